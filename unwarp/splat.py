"""The splat: copy what the image shows onto the atlas, through the read correspondences.

Every pixel of the user's image inside the framing box (at the image's own resolution, not the network's crop) gets
its correspondence by bilinear resampling of the network's raw output (per-panel UV channels are smooth inside a
panel, so resampling them and then taking the most likely panel never mixes two panels), its colour divided by the
read shading, and a weight: the read confidence where the pixel is garment. Colours are accumulated into the atlas
with bilinear weights (each pixel feeds its four nearest texels) and normalised. An image pixel is the front-most
surface by construction: nothing behind it is written.

:func:`push_pull_fill` is the simple fill of the ablation (no learning): the splat's holes are filled from a
weighted image pyramid (a fast approximation of a harmonic fill).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from .correspondence import Correspondence2D, decode, panel_of_uv


def resample_correspondences(logits: torch.Tensor, box: torch.Tensor, xs: torch.Tensor, ys: torch.Tensor,
                             lo: torch.Tensor, hi: torch.Tensor, *, no_background: bool = False) -> dict:
    """The correspondences at image pixel centres ``xs`` (w,) x ``ys`` (h,): bilinear resampling of the network's
    raw output ``logits`` (N, 3P + 5, S, S) read from the framing ``box`` (N, 3), then
    :func:`unwarp.correspondence.decode` (N, h, w, ...). Pixels off the framed crop get no garment. No host
    synchronisation (CUDA-graph safe). ``no_background``: every pixel read as its most likely panel."""
    box = box.float()
    gx = 2 * (xs[None] - box[:, 0:1]) / box[:, 2:3]  # (N, w') the box spans [-1, 1] (align_corners=False)
    gy = 2 * (ys[None] - box[:, 1:2]) / box[:, 2:3]
    n = len(box)
    grid = torch.stack([gx[:, None, :].expand(n, len(ys), len(xs)), gy[:, :, None].expand(n, len(ys), len(xs))], -1)
    lg = F.grid_sample(logits.float(), grid, mode="bilinear", padding_mode="border", align_corners=False)
    if no_background:
        lg[:, 0] = -30.0
    d = decode(lg, lo, hi)
    outside = (grid.abs() > 1).any(-1)  # off the framed crop: nothing was read there
    d["panel"] = torch.where(outside, torch.full_like(d["panel"], -1), d["panel"])
    d["coverage"] = torch.where(outside, torch.zeros_like(d["coverage"]), d["coverage"])
    return d


def box_region(box: torch.Tensor, size) -> tuple[int, int, int, int]:
    """``(x0, y0, x1, y1)``: the integer pixel bounds of the boxes' union (N, 3), clipped to ``size`` = (H, W)."""
    h, w = size
    box = box.float()
    half = box[:, 2] / 2
    x0 = int(max(0, float((box[:, 0] - half).min().floor())))
    y0 = int(max(0, float((box[:, 1] - half).min().floor())))
    x1 = int(min(w, float((box[:, 0] + half).max().ceil())))
    y1 = int(min(h, float((box[:, 1] + half).max().ceil())))
    return x0, y0, max(x1, x0 + 1), max(y1, y0 + 1)


def pixel_correspondences(corr: Correspondence2D, lo: torch.Tensor, hi: torch.Tensor, *, region=None) -> dict:
    """The correspondences of the input image's own pixels (bilinear resampling of ``corr.logits``).

    Args:
        corr: The network's reading. lo, hi: (P, 2) panel boxes (:meth:`PanelLayout.tensors`).
        region: ``(x0, y0, x1, y1)`` integer pixel bounds to resample (default: the boxes' union, clipped).

    Returns:
        :func:`unwarp.correspondence.decode` of the resampled logits, on the ``region`` pixels (N, h, w, ...), plus
        ``region``.
    """
    x0, y0, x1, y1 = box_region(corr.box, corr.image_size) if region is None else region
    dev = corr.logits.device
    xs = torch.arange(x0, x1, device=dev, dtype=torch.float32) + 0.5
    ys = torch.arange(y0, y1, device=dev, dtype=torch.float32) + 0.5
    d = resample_correspondences(corr.logits, corr.box, xs, ys, lo, hi)
    d["region"] = (x0, y0, x1, y1)
    return d


