"""The correspondence dataset: per (garment, pose, view) the atlas UV, masks and shading of a rendered drape.

Layout of a dataset folder::

    meta.json              garment, resolution, views, seed, pattern hash, dress mode, code version
    index.jsonl            one line per written sample: id, pose_id, view, split, shard, row, camera, lights, report
    failures.jsonl         poses whose drape failed a gate (excluded), with the failed gates
    shards/shard_<job>_<k>.npz   compressed arrays of up to ``shard_size`` samples

A pose is finished once its samples' index lines are written, which happens right after their shard was renamed into
place (atomic). Rerunning skips finished poses, so a killed job resumes without losing or duplicating samples.
``--shard i/N`` gives job ``i`` the poses with ``pose_id % N == i``. Splits follow the pose seed, so test poses never
appear in training: ``split = train | val | test`` from a hash of the pose id (80/10/10).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import warp as wp

from patterns.io_utils import append_jsonl, atomic_write, claim_folder, read_jsonl
from patterns.mesh import check_resolution

from ..camera import Camera, frame_legs, frame_torso
from ..cloth.drape import DEFAULT_RESOLUTION
from ..cloth.materials import MATERIAL_JITTER, get_material, jitter_material
from ..errors import SimulationError
from .raycast import Correspondence, Lights, Scene, render_correspondence

SPLITS = ("train", "val", "test")
MIN_RES, MAX_RES = 32, 4096  # px: the image sizes a dataset may have (the unwarpers take no image below 32 px)
#: how a dataset's poses are dressed: one dress on the body at rest for all poses, or one per pose
DRESS_MODES = ("shared", "per_pose")


def split_of(pose_id: int, seed: int = 0) -> str:
    h = int(hashlib.sha256(f"{seed}:{pose_id}".encode()).hexdigest()[:8], 16) % 10
    return "train" if h < 8 else ("val" if h == 8 else "test")


def pose_seed(seed: int, pose_id: int) -> int:
    return int(hashlib.sha256(f"pose:{seed}:{pose_id}".encode()).hexdigest()[:8], 16)


def sample_camera(body, vertices, garment: str, rng: np.random.Generator, res: int, view: int, n_views: int) -> Camera:
    """A seeded camera framing the garment's body region; views spread around the body (front first)."""
    base = 360.0 * view / max(n_views, 1)
    az = base + rng.uniform(-35.0, 35.0)
    el = rng.uniform(-5.0, 20.0)
    frame = frame_legs if garment == "pants" else frame_torso
    return frame(body, vertices, azimuth=az, elevation=el, fov_y=float(rng.uniform(30.0, 45.0)), width=res,
                 height=res, margin=float(rng.uniform(1.05, 1.25)))


def pack_sample(corr: Correspondence) -> dict:
    """Arrays stored for one sample (float16 UV and shading, uint8 coverages)."""
    return {
        "uv": np.nan_to_num(corr.uv, nan=-1.0).astype(np.float16),
        "coverage": np.round(corr.coverage * 255).astype(np.uint8),
        "body_coverage": np.round(corr.body_coverage * 255).astype(np.uint8),
        "shading": corr.shading.astype(np.float16),
        "body_shading": corr.body_shading.astype(np.float16),
        "body_only_coverage": np.round(corr.body_only_coverage * 255).astype(np.uint8),
        "depth": corr.depth.astype(np.float16),
    }


def unpack_sample(arrays: dict, camera: Camera, lights: Lights) -> Correspondence:
    uv = arrays["uv"].astype(np.float32)
    cov = arrays["coverage"].astype(np.float32) / 255
    uv[(uv[..., 0] < 0) | (cov <= 0)] = np.nan
    h, w = cov.shape
    return Correspondence(uv=uv, garment_id=np.where(cov > 0, 0, -1).astype(np.int8), coverage=cov,
                          body_coverage=arrays["body_coverage"].astype(np.float32) / 255,
                          face=np.full((h, w), -1, np.int32), bary=np.zeros((h, w, 2), np.float32),
                          normal=np.zeros((h, w, 3), np.float32), depth=arrays["depth"].astype(np.float32),
                          shading=arrays["shading"].astype(np.float32),
                          body_shading=arrays["body_shading"].astype(np.float32),
                          body_only_coverage=arrays["body_only_coverage"].astype(np.float32) / 255,
                          camera=camera, lights=lights)


