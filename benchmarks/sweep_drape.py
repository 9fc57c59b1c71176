"""Quality sweep: drape a garment on N seeded random poses and record every DrapeReport (resumable).

    python benchmarks/sweep_drape.py --garment tshirt --n 50 --out docs/sweeps/tshirt.jsonl [--device cpu]

Each line of the output is one sample: seed, pose, report. Rerunning skips the seeds already recorded. The summary
(pass rate per gate, timing) is printed at the end. With ``--pictures DIR`` every failing sample is drawn (front,
back, side; panels coloured) to ``DIR/<garment>_seed<N>.png`` with its failed gates in the file's index.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import warp as wp


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--garment", default="tshirt")
    ap.add_argument("--n", type=int, default=50)
    ap.add_argument("--start", type=int, default=0, help="first seed (to split a sweep over processes)")
    ap.add_argument("--spread", type=float, default=0.5)
    ap.add_argument("--resolution", type=float, default=0.02)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--method", default="auto", help="solver method (auto, gauss-seidel, jacobi)")
    ap.add_argument("--substeps", type=int, default=None, help="solver substeps a frame (default: SimConfig's)")
    ap.add_argument("--iterations", type=int, default=None, help="constraint sweeps a substep (default: the solver's)")
    ap.add_argument("--friction", type=float, default=None, help="body friction (default: the material's)")
    ap.add_argument("--refine-from", type=float, default=None,
                    help="coarse-to-fine: dress and pose on a mesh of this edge length [m], settle the requested one")
    ap.add_argument("--seeds", default=None, help="comma-separated seeds to run instead of start..n")
    ap.add_argument("--out", required=True)
    ap.add_argument("--pictures", default=None, help="folder for pictures of the failing samples")
    args = ap.parse_args()
    wp.config.log_level = wp.LOG_ERROR
    from garmentsim import Body, sample_pose, simulate
    from garmentsim.cloth import SimConfig

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    done = set()
    if out.exists():
        old = [json.loads(line) for line in out.read_text().splitlines() if line.strip()]
        done = {r["seed"] for r in old}
        frictions = {r.get("friction") for r in old}
        if args.friction is not None and frictions - {args.friction}:
            raise SystemExit(f"{out} holds samples at friction {sorted(map(str, frictions))}, not {args.friction}: "
                             "resume it with the same --friction, or write another file")
    body = Body.default()
    from dataclasses import replace

    import patterns
    from garmentsim.cloth.materials import get_material

    material = None
    if args.friction is not None:
        material = replace(get_material(None, patterns.load(args.garment)), friction=args.friction)
    seeds = [int(x) for x in args.seeds.split(",")] if args.seeds else range(args.start, args.n)
    for seed in seeds:
        if seed in done:
            continue
        pose = sample_pose(np.random.default_rng(seed), spread=args.spread, body=body)
        t = time.perf_counter()
        d = simulate(args.garment, body, pose, resolution=args.resolution, device=args.device, seed=seed,
                     material=material,
                     config=SimConfig(method=args.method, refine_from=args.refine_from,
                                 **{k: v for k, v in (("substeps", args.substeps), ("iterations", args.iterations))
                                    if v is not None}))
        rec = {"seed": seed, "garment": args.garment, "pattern_hash": d.meta["pattern_hash"],
               "resolution": args.resolution, "device": args.device,
               "method": args.method, "solver": d.meta["solver"],
               "refined_from": d.meta.get("refined_from"), "friction": d.meta["material"]["friction"],
               "wall_s": time.perf_counter() - t, "vertices": len(d.vertices), "pose": pose.to_dict(),
               "report": d.report.to_dict()}
        with open(out, "a") as fh:
            fh.write(json.dumps(rec) + "\n")
        print(f"seed {seed}: {d.report.summary()} ({rec['wall_s']:.1f} s)", flush=True)
        if args.pictures and d.report.failed:
            from garmentsim.cloth.cli import drape_image
            from garmentsim.viz import save_image

            Path(args.pictures).mkdir(parents=True, exist_ok=True)
            save_image(drape_image(d, ("front", "back", "side"), size=(300, 440)),
                       Path(args.pictures) / f"{Path(args.garment).stem}_seed{seed}.png")
    recs = [json.loads(line) for line in out.read_text().splitlines() if line.strip()]
    passed = [not r["report"]["failed"] for r in recs]
    print(f"{args.garment}: {sum(passed)}/{len(recs)} pass ({100 * np.mean(passed):.0f} %), "
          f"median {np.median([r['wall_s'] for r in recs]):.1f} s per sample")
    from collections import Counter

    fails = Counter(g for r in recs for g in r["report"]["failed"])
    print("failed gates:", dict(fails) or "none")
    for key in ("stretch_p95", "stretch_p999", "stretch_max", "overstretched_edges", "body_crossing_edges",
                "self_intersections", "penetration_max_mm", "seam_gap_max_mm"):
        v = [r["report"].get(key, float("nan")) for r in recs]
        print(f"  {key}: median {np.median(v):.4g}, worst {np.max(v):.4g}")
    # where the flat pattern itself cannot lie flat once sewn (the stretch tail gathers there)
    from garmentsim.cloth.report import seam_junctions

    for j in seam_junctions(patterns.mesh_pattern(patterns.load(args.garment), args.resolution), min_excess=20.0):
        print(f"  seam junction {'+'.join(j.panels)}: corners {', '.join(f'{a:.0f}' for a in j.angles)} deg, "
              f"sum {j.total:.0f} for {j.expected:.0f} ({j.excess:+.0f})")


if __name__ == "__main__":
    main()