def coverage_mask(corr: Correspondence2D, lo: torch.Tensor, hi: torch.Tensor, size, *,
                  pixels: dict | None = None) -> torch.Tensor:
    """(N, H, W) bool: the input image's pixels ``corr`` reads as garment (``size`` = (H, W)), at full resolution
    (``pixels``: :func:`pixel_correspondences` of ``corr`` when already made)."""
    d = pixel_correspondences(corr, lo, hi) if pixels is None else pixels
    x0, y0, x1, y1 = d["region"]
    out = torch.zeros(len(corr), *size, dtype=torch.bool, device=d["panel"].device)
    out[:, y0:y1, x0:x1] = d["panel"] >= 0
    return out


def splat(image: torch.Tensor, corr: Correspondence2D, lo: torch.Tensor, hi: torch.Tensor, res: int, *,
          mask: torch.Tensor | None = None, pixels: dict | None = None, **kw) -> tuple[torch.Tensor, torch.Tensor]:
    """Image colours, de-shaded, accumulated into the atlas at the read UVs.

    Args:
        image: (N, 3, H, W) images in [0, 1] (the full-resolution input, the one ``corr.box`` refers to).
        corr: The correspondences read from the framed images. lo, hi: (P, 2) panel boxes.
        res: Atlas resolution R.
        mask: Optional (N, H, W) garment mask given by the user: pixels outside it are not copied.
        pixels: :func:`pixel_correspondences` of ``corr`` when already made (the default region).
        **kw: The options of :func:`splat_pixels` (``lut``, ``min_shading``, ``power``, ``fill_holes``, ``nearest``,
            ``gain``).

    Returns:
        ``(colour (N, 3, R, R) in [0, 1], weight (N, 1, R, R))``: see :func:`splat_pixels`.
    """
    d = pixel_correspondences(corr, lo, hi) if pixels is None else pixels
    x0, y0, x1, y1 = d["region"]
    ok = None if mask is None else mask[:, y0:y1, x0:x1] > 0.5
    return splat_pixels(image[:, :, y0:y1, x0:x1], d, res, ok=ok, **kw)


