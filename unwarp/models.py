"""The Texture Unwarper and its baselines: plain ``nn.Module`` s built from dataclass configs.

``TextureUnwarper(I) = D_t(M(E_i(I)))``: an image autoencoder (E_i, D_i) on input images, a texture autoencoder
(E_t, D_t) on atlas textures, and a latent mapper M between their latent spaces (DeepIron, Kwon & Lee 2023). Latents
are spatial maps (``latent_res`` x ``latent_res`` x ``latent_ch``) or flat vectors (``flat_dim``); the mapper mixes
all positions (image space and atlas space are not aligned), with MLP-Mixer blocks. The direct U-Net is the learned
baseline: the same encoder and decoder, trained image -> atlas with skip connections.

Channel widths stay narrow at full resolution and grow at low resolution (where compute is cheap).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
import torch.nn as nn
import torch.nn.functional as F


@dataclass
class AEConfig:
    """An autoencoder.

    Attributes:
        in_ch: Input channels (3 for textures; 4 for images: RGB + garment mask). out_ch: Output channels.
        res: Input/output resolution (a multiple of ``2 ** len(widths)``).
        widths: Channels after each stride-2 stage (the resolution halves at every stage).
        blocks: Residual blocks at the lowest resolution.
        latent_ch: Channels of the spatial latent. flat_dim: If > 0, a flat latent vector of this size instead.
        chroma_gain: Gain on the colour (chroma) part of the RGB input, around its per-pixel channel mean (1: plain
            RGB). Chroma carries a small part of a fabric's variance (std 0.11 against luminance 0.28 on the training
            textures), so a plain-RGB network learns it far later than brightness (:func:`scale_chroma`). The same
            gain on the output logits saturates the sigmoid at the start and stops learning
            (``benchmarks/colour_probe.py``).
    """

    in_ch: int = 3
    out_ch: int = 3
    res: int = 128
    widths: tuple[int, ...] = (16, 32, 64, 128)
    blocks: int = 2
    latent_ch: int = 32
    flat_dim: int = 0
    chroma_gain: float = 1.0

    @property
    def latent_res(self) -> int:
        return self.res // 2 ** len(self.widths)


@dataclass
class MapperConfig:
    """The latent mapper: ``depth`` MLP-Mixer blocks over the latent's positions (or an MLP for flat latents)."""

    in_ch: int = 32
    out_ch: int = 32
    in_res: int = 8
    out_res: int = 8
    width: int = 256
    depth: int = 4
    flat_in: int = 0
    flat_out: int = 0


@dataclass
class UnwarperConfig:
    """Everything the staged Texture Unwarper and the U-Net baseline are built from."""

    image: AEConfig = field(default_factory=lambda: AEConfig(in_ch=4, out_ch=3))
    texture: AEConfig = field(default_factory=AEConfig)
    mapper: MapperConfig = field(default_factory=MapperConfig)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> UnwarperConfig:
        img, tex = dict(d["image"]), dict(d["texture"])
        img["widths"], tex["widths"] = tuple(img["widths"]), tuple(tex["widths"])
        return cls(AEConfig(**img), AEConfig(**tex), MapperConfig(**d["mapper"]))


def scale_chroma(x: torch.Tensor, gain: float, center: float = 0.0) -> torch.Tensor:
    """``x`` (N, C >= 3, H, W) with the chroma of its first three channels (their deviation from the per-pixel
    channel mean) multiplied by ``gain``; ``center`` is subtracted first and added back (0.5 for images in [0, 1])."""
    if gain == 1.0:
        return x
    rgb = x[:, :3] - center
    y = rgb.mean(1, keepdim=True)
    return torch.cat([center + y + gain * (rgb - y), x[:, 3:]], 1)


def _norm(c: int) -> nn.Module:
    """No normalization. A per-sample norm (GroupNorm, as first built) removes each image's mean and contrast per
    channel group at every layer, and the autoencoders then lost the garment's colors (grey reconstructions after
    thousands of steps); the networks train without one from :func:`init_weights` instead."""
    return nn.Identity()


