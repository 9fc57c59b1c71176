"""Benchmark: 1 vs 2 processes on this machine's CPU, for training (torchrun, gloo) and dataset generation (Ray).

Training: the texture stage of the ``cpu`` recipe, STEPS steps per rank (so 2 ranks see twice the pairs); the rate is
pairs/s from the run's own log. Data: POSES poses of a coarse T-shirt, one process vs a local Ray cluster of 2 tasks.
The ratio is the scaling efficiency: rate(2) / (2 x rate(1)).

    python benchmarks/bench_scale.py --data data/tshirt_gpu [--steps 40] [--poses 6]
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def train_rate(data: str, nproc: int, steps: int, out: Path) -> float:
    args = ["unwarp.train", "--garment", "tshirt", "--data", data, "--config", "cpu", "--stage", "texture",
            "--steps", f"texture={steps}", "--out", str(out), "--device", "cpu", "--threads", str(2 // nproc)]
    if nproc > 1:
        cmd = [shutil.which("torchrun") or "torchrun", "--standalone", f"--nproc_per_node={nproc}", "-m"] + args
    else:
        cmd = [sys.executable, "-m"] + args
    subprocess.run(cmd, check=True, capture_output=True)
    log = json.loads((out / "log.jsonl").read_text().splitlines()[-1])
    from unwarp.train import config_by_name

    return steps * config_by_name("cpu").batch * nproc / log["seconds"]


def data_rate(poses: int, out: Path, ray_jobs: int) -> float:
    kw = dict(poses=poses, views=1, res=64, resolution=0.04, supersample=1, ao_rays=0)
    t = time.perf_counter()
    if ray_jobs:
        import ray

        from garmentsim.render.distributed import generate_ray

        ray.init(num_cpus=ray_jobs, include_dashboard=False, log_to_driver=False)
        try:
            generate_ray("tshirt", out, jobs=ray_jobs, progress=False, **kw)
        finally:
            ray.shutdown()
    else:
        from garmentsim.render.dataset import generate

        generate("tshirt", out, **kw)
    return poses / (time.perf_counter() - t)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--poses", type=int, default=6)
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}")
    t1 = train_rate(a.data, 1, a.steps, tmp / "t1")
    t2 = train_rate(a.data, 2, a.steps, tmp / "t2")
    print(f"training (cpu recipe, texture stage): 1 process {t1:.1f} pairs/s, 2 ranks {t2:.1f} pairs/s, "
          f"efficiency {t2 / (2 * t1):.2f}")
    d1 = data_rate(a.poses, tmp / "d1", 0)
    d2 = data_rate(a.poses, tmp / "d2", 2)
    print(f"dataset generation (coarse T-shirt, 64^2): 1 process {d1:.2f} poses/s, Ray 2 tasks {d2:.2f} poses/s, "
          f"efficiency {d2 / (2 * d1):.2f}")


if __name__ == "__main__":
    main()
