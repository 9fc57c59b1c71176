"""Benchmark: wall time per T-shirt sample (dress + 1.5 s pose transition + settle) and per substep vs mesh size.

    python benchmarks/bench_drape.py --device cpu --sizes coarse,default [--out results.json]
    python benchmarks/bench_drape.py --device cuda:0 --sizes coarse,default,fine --peer newton

Sizes: coarse (3 cm edges, ~1.1K vertices), default (1 cm, ~9.6K vertices), fine (0.7 cm, ~19K vertices).
With ``--peer newton`` the same welded T-shirt mesh, rest shapes, body mesh, time step and number of steps are run in
the same process with Newton's SolverVBD and SolverStyle3D (benchmarks/newton_peer.py), and both quality reports
are printed.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import time

import warp as wp

SIZES = {"coarse": 0.03, "default": 0.01, "fine": 0.007}


def device_name(device: str) -> str:
    d = wp.get_device(device)
    return d.name if d.is_cuda else f"CPU ({platform.machine()}, Warp CPU backend, 1 thread)"


def bench_ours(garment: str, size: str, device: str, pose: str) -> dict:
    from garmentsim import Body, simulate
    from garmentsim.cloth import SimConfig
    from garmentsim.cloth.drape import phase_counts

    body = Body.default()
    t = time.perf_counter()
    d = simulate(garment, body, pose, resolution=SIZES[size], device=device)
    wall = time.perf_counter() - t
    r = d.report
    sim_s = sum(r.wall_time_s[k] for k in ("dress", "pose", "settle") if k in r.wall_time_s)
    frames = sum(r.frames.values())
    (dress_sub, _), (pose_sub, _) = phase_counts(SimConfig(), device, SIZES[size])
    # ms_per_substep: over every phase's substeps (below 2 cm on the CPU the dress's have 2x the pose's sweeps)
    substeps = sum(n * (dress_sub if k == "dress" else pose_sub) for k, n in r.frames.items())
    return {"garment": garment, "size": size, "vertices": len(d.vertices), "device": device_name(device),
            "method": "jacobi" if wp.get_device(device).is_cuda else "gauss-seidel",
            "sample_s": wall, "sim_s": sim_s, "frames": r.frames, "ms_per_frame": 1e3 * sim_s / frames,
            "ms_per_substep": 1e3 * sim_s / substeps, "report": r.to_dict(), "drape": d}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--garment", default="tshirt")
    ap.add_argument("--sizes", default="coarse,default")
    ap.add_argument("--pose", default="walk")
    ap.add_argument("--repeat", type=int, default=1, help="samples per size (the first includes kernel compiles)")
    ap.add_argument("--peer", default="", help="'newton' to run the Newton peer on the same scenario")
    ap.add_argument("--peer-frames", type=int, default=30)
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    wp.config.log_level = wp.LOG_ERROR
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    day = time.strftime("%Y-%m-%d")
    rows = []
    for size in args.sizes.split(","):
        for k in range(args.repeat):
            r = bench_ours(args.garment, size, args.device, args.pose)
            r["run"] = k
            drape = r.pop("drape")
            rows.append(r)
            fails = ", ".join(r["report"]["failed"]) or "pass"
            print(f"| ours ({r['method']}) | {args.garment} {size} | {r['vertices']} | {r['device']} | "
                  f"{r['sample_s']:.2f} s (simulation {r['sim_s']:.2f} s, {sum(r['frames'].values())} frames "
                  f"{r['frames']}) | {r['ms_per_substep']:.3f} ms | {fails} (stretch p95 "
                  f"{100 * r['report']['stretch_p95']:.2f} %) | {day} | {commit} |", flush=True)
        if args.peer == "newton":
            from peer_compare import compare_with_newton

            for row in compare_with_newton(drape, device=args.device, frames=args.peer_frames):
                row.update(size=size, date=day, commit=commit)
                rows.append(row)
                print(f"| {row['solver']} | {args.garment} {size} welded, {args.peer_frames} frames | "
                      f"{row['vertices']} | {row['device']} | {row['ms_per_frame']:.1f} ms/frame | "
                      f"{row['ms_per_substep']:.2f} ms | {row['summary']} | {day} | {commit} |", flush=True)
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(rows, fh, indent=1, default=float)


if __name__ == "__main__":
    main()
