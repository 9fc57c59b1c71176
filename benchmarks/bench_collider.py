"""Benchmark: moving the bodies of a batch one frame (``BodyCollider.update``): each moved sample's collision meshes
refit one by one, against every sample's refits replayed as one captured graph (``BodyCollider.refit_all``, what
``update`` does on CUDA when at least a quarter of the samples move).

    python benchmarks/bench_collider.py --device cuda:0 --samples 128 --frames 60

Both paths give the same bounding volumes (a refit recomputes bounds from the same points), so the closest-point
queries, and the drapes, are the same; the benchmark checks that on one query per sample too.

It also times what a batch of a dataset pays for its collider before the first frame: building one (every sample's
collision meshes) against resetting the one the previous batch gave back (``BodyCollider.reset``: the bodies back
at rest and every mesh refit), median of ``--builds`` each.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import warp as wp


@wp.kernel
def closest_points(ids: wp.array2d(dtype=wp.uint64), q: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec3)):
    s = wp.tid()
    hit = wp.mesh_query_point_no_sign(ids[s, 0], q[s], 1.0)
    if hit.result:
        out[s] = wp.mesh_eval_position(ids[s, 0], hit.face, hit.u, hit.v)


def main():
    from garmentsim import Body, sample_pose
    from garmentsim.cloth.solver import BodyCollider

    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--samples", type=int, default=128)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--builds", type=int, default=3)
    args = ap.parse_args()
    dev = wp.get_device(args.device)
    body = Body.default()
    groups = [(), ("arm.R",), ("arm.L",)]  # the T-shirt's three collision meshes a sample (the sleeves' filters)
    rng = np.random.default_rng(0)
    posed = [body.pose(sample_pose(rng, spread=0.5, body=body)).astype(np.float32) for _ in range(4)]
    n = args.samples
    BodyCollider([body] * 2, groups, dev)  # the first meshes on a device load Warp's modules
    build, reset = [], []
    for _ in range(args.builds):
        wp.synchronize_device(dev)
        t = time.perf_counter()
        col = BodyCollider([body] * n, groups, dev)
        wp.synchronize_device(dev)
        build.append(time.perf_counter() - t)
        col.move_to(np.tile(posed[0], (n, 1)), 20)
        wp.synchronize_device(dev)
        t = time.perf_counter()
        col.reset()
        wp.synchronize_device(dev)
        reset.append(time.perf_counter() - t)
    probe = wp.array(np.tile(np.array([[0.0, 0.3, 0.3]], np.float32), (n, 1)), dtype=wp.vec3, device=dev)
    results = {}
    for mode in ("one by one", "one graph"):
        col._refit_all_pays = (lambda: False) if mode == "one by one" else (lambda: dev.is_cuda)
        times = []
        for f in range(args.frames + 5):
            nxt = posed[f % len(posed)]
            for s in range(n):
                col.target(s)
            col.next_points.assign(np.tile(nxt, (n, 1)))
            wp.synchronize_device(dev)
            t = time.perf_counter()
            col.update(20)
            wp.synchronize_device(dev)
            if f >= 5:
                times.append(time.perf_counter() - t)
        out = wp.zeros(n, dtype=wp.vec3, device=dev)
        wp.launch(closest_points, dim=n, inputs=[col.mesh_ids, probe], outputs=[out], device=dev)
        results[mode] = (1e3 * float(np.median(times)), out.numpy())
    same = bool(np.array_equal(results["one by one"][1], results["one graph"][1]))
    row = {"device": dev.name if dev.is_cuda else platform.processor() or "cpu", "samples": n,
           "meshes": n * len(groups), "ms_one_by_one": round(results["one by one"][0], 3),
           "ms_one_graph": round(results["one graph"][0], 3),
           "ratio": round(results["one by one"][0] / max(results["one graph"][0], 1e-9), 2), "same_queries": same,
           "ms_build": round(1e3 * float(np.median(build)), 1), "ms_reset": round(1e3 * float(np.median(reset)), 1),
           "build_over_reset": round(float(np.median(build)) / max(float(np.median(reset)), 1e-9), 1),
           "date": time.strftime("%Y-%m-%d")}
    print(json.dumps(row))


if __name__ == "__main__":
    main()
