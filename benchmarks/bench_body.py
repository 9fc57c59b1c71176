"""Benchmark: posing the default body per frame (forward kinematics + Warp skinning kernel) vs anny's own forward pass,
and the random-pose sampler's interpenetration check (``Body.interpenetration``) vs the same winding numbers taken
at every query vertex (the check before its bounding-box prefilter and cached masks).

    python benchmarks/bench_body.py [--device cpu|cuda:0] [--frames 200] [--poses 40]

Prints one Markdown table row per measurement; paste into docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import time

import numpy as np
import warp as wp

from garmentsim import Body, named_pose
from garmentsim.body.pose import slerp_rotations


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--poses", type=int, default=40, help="random poses for the interpenetration check")
    ap.add_argument("--anny", action="store_true", help="also time anny's torch forward pass (needs anny)")
    args = ap.parse_args()
    wp.config.log_level = wp.LOG_ERROR
    body = Body.default()
    sk = body.skinner(args.device)
    r0, r1 = body.joint_rotations("a-pose"), body.joint_rotations("walk")
    sk.skin(body.bone_transforms(r1))
    wp.synchronize_device(args.device)
    fk, skin = [], []
    for i in range(args.frames):
        t0 = time.perf_counter()
        tr = body.bone_transforms(slerp_rotations(r0, r1, i / args.frames))
        t1 = time.perf_counter()
        sk.skin(tr)
        wp.synchronize_device(args.device)
        t2 = time.perf_counter()
        fk.append(t1 - t0)
        skin.append(t2 - t1)
    dev = wp.get_device(args.device)
    name = dev.name if dev.is_cuda else f"CPU ({platform.processor() or platform.machine()}, 1 thread)"
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    day = time.strftime("%Y-%m-%d")
    print(f"| pose default body: slerp + FK (numpy) | {name} | {np.median(fk) * 1e3:.2f} ms | {day} | {commit} |")
    print(f"| pose default body: Warp LBS kernel, {body.n_vertices} verts | {name} | {np.median(skin) * 1e3:.3f} ms "
          f"| {day} | {commit} |")
    fast, brute = time_pose_check(body, args.poses)
    print(f"| pose check (`interpenetration`), {args.poses} random poses | host CPU | {fast:.1f} ms | {day} "
          f"| {commit} |")
    print(f"| peer: every query vertex's winding number | host CPU | {brute:.1f} ms ({brute / fast:.1f}x) | {day} "
          f"| {commit} |")
    if args.anny:
        import anny
        import torch

        m = anny.Anny()
        deltas = body.anny_pose_parameters(named_pose("walk"))
        with torch.no_grad():
            m(pose_parameters=deltas, phenotype_kwargs={"gender": 1.0})
            t = []
            for _ in range(20):
                t0 = time.perf_counter()
                m(pose_parameters=deltas, phenotype_kwargs={"gender": 1.0})
                t.append(time.perf_counter() - t0)
        print(f"| peer: anny torch forward (full model) | CPU | {np.median(t) * 1e3:.1f} ms | "
              f"{time.strftime('%Y-%m-%d')} | {commit} |")


def time_pose_check(body: Body, n: int) -> tuple[float, float]:
    """Median ms per pose of ``body.interpenetration`` and of the all-vertex evaluation, on the same ``n`` poses of
    ``sample_angles`` (spread 0.8); raises if their counts differ."""
    import igl
    import trimesh

    from garmentsim.body.body import sample_angles

    rng = np.random.default_rng(0)
    poses = [body.pose(sample_angles(rng, spread=0.8)) for _ in range(n)]
    body.interpenetration(poses[0])
    fast, brute = [], []
    for v in poses:
        t0 = time.perf_counter()
        a = body.interpenetration(v)
        t1 = time.perf_counter()
        nrm = trimesh.Trimesh(v, body.faces, process=False).vertex_normals
        b = {k: 0 if f is None else int((igl.fast_winding_number(v, f, np.ascontiguousarray(v[q] - 0.01 * nrm[q]))
                                         > 0.5).sum()) for k, q, f, _ in body._interpenetration_checks}
        t2 = time.perf_counter()
        if a != b:
            raise RuntimeError(f"prefiltered counts {a} differ from every vertex's {b}")
        fast.append(t1 - t0)
        brute.append(t2 - t1)
    return float(np.median(fast) * 1e3), float(np.median(brute) * 1e3)


if __name__ == "__main__":
    main()
