"""Atlas-space completion: from the splat of what the image showed, the whole atlas.

The network sees, per texel: the splat's colour and weight, the same splat read through each panel's partners
(:func:`partner_maps`: the panel on the garment's other side, front <-> back, and its mirror image, left <-> right,
or the panel itself flipped where it has no left/right twin), each panel's mean seen colour, the atlas mask and the
panel ids, and optionally a prior atlas: the garment's U-Net's whole-atlas guess from the same image
(:class:`UNetPrior`, ``CompletionConfig.prior_ch = 3``), which guesses the hidden panels' fabric as the U-Net does.
It predicts a colour and a blend weight ``a``: the result is ``a * splat + (1 - a) * colour`` where the splat has
weight, the predicted colour elsewhere, so the texels the image showed come straight from the photo unless
the network judges the splat wrong there (a mis-read pixel), and the hidden ones are completed.

It is trained on splats made from the correspondence network's *predicted* UVs on training images
(:mod:`unwarp.train_dense`), so it learns to repair that network's errors.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from .correspondence import PanelLayout, UNet
from .data import crop_to_garment
from .errors import UnwarpError
from .models import DirectUNet


def _swap(name: str, a: str, b: str) -> str:
    return name.replace(a, "\0").replace(b, a).replace("\0", b)


def partners(names) -> list[tuple[int, int]]:
    """Per panel, ``(other side, mirror twin)`` panel indices (-1: none): the other side swaps ``front`` and
    ``back`` in the name; the twin swaps ``_l`` and ``_r`` (a panel without one is its own, flipped, twin)."""
    idx = {n: k for k, n in enumerate(names)}
    out = []
    for n in names:
        other = idx.get(_swap(n, "front", "back"), -1)
        twin_name = _swap(n, "_l", "_r")
        out.append((other if other != idx[n] else -1, idx.get(twin_name, -1)))
    return out


def partner_maps(layout: PanelLayout, res: int) -> np.ndarray:
    """(2, R, R) int64 flat texel index of each texel's partner texel (-1: none, or off the partner's fabric).

    Map 0 (other side): the same position in the partner's bounding box. Map 1 (twin): the position mirrored
    left-right in the twin's box (the twin is the panel itself for a panel without a left/right twin)."""
    lut = layout.lut
    step = lut.shape[0] // res
    ids = lut[step // 2::step, step // 2::step][:res, :res].astype(np.int64)
    out = np.full((2, res, res), -1, np.int64)
    rr, cc = np.nonzero(ids >= 0)
    u = (cc + 0.5) / res
    v = 1 - (rr + 0.5) / res
    pairs = partners(layout.names)
    for k in range(layout.n_panels):
        sel = ids[rr, cc] == k
        if not sel.any():
            continue
        lo, hi = layout.lo[k], layout.hi[k]
        s = (u[sel] - lo[0]) / (hi[0] - lo[0])
        t = (v[sel] - lo[1]) / (hi[1] - lo[1])
        other, twin = pairs[k]
        for m, (q, flip) in enumerate(((other, False), (twin if twin >= 0 else k, True))):
            if q < 0:
                continue
            qs = 1 - s if flip else s
            qu = layout.lo[q, 0] + qs * (layout.hi[q, 0] - layout.lo[q, 0])
            qv = layout.lo[q, 1] + t * (layout.hi[q, 1] - layout.lo[q, 1])
            qc = np.clip((qu * res).astype(np.int64), 0, res - 1)
            qr = np.clip(((1 - qv) * res).astype(np.int64), 0, res - 1)
            good = ids[qr, qc] == q
            tgt = np.where(good, qr * res + qc, -1)
            out[m, rr[sel], cc[sel]] = tgt
    return out


@dataclass
class CompletionConfig:
    """The completion U-Net. n_panels: P. res: Atlas resolution R. widths: channels per level (its first level at
    ``res / scale``: the predicted colour and blend weight are upsampled, the splat stays sharp)."""

    n_panels: int
    res: int = 256
    widths: tuple[int, ...] = (24, 32, 64, 96, 128)
    blocks: int = 1
    scale: int = 2  # the network runs at res / scale; the splat it blends with stays at res
    prior_ch: int = 0  # 3: a prior atlas (the U-Net's, :class:`UNetPrior`) is an input; 0: none

    @property
    def in_ch(self) -> int:
        # splat (3 + weight) x (itself, other side, twin) + panel mean colour (3) + mask + panel one-hot + (x, y)
        # + the prior atlas
        return 4 * 3 + 3 + 1 + self.n_panels + 2 + self.prior_ch

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> CompletionConfig:
        d = dict(d)
        d["widths"] = tuple(d["widths"])
        return cls(**d)


class CompletionNet(nn.Module):
    """``(splat colour (N, 3, R, R), splat weight (N, 1, R, R))`` -> completed atlas (N, 3, R, R) in [0, 1].

    The atlas' constant inputs (mask, panel ids, partner maps) are buffers built from a :class:`PanelLayout`."""

    def __init__(self, cfg: CompletionConfig, layout: PanelLayout):
        super().__init__()
        self.cfg = cfg
        r = cfg.res
        step = layout.lut.shape[0] // r
        ids = torch.from_numpy(layout.lut[step // 2::step, step // 2::step][:r, :r].astype(np.int64))
        self.register_buffer("panel_ids", ids, persistent=False)
        self.register_buffer("partner", torch.from_numpy(partner_maps(layout, r)), persistent=False)
        onehot = F.one_hot(ids.clamp(min=0), layout.n_panels).permute(2, 0, 1).float() * (ids >= 0)
        t = (torch.arange(r) + 0.5) / r * 2 - 1
        yy, xx = torch.meshgrid(t, t, indexing="ij")
        const = torch.cat([(ids >= 0).float()[None], onehot, xx[None], yy[None]])
        self.register_buffer("const", const, persistent=False)
        # (R*R, P) texel -> panel one-hot, zero off the atlas: the panel means' pooling matrix
        self.register_buffer("texel_panel", onehot.flatten(1).T.contiguous(), persistent=False)
        self.net = UNet(cfg.in_ch, 4, cfg.widths, cfg.blocks)

    @property
    def atlas_mask(self) -> torch.Tensor:
        return self.panel_ids >= 0

    def inputs(self, colour: torch.Tensor, weight: torch.Tensor, prior: torch.Tensor | None = None) -> torch.Tensor:
        n, _, r, _ = colour.shape
        w = (weight / (weight + 0.5)).clamp(0, 1)  # a soft "seen" in [0, 1)
        cw = torch.cat([colour * (w > 0), w], 1).flatten(2)  # (N, 4, R*R)
        maps = []
        for m in range(2):
            src = self.partner[m].flatten()
            g = cw[:, :, src.clamp(min=0)] * (src >= 0)
            maps.append(g.view(n, 4, r, r))
        # each panel's mean seen colour, painted over the panel
        oh = self.texel_panel  # (R*R, P)
        ws = (cw[:, 3] @ oh)  # (N, P)
        cs = torch.einsum("ncr,rp->ncp", cw[:, :3] * cw[:, 3:4], oh)
        glob = (cw[:, :3] * cw[:, 3:4]).sum(-1) / cw[:, 3].sum(-1, keepdim=True).clamp(min=1e-6)  # (N, 3)
        pm = torch.where(ws[:, None] > 1e-3, cs / ws[:, None].clamp(min=1e-6), glob[..., None])
        pm_img = (pm @ oh.T).view(n, 3, r, r)
        extra = []
        if self.cfg.prior_ch:
            if prior is None:
                raise UnwarpError("this completion network was trained with a prior atlas (the U-Net's) as an input; "
                                  "none was given")
            if prior.shape[-1] != r:
                prior = F.interpolate(prior.float(), size=(r, r), mode="bilinear", align_corners=False)
            extra = [prior.to(colour.dtype).clamp(0, 1) * self.const[:1]]
        return torch.cat([cw.view(n, 4, r, r), *maps, pm_img, self.const.expand(n, -1, -1, -1), *extra], 1)

    def forward(self, colour: torch.Tensor, weight: torch.Tensor, prior: torch.Tensor | None = None) -> torch.Tensor:
        """Args: colour (N, 3, R, R) de-shaded splat in [0, 1]; weight (N, 1, R, R) its weight; prior (N, 3, R', R')
        a prior atlas in [0, 1] (needed when ``cfg.prior_ch``; resized to R). Returns (N, 3, R, R) in [0, 1]."""
        x = self.inputs(colour, weight, prior) * 2 - 1
        if self.cfg.scale > 1:
            x = F.avg_pool2d(x, self.cfg.scale)
        y = self.net(x)
        if self.cfg.scale > 1:
            y = F.interpolate(y, size=colour.shape[-2:], mode="bilinear", align_corners=False)
        rgb = torch.sigmoid(y[:, :3].float())
        seen = weight > 1e-6
        a = torch.sigmoid(y[:, 3:4].float() + 4.0) * seen  # starts by copying what is seen
        out = a * colour + (1 - a) * rgb
        return torch.where(self.atlas_mask, out, torch.full_like(out, 0.5))


class UNetPrior(nn.Module):
    """The garment's direct U-Net (:class:`unwarp.models.DirectUNet`) as the completion's prior atlas: its
    whole-atlas guess from the image, framed by the garment mask as the U-Net was trained. Made from a file by
    :func:`unwarp.train.load_unet_prior`.

    ``(images (N, 3, H, W) in [0, 1], masks (N, H, W))`` -> (N, 3, R, R) atlas in [0, 1].

    Args:
        model: The U-Net, its weights loaded. garment: Its garment. path: The file it came from (for messages).
        sha: :func:`unwarp.train.file_sha` of that file (a dense file records the prior it was trained with).
    """

    def __init__(self, model: DirectUNet, garment: str, path, sha: str):
        super().__init__()
        self.model = model.eval()
        self.garment = garment
        self.image_res = model.cfg.image.res
        self.path, self.sha = str(path), sha

    def frame(self, images: torch.Tensor, masks: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) images, (N, H, W) masks -> (N, 4, S, S) the U-Net's framed input (image and mask)."""
        img, m = crop_to_garment(images, masks.float(), self.image_res)
        return torch.cat([img, m], 1)

    def forward(self, images: torch.Tensor, masks: torch.Tensor) -> torch.Tensor:
        return self.model(self.frame(images, masks)).float().clamp(0, 1)
