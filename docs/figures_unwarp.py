"""Pictures of docs/unwarp.md: the reality gap of the test protocol.

    python docs/figures_unwarp.py --testset data/test_tshirt --cases 0 1 2 --out docs/images/protocol_tshirt.png
"""

from __future__ import annotations

import argparse

import numpy as np


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--testset", required=True)
    ap.add_argument("--cases", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    from PIL import Image, ImageDraw

    import patterns
    from garmentsim import Body, simulate
    from garmentsim.render import Scene, render_correspondence, render_textured
    from garmentsim.render.textures import checkerboard
    from unwarp.protocol import TestSet

    ts = TestSet(a.testset)
    atlas = patterns.Atlas(patterns.load(ts.garment))
    tex = checkerboard(atlas, 512, square=0.03)
    body = Body.default()
    rows = []
    for i in a.cases:
        ref = ts.reference(i)
        pose, cam = ts.known(i)
        own = simulate(ts.garment, body, pose)  # what a method simulates: the known pose, the pipeline's defaults
        oc = render_correspondence(Scene.from_drapes([own]), cam, supersample=2, ao_rays=4)
        img_ref = render_textured(ref.corr, tex)
        img_own = render_textured(oc, tex)
        both = (ref.corr.coverage >= 0.5) & (oc.coverage >= 0.5)
        d = np.linalg.norm(np.nan_to_num(ref.corr.uv) - np.nan_to_num(oc.uv), axis=-1) * atlas.side * 100  # cm
        heat = np.full(d.shape + (3,), 255, np.uint8)
        x = np.clip(d / 5.0, 0, 1)
        heat[both] = (np.stack([255 * x, 255 * (1 - x), 60 + 0 * x], -1)[both]).astype(np.uint8)
        only = (ref.corr.coverage >= 0.5) ^ (oc.coverage >= 0.5)
        heat[only] = (0, 0, 0)
        rows.append(np.concatenate([img_ref, img_own, heat], 1))
        print(f"case {i}: median fabric offset {np.median(d[both]):.1f} cm, silhouette mismatch "
              f"{only.sum() / max((ref.corr.coverage >= 0.5).sum(), 1):.1%}")
    grid = np.concatenate(rows, 0)
    head = 18
    canvas = Image.new("RGB", (grid.shape[1], grid.shape[0] + head), "white")
    canvas.paste(Image.fromarray(grid), (0, head))
    dr = ImageDraw.Draw(canvas)
    w = grid.shape[1] // 3
    for k, lab in enumerate(["test image: reference drape (1 cm, perturbed cloth)",
                             "a method's own drape (known pose, 2 cm)", "fabric offset 0 (green) .. 5 cm (red)"]):
        dr.text((k * w + 4, 3), lab, fill=(0, 0, 0))
    canvas.save(a.out)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
