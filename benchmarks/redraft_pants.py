"""Experiment: the built-in pants redrafted so that each hip curve meets the waistline at a right angle (the
waist's side-seam corners then add up to 180 degrees instead of 265), written to a specification file for
``sweep_drape.py``. Nothing shipped changes; see docs/drape.md ("Quality gates over 50 seeded random poses").

    python benchmarks/redraft_pants.py --out /tmp/pants_rightangle_specification.json
    python benchmarks/sweep_drape.py --garment /tmp/pants_rightangle_specification.json --n 10 \\
        --out docs/sweeps/pants_rightangle.jsonl
"""

from __future__ import annotations

import argparse
import inspect

import patterns
import patterns.library.design as design
from garmentsim.cloth.report import seam_junctions

#: the hip curves: cubic, leaving the hip vertically (as the outseam below it) and arriving perpendicular to the
#: waistline (front: a horizontal waist; back: the waist rises 3 cm to the center back)
HIPS = {'("hip", "quadratic", [(24.0, -7.0)], None)': '("hip", "cubic", [(23.6, -9.0), (18.5, -5.0)], None)',
        '("hip", "quadratic", [(25.0, -7.0)], None)': '("hip", "cubic", [(24.6, -9.0), (17.7, -4.94)], None)'}


def redrafted_pants():
    src = inspect.getsource(design.pants)
    for old, new in HIPS.items():
        if old not in src:
            raise SystemExit(f"the pants draft changed: {old} not found")
        src = src.replace(old, new)
    ns = dict(vars(design))
    exec(src, ns)  # the same draft with the two hip edges replaced
    return ns["pants"]()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    p = redrafted_pants()
    p.validate()
    p.save(args.out, force=True)
    for name, pat in (("built-in", patterns.load("pants")), ("redrafted", patterns.load(args.out))):
        side = [j for j in seam_junctions(patterns.mesh_pattern(pat, 0.02)) if j.expected == 180.0]
        print(name, "waist/hem corners:", ", ".join(f"{'+'.join(j.panels)} {j.total:.0f}" for j in side[:4]))


if __name__ == "__main__":
    main()