@dataclass
class GenerateSummary:
    poses_done: int
    poses_skipped: int
    samples: int
    failed: int
    seconds: float

    def __str__(self):
        n = self.poses_done + self.failed
        rate = f"pass rate {100.0 * self.poses_done / n:.0f} %" if n else "no pose simulated"
        per = self.seconds / max(self.samples, 1)
        return (f"{self.samples} samples from {self.poses_done} poses ({self.poses_skipped} already done), "
                f"{self.failed} poses failed the gates ({rate}), {per:.2f} s per sample")


def pose_material(pattern, seed: int, pose_id: int):
    """The fabric pose ``pose_id`` of a dataset of ``seed`` drapes with ``material_jitter``: the garment's default,
    jittered (:data:`garmentsim.cloth.materials.MATERIAL_JITTER`) by a stream of its own (not the pose's)."""
    return jitter_material(get_material(None, pattern), np.random.default_rng([int(seed), int(pose_id), 0x6D617472]))


def check_settings(*, poses: int, views: int = 2, res: int = 256, start: int = 0, shard: tuple[int, int] = (0, 1),
                   splits: tuple[str, ...] | None = None, dress: str | None = None, batch_size: int | None = None,
                   spread: float = 0.5, shard_size: int = 32, supersample: int = 2, ao_rays: int = 4) -> None:
    """Refuse bad settings of :func:`generate` (the same arguments) before anything is created or simulated.

    ``poses`` may be 0 here (:func:`generate` then only claims the folder); ``deepiron dataset generate`` asks for 1.

    Raises:
        SimulationError: naming the setting, its value and what it must be.
    """
    def at_least(name: str, value, low) -> None:
        if not isinstance(value, (int, np.integer)) or value < low:
            raise SimulationError(f"--{name} must be a whole number of at least {low}, got {value}")

    at_least("poses", poses, 0)
    at_least("views", views, 1)
    at_least("start", start, 0)
    if not (isinstance(res, (int, np.integer)) and MIN_RES <= res <= MAX_RES):
        raise SimulationError(f"--res must be between {MIN_RES} and {MAX_RES} pixels, got {res}")
    i_job, n_jobs = shard
    if not (n_jobs >= 1 and 0 <= i_job < n_jobs):
        raise SimulationError(f"--shard must be i/N with 0 <= i < N, got {i_job}/{n_jobs}")
    if poses and start >= poses:
        raise SimulationError(f"--start {start} is not below --poses {poses}: no pose ids {start}..{poses - 1} to make")
    if splits is not None and not set(splits) <= set(SPLITS):
        bad = sorted(set(splits) - set(SPLITS))
        raise SimulationError(f"unknown split '{bad[0]}' in --splits (splits: {', '.join(SPLITS)})")
    if dress is not None and dress not in DRESS_MODES:
        raise SimulationError(f"--dress must be one of {', '.join(DRESS_MODES)}, got '{dress}'")
    if batch_size is not None:
        at_least("batch", batch_size, 1)
    if not 0.0 <= spread <= 1.0:
        raise SimulationError(f"spread must be in [0, 1], got {spread}")
    if shard_size < 1 or supersample < 1 or ao_rays < 0:
        raise SimulationError(f"shard_size and supersample must be at least 1 and ao_rays at least 0, got "
                              f"{shard_size}, {supersample} and {ao_rays}")


