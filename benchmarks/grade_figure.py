"""Picture of grading: each garment's placed panels as drafted (grey) and graded onto our body (colour), front view.

    python benchmarks/grade_figure.py GC/assets/Patterns/dress_pencil_specification.json ... \
        --from GC/assets/bodies/mean_all.yaml --out docs/images/garmentcode_graded/grading.png

Both are drawn in GarmentCode's frame (floor at 0, x across, z up), over our default body's front silhouette standing
on the same floor, so the picture shows what the grading changes before the simulator's fit places the garment.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("specs", nargs="+")
    ap.add_argument("--from", dest="source", required=True, help="GarmentCode body file the garments were drafted for")
    ap.add_argument("--out", required=True)
    ap.add_argument("--force", action="store_true")
    a = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    import patterns
    from garmentsim import Body
    from garmentsim.cloth.fit import body_landmarks, grade_to_body
    from patterns.io_utils import atomic_write, check_output

    body = Body.default()
    v = body.rest_vertices - np.array([0.0, 0.0, body_landmarks(body)["floor"]])
    fig, axes = plt.subplots(1, len(a.specs), figsize=(3.2 * len(a.specs), 4.6), squeeze=False)
    for ax, spec in zip(axes[0], a.specs, strict=True):
        drafted = patterns.load(spec)
        graded = grade_to_body(drafted, body, a.source)
        ax.scatter(v[::7, 0], v[::7, 2], s=0.3, c="#d9b99b", zorder=0)
        for k, (pat, style) in enumerate(((drafted, dict(color="0.55", lw=1.0, ls="--")), (graded, {}))):
            for i, p in enumerate(pat.ordered_panels):
                w = p.to_world(np.vstack([p.outline(0.005), p.outline(0.005)[:1]]))
                ax.plot(w[:, 0], w[:, 2], **(style or dict(color=plt.cm.tab10(i % 10), lw=1.4)), zorder=1 + k)
        ax.set_title(Path(spec).name.replace("_specification.json", ""), fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlim(-0.75, 0.75)
        ax.set_ylim(-0.05, 1.85)
        ax.tick_params(labelsize=7)
    axes[0, 0].set_ylabel("height above the floor [m]", fontsize=8)
    fig.suptitle("as drafted for GarmentCode's body (grey, dashed) and graded onto ours (colour)", fontsize=10)
    fig.tight_layout()
    out = check_output(a.out, a.force)
    atomic_write(out, lambda tmp: fig.savefig(tmp, dpi=100, format="png"))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
