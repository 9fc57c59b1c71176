"""Dense image-to-pattern correspondences: for every pixel, which panel it shows and where on that panel it sits.

DensePose-style (Güler et al. 2018): a panel classification (background + one class per pattern panel), and per
panel a (u, v) regression in that panel's own bounding box of the atlas, the loss applied only on the true panel's
channels, so UV is never averaged across a seam. Beside them, the garment shading (to de-shade the colours copied
from the image) and a confidence (the probability that the pixel's read position is within
:data:`CONFIDENT_CM` of the truth), which weights the pixel in the splat (:mod:`unwarp.splat`).

The result is one named structure, :class:`Correspondence2D` (like DensePose's chart result): coverage, panel, UV,
shading, confidence and the framing box; the splat, the completion, the demo and the evaluation consume it.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass
from functools import lru_cache

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from torch.nn.utils.fusion import fuse_conv_bn_eval

import patterns

from .errors import UnwarpError

POSE_CH = 6  # known-pose input channels (:func:`pose_input`): (u, v), coverage, normal (x, y, z)
CONFIDENT_CM = 1.5  # a pixel read within this many cm of fabric of its true position counts as read right
LUT_RES = 1024  # texels of the panel look-up image (UV -> panel)


# ------------------------------------------------------------------------------------------------ panel layout
@dataclass(frozen=True)
class PanelLayout:
    """Where each panel lies in a garment's atlas.

    Attributes:
        names: Panel names, in ``pattern.panel_order`` (panel ``k`` is class ``k + 1``; class 0 is background).
        lo, hi: (P, 2) float atlas-UV corners of each panel's bounding box (v up).
        side: Atlas side [m] (1 UV unit = ``side`` meters of fabric).
        lut: (L, L) int16 panel index of each texel of an ``L`` x ``L`` atlas image (row 0 at the top), -1 off the
            panels.
    """

    names: tuple[str, ...]
    lo: np.ndarray
    hi: np.ndarray
    side: float
    lut: np.ndarray

    @property
    def n_panels(self) -> int:
        return len(self.names)

    def tensors(self, device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(lo (P, 2), hi (P, 2), lut (L, L) long)`` on ``device``."""
        d = torch.device(device)
        return (torch.from_numpy(self.lo).float().to(d), torch.from_numpy(self.hi).float().to(d),
                torch.from_numpy(self.lut.astype(np.int64)).to(d))


@lru_cache(maxsize=8)
def panel_layout(garment: str, lut_res: int = LUT_RES) -> PanelLayout:
    """The :class:`PanelLayout` of an installed garment (``"tshirt"``, ``"pants"``)."""

    return layout_of_atlas(patterns.Atlas(patterns.load(garment)), lut_res)


def layout_of_atlas(atlas, lut_res: int = LUT_RES) -> PanelLayout:
    """The :class:`PanelLayout` of a :class:`patterns.Atlas`."""
    lut = atlas.panel_id_image(lut_res)
    names = tuple(atlas.pattern.panel_order)
    lo, hi = np.zeros((len(names), 2)), np.zeros((len(names), 2))
    for k, _ in enumerate(names):
        r, c = np.nonzero(lut == k)
        # texel edges, not centres: the box holds every UV of the panel
        lo[k] = [c.min() / lut_res, 1 - (r.max() + 1) / lut_res]
        hi[k] = [(c.max() + 1) / lut_res, 1 - r.min() / lut_res]
    return PanelLayout(names, lo, hi, float(atlas.side), lut)


def panel_of_uv(uv: torch.Tensor, lut: torch.Tensor) -> torch.Tensor:
    """Panel index (-1 off the panels or where ``u < 0``) of atlas UVs ``(..., 2)``, nearest texel of ``lut``."""
    n = lut.shape[0]
    c = (uv[..., 0] * n).long().clamp(0, n - 1)
    r = ((1 - uv[..., 1]) * n).long().clamp(0, n - 1)
    p = lut[r, c]
    return torch.where(uv[..., 0] >= 0, p, torch.full_like(p, -1))