def generate(garment: str, out: str | os.PathLike, *, poses: int, views: int = 2, res: int = 256, device: str = "cpu",
             seed: int = 0, shard: tuple[int, int] = (0, 1), resolution: float = DEFAULT_RESOLUTION,
             spread: float = 0.5, shard_size: int = 32, supersample: int = 2, ao_rays: int = 4, body=None,
             progress: bool = False,
             sim_config=None, stop_after: int | None = None, splits: tuple[str, ...] | None = None,
             start: int = 0, gates: dict | None = None, batch_size: int | None = None,
             dress: str | None = None, pose_workers: int | None = None,
             material_jitter: bool = False) -> GenerateSummary:
    """Generate (or resume) a correspondence dataset. See the module docstring for the layout.

    Args:
        garment: Built-in name or specification file.
        out: Dataset folder.
        poses: Number of pose ids (0 .. poses-1) in the whole dataset; this job takes its share of them.
        views: Cameras per pose. res: Image size (square). device: Warp device.
        seed: Dataset seed (poses, cameras, lights). shard: ``(i, N)``: this job's share.
        resolution: Garment mesh edge length [m]. spread: Pose sampler spread.
        shard_size: Samples per shard file. stop_after: Stop after this many new poses (tests use it to simulate a
            kill; the partial shard buffer is dropped, as a kill would).
        start: First pose id (ids ``start .. poses - 1``), to grow a dataset made elsewhere without overlap.
        splits: Only simulate the poses of these splits (e.g. ``("train", "val")`` for a training set whose test
            poses are simulated elsewhere, at another resolution); None: all.
        gates: The drape gates a pose must pass to be kept (default ``garmentsim.cloth.GATES``).
        batch_size: Poses simulated together in one batched solver (:func:`garmentsim.cloth.simulate_many`; each
            drape is bit for bit the one simulated alone). Default: 16 on a GPU, where a batch costs about one
            pose's time, 1 on the CPU, where it gains nothing.
        dress: ``"shared"``: the garment is dressed on the body at rest once (seeded by ``seed``) and every pose
            starts from that dress (:func:`simulate_many` with ``reuse_dress``: the dress is about 40 % of a pose's
            frames, and the same for every pose); ``"per_pose"``: each pose dresses anew, seeded by its pose id.
            Default: ``"shared"`` for a new dataset, and what the folder's ``meta.json`` says for one being resumed
            (``"per_pose"`` for a dataset made before this setting existed); a resumed dataset refuses the other
            mode, and a shared dress goes on with the dress seed its poses were made with.
        pose_workers: Processes that sample the next batches' poses while one simulates (None: up to 4 on a GPU,
            none on the CPU; 0: none, e.g. inside a Ray task that has its own CPU share).
        material_jitter: Each pose drapes its own variation of the garment's default fabric
            (:func:`pose_material`, seeded by the dataset seed and the pose id; recorded in each index row and in
            ``meta.json``, and a resumed dataset keeps its setting). A pose then dresses on its own (a dress
            depends on the fabric): about 40 % more frames a pose with ``dress="shared"``.
    """
    from tqdm.auto import tqdm

    import patterns

    from ..body import Body
    from ..cloth.drape import SimConfig, simulate_many

    i_job, n_jobs = shard
    check_settings(poses=poses, views=views, res=res, start=start, shard=shard, splits=splits, dress=dress,
                   batch_size=batch_size, spread=spread, shard_size=shard_size, supersample=supersample,
                   ao_rays=ao_rays)
    pattern = patterns.load(garment)
    check_resolution(pattern, resolution, default=DEFAULT_RESOLUTION)
    out = Path(out)  # only now, every setting checked, is anything created
    (out / "shards").mkdir(parents=True, exist_ok=True)
    old_meta = out / "meta.json"
    made = json.loads(old_meta.read_text()).get("dress", "per_pose") if old_meta.exists() else None
    dress = (made or "shared") if dress is None else dress
    if made is not None and dress != made:
        raise SimulationError(f"folder {out} holds a dataset made with --dress {made}, not {dress}; use another --out")
    meta = {"garment": pattern.name, "pattern_hash": pattern.content_hash(), "res": res, "views": views,
            "seed": seed, "resolution": resolution, "spread": spread, "supersample": supersample}
    if dress != "per_pose":  # a dataset made before the setting existed has no key, and is per pose
        meta["dress"] = dress
    if material_jitter:  # absent: every pose in the garment's default fabric (as before the setting existed)
        meta["material_jitter"] = {k: list(v) for k, v in MATERIAL_JITTER.items()}
    if sim_config is not None and sim_config.refine_from is not None:  # coarse-to-fine drapes (absent: the fine
        meta["refine_from"] = float(sim_config.refine_from)            # protocol, as before the setting existed)
    from .. import __version__

    claim_folder(out / "meta.json", meta, version=__version__, what="dataset", error=SimulationError)
    index_file, fail_file = out / "index.jsonl", out / "failures.jsonl"
    indexed = read_jsonl(index_file)
    done = {r["pose_id"] for r in indexed} | {r["pose_id"] for r in read_jsonl(fail_file)}
    mine = [p for p in range(start, poses) if p % n_jobs == i_job and (splits is None or split_of(p, seed) in splits)]
    todo = [p for p in mine if p not in done]
    existing = sorted((out / "shards").glob(f"shard_{i_job:03d}of{n_jobs:03d}_*.npz"))
    next_shard = 1 + max([int(f.stem.rsplit("_", 1)[1]) for f in existing], default=-1)
    body = Body.default() if body is None else body
    t0 = time.perf_counter()
    size = batch_size or (16 if wp.get_device(device).is_cuda else 1)
    limit = len(todo) if stop_after is None else min(len(todo), stop_after)
    dress_seed = seed
    made_with = [r["drape_seed"] for r in indexed if r.get("dress_reused")]
    if dress == "shared" and made_with:  # a resumed dataset goes on with the dress its poses were made from
        dress_seed = int(made_with[0])
    elif dress == "shared" and todo:  # a dress that already fails a dressing gate would fail every pose: the next seed
        from ..cloth.drape import dress_garment

        coarse = getattr(sim_config, "refine_from", None)
        dress_res = float(coarse) if coarse is not None and coarse > resolution else resolution  # what poses start from
        for dress_seed in range(seed, seed + 3):
            bad = dress_garment(pattern, body, resolution=dress_res, device=device, seed=dress_seed,
                                config=sim_config, gates=gates).failed(gates)
            if not bad:
                break
        else:
            raise SimulationError(f"the {pattern.name} failed {', '.join(bad)} while dressing on the body at rest with "
                                  f"seeds {seed}-{seed + 2}; try --dress per_pose")
    # forked before this job starts any thread (the bar's monitor, the shard writer), so that no lock is held in the
    # children; they run NumPy, igl and the CPU skinning kernel (compiled and its arrays built here first), never the
    # GPU
    pool = None
    n_batches = -(-limit // max(size, 1))
    workers = _pose_workers(device, n_batches, size) if pose_workers is None else int(pose_workers)
    if workers > 0 and n_batches > 1:
        import multiprocessing

        _sample_poses(todo[:1], body, spread, seed)  # the CPU skinner and the interpenetration tables, before forking
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("fork"),
                                   initializer=_init_pose_worker,
                                   initargs=(body, spread, seed, sim_config or SimConfig()))
        pool.submit(int).result()  # starts every worker now
    try:
        buf: list[tuple[dict, dict]] = []  # (arrays, index row)
        n_samples = n_failed = n_new = 0
        bar = tqdm(total=len(todo), desc=f"{pattern.name} poses", disable=None if progress else True, unit="pose")

        # shards are compressed in background threads, several at once (zlib releases the GIL; one thread was the
        # critical path on a GPU, 2.2 s a shard), and written and indexed by one more thread in order while the next
        # poses simulate, so the shards and the index rows keep their order whatever the timing; a shard's rows
        # are indexed only once its file is in place
        compressor = ThreadPoolExecutor(max_workers=max(1, min(4, (os.cpu_count() or 2) - 1)))
        writer = ThreadPoolExecutor(max_workers=1)
        pending: list = []

        def compress(arrays: dict) -> bytes:
            buf = io.BytesIO()
            np.savez_compressed(buf, **arrays)
            return buf.getvalue()

        def write_shard(name: str, packed, rows: list[dict]) -> None:
            data = packed.result()
            atomic_write(out / "shards" / name, lambda tmp: _write_bytes(tmp, data))
            append_jsonl(index_file, rows)

        def flush():
            nonlocal next_shard, buf
            for f in pending:  # a failed write stops the job at the next shard, not at its end
                if f.done() and f.exception() is not None:
                    writer.shutdown(wait=True)
                    compressor.shutdown(wait=True)
                    raise f.exception()
            if not buf:
                return
            name = f"shard_{i_job:03d}of{n_jobs:03d}_{next_shard:05d}.npz"
            arrays = {}
            for k in buf[0][0]:
                arrays[k] = np.stack([a[k] for a, _ in buf])
            rows = [dict(row, shard=name, row=row_i) for row_i, (_, row) in enumerate(buf)]
            pending.append(writer.submit(write_shard, name, compressor.submit(compress, arrays), rows))
            next_shard += 1
            buf = []

        def _keep(drape, pose_id: int, rng, pose) -> tuple[int, int]:
            """Index a failed pose, or render a passed one's views into the buffer; -> (samples added, failures)."""
            if not drape.report.passed:
                append_jsonl(fail_file, [{"pose_id": pose_id, "failed": drape.report.failed,
                                          "report": drape.report.to_dict(), "pose": pose.to_dict()}])
                return 0, 1
            scene = Scene.from_drapes([drape], device)
            for view in range(views):
                cam = sample_camera(body, drape.body_vertices, pattern.name, rng, res, view, views)
                lights = Lights.random(rng, cam)
                corr = render_correspondence(scene, cam, lights=lights, supersample=supersample, ao_rays=ao_rays,
                                             seed=pose_id * 16 + view)
                row = {"id": f"{pose_id:07d}_{view}", "pose_id": pose_id, "view": view,
                       "split": split_of(pose_id, seed), "camera": cam.to_dict(), "lights": lights.to_dict(),
                       "pose": pose.to_dict(), "report": drape.report.to_dict(), "device": str(drape.meta["device"]),
                       "garment": pattern.name, "pattern_hash": meta["pattern_hash"],
                       "code_version": drape.meta["code_version"], "seed": seed, "drape_seed": drape.meta["seed"],
                       "dress_reused": bool(drape.meta.get("dress_reused", False))}
                if material_jitter:
                    row["material"] = drape.meta["material"]
                if drape.meta.get("refined_from") is not None:  # coarse-to-fine: its coarse drape, and a fallback
                    row["refined_from"] = drape.meta["refined_from"]
                buf.append((pack_sample(corr), row))
            # a pose's views always share a shard, so a pose is either fully indexed or not at all
            if len(buf) >= shard_size:
                flush()
            return views, 0

        # each pose has its own random stream (pose, then cameras and lights), so poses are the same in any order and
        # process: on a GPU the next batches' poses (each checked against interpenetration on the host, ~30 ms) are
        # sampled by worker processes while this batch simulates (the first batch's by all of them at once); on the
        # CPU, where the simulation needs the cores, in this process
        batches = [todo[first:min(first + size, limit)] for first in range(0, limit, size)]
        # up to two batches ahead, in chunks of a few poses per task
        chunks = [[ids[i:i + 4] for i in range(0, len(ids), 4)] for ids in batches]
        ahead: dict[int, list] = {}

        def submit(k: int) -> None:
            if pool is not None and k < len(batches) and k not in ahead:
                ahead[k] = [pool.submit(_sample_poses_worker, c) for c in chunks[k]]

        submit(0)  # the first batch's poses from the workers too, in parallel (this process would wait for them anyway)
        for k, ids in enumerate(batches):
            submit(k + 1), submit(k + 2)
            try:
                parts = [f.result() for f in ahead.pop(k)] if k in ahead else None
            except BrokenProcessPool:  # a worker died (e.g. out of memory): sample here from now on
                pool.shutdown(wait=False, cancel_futures=True)
                pool, parts = None, None
                ahead.clear()
            if parts is not None:
                rngs, poses_ = [r for p in parts for r in p[0]], [q for p in parts for q in p[1]]
                transitions = [t for p in parts for t in p[2]]
            else:
                rngs, poses_ = _sample_poses(ids, body, spread, seed)
                transitions = [None] * len(ids)
            shared = dress == "shared"
            jobs = [dict(garment=pattern, pose=p, seed=dress_seed if shared else i, transition=t,
                         material=pose_material(pattern, seed, i) if material_jitter else None)
                    for p, i, t in zip(poses_, ids, transitions, strict=True)]
            drapes = simulate_many(jobs, body, resolution=resolution, device=device, config=sim_config, gates=gates,
                                   reuse_dress=shared)
            for pose_id, rng, pose, drape in zip(ids, rngs, poses_, drapes, strict=True):
                n_new += 1
                bar.update(1)
                n_samples_new, n_failed_new = _keep(drape, pose_id, rng, pose)
                n_samples += n_samples_new
                n_failed += n_failed_new
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    if stop_after is None or n_new < stop_after:
        flush()
    writer.shutdown(wait=True)
    compressor.shutdown(wait=True)
    for f in pending:
        f.result()  # a failed write raises here
    bar.close()
    return GenerateSummary(poses_done=n_new - n_failed, poses_skipped=len(mine) - len(todo), samples=n_samples,
                           failed=n_failed, seconds=time.perf_counter() - t0)