def init_weights(module: nn.Module) -> nn.Module:
    """Variance-preserving initialization for SiLU networks without normalization: every convolution's weights
    ~ N(0, gain^2 / fan_in) with the SiLU gain (1.68; a transposed stride-2 convolution's fan-in is a quarter of its
    kernel), zero biases, and the last convolution of every residual block at zero (each block starts as the
    identity). Kaiming's ReLU gain lets the signal shrink by ~0.7 a layer: the latents of these stacks started 20x
    too small and the networks learned colors only after thousands of steps."""
    silu_gain = 1.68  # 1 / sqrt(E[silu(x)^2]) for x ~ N(0, 1)
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
            k = m.kernel_size[0] * m.kernel_size[1]
            if isinstance(m, nn.ConvTranspose2d):
                fan_in = m.in_channels * k / (m.stride[0] * m.stride[1])
            else:
                fan_in = m.in_channels // m.groups * k
            nn.init.normal_(m.weight, 0.0, silu_gain / fan_in**0.5)
            nn.init.zeros_(m.bias)
    for m in module.modules():
        if isinstance(m, ResBlock):
            nn.init.zeros_(m.body[-1].weight)
    return module


class ResBlock(nn.Module):
    def __init__(self, c: int):
        super().__init__()
        self.body = nn.Sequential(_norm(c), nn.SiLU(), nn.Conv2d(c, c, 3, padding=1), _norm(c), nn.SiLU(),
                                  nn.Conv2d(c, c, 3, padding=1))

    def forward(self, x):
        return x + self.body(x)


class Encoder(nn.Module):
    """(N, in_ch, R, R) -> latent (N, latent_ch, r, r) or (N, flat_dim); ``features`` also returns every stage."""

    def __init__(self, cfg: AEConfig):
        super().__init__()
        self.cfg = cfg
        stages, c = [], cfg.in_ch
        for w in cfg.widths:
            stages.append(nn.Sequential(nn.Conv2d(c, w, 4, stride=2, padding=1), _norm(w), nn.SiLU(),
                                        nn.Conv2d(w, w, 3, padding=1), _norm(w), nn.SiLU()))
            c = w
        self.stages = nn.ModuleList(stages)
        self.mid = nn.Sequential(*[ResBlock(c) for _ in range(cfg.blocks)])
        self.to_latent = nn.Conv2d(c, cfg.latent_ch, 1)
        r = cfg.latent_res
        self.flat = nn.Linear(cfg.latent_ch * r * r, cfg.flat_dim) if cfg.flat_dim else None

    def features(self, x):
        x = scale_chroma(x, self.cfg.chroma_gain, 0.5) if self.cfg.in_ch >= 3 else x
        feats = []
        for s in self.stages:
            x = s(x)
            feats.append(x)
        x = self.mid(x)
        z = self.to_latent(x)
        if self.flat is not None:
            z = self.flat(z.flatten(1))
        return z, feats

    def forward(self, x):
        return self.features(x)[0]


