"""Gallery: a built-in garment draped in named poses, front and back, each labelled with its gate result.

    python benchmarks/drape_gallery.py --garment tshirt \\
        --poses a-pose,t-pose,walk,arm-raised,hands-on-hips,arms-forward,twist --out docs/images/drape_tshirt.png
    python benchmarks/drape_gallery.py --garment pants --poses a-pose,walk,wide-stance,crouch,twist,arms-forward \\
        --out docs/images/drape_pants.png
"""

from __future__ import annotations

import argparse

import warp as wp


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--garment", default="tshirt")
    ap.add_argument("--poses", default="a-pose,walk")
    ap.add_argument("--resolution", type=float, default=0.02)
    ap.add_argument("--cols", type=int, default=3, help="poses per row (each pose takes two tiles)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    wp.config.log_level = wp.LOG_ERROR
    import numpy as np

    from garmentsim import Body, simulate
    from garmentsim.cloth.cli import drape_image
    from garmentsim.viz import grid, save_image

    body = Body.default()
    tiles, labels = [], []
    for name in args.poses.split(","):
        d = simulate(args.garment, body, name, resolution=args.resolution)
        img = drape_image(d, ("front", "back"), size=(300, 440))
        w = img.shape[1] // 2
        tiles += [img[:, :w], img[:, w:]]
        result = "passes" if d.report.passed else "fails " + ", ".join(d.report.failed)
        labels += [f"\n{name}: {result}", ""]
        print(f"{args.garment} {name}: {d.report.summary()}", flush=True)
    save_image(grid([np.ascontiguousarray(t) for t in tiles], cols=2 * args.cols, labels=labels), args.out)
    print("wrote", args.out)


if __name__ == "__main__":
    main()
