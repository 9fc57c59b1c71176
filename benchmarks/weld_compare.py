"""Figure: the same drapes with the seams welded the earlier way (each panel's copy of a seam vertex solved on its
own, then the copies averaged) and as one particle per seam group (the current solver), coloured by edge strain and
seen close up where the copies disagreed most: the crotch point of the `walk` pants at 2 cm and the shoulder of
the 1 cm T-shirt at rest.

The earlier solver runs from a tree of an earlier commit, in a subprocess (the same patterns, mesh and protocol):

    mkdir /tmp/old && git archive 892d5d9 garmentsim patterns | tar -x -C /tmp/old
    python benchmarks/weld_compare.py --old /tmp/old --out docs/images/sweeps/weld_compare.png

Both run 4 Gauss-Seidel sweeps (:data:`SWEEPS`; the current default at 1 cm is 8), so only the weld differs.
Each vertex is coloured by the largest strain of its edges (turbo: 0 % blue, 40 %, the torn-edge limit, and above
dark red); each tile's label gives the worst edge and the gates the drape fails.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import warp as wp

#: (garment, pose, mesh resolution [m], close-up target (x, y, z) [m], views (names or directions), distance [m])
CASES = [("pants", "walk", 0.02, (0.0, -0.02, -0.12), ((0.0, -1.0, -0.6), (0.0, 1.0, -0.6)), 0.8),
         ("tshirt", None, 0.01, (0.17, -0.02, 0.43), ("front", "side"), 0.55)]

#: Gauss-Seidel sweeps for both solvers (the earlier default at every mesh size), so only the weld differs
SWEEPS = 4

_OLD = """
import sys, warp as wp
wp.config.log_level = wp.LOG_ERROR
from garmentsim import Body, simulate
g, pose, res, out = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4]
import garmentsim
assert garmentsim.__file__.startswith(sys.argv[5]), garmentsim.__file__  # the tree's code, not the installed one
from garmentsim.cloth import SimConfig
cfg = SimConfig(iterations=int(sys.argv[6]))
d = simulate(g, Body.default(), None if pose == "rest" else pose, resolution=res, config=cfg)
d.save(out, force=True)
print(",".join(d.report.failed) or "passes", d.report.stretch_max, d.report.stretch_p999)
"""


def drape_with(tree: str, garment: str, pose, res: float, path: Path) -> tuple[np.ndarray, str, float, float]:
    """Drape with the code of ``tree`` in a subprocess; (V, 3) vertices, failed gates, worst edge, p99.9."""
    env = dict(os.environ, PYTHONPATH=str(Path(tree).resolve()))
    # run from the temporary folder: `python -c` puts the working directory first on sys.path
    out = subprocess.run([sys.executable, "-c", _OLD, garment, pose or "rest", str(res), str(path),
                          str(Path(tree).resolve()), str(SWEEPS)], env=env,
                         cwd=path.parent, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1]
    out = out.split()
    from garmentsim.cloth import Drape

    return Drape.load(path).vertices, out[0], float(out[1]), float(out[2])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--old", required=True, help="a tree (garmentsim/, patterns/) of the solver to compare with")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    wp.config.log_level = wp.LOG_ERROR
    from draft_compare import vertex_strain  # benchmarks/ is on the path of a script run from it

    from garmentsim import Body, simulate
    from garmentsim.cloth import SimConfig
    from garmentsim.viz import BODY_COLOR, grid, render_views, save_image

    body = Body.default()
    tiles, labels = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for garment, pose, res, target, views, dist in CASES:
            new = simulate(garment, body, pose, resolution=res, config=SimConfig(iterations=SWEEPS))
            old_q, old_failed, old_max, old_p999 = drape_with(args.old, garment, pose, res, Path(tmp) / "old.npz")
            if old_q.shape != new.vertices.shape:
                raise SystemExit(f"{garment}: the trees mesh differently ({old_q.shape} vs {new.vertices.shape})")
            r = new.report
            for name, q, failed, worst, p999 in (
                    ("copies averaged", old_q, old_failed, old_max, old_p999),
                    ("one particle", new.vertices, ",".join(r.failed) or "passes", r.stretch_max, r.stretch_p999)):
                s = vertex_strain(q, new.faces, new.pattern_mesh.rest_2d)
                tiles.append(render_views(
                    [dict(vertices=new.body_vertices, faces=new.body_faces, color=BODY_COLOR),
                     dict(vertices=q, faces=new.faces, scalars=np.clip(s, 0, 0.4), cmap="turbo", clim=(0, 0.4),
                          show_scalar_bar=False)],
                    views=views, size=(300, 300), target=target, distance=dist))
                labels.append(f"{garment} {pose or 'rest'} {100 * res:.0f} cm, weld: {name}\n"
                              f"worst edge {100 * worst:.0f} %, p99.9 {100 * p999:.0f} %; {failed.replace(',', ', ')}")
                print(labels[-1].replace("\n", "; "), flush=True)
    save_image(grid(tiles, cols=2, labels=labels), args.out)
    print("wrote", args.out)


if __name__ == "__main__":
    main()
