"""Host cost of a batch's per-sample setup: what :func:`simulate_many` does on the host before a batch's first frame
(the dress keys, each sample's pattern, placement, model and pose transition), for a shared-dress dataset batch.

    python benchmarks/bench_setup.py --poses 64 --reps 5 [--old DIR]

On a GPU the frames are fast and this setup runs on the host's main thread between batches, so it is a share of a
dataset's time; it is the same host work on any device (the samples' models are built on the host), so the CPU
measures it. ``--ahead`` gives the jobs their pose transitions computed beforehand, as the dataset generator's pose
workers do. With ``--old DIR`` (a ``git archive <commit> garmentsim patterns benchmarks`` tree) the same
measurement runs on that code in a subprocess, interleaved rep by rep, and the ratio is printed.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time


def measure(poses: int, reps: int, ahead: bool) -> list[float]:
    """Milliseconds per sample of each rep (the first, untimed, fills the caches a dataset job fills once)."""
    import numpy as np
    import warp as wp

    wp.config.log_level = wp.LOG_ERROR
    import garmentsim.cloth.drape as D
    from garmentsim import Body, sample_pose

    body, cfg, dev = Body.default(), D.SimConfig(), wp.get_device("cpu")
    frames = int(round(cfg.pose_s * cfg.fps))
    poses_ = [sample_pose(np.random.default_rng(i), spread=0.5, body=body) for i in range(poses)]
    jobs = [dict(garment="tshirt", pose=p, seed=0) for p in poses_]
    if ahead and hasattr(D, "pose_transition"):
        for j in jobs:
            j["transition"] = D.pose_transition(body, j["pose"].clamped(), frames)
    D.dress_garment("tshirt", body, resolution=0.02, config=cfg)  # the shared dress, made once per dataset
    out = []
    for _ in range(reps + 1):
        t = time.perf_counter()
        js = D._with_patterns(jobs) if hasattr(D, "_with_patterns") else jobs
        dressed = D._dress_many(js, body, 0.02, dev, cfg, D.GATES, poses, False)
        [D._Sample(k, j, body, 0.02, dev, cfg, dressed=dressed[k]) for k, j in enumerate(js)]
        out.append((time.perf_counter() - t) / poses * 1000.0)
    return out[1:]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=64)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--ahead", action="store_true", help="pose transitions computed beforehand (the pose workers)")
    ap.add_argument("--old", default=None, help="a peer tree, measured in a subprocess")
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)  # one rep, JSON out (the peer's side)
    a = ap.parse_args()
    if a.one:
        print(json.dumps(measure(a.poses, 1, a.ahead)))
        return
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

    def run(tree: str) -> float:
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([tree, os.environ.get("PYTHONPATH", "")]))
        args = [sys.executable, os.path.abspath(__file__), "--one", "--poses", str(a.poses)] + (["--ahead"] if a.ahead
                                                                                                 else [])
        res = subprocess.run(args, env=env, cwd="/", capture_output=True, text=True, check=True)
        return json.loads(res.stdout.strip().splitlines()[-1])[0]

    new, old = [], []
    for _ in range(a.reps):  # interleaved, so that load on the machine falls on both alike
        new.append(run(here))
        if a.old:
            old.append(run(os.path.abspath(a.old)))
    row = {"poses": a.poses, "ahead": a.ahead, "ms_per_sample": round(statistics.median(new), 2)}
    if old:
        row.update(peer=a.old, peer_ms_per_sample=round(statistics.median(old), 2),
                   ratio=round(statistics.median(old) / statistics.median(new), 2))
    print(json.dumps(row))


if __name__ == "__main__":
    main()