def splat_pixels(img: torch.Tensor, d: dict, res: int, *, ok: torch.Tensor | None = None,
                 lut: torch.Tensor | None = None, min_shading: float = 0.05, power: float = 2.0,
                 fill_holes: bool = True, nearest: bool = True,
                 gain: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The splat of pixels whose correspondences are read: every pixel is accumulated (a pixel not copied with a
    weight of 0), so the shapes do not depend on the image's content (no host synchronisation: CUDA-graph safe).

    Args:
        img: (N, 3, h, w) the pixels' colours in [0, 1]. d: Their correspondences (:func:`resample_correspondences`).
        res: Atlas resolution R. ok: Optional (N, h, w) bool: pixels that may be copied (a given garment mask).
        lut: Optional (L, L) panel look-up (:meth:`PanelLayout.tensors`): a pixel whose read UV falls off its
            read panel's fabric is not copied.
        min_shading: Shading floor of the de-shading. power: Weight = confidence ** power (read-wrong pixels count
            far less). fill_holes: Texels between splatted texels (one-texel holes of a sparse splat) are filled
            from their 3 x 3 neighbours, at a third of their weight.
        nearest: Each pixel feeds its nearest texel (False: its four nearest, bilinear weights).
        gain: Optional (N, 3) per-channel factor on the de-shaded colours (before they are clipped to [0, 1]): a
            correction of the read light's brightness and tint (:class:`unwarp.dense.DensePredictor`'s
            ``colour_ref``).

    Returns:
        ``(colour (N, 3, R, R) in [0, 1], weight (N, 1, R, R))``: the weight is the accumulated confidence-weighted
        pixel count of each texel (0: the image did not show it).
    """
    img = img.float()
    n = img.shape[0]
    keep = d["panel"] >= 0
    if ok is not None:
        keep = keep & ok
    if lut is not None:
        keep = keep & (panel_of_uv(d["uv"], lut) == d["panel"])
    col = img / d["shading"].movedim(-1, 1).clamp(min=min_shading)
    if gain is not None:
        col = col * gain.to(col)[:, :, None, None]
    col = col.clamp(0, 1)
    wt = d["confidence"].clamp(1e-4, 1) ** power * keep
    uv = d["uv"]
    fx = uv[..., 0] * res - 0.5
    fy = (1 - uv[..., 1]) * res - 0.5
    sums = torch.zeros(n * res * res, 4, device=img.device)
    base = torch.arange(n, device=img.device)[:, None, None] * res * res
    vals = torch.cat([col.movedim(1, -1), torch.ones_like(wt)[..., None]], -1).flatten(0, 2)  # (N h w, 4)
    if nearest:
        taps, c0, r0 = ((0, 0),), (fx + 0.5).floor(), (fy + 0.5).floor()
    else:
        taps, c0, r0 = ((0, 0), (0, 1), (1, 0), (1, 1)), fx.floor(), fy.floor()
    for dc, dr in taps:
        cc, rr = c0 + dc, r0 + dr
        bw = wt if nearest else (1 - (fx - cc).abs()) * (1 - (fy - rr).abs()) * wt
        inside = keep & (cc >= 0) & (cc < res) & (rr >= 0) & (rr < res) & (bw > 0)
        idx = base + rr.clamp(0, res - 1).long() * res + cc.clamp(0, res - 1).long()
        sums.index_add_(0, idx.flatten(), vals * (bw * inside).flatten()[:, None])
    sums = sums.view(n, res, res, 4).movedim(-1, 1)
    weight = sums[:, 3:]
    colour = sums[:, :3] / weight.clamp(min=1e-8)
    if fill_holes:
        k = torch.ones(1, 1, 3, 3, device=img.device)
        ns = F.conv2d(sums[:, :3], k.expand(3, 1, 3, 3), padding=1, groups=3)
        nw = F.conv2d(weight, k, padding=1)
        hole = (weight <= 1e-6) & (nw > 1e-6)
        colour = torch.where(hole, ns / nw.clamp(min=1e-8), colour)
        weight = torch.where(hole, nw / 27, weight)
    colour = torch.where(weight > 1e-6, colour, torch.zeros_like(colour))
    return colour.clamp(0, 1), weight


def push_pull_fill(colour: torch.Tensor, weight: torch.Tensor, atlas_mask: torch.Tensor,
                   background: float = 0.5) -> torch.Tensor:
    """Fill every texel of the atlas mask the splat left empty from its seen neighbours, near ones first.

    A weighted pyramid: halve with weighted averages until every texel is reached, then go back up, keeping each
    level's own values where it has some weight. Texels with no seen texel anywhere get the mean seen colour.

    Args:
        colour: (N, 3, R, R). weight: (N, 1, R, R) (0: unseen). atlas_mask: (R, R) or (1, 1, R, R) bool / float.

    Returns:
        (N, 3, R, R) filled atlas, ``background`` off the mask.
    """
    w = (weight > 1e-6).float()
    levels = [(colour * w, w)]
    while levels[-1][0].shape[-1] > 1 and bool((levels[-1][1] <= 0).any()):
        c, ww = levels[-1]
        levels.append((F.avg_pool2d(c, 2, ceil_mode=True), F.avg_pool2d(ww, 2, ceil_mode=True)))
    c, ww = levels[-1]
    mean = (colour * w).sum((2, 3), keepdim=True) / w.sum((2, 3), keepdim=True).clamp(min=1e-8)
    cur = torch.where(ww > 0, c / ww.clamp(min=1e-8), mean.expand_as(c))
    for c, ww in levels[-2::-1]:
        up = F.interpolate(cur, size=c.shape[-2:], mode="bilinear", align_corners=False)
        cur = torch.where(ww > 0, c / ww.clamp(min=1e-8), up)
    m = atlas_mask.float()
    while m.dim() < 4:
        m = m[None]
    return torch.where(m > 0.5, cur, torch.full_like(cur, background))
