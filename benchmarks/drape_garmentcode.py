"""Drape GarmentCode's own specification files on the default body and record their reports and pictures.

    python benchmarks/drape_garmentcode.py GC/assets/Patterns/*_specification.json --out docs/images/garmentcode \
        --jsonl docs/sweeps/garmentcode.jsonl

GarmentCode's files (https://github.com/maria-korosteleva/GarmentCode, MIT, ``assets/Patterns``) are not shipped
here; point this at a checkout. Each garment is fitted to our body (``garmentsim.cloth.fit``), dressed in the rest
pose and, with ``--pose``, posed; one picture (front, back, side; panels coloured) and one JSON line per garment.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("specs", nargs="+")
    ap.add_argument("--out", required=True, help="folder for the pictures")
    ap.add_argument("--jsonl", required=True, help="reports, one line per garment (appended)")
    ap.add_argument("--gallery", default=None, help="also paste every garment's front and back into this PNG")
    ap.add_argument("--resolution", type=float, default=0.02)
    ap.add_argument("--pose", default=None)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--seeds", default="0", help="comma-separated drape seeds (the placement jitter); pictures are "
                    "of the first")
    ap.add_argument("--grade-from", default=None, help="grade each garment from this GarmentCode body file "
                    "(e.g. GC/assets/bodies/mean_all.yaml) onto ours first")
    a = ap.parse_args()
    import warp as wp

    wp.config.log_level = wp.LOG_ERROR
    from garmentsim import Body, simulate
    from garmentsim.cloth.cli import drape_image
    from garmentsim.cloth.fit import grade_to_body
    from garmentsim.viz import save_image
    from patterns.errors import DeepironError

    body = Body.default()
    pictures = []
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for spec in a.specs:
        name = Path(spec).name.replace("_specification.json", "").replace(".json", "")
        for k, seed in enumerate(int(s) for s in a.seeds.split(",")):
            t = time.perf_counter()
            try:
                garment = grade_to_body(spec, body, a.grade_from) if a.grade_from else spec
                d = simulate(garment, body, a.pose, resolution=a.resolution, device=a.device, seed=seed)
            except DeepironError as e:
                rec = {"garment": name, "seed": seed, "error": " ".join(str(e).split())}
                print(f"{name}: {rec['error']}", flush=True)
            else:
                rec = {"garment": name, "seed": seed, "graded_from": a.grade_from, "resolution": a.resolution,
                       "pose": a.pose, "vertices": len(d.vertices),
                       "wall_s": time.perf_counter() - t, "report": d.report.to_dict()}
                if k == 0:
                    save_image(drape_image(d, ("front", "back", "side"), size=(300, 440)), out / f"{name}.png",
                               force=True)
                    pictures.append(out / f"{name}.png")
                print(f"{name} seed {seed} ({len(d.vertices)} vertices, {rec['wall_s']:.0f} s): "
                      f"{d.report.summary()}", flush=True)
            with open(a.jsonl, "a") as fh:
                fh.write(json.dumps(rec) + "\n")
    if a.gallery and pictures:
        save_image(gallery(pictures), a.gallery, force=True)


def gallery(paths, cols: int = 2):
    """The front and back (the first two thirds) of each garment's picture, ``cols`` garments a row."""
    import numpy as np
    from PIL import Image

    from garmentsim.viz import grid

    ims = [np.asarray(Image.open(p).convert("RGB")) for p in paths]
    return grid([im[:, :2 * im.shape[1] // 3] for im in ims], cols)

if __name__ == "__main__":
    main()
