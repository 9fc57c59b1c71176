"""Training pairs synthesized on the fly: (image, atlas texture) from stored correspondences and generated textures.

A correspondence (atlas UV, garment coverage, shading, the body behind the garment) is rendered once per simulated
pose and view (``deepiron dataset generate``); any texture is pasted on in a ``grid_sample``, so every view serves as
many textures as training wants:

    image = coverage * shading * T(uv) + (1 - coverage) * (body_only * skin * body_shading + (1 - body_only) * bg)

then light tint, exposure, noise, slight blur and JPEG-like blocking. Images are framed by the garment's bounding
box (:func:`garment_box`, a square with a fixed margin, resized to the model resolution); any user image cropped the
same way (:func:`crop_to_garment`) matches what the models saw.

Everything runs batched on the device (CPU or CUDA) in torch.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

from .correspondence import frame_targets, pose_input
from .errors import UnwarpError
from .folders import check_pattern_hash, dataset_rows  # noqa: F401 (re-exported: unwarp.data's API)
from .gapbank import load_gapbank
from .posemaps import load_posemaps
from .textures import SEED_RANGES

CROP_MARGIN = 1.15  # side of the square crop / longest side of the garment's bounding box
BARE_SHARE = 1 / 16  # the share of dense training pairs that show a body alone (PairSynthesizer.dense_batch)


# ------------------------------------------------------------------------------------------------ framing
def garment_box(mask: torch.Tensor, margin: float = CROP_MARGIN) -> torch.Tensor:
    """Square crop boxes around each garment mask.

    Args:
        mask: (N, H, W) bool or float garment masks.

    Returns:
        (N, 3) float ``(center_x, center_y, side)`` in pixels (x = column, y = row; pixel centers at +0.5).
    """
    m = mask > 0.5 if mask.dtype != torch.bool else mask
    if not bool(m.flatten(1).any(1).all()):
        bad = int(torch.nonzero(~m.flatten(1).any(1))[0])
        raise UnwarpError(f"garment mask {bad} of the batch is empty: nothing to unwarp")
    return mask_box(m, margin)


def mask_box(m: torch.Tensor, margin: float = CROP_MARGIN) -> torch.Tensor:
    """:func:`garment_box` without the check for empty masks (no host synchronisation: CUDA-graph safe); an empty
    mask gets a box of side 0 far off the image."""
    n, h, w = m.shape
    rows = m.any(2)
    cols = m.any(1)
    ar = torch.arange(h, device=m.device)
    ac = torch.arange(w, device=m.device)
    big = 1 << 30
    r0 = torch.where(rows, ar, big).min(1).values
    r1 = torch.where(rows, ar, -1).max(1).values + 1
    c0 = torch.where(cols, ac, big).min(1).values
    c1 = torch.where(cols, ac, -1).max(1).values + 1
    side = torch.maximum(r1 - r0, c1 - c0).float() * margin
    return torch.stack([(c0 + c1).float() / 2, (r0 + r1).float() / 2, side], 1)


def crop_grid(box: torch.Tensor, size: tuple[int, int], out_res: int) -> torch.Tensor:
    """``grid_sample`` grid (N, S, S, 2) that resamples an (H, W) image inside ``box`` (see :func:`garment_box`)."""
    h, w = size
    n = box.shape[0]
    t = (torch.arange(out_res, device=box.device, dtype=torch.float32) + 0.5) / out_res - 0.5  # -0.5 .. 0.5
    x = box[:, 0:1] + t[None] * box[:, 2:3]  # (N, S) pixel coordinates (pixel centers at +0.5)
    y = box[:, 1:2] + t[None] * box[:, 2:3]
    gx = 2 * x / w - 1
    gy = 2 * y / h - 1
    return torch.stack([gx[:, None, :].expand(n, out_res, out_res), gy[:, :, None].expand(n, out_res, out_res)], -1)


def crop_to_garment(image: torch.Tensor, mask: torch.Tensor, res: int, *, margin: float = CROP_MARGIN,
                    box: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Frame images by their garment: (N, C, H, W) images and (N, H, W) masks -> (N, C, S, S), (N, 1, S, S).

    Downscaling averages (area-like, by blurring before sampling) so thin stripes do not alias. The blur is a box
    of about the downscaling factor, in two 1D passes (the same average as one 2D box, at a cost linear in its
    side); a factor of 16 and more (a large photo framed for a model) first averages blocks of ``factor // 8``
    pixels, so the blur stays one of 8 to 15 pixels (atlases within 0.3 % of the full blur's on average).
    """
    box = garment_box(mask, margin) if box is None else box
    out = crop_boxes(torch.cat([image, mask[:, None].float()], 1), box, res, frame_params(box, res))
    return out[:, :-1], out[:, -1:]


def frame_params(box: torch.Tensor, res: int) -> tuple[int, int]:
    """The framing's filter sizes for boxes ``box`` (N, 3) framed to ``res``: ``(d, k)``, the block average's side
    (1: none) and the box blur's side in the reduced image (1: none) of :func:`crop_boxes` (reads the boxes on the
    host)."""
    scale = float((box[:, 2] / res).max())
    d = 1
    if scale >= 16:  # blocks of d x d pixels averaged first
        d = int(scale) // 8
        scale = scale / d
    return d, (int(scale) if scale > 1.5 else 1)