# ------------------------------------------------------------------------------------------------ targets
def frame_targets(uv: torch.Tensor, coverage: torch.Tensor, shading: torch.Tensor, grid: torch.Tensor,
                  lut: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The renderer's correspondences resampled through a crop grid, exactly as the image was framed.

    Bilinear inside a panel; nearest where the bilinear value straddles a seam (its UV falls on another panel than
    the nearest pixel's) or the silhouette (a neighbour is not garment).

    Args:
        uv: (N, H, W, 2) atlas UV (-1 off the garment). coverage: (N, H, W) garment coverage in [0, 1].
        shading: (N, H, W, 3) garment shading. grid: (N, S, S, 2) ``grid_sample`` grid (:func:`unwarp.data.crop_grid`).
        lut: (L, L) long panel look-up (:meth:`PanelLayout.tensors`).

    Returns:
        ``(uv (N, S, S, 2), panel (N, S, S) long: 0 background, k + 1 panel k, shading (N, S, S, 3))``.
    """
    uvc = uv.float().permute(0, 3, 1, 2)
    hard = (coverage >= 0.5).float()[:, None]
    kw = dict(padding_mode="zeros", align_corners=False)
    uv_near = F.grid_sample(uvc, grid, mode="nearest", **kw).permute(0, 2, 3, 1)
    g_near = F.grid_sample(hard, grid, mode="nearest", **kw)[:, 0] > 0.5
    uv_bil = F.grid_sample(uvc, grid, mode="bilinear", **kw).permute(0, 2, 3, 1)
    g_bil = F.grid_sample(hard, grid, mode="bilinear", **kw)[:, 0]
    p_near = panel_of_uv(uv_near, lut)
    p_bil = panel_of_uv(uv_bil, lut)
    smooth = (g_bil > 0.999) & (p_bil == p_near)
    out_uv = torch.where(smooth[..., None], uv_bil, uv_near)
    panel = torch.where(g_near & (p_near >= 0), p_near + 1, torch.zeros_like(p_near))
    out_uv = torch.where(panel[..., None] > 0, out_uv, torch.full_like(out_uv, -1.0))
    sh = F.grid_sample(shading.float().permute(0, 3, 1, 2), grid, mode="bilinear", **kw).permute(0, 2, 3, 1)
    return out_uv, panel, sh


def pose_input(uv: torch.Tensor, coverage: torch.Tensor, normal: torch.Tensor, grid: torch.Tensor,
               lut: torch.Tensor) -> torch.Tensor:
    """Known-pose maps (:mod:`unwarp.posemaps`) framed exactly like the image, as the correspondence network's pose
    input: (N, POSE_CH, S, S) channels (u, v) * 2 - 1, coverage, normal (x, y, z), all 0 where the drape does not cover
    the framed pixel (resampled as :func:`frame_targets` resamples the targets).

    Args:
        uv: (N, H, W, 2) atlas UV (-1 off the drape). coverage: (N, H, W) in [0, 1]. normal: (N, H, W, 3) unit
            normal in the camera's frame. grid: (N, S, S, 2) crop grid. lut: (L, L) long panel look-up.
    """
    t_uv, panel, nrm = frame_targets(uv, coverage, normal, grid, lut)
    on = (panel > 0).float()[:, None]
    return torch.cat([t_uv.permute(0, 3, 1, 2) * 2 - 1, on, nrm.permute(0, 3, 1, 2)], 1) * on


# ------------------------------------------------------------------------------------------------ the result
@dataclass
class Correspondence2D:
    """What the correspondence network read from framed images (batched; one image: N = 1).

    Attributes:
        coverage: (N, S, S) garment probability.
        panel: (N, S, S) long panel index (-1: background).
        uv: (N, S, S, 2) atlas UV (v up) on the read panel (-1 on background).
        shading: (N, S, S, 3) garment shading (image colour = fabric colour x shading).
        confidence: (N, S, S) probability that the pixel's UV is within :data:`CONFIDENT_CM` of the truth.
        box: (N, 3) the framing ``(center_x, center_y, side)`` in pixels of the input image.
        image_size: ``(H, W)`` of the input image the box refers to.
        logits: (N, 3P + 5, S, S) the network's raw output (for full-resolution resampling, :mod:`unwarp.splat`).
    """

    coverage: torch.Tensor
    panel: torch.Tensor
    uv: torch.Tensor
    shading: torch.Tensor
    confidence: torch.Tensor
    box: torch.Tensor
    image_size: tuple[int, int]
    logits: torch.Tensor

    def __len__(self) -> int:
        return int(self.coverage.shape[0])

    def uv_image(self) -> np.ndarray:
        """(N, S, S, 3) uint8 picture of the read correspondence: (u, v, panel shade) as RGB, black background."""
        return uv_picture(self.uv, self.panel)


def uv_picture(uv: torch.Tensor, panel: torch.Tensor) -> np.ndarray:
    """(N, S, S, 3) uint8: u as red, v as green, the panel's index as blue, black where ``panel < 0``."""
    uv = torch.nan_to_num(uv, nan=0.0)  # background pixels may carry no UV (NaN)
    u = uv[..., 0].clamp(0, 1)
    v = uv[..., 1].clamp(0, 1)
    b = 0.25 + 0.75 * (panel.clamp(min=0) % 4).float() / 3
    rgb = torch.where((panel >= 0)[..., None], torch.stack([u, v, b], -1), torch.zeros(()))
    return (rgb.cpu().numpy() * 255 + 0.5).astype(np.uint8)


def decode(logits: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> dict[str, torch.Tensor]:
    """The network's raw output (N, 3P + 5, ...) -> per-pixel ``coverage, panel, uv, shading, confidence, prob``.

    Channels: P + 1 panel logits (0: background), 2P per-panel box coordinates (sigmoid), 3 shading (softplus),
    1 confidence logit. Works on any spatial shape (the splat decodes upsampled logits)."""
    p = lo.shape[0]
    prob = logits[:, :p + 1].float().softmax(1)
    panel = prob[:, 1:].max(1).indices  # the first maximum, as argmax, but 6x faster on the CPU (torch 2.13)
    garment = prob[:, 0] < 0.5
    st = torch.sigmoid(logits[:, p + 1:3 * p + 1].float())
    n, _, *sp = st.shape
    st = st.view(n, p, 2, *sp)
    sel = st.gather(1, panel[:, None, None].expand(n, 1, 2, *sp))[:, 0]  # (N, 2, ...)
    lo_p = lo[panel].movedim(-1, 1)
    hi_p = hi[panel].movedim(-1, 1)
    uv = (lo_p + sel * (hi_p - lo_p)).movedim(1, -1)
    shading = F.softplus(logits[:, 3 * p + 1:3 * p + 4].float()).movedim(1, -1)
    conf = torch.sigmoid(logits[:, 3 * p + 4].float())
    panel = torch.where(garment, panel, torch.full_like(panel, -1))
    uv = torch.where(garment[..., None], uv, torch.full_like(uv, -1.0))
    return dict(coverage=1 - prob[:, 0], panel=panel, uv=uv, shading=shading, confidence=conf, prob=prob)


# ------------------------------------------------------------------------------------------------ the network
@dataclass
class CorrespondenceConfig:
    """The correspondence U-Net.

    Attributes:
        n_panels: Pattern panels P (classes: P + 1). res: Input size S (a multiple of ``2 ** len(widths)``).
        widths: Channels per resolution level, full resolution first (each later level halves the resolution).
        in_ch: Input channels (RGB). blocks: Residual blocks at the lowest level.
        pose_ch: Known-pose input channels (:func:`pose_input`; 0: the image alone). A network with them reads an
            image without a pose too (those channels zero, as one training pair in :attr:`unwarp.train_dense.
            DenseConfig.pose_drop` is).
    """

    n_panels: int
    res: int = 256
    widths: tuple[int, ...] = (16, 32, 64, 96, 128, 192)
    in_ch: int = 3
    blocks: int = 2
    pose_ch: int = 0

    @property
    def out_ch(self) -> int:
        return 3 * self.n_panels + 5

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> CorrespondenceConfig:
        d = dict(d)
        d["widths"] = tuple(d["widths"])
        return cls(**d)


def _conv(ci: int, co: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(ci, co, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(co),
                         nn.ReLU(inplace=True))


def fold_batchnorms(module: nn.Module) -> nn.Module:
    """An inference copy of ``module`` whose every BatchNorm2d right after a Conv2d (in one ``nn.Sequential``) is
    folded into that convolution (:func:`torch.nn.utils.fusion.fuse_conv_bn_eval`; the norm becomes an identity):
    the same outputs up to float rounding, one pass over the feature map fewer per convolution on the CPU and one
    kernel launch fewer on a GPU. The module itself is left as it is (training keeps its norms)."""
    out = copy.deepcopy(module).eval()
    for seq in [m for m in out.modules() if isinstance(m, nn.Sequential)]:
        for i in range(len(seq) - 1):
            if isinstance(seq[i], nn.Conv2d) and isinstance(seq[i + 1], nn.BatchNorm2d):
                seq[i] = fuse_conv_bn_eval(seq[i], seq[i + 1])
                seq[i + 1] = nn.Identity()
    return out


class _Res(nn.Module):
    def __init__(self, c: int):
        super().__init__()
        self.a, self.b = _conv(c, c), nn.Sequential(nn.Conv2d(c, c, 3, padding=1, bias=False), nn.BatchNorm2d(c))

    def forward(self, x):
        return F.relu(x + self.b(self.a(x)))


class _GlobalContext(nn.Module):
    """Every position gets an MLP of the whole map's mean added (one decision per image, e.g. front or back view,
    instead of a patchwork of local ones)."""

    def __init__(self, c: int):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(c, c), nn.ReLU(inplace=True), nn.Linear(c, c))
        nn.init.zeros_(self.mlp[-1].weight)  # starts as the identity
        nn.init.zeros_(self.mlp[-1].bias)

    def forward(self, x):
        return x + self.mlp(x.mean((2, 3)))[:, :, None, None]


class UNet(nn.Module):
    """A U-Net: a stride-2 convolution and a 3x3 convolution per level down, residual blocks with a global context
    at the lowest level, bilinear upsampling, the skip concatenated and two 3x3 convolutions per level up, a 1x1
    head. BatchNorm (inference is batch 1)."""

    def __init__(self, in_ch: int, out_ch: int, widths: tuple[int, ...], blocks: int = 2):
        super().__init__()
        self.stem = nn.Sequential(_conv(in_ch, widths[0]), _conv(widths[0], widths[0]))
        self.down = nn.ModuleList(nn.Sequential(_conv(a, b, 2), _conv(b, b))
                                  for a, b in zip(widths, widths[1:], strict=False))
        mid = []
        for _ in range(blocks):
            mid += [_Res(widths[-1]), _GlobalContext(widths[-1])]
        self.mid = nn.Sequential(*mid)
        self.up = nn.ModuleList(nn.Sequential(_conv(b + a, a), _conv(a, a))
                                for a, b in zip(widths[:-1][::-1], widths[1:][::-1], strict=True))
        self.head = nn.Conv2d(widths[0], out_ch, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = [self.stem(x)]
        for d in self.down:
            skips.append(d(skips[-1]))
        y = self.mid(skips.pop())
        for u in self.up:
            s = skips.pop()
            y = u(torch.cat([F.interpolate(y, size=s.shape[-2:], mode="bilinear", align_corners=False), s], 1))
        return self.head(y)


class CorrespondenceNet(nn.Module):
    """Framed RGB image (N, 3, S, S) in [0, 1] -> raw correspondence logits (N, 3P + 5, S, S) (:func:`decode`).
    Two coordinate channels are appended to the input (CoordConv), then, with ``cfg.pose_ch``, the known-pose
    input (N, pose_ch, S, S) (:func:`pose_input`; zeros when ``pose`` is None: no pose given). Appended last, so a
    network without them warm-starts one with them (the new input weights zero: the same outputs)."""

    def __init__(self, cfg: CorrespondenceConfig):
        super().__init__()
        self.cfg = cfg
        self.net = UNet(cfg.in_ch + 2 + cfg.pose_ch, cfg.out_ch, cfg.widths, cfg.blocks)

    def forward(self, image: torch.Tensor, pose: torch.Tensor | None = None) -> torch.Tensor:
        n, _, h, w = image.shape
        ys = torch.linspace(-1, 1, h, device=image.device, dtype=image.dtype)
        xs = torch.linspace(-1, 1, w, device=image.device, dtype=image.dtype)
        yy, xx = torch.meshgrid(ys, xs, indexing="ij")
        coords = torch.stack([xx, yy])[None].expand(n, 2, h, w)  # where in the frame (CoordConv)
        xs_in = [image * 2 - 1, coords]
        if self.cfg.pose_ch:
            xs_in.append(image.new_zeros(n, self.cfg.pose_ch, h, w) if pose is None else pose.to(image.dtype))
        elif pose is not None:
            raise UnwarpError("this correspondence network takes no known-pose input (pose_ch 0)")
        return self.net(torch.cat(xs_in, 1))


# ------------------------------------------------------------------------------------------------ the loss
def correspondence_loss(logits: torch.Tensor, uv: torch.Tensor, panel: torch.Tensor, shading: torch.Tensor,
                        lo: torch.Tensor, hi: torch.Tensor, side: float) -> tuple[torch.Tensor, dict]:
    """Cross-entropy of the classes (background + panels), and of the panels alone on garment pixels, + UV L1 in cm
    on the true panel's channels + shading L1 + confidence BCE.

    Args:
        logits: (N, 3P + 5, S, S). uv, panel, shading: the framed targets (:func:`frame_targets`).
        lo, hi: (P, 2) panel boxes. side: Atlas side [m].

    Returns:
        ``(loss, logs)``; logs hold the median UV error [cm] of the garment pixels, the panel accuracy and the
        coverage IoU of the batch.
    """
    p = lo.shape[0]
    logits = logits.float()
    ce = F.cross_entropy(logits[:, :p + 1], panel)
    g = panel > 0
    # the panel alone, on garment pixels (the full cross-entropy is mostly the easy background)
    ce_panel = (F.cross_entropy(logits[:, 1:p + 1], (panel - 1).clamp(min=0), reduction="none") * g).sum() \
        / g.sum().clamp(min=1)
    n, _, s1, s2 = logits.shape
    st = torch.sigmoid(logits[:, p + 1:3 * p + 1]).view(n, p, 2, s1, s2)
    tp = (panel - 1).clamp(min=0)
    sel = st.gather(1, tp[:, None, None].expand(n, 1, 2, s1, s2))[:, 0].movedim(1, -1)  # (N, S, S, 2)
    uv_true_panel = lo[tp] + sel * (hi[tp] - lo[tp])
    err_cm = (uv_true_panel - uv).abs() * side * 100
    l_uv = (err_cm.sum(-1) * g).sum() / g.sum().clamp(min=1)
    sh = F.softplus(logits[:, 3 * p + 1:3 * p + 4]).movedim(1, -1)
    l_sh = ((sh - shading).abs().mean(-1) * g).sum() / g.sum().clamp(min=1)
    with torch.no_grad():
        d = decode(logits, lo, hi)
        read_err = ((d["uv"] - uv).norm(dim=-1) * side * 100)
        right = g & (d["panel"] == panel - 1) & (read_err < CONFIDENT_CM)
        where = g | (d["panel"] >= 0)
    l_conf = (F.binary_cross_entropy_with_logits(logits[:, 3 * p + 4], right.float(), reduction="none")
              * where).sum() / where.sum().clamp(min=1)
    loss = ce + ce_panel + 0.1 * l_uv + 2.0 * l_sh + 0.2 * l_conf
    with torch.no_grad():
        pg = d["panel"] >= 0
        iou = float((pg & g).sum() / (pg | g).sum().clamp(min=1))
        acc = float(((d["panel"] == panel - 1) & g).sum() / g.sum().clamp(min=1))
        med = float(read_err[g].median()) if bool(g.any()) else float("nan")
    return loss, {"ce": float(ce.detach()), "uv_cm": float(l_uv.detach()), "shade": float(l_sh.detach()),
                  "conf": float(l_conf.detach()), "median_cm": med, "panel_acc": acc, "iou": iou}


def logits_of_truth(uv: torch.Tensor, panel: torch.Tensor, shading: torch.Tensor, lo: torch.Tensor,
                    hi: torch.Tensor, *, sharp: float = 30.0) -> torch.Tensor:
    """Raw logits (N, 3P + 5, S, S) that :func:`decode` reads back as the given correspondences (the renderer's
    truth, for tests and for the oracle rows: the splat of the true correspondences).

    Args:
        uv: (N, S, S, 2) atlas UV. panel: (N, S, S) long class (0 background, k + 1 panel k). shading: (N, S, S, 3).
        lo, hi: (P, 2) panel boxes. sharp: Logit margin of the true panel class.
    """
    p = lo.shape[0]
    n, s1, s2 = panel.shape
    cls = F.one_hot(panel.clamp(0, p), p + 1).movedim(-1, 1).float() * 2 * sharp - sharp
    tp = (panel - 1).clamp(min=0)
    st = ((uv - lo[tp]) / (hi[tp] - lo[tp])).clamp(1e-4, 1 - 1e-4)
    box = torch.logit(st).movedim(-1, 1)  # (N, 2, S, S): every panel's channels hold the true panel's coordinates
    boxes = box[:, None].expand(n, p, 2, s1, s2).reshape(n, 2 * p, s1, s2)
    sh = shading.clamp(min=1e-3).movedim(-1, 1)
    inv_softplus = sh + torch.log(-torch.expm1(-sh))
    conf = torch.full((n, 1, s1, s2), sharp, device=uv.device)
    return torch.cat([cls, boxes, inv_softplus, conf], 1)