def _write_bytes(path, data: bytes) -> None:
    """Write a compressed shard's bytes to ``path`` (the temp file :func:`atomic_write` renames into place)."""
    with open(path, "wb") as fh:
        fh.write(data)


def _sample_poses(ids: list[int], body, spread: float, seed: int):
    """The poses of ``ids`` and their random streams (which go on to draw the cameras and lights)."""
    from ..body import sample_pose

    rngs = [np.random.default_rng(pose_seed(seed, p)) for p in ids]
    return rngs, [sample_pose(r, spread=spread, body=body) for r in rngs]


_WORKER: dict = {}


def _init_pose_worker(body, spread: float, seed: int, cfg) -> None:
    """A pose-sampling worker's start: its job's body, settings and protocol (:class:`SimConfig`); Ctrl-C is left to
    the parent (which stops it)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _WORKER.update(body=body, spread=spread, seed=seed, cfg=cfg)


def _sample_poses_worker(ids: list[int]):
    """:func:`_sample_poses` in a worker, and each pose's transition from rest as the drape's pose phase makes it
    (10 ms a pose, off the simulation loop): (random streams, poses, transitions) of ``ids``, pickled back to the
    job."""
    from ..body.pose import as_pose
    from ..cloth.drape import pose_frames, pose_transition

    body, cfg = _WORKER["body"], _WORKER["cfg"]
    rngs, poses = _sample_poses(ids, body, _WORKER["spread"], _WORKER["seed"])
    transitions = []
    for p in poses:
        pose = as_pose(p).clamped()
        n = pose_frames(body, pose, cfg)
        transitions.append(pose_transition(body, pose, n) if n else None)
    return rngs, poses, transitions


def _pose_workers(device: str, n_batches: int, size: int) -> int:
    """Pose-sampling worker processes for a job: none on the CPU or for a single batch, else up to 4 (one per spare
    core this process may use, leaving two for the simulation loop and the shard writer)."""
    if n_batches < 2 or not wp.get_device(device).is_cuda:
        return 0
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(0, min(4, cores - 2, size))


class CorrespondenceDataset:
    """Read a generated dataset: ``len(ds)``, ``ds[i] -> (Correspondence, row)``, filtered by split."""

    def __init__(self, path: str | os.PathLike, split: str | None = None):
        self.path = Path(path)
        if not (self.path / "index.jsonl").exists():
            raise SimulationError(f"folder {self.path}: no index.jsonl (not a dataset)")
        self.meta = json.loads((self.path / "meta.json").read_text())
        rows = read_jsonl(self.path / "index.jsonl")
        if split is not None:
            if split not in SPLITS:
                raise SimulationError(f"unknown split '{split}' ({', '.join(SPLITS)})")
            rows = [r for r in rows if r["split"] == split]
        self.rows = rows
        self._cache: dict[str, dict] = {}

    def __len__(self) -> int:
        return len(self.rows)

    def _shard(self, name: str) -> dict:
        if name not in self._cache:
            with np.load(self.path / "shards" / name) as z:
                self._cache = {name: {k: z[k] for k in z.files}}
        return self._cache[name]

    def __getitem__(self, i: int) -> tuple[Correspondence, dict]:
        row = self.rows[i]
        sh = self._shard(row["shard"])
        arrays = {k: v[row["row"]] for k, v in sh.items()}
        return unpack_sample(arrays, Camera.from_dict(row["camera"]), Lights.from_dict(row["lights"])), row
