"""Figure: the same seeded poses draped on two drafts of each built-in garment, coloured by edge strain.

Each cloth vertex is coloured by the largest strain of its edges (turbo: 0 % blue, 20 % green-yellow, 40 % and
above, the torn-edge limit, dark red), so a torn corner shows as a red spot; each tile's label gives the draft, the
seed, the worst edge and the gates it fails.

    git show 406c116:patterns/library/pants.json > /tmp/draft1/pants.json   # (and tshirt.json)
    python benchmarks/draft_compare.py --old /tmp/draft1 --seeds 0,4 --out docs/images/sweeps/draft_compare.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import warp as wp


def vertex_strain(vertices: np.ndarray, faces: np.ndarray, rest_2d: np.ndarray) -> np.ndarray:
    """(V,) largest strain of each vertex's edges (length over the flat pattern's, minus 1): ``vertices`` (V, 3) [m],
    ``faces`` (F, 3), ``rest_2d`` (V, 2) the flat pattern [m]."""
    f = np.asarray(faces)
    e = np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0)
    rest = np.linalg.norm(rest_2d[e[:, 0]] - rest_2d[e[:, 1]], axis=1)
    s = np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1) / rest - 1.0
    out = np.zeros(len(vertices))
    np.maximum.at(out, e[:, 0], s)
    np.maximum.at(out, e[:, 1], s)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--old", required=True, help="folder with the earlier drafts' tshirt.json and pants.json")
    ap.add_argument("--garments", default="tshirt,pants")
    ap.add_argument("--seeds", default="0,4")
    ap.add_argument("--views", default="front,side")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    wp.config.log_level = wp.LOG_ERROR
    from garmentsim import Body, sample_pose, simulate
    from garmentsim.viz import BODY_COLOR, grid, render_views, save_image

    body = Body.default()
    tiles, labels = [], []
    for g in args.garments.split(","):
        for seed in map(int, args.seeds.split(",")):
            pose = sample_pose(np.random.default_rng(seed), spread=0.5, body=body)
            for draft, spec in (("draft 1", Path(args.old) / f"{g}.json"), ("draft 2", g)):
                d = simulate(str(spec), body, pose, seed=seed)
                s = vertex_strain(d.vertices, d.faces, d.pattern_mesh.rest_2d)
                z = d.vertices[:, 2]
                tiles.append(render_views(
                    [dict(vertices=d.body_vertices, faces=d.body_faces, color=BODY_COLOR),
                     dict(vertices=d.vertices, faces=d.faces, scalars=np.clip(s, 0, 0.4), cmap="turbo",
                          clim=(0, 0.4), show_scalar_bar=False)],
                    views=tuple(args.views.split(",")), size=(260, 400),
                    target=(0.0, float(d.vertices[:, 1].mean()), float(0.5 * (z.min() + z.max()))),
                    distance=1.9 * float(max(z.max() - z.min(), 0.6)) + 0.8))
                r = d.report
                labels.append(f"{g} {draft}, seed {seed}\nworst edge {100 * r.stretch_max:.0f} %, "
                              f"p99.9 {100 * r.stretch_p999:.0f} %\n" + (", ".join(r.failed) or "passes"))
                print(labels[-1].replace("\n", "; "), flush=True)
    save_image(grid(tiles, cols=2, labels=labels), args.out)
    print("wrote", args.out)


if __name__ == "__main__":
    main()
