"""Where a CPU drape's time goes: CPU graph capture against plain launches, the phases' step counts, and the kernels.

    python benchmarks/bench_cpu_drape.py graph --resolution 0.02      # each frame a Warp CPU graph vs plain launches
    python benchmarks/bench_cpu_drape.py counts --resolution 0.01     # pose and settle in 40 x 5 (default) vs 20 x 8
    python benchmarks/bench_cpu_drape.py kernels --resolution 0.01    # seconds per kernel (plain launches, timed)
    python benchmarks/bench_cpu_drape.py packed --resolution 0.01     # packed constraint records vs five arrays

Each prints one JSON line per variant: wall seconds of ``garmentsim.simulate`` (after a warm-up drape, so no kernel
compiles), frames and wall time per phase, whether every gate passed, and the sum of |vertices| (the same sum means
the same drape).
"""

from __future__ import annotations

import argparse
import collections
import json
import time

import numpy as np


def run(garment: str, pose: str, resolution: float, *, use_graph: bool = True, config=None) -> dict:
    import garmentsim
    from garmentsim.cloth import solver as S

    orig = S.ClothSolver.__init__

    def init(self, *a, **k):
        k["use_graph"] = use_graph
        orig(self, *a, **k)

    S.ClothSolver.__init__ = init
    try:
        t = time.perf_counter()
        d = garmentsim.simulate(garment, pose=pose, resolution=resolution, config=config)
        sec = time.perf_counter() - t
    finally:
        S.ClothSolver.__init__ = orig
    r = d.report
    return dict(seconds=round(sec, 2), frames=r.frames, phase_s={k: round(v, 2) for k, v in r.wall_time_s.items()},
                passed=bool(r.passed), failed=list(r.failed), vertices=len(d.vertices),
                abs_sum=float(np.abs(d.vertices).sum()))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=["graph", "counts", "kernels", "packed"])
    p.add_argument("--garment", default="tshirt")
    p.add_argument("--pose", default="walk")
    p.add_argument("--resolution", type=float, default=0.01)
    a = p.parse_args()
    import subprocess

    import garmentsim
    from garmentsim.cloth.drape import SimConfig

    garmentsim.simulate(a.garment, pose=a.pose, resolution=0.06)  # every kernel module loaded
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    head = dict(garment=a.garment, pose=a.pose, resolution=a.resolution, commit=commit, date=time.strftime("%Y-%m-%d"),
                device="cpu (Warp CPU backend, 1 thread)")
    if a.what == "graph":
        for g in (True, False):
            print(json.dumps(dict(head, variant="graph" if g else "plain launches", **run(
                a.garment, a.pose, a.resolution, use_graph=g))), flush=True)
    elif a.what == "packed":
        from garmentsim.cloth.solver import ClothSolver

        for packed in (True, False, True, False):  # alternating, twice
            ClothSolver.packed = packed
            print(json.dumps(dict(head, variant="packed records" if packed else "five arrays",
                                  **run(a.garment, a.pose, a.resolution))), flush=True)
        ClothSolver.packed = True
    elif a.what == "counts":
        for label, cfg in [("pose 40x5 (default)", SimConfig()),
                           ("pose 20x8", SimConfig(pose_substeps=20, pose_iterations=8))]:
            print(json.dumps(dict(head, variant=label, **run(a.garment, a.pose, a.resolution, config=cfg))), flush=True)
    else:
        import warp as wp

        from garmentsim.cloth import solver as S

        acc, cnt = collections.defaultdict(float), collections.Counter()
        real = wp.launch

        def launch(kernel, *args, **kw):
            t = time.perf_counter()
            out = real(kernel, *args, **kw)
            acc[kernel.key] += time.perf_counter() - t
            cnt[kernel.key] += 1
            return out

        wp.launch = S.wp.launch = launch
        try:
            res = run(a.garment, a.pose, a.resolution, use_graph=False)
        finally:
            wp.launch = S.wp.launch = real
        kernels = {k: dict(seconds=round(v, 2), launches=cnt[k], us_per_launch=round(1e6 * v / cnt[k], 1))
                   for k, v in sorted(acc.items(), key=lambda kv: -kv[1])}
        print(json.dumps(dict(head, variant="plain launches, each timed", **res, kernels=kernels)), flush=True)


if __name__ == "__main__":
    main()
