"""Experiment: a built-in garment redrafted so that its seams meet the edges and curves they end on at right
angles, written to a specification file for ``sweep_drape.py``. Nothing shipped changes; see docs/drape.md
("Quality gates over 50 seeded random poses").

- pants: each hip curve meets the waistline at a right angle (the waist's side-seam corners add up to 180 degrees
  instead of 265);
- tshirt: the armholes leave the side seams, and the sleeve caps the underarm seams, at right angles (the underarm
  point gets 360 degrees instead of 616).

    python benchmarks/redraft.py --garment pants --out /tmp/pants_rightangle_specification.json
    python benchmarks/sweep_drape.py --garment /tmp/pants_rightangle_specification.json --n 10 \\
        --out docs/sweeps/pants_rightangle.jsonl
"""

from __future__ import annotations

import argparse
import inspect

import patterns
import patterns.library.design as design
from garmentsim.cloth.report import seam_junctions

#: per garment, edges of its draft replaced (draft coordinates in cm)
REDRAFTS = {
    # the hip curves: cubic, leaving the hip vertically (as the outseam below it) and arriving perpendicular to the
    # waistline (front: a horizontal waist; back: the waist rises 3 cm to the center back)
    "pants": {'("hip", "quadratic", [(24.0, -7.0)], None)': '("hip", "cubic", [(23.6, -9.0), (18.5, -5.0)], None)',
              '("hip", "quadratic", [(25.0, -7.0)], None)': '("hip", "cubic", [(24.6, -9.0), (17.7, -4.94)], None)'},
    # the armholes leave the underarm point horizontally (perpendicular to the side seam) and reach the shoulder
    # vertically; the sleeve cap leaves the underarm point perpendicular to the underarm seam (a bell-shaped cap)
    "tshirt": {'("armhole_l", "quadratic", [(18.6, 34.0)], None)':
                   '("armhole_l", "cubic", [(19.0, 28.5), (18.5, 33.0)], None)',
               '("armhole_r", "quadratic", [(-18.6, 34.0)], None)':
                   '("armhole_r", "cubic", [(-18.5, 33.0), (-19.0, 28.5)], None)',
               '("cap", "cubic", [(-7.5, 0.0), (-15.5, -5.0)], None)':
                   '("cap", "cubic", [(-7.5, 0.0), (-10.06, -9.2)], None)'},
}


def redrafted(garment: str):
    src = inspect.getsource(getattr(design, garment))
    for old, new in REDRAFTS[garment].items():
        if old not in src:
            raise SystemExit(f"the {garment} draft changed: {old} not found")
        src = src.replace(old, new)
    ns = dict(vars(design))
    exec(src, ns)  # the same draft with those edges replaced
    return ns[garment]()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--garment", default="pants", choices=sorted(REDRAFTS))
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    p = redrafted(args.garment)
    p.validate()
    p.save(args.out, force=True)
    for name, pat in (("built-in", patterns.load(args.garment)), ("redrafted", patterns.load(args.out))):
        worst = seam_junctions(patterns.mesh_pattern(pat, 0.02), min_excess=20.0)[:3]
        print(name, "worst seam junctions:", "; ".join(f"{'+'.join(j.panels)} {j.total:.0f} (for {j.expected:.0f})"
                                                        for j in worst))


if __name__ == "__main__":
    main()