def crop_boxes(x: torch.Tensor, box: torch.Tensor, res: int, params: tuple[int, int]) -> torch.Tensor:
    """(N, C, H, W) -> (N, C, S, S): ``x`` (or one image, N = 1) resampled inside ``box`` (N, 3) with the filters
    ``params`` of :func:`frame_params` (no host synchronisation: CUDA-graph safe for fixed ``params``)."""
    d, k = params
    if d > 1:  # blocks of d x d pixels averaged: the box in the reduced image's pixels
        x = F.avg_pool2d(x, d, stride=d, ceil_mode=True)
        box = box / d
    h, w = x.shape[-2:]
    if k > 1:  # prefilter: average pooling to about the output scale
        x = F.avg_pool2d(x, (k, 1), stride=1, padding=(k // 2, 0), count_include_pad=False)
        x = F.avg_pool2d(x, (1, k), stride=1, padding=(0, k // 2), count_include_pad=False)[..., :h, :w]
    g = crop_grid(box, (h, w), res)
    if len(x) == 1 < len(g):  # one image, several boxes (filtered once)
        x = x.expand(len(g), -1, -1, -1)
    return F.grid_sample(x, g, mode="bilinear", padding_mode="border", align_corners=False)


# ------------------------------------------------------------------------------------------------ views
@dataclass
class ViewBank:
    """Correspondences of many views as tensors (one device), ready for compositing.

    Attributes:
        uv: (N, H, W, 2) float16 atlas UV (-1 where no garment).
        coverage: (N, H, W) uint8 garment coverage x 255.
        shading: (N, H, W, 3) float16 garment shading.
        body_only: (N, H, W) uint8 body coverage without the garment x 255.
        body_shading: (N, H, W, 3) float16.
        pose_ids: (N,) int64. garment: Garment name. view_ids: (N,) int64 view number within its pose.
        gap_visible, gap_px, gap_shading: (N, R, R) bool, (N, R, R, 2) float16 and (N, R, R, 3) float16: what the
            hybrid's own drape of the view's known pose sees (:mod:`unwarp.gapbank`), after :meth:`attach_gap`.
        pose_uv, pose_cov, pose_normal, pose_has: (N, H, W, 2) float16, (N, H, W) uint8 x 255, (N, H, W, 3) int8
            x 127 and (N,) bool: the known-pose maps of each view (:mod:`unwarp.posemaps`), after
            :meth:`attach_pose_maps` (``pose_has``: the folders hold the view).
    """

    uv: torch.Tensor
    coverage: torch.Tensor
    shading: torch.Tensor
    body_only: torch.Tensor
    body_shading: torch.Tensor
    pose_ids: torch.Tensor
    garment: str
    view_ids: torch.Tensor | None = None
    gap_visible: torch.Tensor | None = None
    gap_px: torch.Tensor | None = None
    gap_shading: torch.Tensor | None = None
    pose_uv: torch.Tensor | None = None
    pose_cov: torch.Tensor | None = None
    pose_normal: torch.Tensor | None = None
    pose_has: torch.Tensor | None = None

    def __len__(self) -> int:
        return int(self.uv.shape[0])

    @property
    def res(self) -> int:
        return int(self.uv.shape[1])

    @property
    def has_gap(self) -> bool:
        return self.gap_px is not None

    def _map(self, fn) -> ViewBank:
        """A bank of ``fn(tensor)`` of each of this bank's per-view tensors (None stays None)."""
        t = {f.name: (None if getattr(self, f.name) is None else fn(getattr(self, f.name)))
             for f in dataclasses.fields(self) if f.name != "garment"}
        return ViewBank(garment=self.garment, **t)

    def to(self, device) -> ViewBank:
        return self._map(lambda x: x.to(device))

    def select(self, idx) -> ViewBank:
        """The views ``idx`` ((M,) indices or an (N,) bool mask) of the bank, every field with them."""
        idx = torch.as_tensor(idx)
        return self._map(lambda x: x[idx.to(x.device)])

    def attach_gap(self, paths, *, min_cover: float = 0.9) -> ViewBank:
        """This bank with the gap views of gap-bank folder(s) (``deepiron gapbank build``) attached, matched by
        (pose id, view). Views the banks do not hold get no visible texels (their projection is empty).

        Raises:
            UnwarpError: the banks cover fewer than ``min_cover`` of the views, or the bank has no view ids.
        """
        if self.view_ids is None:
            raise UnwarpError("these views have no view ids (a bank made from correspondences); a gap bank needs them")
        gaps = load_gapbank(paths, self.garment)
        if not gaps:
            raise UnwarpError(f"gap bank(s) {paths} hold no views")
        r = next(iter(gaps.values()))[0].shape[0]
        n = len(self)
        vis = np.zeros((n, r, r), bool)
        px = np.zeros((n, r, r, 2), np.float16)
        sh = np.zeros((n, r, r, 3), np.float16)
        hit = 0
        for i, (p, v) in enumerate(zip(self.pose_ids.tolist(), self.view_ids.tolist(), strict=True)):
            g = gaps.get((p, v))
            if g is not None:
                vis[i], px[i], sh[i] = g
                hit += 1
        if hit < min_cover * n:
            raise UnwarpError(f"gap bank(s) {paths} cover {hit} of {n} training views (at least "
                              f"{min_cover:.0%} needed): finish them with `deepiron gapbank build`")
        return dataclasses.replace(self, gap_visible=torch.from_numpy(vis), gap_px=torch.from_numpy(px),
                                   gap_shading=torch.from_numpy(sh))

    def attach_pose_maps(self, paths, *, min_cover: float = 0.9) -> ViewBank:
        """This bank with the known-pose maps of pose-map folder(s) (``deepiron posemaps build``) attached, matched
        by (pose id, view). Views the folders do not hold get empty maps (``pose_has`` False: no pose given).

        Raises:
            UnwarpError: the folders cover fewer than ``min_cover`` of the views, their maps are of another size
                than the views, or the bank has no view ids.
        """
        if self.view_ids is None:
            raise UnwarpError("these views have no view ids (a bank made from correspondences); pose maps need them")
        maps = load_posemaps(paths, self.garment)
        n, h, w = len(self), self.res, self.uv.shape[2]
        uv = np.full((n, h, w, 2), -1, np.float16)
        cov = np.zeros((n, h, w), np.uint8)
        nrm = np.zeros((n, h, w, 3), np.int8)
        has = np.zeros(n, bool)
        for i, (p, v) in enumerate(zip(self.pose_ids.tolist(), self.view_ids.tolist(), strict=True)):
            m = maps.get((p, v))
            if m is not None:
                if m[1].shape != (h, w):
                    raise UnwarpError(f"pose maps {paths} are {m[1].shape[1]}x{m[1].shape[0]} pixels, the views "
                                      f"{w}x{h}")
                uv[i], cov[i], nrm[i] = m
                has[i] = True
        if has.sum() < min_cover * n:
            raise UnwarpError(f"pose maps {paths} cover {int(has.sum())} of {n} training views (at least "
                              f"{min_cover:.0%} needed): finish them with `deepiron posemaps build`")
        return dataclasses.replace(self, pose_uv=torch.from_numpy(uv), pose_cov=torch.from_numpy(cov),
                                   pose_normal=torch.from_numpy(nrm), pose_has=torch.from_numpy(has))

    @classmethod
    def from_datasets(cls, paths, splits=("train",), *, max_views: int | None = None) -> ViewBank:
        """Load the views of the given splits from one or more dataset folders (``deepiron dataset generate``); a
        pose found in several folders is taken from the first."""
        arrays = {k: [] for k in ("uv", "coverage", "shading", "body_only_coverage", "body_shading")}
        pids, vids, seen, garment = [], [], set(), None
        paths = [paths] if isinstance(paths, str | os.PathLike) else list(paths)
        for p in paths:
            p = Path(p)
            rows = dataset_rows(p, splits)
            meta = json.loads((p / "meta.json").read_text())
            if garment is None:
                garment = meta["garment"]
            elif meta["garment"] != garment:
                raise UnwarpError(f"folder {p}: holds garment '{meta['garment']}', the others '{garment}'")
            check_pattern_hash(p, meta, "dataset", "deepiron dataset generate")
            rows = [r for r in rows if r["pose_id"] not in seen]
            by_shard: dict[str, list[dict]] = {}
            for r in rows:
                by_shard.setdefault(r["shard"], []).append(r)
            mine = set()
            for shard, rs in sorted(by_shard.items()):
                with np.load(p / "shards" / shard) as z:
                    sel = np.array([r["row"] for r in rs])
                    for k in arrays:
                        arrays[k].append(z[k][sel])
                pids += [r["pose_id"] for r in rs]
                vids += [r["view"] for r in rs]
                mine |= {r["pose_id"] for r in rs}
            seen |= mine
        if not pids:
            raise UnwarpError(f"no views of split(s) {', '.join(splits)} in {', '.join(map(str, paths))}")
        cat = {k: np.concatenate(v) for k, v in arrays.items()}
        if max_views is not None:
            cat = {k: v[:max_views] for k, v in cat.items()}
            pids, vids = pids[:max_views], vids[:max_views]
        return cls(uv=torch.from_numpy(cat["uv"]), coverage=torch.from_numpy(cat["coverage"]),
                   shading=torch.from_numpy(cat["shading"]), body_only=torch.from_numpy(cat["body_only_coverage"]),
                   body_shading=torch.from_numpy(cat["body_shading"]), pose_ids=torch.tensor(pids), garment=garment,
                   view_ids=torch.tensor(vids))

    @classmethod
    def from_correspondences(cls, corrs, garment: str, pose_ids=None) -> ViewBank:
        """A bank from :class:`garmentsim.render.Correspondence` objects (e.g. test views)."""
        from garmentsim.render.dataset import pack_sample

        packed = [pack_sample(c) for c in corrs]
        st = {k: torch.from_numpy(np.stack([p[k] for p in packed])) for k in packed[0]}
        pids = torch.tensor(list(range(len(corrs))) if pose_ids is None else list(pose_ids))
        return cls(uv=st["uv"], coverage=st["coverage"], shading=st["shading"], body_only=st["body_only_coverage"],
                   body_shading=st["body_shading"], pose_ids=pids, garment=garment)


# ------------------------------------------------------------------------------------------------ compositing
SKIN_TONES = torch.tensor([[0.96, 0.80, 0.69], [0.92, 0.72, 0.58], [0.80, 0.60, 0.45], [0.65, 0.46, 0.33],
                           [0.48, 0.33, 0.24], [0.36, 0.24, 0.17]])


def uv_grid(uv: torch.Tensor) -> torch.Tensor:
    """Atlas UV (N, H, W, 2) (v up) -> ``grid_sample`` coordinates (x right, y down, in [-1, 1])."""
    return torch.stack([2 * uv[..., 0] - 1, 1 - 2 * uv[..., 1]], -1)


def composite(views: ViewBank, idx: torch.Tensor, textures: torch.Tensor, skin: torch.Tensor,
              background: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Paste atlas textures onto views.

    Args:
        views: The bank. idx: (N,) view indices.
        textures: (N, 3, R, R) atlas textures in [0, 1].
        skin: (N, 3) body colors. background: (N, 3, H, W) backgrounds.

    Returns:
        ``(image (N, 3, H, W) in [0, 1], garment coverage (N, H, W))`` at the views' resolution.
    """
    dt = textures.dtype
    uv = views.uv[idx].to(dt)
    cov = views.coverage[idx].to(dt) / 255
    sh = views.shading[idx].to(dt).permute(0, 3, 1, 2)
    bo = views.body_only[idx].to(dt)[:, None] / 255
    bsh = views.body_shading[idx].to(dt).permute(0, 3, 1, 2)
    tex = F.grid_sample(textures, uv_grid(uv), mode="bilinear", padding_mode="border", align_corners=False)
    garment = tex * sh
    behind = bo * skin[:, :, None, None] * bsh + (1 - bo) * background
    c = cov[:, None]
    return (c * garment + (1 - c) * behind).clamp(0, 1), cov


def random_backgrounds(n: int, h: int, w: int, gen: torch.Generator, device) -> torch.Tensor:
    """(N, 3, H, W) backgrounds: a flat color, a vertical gradient or smooth noise (a third each)."""
    dev = torch.device(device)
    c0 = torch.rand(n, 3, 1, 1, generator=gen, device=dev)
    c1 = torch.rand(n, 3, 1, 1, generator=gen, device=dev)
    kind = torch.randint(0, 3, (n, 1, 1, 1), generator=gen, device=dev)
    ramp = torch.linspace(0, 1, h, device=dev)[None, None, :, None]
    grad = c0 + (c1 - c0) * ramp
    noise = F.interpolate(torch.rand(n, 1, 6, 6, generator=gen, device=dev), size=(h, w), mode="bicubic",
                          align_corners=False).clamp(0, 1)
    blob = c0 + (c1 - c0) * noise
    bg = torch.where(kind == 0, c0.expand(n, 3, h, w), torch.where(kind == 1, grad.expand(n, 3, h, w), blob))
    return bg


# ------------------------------------------------------------------------------------------------ augmentation
def _dct_matrix(device, dtype) -> torch.Tensor:
    k = torch.arange(8, device=device, dtype=torch.float64)
    m = torch.cos(np.pi * (2 * k[None] + 1) * k[:, None] / 16) * np.sqrt(2 / 8)
    m[0] /= np.sqrt(2)
    return m.to(dtype)


_JPEG_Q = torch.tensor([[16, 11, 10, 16, 24, 40, 51, 61], [12, 12, 14, 19, 26, 58, 60, 55],
                        [14, 13, 16, 24, 40, 57, 69, 56], [14, 17, 22, 29, 51, 87, 80, 62],
                        [18, 22, 37, 56, 68, 109, 103, 77], [24, 35, 55, 64, 81, 104, 113, 92],
                        [49, 64, 78, 87, 103, 121, 120, 101], [72, 92, 95, 98, 112, 100, 103, 99]], dtype=torch.float32)


def jpeg_like(x: torch.Tensor, quality: torch.Tensor) -> torch.Tensor:
    """JPEG's lossy step on (N, 3, H, W) images in [0, 1] (H, W multiples of 8): YCbCr, 8x8 DCT, quantization with
    the standard luminance table scaled by ``quality`` (N,) in [1, 100], and back. Chroma is not subsampled."""
    n, _, h, w = x.shape
    m = _dct_matrix(x.device, x.dtype)
    ycc = torch.stack([0.299 * x[:, 0] + 0.587 * x[:, 1] + 0.114 * x[:, 2],
                       -0.168736 * x[:, 0] - 0.331264 * x[:, 1] + 0.5 * x[:, 2],
                       0.5 * x[:, 0] - 0.418688 * x[:, 1] - 0.081312 * x[:, 2]], 1) * 255
    b = ycc.reshape(n, 3, h // 8, 8, w // 8, 8).permute(0, 1, 2, 4, 3, 5)
    coef = m @ b @ m.T
    q = quality.clamp(1, 100).to(x.dtype)
    s = torch.where(q < 50, 5000 / q, 200 - 2 * q) / 100
    table = (_JPEG_Q.to(x.device, x.dtype)[None] * s[:, None, None]).clamp(min=1)[:, None, None, None]
    coef = torch.round(coef / table) * table
    b = m.T @ coef @ m
    ycc = b.permute(0, 1, 2, 4, 3, 5).reshape(n, 3, h, w) / 255
    y, cb, cr = ycc[:, 0], ycc[:, 1], ycc[:, 2]
    return torch.stack([y + 1.402 * cr, y - 0.344136 * cb - 0.714136 * cr, y + 1.772 * cb], 1).clamp(0, 1)


def augment(x: torch.Tensor, gen: torch.Generator, strength: float = 1.0) -> torch.Tensor:
    """Camera-like corruption of (N, 3, H, W) images: tint, exposure, slight blur, noise, JPEG blocking."""
    n, dev = x.shape[0], x.device
    r = lambda *s: torch.rand(*s, generator=gen, device=dev, dtype=x.dtype)  # noqa: E731
    tint = 1 + strength * 0.08 * (2 * r(n, 3, 1, 1) - 1)
    expo = torch.exp(strength * 0.25 * (2 * r(n, 1, 1, 1) - 1))
    x = (x * tint * expo).clamp(0, 1)
    blur = torch.nonzero(r(n) < 0.3 * strength)[:, 0]  # only the images that get it are blurred
    if len(blur):
        k = torch.tensor([0.25, 0.5, 0.25], device=dev, dtype=x.dtype)
        kk = (k[:, None] * k[None]).expand(3, 1, 3, 3)
        x = x.clone()
        x[blur] = F.conv2d(F.pad(x[blur], (1, 1, 1, 1), mode="replicate"), kk, groups=3)
    sigma = strength * 0.02 * r(n, 1, 1, 1)
    x = (x + sigma * torch.randn(x.shape, generator=gen, device=dev, dtype=x.dtype)).clamp_(0, 1)
    if x.shape[-1] % 8 == 0 and x.shape[-2] % 8 == 0:
        use = torch.nonzero(r(n) < 0.5 * strength)[:, 0]
        q = 35 + 60 * r(n)
        if len(use):
            x[use] = jpeg_like(x[use], q[use])
    return x


# ------------------------------------------------------------------------------------------------ pairs
@dataclass
class PairBatch:
    """One batch of training pairs.

    Attributes:
        image: (N, 3, S, S) input images in [0, 1], framed by the garment.
        mask: (N, 1, S, S) garment mask of the image (soft at the border).
        texture: (N, 3, R, R) the atlas textures (the targets).
        atlas_mask: (1, 1, R, R) fabric texels of the atlas.
        view_idx: (N,) view indices into the bank. box: (N, 3) garment crop boxes in view pixels.
        projected, visible: (N, 3, R, R) and (N, 1, R, R) the image projected onto the atlas, when asked for: through
            the hybrid's own drape of the known pose where the bank has gap views (:func:`real_projection`), else
            with a simulated reality gap (:func:`gapped_projection`).
        uv, panel, shading: the correspondence targets of :meth:`PairSynthesizer.dense_batch`, framed exactly like
            ``image`` (:func:`unwarp.correspondence.frame_targets`): (N, S, S, 2) atlas UV (-1 off the garment),
            (N, S, S) long panel class (0 background, k + 1 panel k), (N, S, S, 3) shading.
        full_image: (N, 3, H, W) the unframed image at the views' resolution (``box`` is in its pixels).
        full_mask: (N, H, W) the garment's coverage in [0, 1] of ``full_image`` (:meth:`PairSynthesizer.dense_batch`).
        pose: (N, 6, S, S) the known-pose input framed like ``image`` (:func:`unwarp.correspondence.pose_input`),
            zero for pairs given no pose, when the bank has pose maps (:meth:`PairSynthesizer.dense_batch`).
    """

    image: torch.Tensor
    mask: torch.Tensor
    texture: torch.Tensor
    atlas_mask: torch.Tensor
    view_idx: torch.Tensor
    box: torch.Tensor
    projected: torch.Tensor | None = None
    visible: torch.Tensor | None = None
    uv: torch.Tensor | None = None
    panel: torch.Tensor | None = None
    shading: torch.Tensor | None = None
    full_image: torch.Tensor | None = None
    full_mask: torch.Tensor | None = None
    pose: torch.Tensor | None = None


class PairSynthesizer:
    """Batched (image, texture) pairs from a :class:`ViewBank` and a texture sampler, on one device.

    Args:
        views: Correspondences (moved to ``device``).
        textures: A :class:`unwarp.textures.TextureSampler` (its atlas resolution is the target's).
        image_res: Model input size S.
        device: torch device. augment: Augmentation strength (0: none).
        dtype: Compositing precision (float16 on CUDA is faster; textures are converted).
        pool: If > 0, the textures of the first ``pool`` training seeds are generated once and batches draw from
            them (generation, not the GPU, bounds a fast device's training otherwise), each draw recoloured by a
            random channel permutation and, half the time, inversion (12 variants of each pooled texture).
        pose_drop: With pose maps in ``views``: the share of :meth:`dense_batch` pairs given no pose (zero maps).
        bare_share: The share of :meth:`dense_batch` pairs that show a body alone (no garment; every target
            background).
    """

    def __init__(self, views: ViewBank, textures, *, image_res: int = 128, device="cpu", augment: float = 1.0,
                 dtype=torch.float32, pool: int = 0, pose_drop: float = 0.3, bare_share: float = BARE_SHARE):
        self.device = torch.device(device)
        self.pose_drop = float(pose_drop)
        if not 0 <= bare_share < 1:
            raise UnwarpError(f"bare_share {bare_share}: the share of pairs with no garment must be in [0, 1)")
        self.bare_share = float(bare_share)
        self.views = views.to(self.device)
        self.textures = textures
        self.image_res = image_res
        self.augment = augment
        self.dtype = dtype
        self.atlas_mask = textures.mask.to(self.device)[None, None].float()
        self.pool = None
        if pool:
            lo = SEED_RANGES["train"][0]
            self.pool = torch.cat([textures.sample(list(range(lo + k, lo + min(k + 64, pool)))).to(self.device).half()
                                   for k in tqdm(range(0, pool, 64), desc="texture pool", unit="batch", leave=False)])

    def make(self, view_idx: torch.Tensor, texture_seeds, seed: int, *, projection: bool = False) -> PairBatch:
        """Pairs for the given views and texture seeds; ``seed`` drives skin, background and augmentation."""
        gen = torch.Generator(device=self.device).manual_seed(int(seed))
        view_idx = view_idx.to(self.device)
        n = len(view_idx)
        tex = self._textures(texture_seeds, gen)
        h = w = self.views.res
        skin_i = torch.randint(0, len(SKIN_TONES), (n,), generator=gen, device=self.device)
        skin = SKIN_TONES.to(self.device)[skin_i] * (0.9 + 0.2 * torch.rand(n, 1, generator=gen, device=self.device))
        bg = random_backgrounds(n, h, w, gen, self.device)
        img, cov = composite(self.views, view_idx, tex.to(self.dtype), skin.to(self.dtype), bg.to(self.dtype))
        box = garment_box(cov >= 0.5)
        proj = vis = None
        real = projection and self.views.has_gap
        if real:  # as at test time: the camera-corrupted full view is projected, then framed for the network
            if self.augment > 0:
                img = augment(img.float(), gen, self.augment)
            proj, vis = real_projection(self.views, view_idx, img.float(), cov >= 0.5, tex.shape[-1])
        elif projection:
            proj, vis = gapped_projection(self.views, view_idx, img.float(), tex.shape[-1], gen)
        img, mask = crop_to_garment(img, cov, self.image_res, box=box)
        if self.augment > 0 and not real:
            img = augment(img, gen, self.augment)
        return PairBatch(img.float(), mask.float(), tex.float(), self.atlas_mask, view_idx, box, proj, vis)

    def dense_batch(self, n: int, step: int, lut: torch.Tensor, *, seed: int = 0, texture_split: str = "train",
                    reframe: bool = True) -> PairBatch:
        """The ``step``-th batch of a seeded stream of pairs with correspondence targets, for the ``dense`` method.

        Augmented more widely than :meth:`batch`: :attr:`bare_share` of the pairs with no garment (the body alone as
        the renderer draws it, every pixel a background target: a body alone must read as no garment; one in
        sixteen by default), a quarter of the skins any colour, a third of the backgrounds another fabric, the
        lighting rescaled (a global gain, a tint and a smooth gain field on the garment's and the body's shading,
        carried into the shading target), the camera distance and framing varied (the crop box scaled by 0.9-2.2
        and shifted), then the camera corruption of :func:`augment` on the whole view.

        Args:
            n: Pairs. step: Stream position. lut: (L, L) long panel look-up of the atlas
                (:meth:`unwarp.correspondence.PanelLayout.tensors`). seed: Stream seed.
            reframe: Vary the camera distance and framing (False: the plain garment box, as at test time).
        """
        idx, tseeds, s = self._draw(n, step, seed, texture_split)
        gen = torch.Generator(device=self.device).manual_seed(s)
        dev = self.device
        view_idx = idx.to(dev)
        r = lambda *sh: torch.rand(*sh, generator=gen, device=dev)  # noqa: E731
        tex = self._textures(tseeds, gen).float()
        h = w = self.views.res
        skin = SKIN_TONES.to(dev)[torch.randint(0, len(SKIN_TONES), (n,), generator=gen, device=dev)]
        skin = torch.where(r(n, 1) < 0.25, 0.1 + 0.85 * r(n, 3), skin * (0.9 + 0.2 * r(n, 1)))
        bg = random_backgrounds(n, h, w, gen, dev)
        other = tex[torch.randperm(n, generator=gen, device=dev)]
        other = F.interpolate(other, size=(h, w), mode="bilinear", align_corners=False).flip(-1)
        bg = torch.where(r(n, 1, 1, 1) < 1 / 3, other, bg)
        a = self.augment  # the lighting's variation scales with the augmentation strength (0: as rendered)
        light = torch.exp(a * 0.35 * (2 * r(n, 1, 1, 1) - 1)) * (1 + a * 0.08 * (2 * r(n, 3, 1, 1) - 1))
        light = light * (1 + a * 0.25 * _smooth_noise(n, 1, h, 4, gen, dev))
        uv = self.views.uv[view_idx].float()
        cov = self.views.coverage[view_idx].float() / 255
        sh = self.views.shading[view_idx].float().permute(0, 3, 1, 2) * light
        bo = self.views.body_only[view_idx].float()[:, None] / 255
        bsh = self.views.body_shading[view_idx].float().permute(0, 3, 1, 2) * light
        garment = F.grid_sample(tex, uv_grid(uv), mode="bilinear", padding_mode="border", align_corners=False) * sh
        # bare_share of the pairs show no garment: the body alone, as the renderer draws it behind the garment (its
        # own coverage and shading; the torso bare), every target background. (Until 2026-12-25 the garment's place
        # was painted skin with the garment's shading and silhouette: a skin-coloured garment, not a bare body.)
        bare = r(n) < self.bare_share
        behind = bo * skin[:, :, None, None] * bsh + (1 - bo) * bg
        c = torch.where(bare[:, None, None, None], torch.zeros_like(cov[:, None]), cov[:, None])
        img = (c * garment + (1 - c) * behind).clamp(0, 1)
        if self.augment > 0:
            img = augment(img, gen, self.augment)
        box = garment_box(cov >= 0.5)
        zoom = torch.where(r(n) < 0.5, torch.exp(np.log(0.9) + (np.log(2.2) - np.log(0.9)) * r(n)),
                           0.95 + 0.15 * r(n))
        shift = (2 * r(n, 2) - 1) * 0.08 * box[:, 2:3]
        if reframe:
            box = torch.cat([box[:, :2] + shift, box[:, 2:3] * zoom[:, None]], 1)
        framed, mask = crop_to_garment(img, cov, self.image_res, box=box)
        grid = crop_grid(box, (h, w), self.image_res)
        t_uv, t_panel, t_sh = frame_targets(uv, cov, sh.permute(0, 2, 3, 1), grid, lut)
        t_panel = torch.where(bare[:, None, None], torch.zeros_like(t_panel), t_panel)
        t_uv = torch.where(bare[:, None, None, None], torch.full_like(t_uv, -1.0), t_uv)
        pose = None
        if self.views.pose_uv is not None:  # the known-pose maps, framed like the image (drawn last: the stream above
            v = self.views  # is the same with and without them)
            pose = pose_input(v.pose_uv[view_idx].float(), v.pose_cov[view_idx].float() / 255,
                              v.pose_normal[view_idx].float() / 127, grid, lut)
            given = v.pose_has[view_idx] & (r(n) >= self.pose_drop)
            pose = pose * given[:, None, None, None]
        return PairBatch(framed.float(), mask.float(), tex, self.atlas_mask, view_idx, box, uv=t_uv, panel=t_panel,
                         shading=t_sh, full_image=img.float(), full_mask=cov, pose=pose)

    def _textures(self, texture_seeds, gen: torch.Generator) -> torch.Tensor:
        """(N, 3, R, R) textures: pool entries recoloured, or freshly generated ones."""
        if self.pool is not None:  # texture_seeds index the pool
            return recolor(self.pool[torch.as_tensor(np.asarray(texture_seeds), device=self.device).long()].float(),
                           gen)
        return self.textures.sample(list(map(int, texture_seeds))).to(self.device)

    def batch(self, n: int, step: int, *, seed: int = 0, texture_split: str = "train",
              projection: bool = False) -> PairBatch:
        """The ``step``-th random batch of ``n`` pairs of a seeded stream (views and texture seeds drawn from
        ``step``, so a resumed run sees the same batches)."""
        idx, tseeds, s = self._draw(n, step, seed, texture_split)
        return self.make(idx, tseeds, s, projection=projection)

    def texture_batch(self, n: int, step: int, *, seed: int = 0, texture_split: str = "train") -> torch.Tensor:
        """The textures of :meth:`batch` ``(n, step, seed)`` alone, (N, 3, R, R), without compositing their images
        (the texture autoencoder's stage needs nothing else)."""
        _, tseeds, s = self._draw(n, step, seed, texture_split)
        return self._textures(tseeds, torch.Generator(device=self.device).manual_seed(s)).float()

    def _draw(self, n: int, step: int, seed: int, texture_split: str):
        g = np.random.default_rng([seed, step])
        lo, hi = SEED_RANGES[texture_split]
        idx = torch.from_numpy(g.integers(0, len(self.views), n))
        tseeds = g.integers(0, len(self.pool), n) if self.pool is not None else g.integers(lo, hi, n)
        return idx, tseeds, int(g.integers(0, 2**62))


def recolor(tex: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Per texture, a random permutation of the colour channels and, half the time, inversion (``1 - x``); the
    neutral 0.5 outside the atlas stays 0.5. tex: (N, 3, R, R) in [0, 1]."""
    n = tex.shape[0]
    perm = torch.argsort(torch.rand(n, 3, generator=gen, device=tex.device), dim=1)
    out = torch.gather(tex, 1, perm[:, :, None, None].expand_as(tex))
    inv = torch.rand(n, 1, 1, 1, generator=gen, device=tex.device) < 0.5
    return torch.where(inv, 1 - out, out)


def _smooth_noise(n: int, c: int, res: int, cells: int, gen: torch.Generator, device) -> torch.Tensor:
    """(N, C, res, res) smooth noise in [-1, 1] from a ``cells`` x ``cells`` random grid."""
    z = 2 * torch.rand(n, c, cells, cells, generator=gen, device=device) - 1
    return F.interpolate(z, size=(res, res), mode="bicubic", align_corners=False).clamp(-1, 1)


def gapped_projection(views: ViewBank, idx: torch.Tensor, image: torch.Tensor, res: int, gen: torch.Generator,
                      *, gap: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """What the projection baseline would hand the hybrid, with a simulated reality gap, for training pairs.

    The image (at the views' resolution) is divided by its true shading and splatted onto the atlas through the
    view's true UVs; then the gap the hybrid meets at test time (its drape's folds are not the photo's, its pose and
    camera are estimates, its lights are the defaults; docs/unwarp.md measures 3-6 cm of median fabric offset on the
    test set) is imitated: a smooth random displacement of up to ``6 * gap`` % of the atlas side (about 6-8 cm of
    fabric), a smooth shading error of up to +-15 %, and random patches of lost visibility.

    Returns:
        ``(projected (N, 3, R, R), visible (N, 1, R, R))``.
    """
    dev = image.device
    n, _, h, w = image.shape
    uv = views.uv[idx].float()
    cov = views.coverage[idx].float() / 255
    sh = views.shading[idx].float().permute(0, 3, 1, 2)
    col = (image / sh.clamp(min=0.05)).clamp(0, 1)
    ok = (cov >= 0.99) & (uv[..., 0] >= 0)
    ci = (uv[..., 0] * res).long().clamp(0, res - 1)
    ri = ((1 - uv[..., 1]) * res).long().clamp(0, res - 1)
    flat = (torch.arange(n, device=dev)[:, None, None] * res * res + ri * res + ci)[ok]
    sums = torch.zeros(n * res * res, 3, device=dev).index_add_(0, flat, col.permute(0, 2, 3, 1)[ok])
    cnt = torch.zeros(n * res * res, device=dev).index_add_(0, flat, torch.ones(len(flat), device=dev))
    sums = sums.view(n, res, res, 3).permute(0, 3, 1, 2)
    cnt = cnt.view(n, 1, res, res)
    k = torch.ones(1, 1, 3, 3, device=dev) / 9
    bs = F.conv2d(sums, k.expand(3, 1, 3, 3), padding=1, groups=3)
    bc = F.conv2d(cnt, k, padding=1)
    proj = torch.where(cnt > 0, sums / cnt.clamp(min=1), bs / bc.clamp(min=1e-6))
    vis = (bc > 0).float()
    # the gap: displacement, shading error, lost and spurious visibility
    amp = gap * 0.12 * torch.rand(n, 1, 1, 1, generator=gen, device=dev)  # grid units: 2 = the atlas side
    disp = _smooth_noise(n, 2, res, 5, gen, dev).permute(0, 2, 3, 1) * amp[..., 0:1]
    t = (torch.arange(res, device=dev, dtype=torch.float32) + 0.5) / res * 2 - 1
    base = torch.stack(torch.meshgrid(t, t, indexing="xy"), -1)[None]
    g = base + disp
    proj = F.grid_sample(proj, g, mode="bilinear", padding_mode="border", align_corners=False)
    vis = F.grid_sample(vis, g, mode="nearest", padding_mode="zeros", align_corners=False)
    proj = (proj * (1 + gap * 0.15 * _smooth_noise(n, 3, res, 3, gen, dev))).clamp(0, 1)
    lost = _smooth_noise(n, 1, res, 8, gen, dev) > 1 - 0.8 * gap * torch.rand(n, 1, 1, 1, generator=gen, device=dev)
    vis = vis * (~lost).float()
    return proj, vis


def erode_mask(mask: torch.Tensor, iterations: int = 2) -> torch.Tensor:
    """Binary erosion of (N, H, W) bool masks with the 4-neighbour cross, outside the image counting as empty
    (``scipy.ndimage.binary_erosion``'s defaults)."""
    m = mask.float()[:, None]
    cross = torch.tensor([[0.0, 1, 0], [1, 1, 1], [0, 1, 0]], device=mask.device)[None, None]
    for _ in range(iterations):
        m = (F.conv2d(m, cross, padding=1) > 4.5).float()
    return m[:, 0] > 0.5


def real_projection(views: ViewBank, idx: torch.Tensor, image: torch.Tensor, mask: torch.Tensor,
                    res: int) -> tuple[torch.Tensor, torch.Tensor]:
    """What the hybrid is given at test time, for training pairs: the image projected through the hybrid's own
    drape of the view's known pose (the bank's gap views, :mod:`unwarp.gapbank`), the rule of
    :func:`unwarp.baselines.projected_colors` in torch: ``image / shading`` sampled bilinearly at every texel seen,
    kept where it lands at least two pixels inside the garment mask.

    Args:
        views: A bank with gap views attached. idx: (N,) view indices.
        image: (N, 3, H, W) images at the views' resolution. mask: (N, H, W) bool garment masks.
        res: Atlas resolution of the result (the gap views' grid is upsampled to it, :func:`upsample_projection`).

    Returns:
        ``(projected (N, 3, res, res), visible (N, 1, res, res))``, zero where not visible.
    """
    if not views.has_gap:
        raise UnwarpError("these views have no gap views attached (ViewBank.attach_gap)")
    n, _, h, w = image.shape
    vis = views.gap_visible[idx]
    px = views.gap_px[idx].float()
    sh = views.gap_shading[idx].float().permute(0, 3, 1, 2)
    x, y = px[..., 0].clamp(0, w - 1), px[..., 1].clamp(0, h - 1)
    inner = erode_mask(mask)
    r, c = y.round().long(), x.round().long()
    vis = vis & inner[torch.arange(n, device=image.device)[:, None, None], r, c]
    grid = torch.stack([2 * x / (w - 1) - 1, 2 * y / (h - 1) - 1], -1)
    col = F.grid_sample(image.float(), grid, mode="bilinear", padding_mode="border", align_corners=True)
    col = (col / sh.clamp(min=0.05)).clamp(0, 1)
    vis = vis[:, None].float()
    return upsample_projection(col * vis, vis, res)


def upsample_projection(projected: torch.Tensor, visible: torch.Tensor, res: int) -> tuple[torch.Tensor, torch.Tensor]:
    """A projection (N, 3, R, R) and its visibility (N, 1, R, R) on a coarser texel grid -> the atlas resolution:
    colours by visibility-weighted bilinear interpolation, visibility by nearest neighbour. Unchanged at R = res."""
    if projected.shape[-1] == res:
        return projected * visible, visible
    num = F.interpolate(projected * visible, size=(res, res), mode="bilinear", align_corners=False)
    den = F.interpolate(visible, size=(res, res), mode="bilinear", align_corners=False)
    vis = F.interpolate(visible, size=(res, res), mode="nearest")
    return torch.where(den > 1e-6, num / den.clamp(min=1e-6), 0.0) * vis, vis


class PairStream(torch.utils.data.IterableDataset):
    """An endless, seeded stream of :class:`PairBatch` es for ``DataLoader(stream, batch_size=None)``.

    Each worker (and each DDP rank, via ``rank``/``world``) draws its own batches: batch ``k`` of worker ``i`` of
    ``m`` is step ``k * m + i`` of the synthesizer's stream.
    """

    def __init__(self, synth: PairSynthesizer, batch_size: int, *, seed: int = 0, start_step: int = 0, rank: int = 0,
                 world: int = 1):
        self.synth, self.batch_size, self.seed = synth, batch_size, seed
        self.start_step, self.rank, self.world = start_step, rank, world

    def __iter__(self):
        info = torch.utils.data.get_worker_info()
        wid, nw = (0, 1) if info is None else (info.id, info.num_workers)
        stride = nw * self.world
        k = self.start_step * stride + self.rank * nw + wid
        while True:
            yield self.synth.batch(self.batch_size, k, seed=self.seed)
            k += stride