class Decoder(nn.Module):
    """Latent -> (N, out_ch, R, R) in [0, 1]; optional skip features (the U-Net) are concatenated per stage."""

    def __init__(self, cfg: AEConfig, skip_widths: tuple[int, ...] | None = None):
        super().__init__()
        self.cfg = cfg
        r = cfg.latent_res
        ws = list(cfg.widths)[::-1]
        self.unflat = nn.Linear(cfg.flat_dim, cfg.latent_ch * r * r) if cfg.flat_dim else None
        self.from_latent = nn.Conv2d(cfg.latent_ch, ws[0], 3, padding=1)
        self.mid = nn.Sequential(*[ResBlock(ws[0]) for _ in range(cfg.blocks)])
        skips = list(skip_widths[::-1]) if skip_widths else [0] * len(ws)
        ups, c = [], ws[0]
        outs = ws[1:] + [max(ws[-1] // 2, 8)]
        for w, s in zip(outs, skips, strict=True):
            ups.append(nn.Sequential(nn.Conv2d(c + s, c, 3, padding=1), _norm(c), nn.SiLU(),
                                     nn.ConvTranspose2d(c, w, 4, stride=2, padding=1), _norm(w), nn.SiLU()))
            c = w
        self.ups = nn.ModuleList(ups)
        self.out = nn.Conv2d(c, cfg.out_ch, 3, padding=1)

    def forward(self, z, skips=None):
        if self.unflat is not None:
            r = self.cfg.latent_res
            z = self.unflat(z).view(-1, self.cfg.latent_ch, r, r)
        x = self.mid(self.from_latent(z))
        for k, up in enumerate(self.ups):
            if skips is not None:
                s = skips[-1 - k]
                x = torch.cat([x, F.interpolate(s, size=x.shape[-2:], mode="bilinear", align_corners=False)], 1)
            x = up(x)
        return torch.sigmoid(self.out(x))


class Autoencoder(nn.Module):
    def __init__(self, cfg: AEConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = Encoder(cfg)
        self.decoder = Decoder(cfg)
        init_weights(self)

    def forward(self, x):
        return self.decoder(self.encoder(x))


class TextureAutoencoder(Autoencoder):
    """E_t, D_t on (N, 3, R, R) atlas textures."""


class ImageAutoencoder(Autoencoder):
    """E_i, D_i on (N, 4, S, S) images (RGB + garment mask) -> (N, 3, S, S) RGB."""


class MixerBlock(nn.Module):
    """Token mixing (across latent positions) then channel mixing, each a residual MLP."""

    def __init__(self, tokens: int, ch: int, hidden: int):
        super().__init__()
        self.n1, self.n2 = nn.LayerNorm(ch), nn.LayerNorm(ch)
        self.tok = nn.Sequential(nn.Linear(tokens, hidden), nn.GELU(), nn.Linear(hidden, tokens))
        self.chn = nn.Sequential(nn.Linear(ch, 2 * ch), nn.GELU(), nn.Linear(2 * ch, ch))

    def forward(self, x):  # (N, T, C)
        x = x + self.tok(self.n1(x).transpose(1, 2)).transpose(1, 2)
        return x + self.chn(self.n2(x))


class LatentMapper(nn.Module):
    """M: image latent -> texture latent. Spatial latents: Mixer blocks over all positions; flat latents: an MLP."""

    def __init__(self, cfg: MapperConfig):
        super().__init__()
        self.cfg = cfg
        if cfg.flat_in:
            self.mlp = nn.Sequential(nn.Linear(cfg.flat_in, cfg.width * 4), nn.GELU(),
                                     *[m for _ in range(cfg.depth - 1)
                                       for m in (nn.Linear(cfg.width * 4, cfg.width * 4), nn.GELU())],
                                     nn.Linear(cfg.width * 4, cfg.flat_out))
            return
        t_in, t_out = cfg.in_res**2, cfg.out_res**2
        hid = cfg.width
        self.proj_in = nn.Linear(cfg.in_ch, hid)
        self.pos = nn.Parameter(torch.zeros(1, t_in, hid))
        self.resize = nn.Linear(t_in, t_out) if t_in != t_out else nn.Identity()
        self.blocks = nn.Sequential(*[MixerBlock(t_out, hid, 2 * t_out) for _ in range(cfg.depth)])
        self.norm = nn.LayerNorm(hid)
        self.proj_out = nn.Linear(hid, cfg.out_ch)

    def forward(self, z):
        if self.cfg.flat_in:
            return self.mlp(z)
        n = z.shape[0]
        x = self.proj_in(z.flatten(2).transpose(1, 2)) + self.pos
        x = self.resize(x.transpose(1, 2)).transpose(1, 2)
        x = self.proj_out(self.norm(self.blocks(x)))
        r = self.cfg.out_res
        return x.transpose(1, 2).reshape(n, self.cfg.out_ch, r, r)


class TextureUnwarper(nn.Module):
    """``D_t(M(E_i(I)))``: (N, 4, S, S) image + mask -> (N, 3, R, R) atlas texture."""

    def __init__(self, cfg: UnwarperConfig):
        super().__init__()
        self.cfg = cfg
        self.image_ae = ImageAutoencoder(cfg.image)
        self.texture_ae = TextureAutoencoder(cfg.texture)
        self.mapper = LatentMapper(cfg.mapper)
        init_weights(self)

    def forward(self, x):
        return self.texture_ae.decoder(self.mapper(self.image_ae.encoder(x)))


class DirectUNet(nn.Module):
    """The learned baseline (pix2pix-like generator): image -> atlas with skip connections, the unwarper's encoder,
    mapper and decoder shapes, trained end to end."""

    def __init__(self, cfg: UnwarperConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = Encoder(cfg.image)
        self.mapper = LatentMapper(cfg.mapper)
        self.decoder = Decoder(cfg.texture, skip_widths=cfg.image.widths)
        init_weights(self)

    def forward(self, x):
        z, feats = self.encoder.features(x)
        return self.decoder(self.mapper(z), skips=feats)


def unwarper_config(image_res: int = 128, atlas_res: int = 128, *, widths=(16, 32, 64, 128), latent_ch: int = 32,
                    flat_dim: int = 0, mapper_width: int = 256, mapper_depth: int = 4) -> UnwarperConfig:
    """A consistent config: both autoencoders, and a mapper between their latents."""
    img = AEConfig(in_ch=4, out_ch=3, res=image_res, widths=tuple(widths), latent_ch=latent_ch, flat_dim=flat_dim)
    tex = AEConfig(in_ch=3, out_ch=3, res=atlas_res, widths=tuple(widths), latent_ch=latent_ch, flat_dim=flat_dim)
    mp = MapperConfig(in_ch=latent_ch, out_ch=latent_ch, in_res=img.latent_res, out_res=tex.latent_res,
                      width=mapper_width, depth=mapper_depth, flat_in=flat_dim, flat_out=flat_dim)
    return UnwarperConfig(img, tex, mp)


@dataclass
class FusionConfig:
    """The pose-aware hybrid's atlas-space U-Net: (unwarper atlas, projected atlas, visibility, atlas mask) -> atlas."""

    res: int = 128
    widths: tuple[int, ...] = (16, 32, 64)
    blocks: int = 2
    global_color: bool = False  # also feed the seen texels' mean and spread of colour, everywhere (see AtlasFusion)

    @classmethod
    def from_dict(cls, d: dict) -> FusionConfig:
        return cls(**{**d, "widths": tuple(d["widths"])})


def seen_color_stats(projected: torch.Tensor, visible: torch.Tensor) -> torch.Tensor:
    """(N, 7) per image: mean and standard deviation of the projected colour over the visible texels, and the
    visible fraction (zeros where nothing is seen). projected: (N, 3, R, R), visible: (N, 1, R, R)."""
    w = visible.float()
    n = w.sum((2, 3)).clamp(min=1)
    mean = (projected * w).sum((2, 3)) / n
    var = (((projected - mean[..., None, None]) ** 2) * w).sum((2, 3)) / n
    return torch.cat([mean, var.clamp(min=0).sqrt(), w.mean((2, 3))], 1)


class AtlasFusion(nn.Module):
    """A small U-Net in atlas space; the projection's colors, where visible, pass through a learned gate so sharp
    visible texels survive and hidden ones come from the unwarper's prior. With ``global_color`` the seen texels'
    colour statistics (:func:`seen_color_stats`) are broadcast to every texel: a U-Net's reach is a few dozen
    texels, and the panels the view hides lie elsewhere in the atlas than the ones it sees."""

    def __init__(self, cfg: FusionConfig):
        super().__init__()
        self.cfg = cfg
        cin = 8 + (7 if cfg.global_color else 0)
        ae = AEConfig(in_ch=cin, out_ch=4, res=cfg.res, widths=tuple(cfg.widths), blocks=cfg.blocks,
                      latent_ch=cfg.widths[-1])
        self.encoder = Encoder(ae)
        self.decoder = Decoder(ae, skip_widths=tuple(cfg.widths))
        self.stem = nn.Conv2d(cin, 16, 3, padding=1)
        self.head = nn.Conv2d(16 + 4, 4, 3, padding=1)
        init_weights(self)

    def forward(self, unwarped, projected, visible, atlas_mask):
        x = torch.cat([unwarped, projected * visible, visible, atlas_mask.expand_as(visible)], 1)
        if self.cfg.global_color:
            g = seen_color_stats(projected * visible, visible).to(x.dtype)
            x = torch.cat([x, g[..., None, None].expand(-1, -1, *x.shape[-2:])], 1)
        z, feats = self.encoder.features(x)
        y = self.decoder(z, skips=feats)  # sigmoid outputs in [0, 1]
        h = self.head(torch.cat([F.silu(self.stem(x)), y], 1))
        color = torch.sigmoid(h[:, :3])
        gate = torch.sigmoid(h[:, 3:4]) * visible  # trust in the projection, only where it sees
        return gate * projected + (1 - gate) * color


class HybridUnwarper(nn.Module):
    """The Texture Unwarper's atlas fused with the pose-aware projection: ``fusion(D_t(M(E_i(I))), P, V)``."""

    def __init__(self, cfg: UnwarperConfig, fusion: FusionConfig):
        super().__init__()
        self.unwarper = TextureUnwarper(cfg)
        self.fusion = AtlasFusion(fusion)

    def forward(self, x, projected, visible, atlas_mask):
        u = self.unwarper(x)
        if projected.shape[-1] != u.shape[-1]:
            u = F.interpolate(u, size=projected.shape[-2:], mode="bilinear", align_corners=False)
        return self.fusion(u, projected, visible, atlas_mask)
