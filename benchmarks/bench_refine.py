"""Coarse-to-fine drapes against the fine protocol: time, gates, and how far apart the two drapes hang.

    python benchmarks/bench_refine.py --resolution 0.01 --refine-from 0.02 [--cases tshirt:walk,pants:walk,...]
        [--figure docs/images/refine_compare.png]

Per case, in one process, one after the other (after a warm-up drape, so no kernel compiles): the fine protocol
(``SimConfig()``) and the coarse-to-fine drape (``SimConfig(refine_from=...)``), seed 0; then the fine protocol
again with seed 1. Each prints one JSON line: wall seconds, frames, gates, the stretch percentiles, and the vertex
distances [mm] (median, p95) of the coarse-to-fine drape and of the seed-1 drape from the seed-0 fine drape (the
seed moves every vertex by 0.1 mm at the start: the second distance is how far two equally valid drapes of the
protocol hang apart). The figure puts the fine and coarse-to-fine drapes of each case side by side.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time

import numpy as np


def _run(garment, pose, res, cfg, seed=0):
    import garmentsim

    t = time.perf_counter()
    d = garmentsim.simulate(garment, pose=pose, resolution=res, config=cfg, seed=seed)
    return d, time.perf_counter() - t


def _row(d, sec, ref=None):
    r = d.report
    out = dict(seconds=round(sec, 2), frames=r.frames, passed=bool(r.passed), failed=list(r.failed),
               stretch_p95=round(r.stretch_p95, 4), stretch_p999=round(r.stretch_p999, 4),
               stretch_max=round(r.stretch_max, 4), penetration_max_mm=round(r.penetration_max_mm, 2),
               seam_gap_max_mm=round(r.seam_gap_max_mm, 2))
    fell = (d.meta.get("refined_from") or {}).get("fell_back")
    if fell:  # the coarse-to-fine drape failed these gates: the fine protocol made this one (refine_fallback)
        out.update(fell_back=fell, refined_s=round(d.meta["refined_from"]["refined_s"], 2))
    if ref is not None:
        dist = 1000.0 * np.linalg.norm(d.vertices - ref.vertices, axis=1)
        out.update(dist_median_mm=round(float(np.median(dist)), 1),
                   dist_p95_mm=round(float(np.percentile(dist, 95)), 1))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--resolution", type=float, default=0.01)
    p.add_argument("--refine-from", type=float, default=0.02)
    p.add_argument("--cases", default="tshirt:walk,pants:walk,pants:crouch")
    p.add_argument("--figure", default=None)
    p.add_argument("--no-seed1", action="store_true", help="skip the second seed of the fine protocol")
    a = p.parse_args()
    import garmentsim
    from garmentsim.cloth import SimConfig

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    head = dict(resolution=a.resolution, refine_from=a.refine_from, commit=commit, date=time.strftime("%Y-%m-%d"),
                device="cpu (Warp CPU backend, 1 thread)")
    garmentsim.simulate("tshirt", pose="walk", resolution=0.06)  # every kernel module loaded
    pictures = []
    for case in a.cases.split(","):
        garment, pose = case.split(":")
        fine, t_fine = _run(garment, pose, a.resolution, SimConfig())
        print(json.dumps(dict(head, garment=garment, pose=pose, variant="fine protocol", **_row(fine, t_fine))),
              flush=True)
        ref, t_ref = _run(garment, pose, a.resolution, SimConfig(refine_from=a.refine_from))
        print(json.dumps(dict(head, garment=garment, pose=pose, variant="coarse-to-fine",
                              speedup=round(t_fine / t_ref, 2), **_row(ref, t_ref, fine))), flush=True)
        if not a.no_seed1:
            other, t_other = _run(garment, pose, a.resolution, SimConfig(), seed=1)
            print(json.dumps(dict(head, garment=garment, pose=pose, variant="fine protocol, seed 1",
                                  **_row(other, t_other, fine))), flush=True)
        pictures.append((fine, ref, f"{t_fine:.1f} s", f"{t_ref:.1f} s"))
    if a.figure:
        from PIL import Image, ImageDraw

        from garmentsim.cloth.cli import drape_image
        from garmentsim.viz import save_image

        rows = []
        for fine, ref, tf, tr in pictures:
            pair = [drape_image(fine, ("front", "back"), size=(300, 420)),
                    drape_image(ref, ("front", "back"), size=(300, 420))]
            for img, label in zip(pair, (f"fine protocol, {tf}", f"coarse-to-fine, {tr}"), strict=True):
                im = Image.fromarray(img)
                ImageDraw.Draw(im).text((8, im.height - 18), label, fill=(0, 0, 0))
                img[...] = np.asarray(im)
            rows.append(np.concatenate(pair, axis=1))
        width = max(r.shape[1] for r in rows)
        rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
        save_image(np.concatenate(rows, axis=0), a.figure)
        print(f"wrote {a.figure}")


if __name__ == "__main__":
    main()
