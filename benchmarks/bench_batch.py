"""Benchmark: samples per second of the batched solver against the batch size N (one garment, N random poses).

    python benchmarks/bench_batch.py --device cpu --resolution 0.02 --sizes 1,4
    python benchmarks/bench_batch.py --device cuda:0 --resolution 0.01 --sizes 1,8,32,128 --out $OUT/batch.json

Every batch runs the full protocol of ``garmentsim.simulate`` per sample (dress, 1.5 s pose transition, settle, each
ending when that sample is static) in one :func:`garmentsim.cloth.simulate_many`. The wall time is split into setup
(meshing, fitting and building each sample's model, then the batched model, solver and collider), the simulation
and the quality reports. Kernels are compiled by a warm-up batch first. Each sample's drape is the one it gets alone
(tests/test_batch.py), so samples/s compare like for like. One batch runs every phase with the dress's solver counts:
that is ``simulate``'s protocol wherever the pose phase has the same counts (Jacobi, the GPU's method; Gauss-Seidel
at 2 cm and coarser). Gauss-Seidel on a finer mesh poses in smaller steps in ``simulate`` (``drape.phase_counts``),
which this benchmark does not time; each row records the counts it ran.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import time

import numpy as np
import warp as wp


def run_batch(n: int, device: str, resolution: float, garment: str, seed: int = 0) -> dict:
    from garmentsim import Body, sample_pose
    from garmentsim.cloth import GATES, SimConfig
    from garmentsim.cloth.drape import _Batch, _Sample, phase_counts

    body = Body.default()
    rng = np.random.default_rng(seed)
    jobs = [dict(garment=garment, pose=sample_pose(rng, spread=0.5, body=body), seed=k) for k in range(n)]
    cfg, dev = SimConfig(), wp.get_device(device)
    wp.synchronize_device(dev)
    t0 = time.perf_counter()
    samples = [_Sample(k, job, body, resolution, dev, cfg) for k, job in enumerate(jobs)]
    t1 = time.perf_counter()
    # one batch runs every phase with the dress's counts (the module docstring says when that is simulate's protocol)
    counts = phase_counts(cfg, dev, resolution)[0]
    batch = _Batch(samples, resolution, dev, cfg, GATES, False, counts)
    wp.synchronize_device(dev)
    t2 = time.perf_counter()
    batch.run(cfg)
    wp.synchronize_device(dev)
    t3 = time.perf_counter()
    drapes = [x.drape(GATES, dev) for x in samples]
    t4 = time.perf_counter()
    frames = max(sum(d.report.frames.values()) for d in drapes)
    return {"n": n, "vertices": int(batch.model.particle_count // n), "wall_s": t4 - t0, "samples_per_s": n / (t4 - t0),
            "setup_samples_s": t1 - t0, "setup_batch_s": t2 - t1, "sim_s": t3 - t2, "report_s": t4 - t3,
            "frames": frames, "ms_per_frame": 1e3 * (t3 - t2) / frames,
            "passed": int(sum(d.report.passed for d in drapes)), "substeps_x_sweeps": list(counts)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--garment", default="tshirt")
    ap.add_argument("--resolution", type=float, default=0.01)
    ap.add_argument("--sizes", default="1,8,32,128")
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    wp.config.log_level = wp.LOG_ERROR
    wp.init()
    d = wp.get_device(args.device)
    name = d.name if d.is_cuda else f"CPU ({platform.machine()}, Warp CPU backend, 1 thread)"
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    run_batch(1, args.device, 0.05, args.garment, seed=99)  # compile the kernels
    rows = []
    for n in [int(x) for x in args.sizes.split(",")]:
        r = run_batch(n, args.device, args.resolution, args.garment)
        r.update(device=name, date=time.strftime("%Y-%m-%d"), commit=commit, resolution=args.resolution)
        rows.append(r)
        print(json.dumps(r), flush=True)
        if args.out:
            with open(args.out, "w") as fh:
                json.dump(rows, fh, indent=1)
    base = rows[0]["samples_per_s"]
    for r in rows:
        print(f"N={r['n']:4d}  {r['samples_per_s']:.2f} samples/s ({r['samples_per_s'] / base:.1f}x N={rows[0]['n']})"
              f"  setup {r['setup_samples_s'] + r['setup_batch_s']:.2f} s  sim {r['sim_s']:.2f} s"
              f"  ({r['ms_per_frame']:.1f} ms/frame)  report {r['report_s']:.2f} s  passed {r['passed']}/{r['n']}")


if __name__ == "__main__":
    main()
