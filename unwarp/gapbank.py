"""Real reality gaps for training the pose-aware hybrid.

At test time the hybrid projects the image through *its own* drape of the *known* pose (true pose + noise) seen from
the *known* camera (true camera + noise), while the image shows other folds (:mod:`unwarp.protocol`). A synthetic
displacement of the true projection (:func:`unwarp.data.gapped_projection`) is far kinder than that: on the T-shirt
its visible texels are off by an L1 of 0.07 against the test projection's 0.15, so a fusion trained on it trusts
the projection too much. A **gap bank** holds, for every training view of a dataset, what the hybrid would really
be given: the pipeline's default drape of a noisy copy of the view's pose, seen from a noisy copy of its camera
(the protocol's noise levels), as texel visibility, texel image positions and texel shading. The training images
are still composited from the dataset's own drape, so the gap between the two is a real one of the same kind as the
test protocol's (other mesh, other folds, pose and camera errors, guessed lights).

Layout of a gap-bank folder (``build_gapbank``; resumable, each pose written atomically)::

    meta.json            garment, dataset, settings, code version
    index.jsonl          one line per pose: pose id, views, known pose, known cameras
    views/<pose_id>.npz  visible (V, R, R) bool, px (V, R, R, 2) float16 (col, row), shading (V, R, R, 3) float16
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

import patterns
from patterns.io_utils import append_jsonl, atomic_write, claim_folder, read_jsonl
from patterns.mesh import check_resolution

from . import geometry as G
from .baselines import MIN_COS, view_of_drape
from .errors import UnwarpError
from .folders import check_pattern_hash, dataset_rows
from .protocol import PROTOCOL, _rng, noisy_camera, noisy_pose

GAP_RES = 128  # texel grid of a gap bank; the hybrid's training upsamples it to the atlas resolution


def build_gapbank(data: str | os.PathLike, out: str | os.PathLike, *, splits=("train", "val"), res: int = GAP_RES,
                  resolution: float | None = None, seed: int = 0, device: str = "cpu", batch_size: int | None = None,
                  limit: int | None = None, progress: bool = True, body=None, sim_config=None) -> Path:
    """Simulate (or resume) the hybrid's own drapes of a dataset's views. See the module docstring.

    Args:
        data: Dataset folder. out: Gap-bank folder.
        splits: The dataset splits to cover (never the test split: its poses are the test set's).
        res: Texel grid R. resolution: Mesh edge of the own drapes [m] (default: the pipeline's, as the hybrid uses).
        seed: Seed of the pose and camera noise. device: Warp device.
        batch_size: Poses simulated together (default 16 on a GPU, 1 on the CPU).
        limit: Stop after this many new poses (tests, time-boxed jobs).
        body: The body (default: anny female). sim_config: Simulation settings (tests use short ones).
    """
    out = Path(out)
    pattern, resolution, by_pose, todo = open_bank(data, out, splits=splits, resolution=resolution, seed=seed,
                                                   limit=limit, what="gap bank",
                                                   extra=dict(res=res, lights="headlight", min_cos=MIN_COS))
    atlas = patterns.Atlas(pattern)
    bar = tqdm(total=len(todo), desc=f"{pattern.name} gap bank", unit="pose", disable=None if progress else True)
    for p, views, known, cams, drape in own_drapes(by_pose, todo, pattern, seed=seed, resolution=resolution,
                                                   device=device, batch_size=batch_size, body=body,
                                                   sim_config=sim_config):
        vis, px, sh = [], [], []
        for cam in cams:
            v = view_of_drape(drape, cam, res, atlas.side, device=device)
            ok = v["visible"]
            texel_shading = G.sample_image(v["shading"], v["px"].astype(np.float64))
            vis.append(ok)
            px.append(np.where(ok[..., None], np.nan_to_num(v["px"]), 0).astype(np.float16))
            sh.append(np.where(ok[..., None], texel_shading, 0).astype(np.float16))
        arrays = dict(visible=np.stack(vis), px=np.stack(px), shading=np.stack(sh),
                      view=np.array([r["view"] for r in views], np.int16))
        write_pose(out, p, arrays, views, known, cams, drape)
        bar.update(1)
    bar.close()
    return out


def open_bank(data, out: Path, *, splits, resolution: float | None, seed: int, limit: int | None, what: str,
              extra: dict):
    """Make (or reopen, checking its settings) a folder of own drapes of a dataset's training poses.

    Returns:
        ``(pattern, mesh edge [m], {pose_id: [dataset rows]}, pose ids still to do (at most ``limit``))``.
    """
    if "test" in (splits or ()):
        raise UnwarpError(f"a {what} is for training views: the test split's poses belong to the test set")
    from garmentsim import __version__
    from garmentsim.cloth.drape import DEFAULT_RESOLUTION

    data = Path(data)
    rows = dataset_rows(data, splits)
    if not rows:
        raise UnwarpError(f"folder {data}: no views of split(s) {', '.join(splits)}")
    pattern = patterns.load(json.loads((data / "meta.json").read_text())["garment"])
    resolution = DEFAULT_RESOLUTION if resolution is None else resolution
    check_resolution(pattern, resolution, default=DEFAULT_RESOLUTION)  # before the folder is made
    resolution = float(resolution)
    meta = dict(garment=pattern.name, pattern_hash=pattern.content_hash(), dataset=data.resolve().name,
                **extra, resolution=resolution, seed=seed, pose_noise_deg=PROTOCOL["pose_noise_deg"],
                camera_noise_m=PROTOCOL["camera_noise_m"], camera_noise_deg=PROTOCOL["camera_noise_deg"])
    (out / "views").mkdir(parents=True, exist_ok=True)
    claim_folder(out / "meta.json", meta, version=__version__, what=what, error=UnwarpError)
    done = {r["pose_id"] for r in read_index(out)}
    by_pose: dict[int, list[dict]] = {}
    for r in rows:
        by_pose.setdefault(int(r["pose_id"]), []).append(r)
    todo = [p for p in sorted(by_pose) if p not in done]
    return pattern, resolution, by_pose, todo if limit is None else todo[:limit]


def own_drapes(by_pose: dict, todo: list, pattern, *, seed: int, resolution: float, device: str,
               batch_size: int | None, body=None, sim_config=None):
    """The method's own drapes of training poses' *known* poses, batch by batch.

    Args:
        by_pose: ``{pose_id: [dataset rows of its views]}``. todo: Pose ids to drape, in order.
        pattern: The garment's pattern. seed: Seed of the pose and camera noise (per pose: resumable).
        resolution: Mesh edge [m]. device: Warp device. batch_size: Poses simulated together (default 16 on a GPU,
            1 on the CPU). body: The body (default: anny female). sim_config: Simulation settings.

    Yields:
        ``(pose_id, views (rows sorted by view), known pose, known cameras (one a view), drape)``: the known pose is
        the view's true pose plus the protocol's noise, each camera the true one plus noise (:mod:`unwarp.protocol`).
    """
    from garmentsim import Body, Pose
    from garmentsim.camera import Camera
    from garmentsim.cloth.drape import simulate_many

    body = Body.default() if body is None else body
    size = max(int(batch_size or (16 if str(device).startswith("cuda") else 1)), 1)
    for first in range(0, len(todo), size):
        ids = todo[first:first + size]
        rngs = {p: _rng("gap", seed, p) for p in ids}
        known = {p: noisy_pose(Pose.from_dict(by_pose[p][0]["pose"]), rngs[p]) for p in ids}
        drapes = simulate_many([dict(garment=pattern, pose=known[p]) for p in ids], body, resolution=resolution,
                               device=device, config=sim_config, batch_size=size)
        for p, drape in zip(ids, drapes, strict=True):
            views = sorted(by_pose[p], key=lambda r: r["view"])
            cams = [noisy_camera(Camera.from_dict(r["camera"]), rngs[p]) for r in views]
            yield p, views, known[p], cams, drape


def write_pose(out: Path, pose_id: int, arrays: dict, views: list, known, cams: list, drape) -> None:
    """One pose's arrays into ``out/views/`` (atomically), then its line into ``out/index.jsonl``."""
    atomic_write(out / "views" / f"{pose_id:07d}.npz", lambda tmp, a=arrays: np.savez_compressed(tmp, **a))
    line = dict(pose_id=pose_id, views=[int(r["view"]) for r in views], known_pose=known.to_dict(),
                known_cameras=[c.to_dict() for c in cams], report=drape.report.to_dict())
    append_jsonl(out / "index.jsonl", [line])  # indexed only once its file is in place


def read_index(path: str | os.PathLike) -> list[dict]:
    """The poses a gap-bank folder holds (a line cut by a kill, or one whose file is missing, is skipped)."""
    p = Path(path)
    return [r for r in read_jsonl(p / "index.jsonl") if (p / "views" / f"{r['pose_id']:07d}.npz").is_file()]


def load_gapbank(paths, garment: str) -> dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``{(pose_id, view): (visible (R, R), px (R, R, 2), shading (R, R, 3))}`` of one or more gap-bank folders."""
    paths = [paths] if isinstance(paths, str | os.PathLike) else list(paths)
    out, res = {}, None
    for p in map(Path, paths):
        if not (p / "meta.json").is_file():
            raise UnwarpError(f"folder {p}: not a gap bank (no meta.json; `deepiron gapbank build` makes one)")
        meta = json.loads((p / "meta.json").read_text())
        if meta["garment"] != garment:
            raise UnwarpError(f"folder {p}: a gap bank of garment '{meta['garment']}', training '{garment}'")
        check_pattern_hash(p, meta, "gap bank", "deepiron gapbank build")
        if res is not None and meta["res"] != res:
            raise UnwarpError(f"folder {p}: gap banks of texel grids {res} and {meta['res']} cannot be mixed")
        res = meta["res"]
        for key, arrays in bank_views(p, ("visible", "px", "shading"), "gap view").items():
            out.setdefault(key, arrays)
    return out


def bank_views(folder: Path, keys: tuple[str, ...], what: str) -> dict[tuple[int, int], tuple[np.ndarray, ...]]:
    """``{(pose_id, view): (one view's array of each of keys)}`` of the poses a bank folder indexes (a gap bank,
    :mod:`unwarp.posemaps`' folders); an unreadable file raises :class:`UnwarpError` naming it and ``what``."""
    out = {}
    for r in read_index(folder):
        f = folder / "views" / f"{r['pose_id']:07d}.npz"
        try:
            with np.load(f) as z:
                arrays, views = [z[k] for k in keys], z["view"]
        except (OSError, ValueError, KeyError) as e:
            raise UnwarpError(f"file {f}: unreadable {what} ({e})") from e
        for k, v in enumerate(views):
            out[(int(r["pose_id"]), int(v))] = tuple(a[k] for a in arrays)
    return out
