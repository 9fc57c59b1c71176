"""Dataset generation spread over a Ray cluster: one Ray task per pose shard.

Each task is exactly a ``deepiron dataset generate --shard i/N`` job (its own shard files, index lines appended under
a lock), so the result is merged by the index as single-process shards are, and is the same dataset, sample for
sample, as one process with the same seed. A task that dies is retried by Ray and resumes its shard (finished poses
are skipped, a half-written shard is never indexed); rerunning the whole command resumes the same way. The output
folder must be visible to every worker (one machine, or a shared filesystem).

    deepiron dataset generate --garment tshirt --poses 2000 --out data/tshirt --ray [--address auto] [--jobs 64]

Ray is an optional extra: ``pip install ".[cluster]"``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from ..errors import SimulationError
from .dataset import GenerateSummary, generate


def _import_ray():
    try:
        import ray
    except ImportError:
        raise SimulationError("--ray needs Ray: pip install 'deepiron[cluster]' (or pip install ray)") from None
    return ray


def generate_ray(garment: str, out: str | os.PathLike, *, poses: int, jobs: int | None = None,
                 address: str | None = None, gpus_per_job: float = 0.0, cpus_per_job: float = 1.0,
                 max_retries: int = 3, progress: bool = True, **kw) -> GenerateSummary:
    """Generate a dataset with one Ray task per pose shard.

    Args:
        garment, out, poses, **kw: As :func:`garmentsim.render.dataset.generate` (``shard`` is set per task;
            ``device`` is ``"cuda:0"`` inside a task when ``gpus_per_job`` > 0, Ray choosing the GPU).
        jobs: Shards (default: the cluster's CPU count divided by ``cpus_per_job``).
        address: Ray cluster address (``"auto"`` joins a running cluster; None starts a local one if needed).
        gpus_per_job, cpus_per_job: Resources of each task. max_retries: Retries of a task whose worker died.

    Returns:
        The summed :class:`GenerateSummary` of every shard.
    """
    ray = _import_ray()
    from tqdm.auto import tqdm

    t0 = time.perf_counter()
    if not ray.is_initialized():
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False,
                 runtime_env={"env_vars": {"PYTHONPATH": os.pathsep.join(
                     [str(Path(__file__).resolve().parents[2])] + os.environ.get("PYTHONPATH", "").split(os.pathsep))}})
    if jobs is None:
        jobs = max(1, int(ray.cluster_resources().get("CPU", 1) // max(cpus_per_job, 1e-9)))
    out = Path(out)
    kw = dict(kw)
    kw.pop("shard", None)
    kw.setdefault("pose_workers", 0)  # a task keeps to its own CPU share: no pose-sampling processes of its own
    if gpus_per_job > 0:
        kw["device"] = "cuda:0"
    # claim the folder once, before the tasks race for it (no poses: writes meta.json only)
    generate(garment, out, poses=0, **{k: v for k, v in kw.items() if k not in ("stop_after",)})

    @ray.remote(max_retries=max_retries, num_cpus=cpus_per_job, num_gpus=gpus_per_job)
    def shard_job(i: int) -> GenerateSummary:
        return generate(garment, out, poses=poses, shard=(i, jobs), progress=False, **kw)

    pending = [shard_job.remote(i) for i in range(jobs)]
    parts = []
    with tqdm(total=jobs, desc=f"{garment} shards (ray)", unit="shard", disable=None if progress else True) as bar:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            parts.extend(ray.get(done))
            bar.update(len(done))
    return GenerateSummary(poses_done=sum(p.poses_done for p in parts),
                           poses_skipped=sum(p.poses_skipped for p in parts), samples=sum(p.samples for p in parts),
                           failed=sum(p.failed for p in parts), seconds=time.perf_counter() - t0)
