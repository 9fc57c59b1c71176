"""Known-pose maps: the method's own drape of the *known* pose, rendered from the *known* camera, as per-pixel input
channels of the correspondence network (the issue's "feed the known-pose drape's rendered UV/normal map as extra
input channels, so the network refines a pose prior instead of starting cold").

At test time a user may give the pose and camera the photo was taken in (the protocol hands every method the true
ones plus noise, :mod:`unwarp.protocol`). ``dense`` drapes the garment in that pose with the pipeline's defaults
(:class:`unwarp.dense.PosePrior`) and renders, at the image's own size, where each of the drape's panels would be
seen: atlas (u, v), coverage and the surface normal in the camera's frame. Its folds are not the photo's, so the
network learns how far to trust it. To train on the same kind of map, a **pose-map folder** holds, for every
training view of a dataset, that map of a noisy copy of the view's pose seen from a noisy copy of its camera (the
protocol's noise levels, the gap bank's own drapes: :func:`unwarp.gapbank.own_drapes`). The training images are
still composited from the dataset's own drape, so the map is off from the image as it is at test time.

Layout of a pose-map folder (:func:`build_posemaps`; resumable, each pose written atomically)::

    meta.json            garment, dataset, settings, code version
    index.jsonl          one line per pose: pose id, views, known pose, known cameras
    views/<pose_id>.npz  uv (V, H, W, 2) float16 (-1 off the drape), coverage (V, H, W) uint8 x 255,
                         normal (V, H, W, 3) int8 x 127 (camera frame: right, up, towards the camera), view (V,)
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from .errors import UnwarpError
from .folders import check_pattern_hash
from .gapbank import bank_views, open_bank, own_drapes, write_pose


def maps_of_correspondence(corr) -> dict[str, np.ndarray]:
    """A rendered correspondence as known-pose maps.

    Args:
        corr: A :class:`garmentsim.render.Correspondence` (H x W).

    Returns:
        ``{"uv": (H, W, 2) float32 atlas UV (-1 where the drape does not cover the pixel), "coverage": (H, W)
        float32 in [0, 1], "normal": (H, W, 3) float32 unit normal in the camera's frame (right, up, towards the
        camera; 0 off the drape)}``.
    """
    r, u, f = corr.camera.basis()
    cov = np.asarray(corr.coverage, np.float32)
    on = cov >= 0.5
    uv = np.where(on[..., None], np.nan_to_num(np.asarray(corr.uv, np.float32), nan=-1.0), -1.0)
    n = np.nan_to_num(np.asarray(corr.normal, np.float64))
    normal = np.stack([n @ r, n @ u, -(n @ f)], -1) * on[..., None]
    return dict(uv=uv.astype(np.float32), coverage=cov, normal=normal.astype(np.float32))


def render_pose_maps(drape, camera, *, device: str = "cpu") -> dict[str, np.ndarray]:
    """The known-pose maps (:func:`maps_of_correspondence`) of ``drape`` seen from ``camera``, rendered as
    :class:`unwarp.dense.PosePrior` renders them at test time (one sample a pixel, no occlusion rays)."""
    from garmentsim.render import Scene, render_correspondence

    return maps_of_correspondence(render_correspondence(Scene.from_drapes([drape], device), camera, supersample=1,
                                                        ao_rays=0))


def pack_maps(maps: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Known-pose maps as stored: uv float16, coverage uint8 x 255, normal int8 x 127."""
    return dict(uv=maps["uv"].astype(np.float16), coverage=np.round(np.clip(maps["coverage"], 0, 1) * 255).astype(
        np.uint8), normal=np.round(np.clip(maps["normal"], -1, 1) * 127).astype(np.int8))


def unpack_maps(uv: np.ndarray, coverage: np.ndarray, normal: np.ndarray) -> dict[str, np.ndarray]:
    """The inverse of :func:`pack_maps` (float32 arrays)."""
    return dict(uv=uv.astype(np.float32), coverage=coverage.astype(np.float32) / 255,
                normal=normal.astype(np.float32) / 127)


def build_posemaps(data: str | os.PathLike, out: str | os.PathLike, *, splits=("train", "val"),
                   resolution: float | None = None, seed: int = 0, device: str = "cpu", batch_size: int | None = None,
                   limit: int | None = None, progress: bool = True, body=None, sim_config=None) -> Path:
    """Simulate (or resume) the known-pose maps of a dataset's views. See the module docstring.

    Args:
        data: Dataset folder. out: Pose-map folder.
        splits: The dataset splits to cover (never the test split: its poses are the test set's).
        resolution: Mesh edge of the own drapes [m] (default: the pipeline's, as :class:`unwarp.dense.PosePrior`).
        seed: Seed of the pose and camera noise. device: Warp device.
        batch_size: Poses simulated together (default 16 on a GPU, 1 on the CPU).
        limit: Stop after this many new poses (tests, time-boxed jobs).
        body: The body (default: anny female). sim_config: Simulation settings (tests use short ones).
    """
    out = Path(out)
    pattern, resolution, by_pose, todo = open_bank(data, out, splits=splits, resolution=resolution, seed=seed,
                                                   limit=limit, what="pose-map folder", extra=dict(kind="posemaps"))
    bar = tqdm(total=len(todo), desc=f"{pattern.name} pose maps", unit="pose", disable=None if progress else True)
    for p, views, known, cams, drape in own_drapes(by_pose, todo, pattern, seed=seed, resolution=resolution,
                                                   device=device, batch_size=batch_size, body=body,
                                                   sim_config=sim_config):
        maps = [pack_maps(render_pose_maps(drape, cam, device=device)) for cam in cams]
        arrays = {k: np.stack([m[k] for m in maps]) for k in ("uv", "coverage", "normal")}
        arrays["view"] = np.array([r["view"] for r in views], np.int16)
        write_pose(out, p, arrays, views, known, cams, drape)
        bar.update(1)
    bar.close()
    return out


def load_posemaps(paths, garment: str) -> dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``{(pose_id, view): (uv (H, W, 2) float16, coverage (H, W) uint8, normal (H, W, 3) int8)}`` of one or more
    pose-map folders (as stored, :func:`unpack_maps` turns them to floats)."""
    paths = [paths] if isinstance(paths, str | os.PathLike) else list(paths)
    out = {}
    for p in map(Path, paths):
        if not (p / "meta.json").is_file():
            raise UnwarpError(f"folder {p}: not a pose-map folder (no meta.json; `deepiron posemaps build` makes one)")
        meta = json.loads((p / "meta.json").read_text())
        if meta.get("kind") != "posemaps":
            raise UnwarpError(f"folder {p}: not a pose-map folder (`deepiron posemaps build` makes one)")
        if meta["garment"] != garment:
            raise UnwarpError(f"folder {p}: pose maps of garment '{meta['garment']}', training '{garment}'")
        check_pattern_hash(p, meta, "pose-map folder", "deepiron posemaps build")
        for key, arrays in bank_views(p, ("uv", "coverage", "normal"), "pose maps").items():
            out.setdefault(key, arrays)
    return out
