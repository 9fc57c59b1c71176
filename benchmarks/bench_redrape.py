"""Re-draping one garment in pose after pose, as the demo and the pose-aware baseline do: each `simulate` call
dressing the garment again, against `simulate(..., reuse_dress=True)` starting every call but the first from the
kept dress (the same drapes, bit for bit). Both in one process, ``--repeat`` times, which goes first alternating;
each call's time is its fastest over the repeats (the shared CPU here is noisy).

    python benchmarks/bench_redrape.py --garment tshirt --resolution 0.03 --poses walk,arm-raised,crouch --repeat 3
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--garment", default="tshirt")
    ap.add_argument("--resolution", type=float, default=0.03)
    ap.add_argument("--poses", default="walk,arm-raised,crouch")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    import garmentsim
    from garmentsim.cloth.drape import clear_caches

    poses = a.poses.split(",")
    body = garmentsim.Body.default()
    garmentsim.simulate(a.garment, body, poses[0], resolution=0.08, device=a.device)  # kernels, body, pose code
    out = {False: ([np.inf] * len(poses), None), True: ([np.inf] * len(poses), None)}
    for r in range(a.repeat):
        for reuse in ((False, True) if r % 2 == 0 else (True, False)):
            clear_caches()
            times, drapes = [], []
            for p in poses:
                t0 = time.perf_counter()
                drapes.append(garmentsim.simulate(a.garment, body, p, resolution=a.resolution, device=a.device,
                                                  reuse_dress=reuse))
                times.append(time.perf_counter() - t0)
            out[reuse] = ([min(x, y) for x, y in zip(out[reuse][0], times, strict=True)], drapes)
    same = all(np.array_equal(x.vertices, y.vertices) for x, y in zip(out[False][1], out[True][1], strict=True))
    print(json.dumps({"garment": a.garment, "resolution": a.resolution, "device": a.device, "poses": poses,
                      "repeat": a.repeat,
                      "dress_each_s": [round(t, 2) for t in out[False][0]],
                      "reuse_dress_s": [round(t, 2) for t in out[True][0]],
                      "after_the_first": round(sum(out[False][0][1:]) / max(sum(out[True][0][1:]), 1e-9), 2),
                      "all": round(sum(out[False][0]) / max(sum(out[True][0]), 1e-9), 2),
                      "same_drapes": same, "passed": [d.report.passed for d in out[True][1]]}))


if __name__ == "__main__":
    main()
