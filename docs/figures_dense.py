"""The figure of docs/unwarp.md's `dense` section: per test case, the input, the read correspondence, the true one,
the splat, the completion's prior atlas (the U-Net's guess, for a file that takes one), the completed atlas and the
truth.

    python docs/figures_dense.py --weights tshirt=unwarp/weights/tshirt_dense.pt pants=unwarp/weights/pants_dense.pt \\
        --testsets tshirt=data/test_tshirt pants=data/test_pants --out docs/images/dense_method.png
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from PIL import Image, ImageDraw


def rows_for(garment: str, weights: str, testset: str, picks, row: str = "procedural") -> tuple[list[np.ndarray], bool]:
    from unwarp.correspondence import panel_of_uv, uv_picture
    from unwarp.dense import DensePredictor
    from unwarp.eval import Evaluator
    from unwarp.splat import pixel_correspondences

    pred = DensePredictor(weights)
    ev = Evaluator(testset, res=128, textures_per_pose=1, rows=(row,))
    lo, hi, lut = pred.layout.tensors("cpu")
    out = []
    for k, c in enumerate(ev.cases(row)):
        if k not in picks:
            continue
        ref = ev.ts.reference(c.case)
        uv = torch.from_numpy(np.asarray(ref.corr.uv, np.float32))
        cov = torch.from_numpy(np.asarray(ref.corr.coverage, np.float32))
        tp = torch.where(cov >= 0.5, panel_of_uv(uv, lut), -1)
        rd = pred.read(c.input.image, c.input.mask)
        h, w = uv.shape[:2]
        d = pixel_correspondences(rd.correspondence, lo, hi, region=(0, 0, w, h))
        s = h

        def big(a, s=s):
            return np.asarray(Image.fromarray(a).resize((s, s), Image.Resampling.NEAREST))

        truth = (np.clip(c.texture, 0, 1) * 255 + 0.5).astype(np.uint8)
        cols = [c.input.image, uv_picture(d["uv"], d["panel"])[0], uv_picture(uv[None], tp[None])[0], big(rd.splat)]
        if rd.prior is not None:
            cols.append(big(rd.prior))
        out.append(np.concatenate(cols + [big(rd.atlas), big(truth)], 1))
    return out, pred.prior_net is not None


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", nargs="+", required=True, metavar="GARMENT=FILE")
    p.add_argument("--testsets", nargs="+", required=True, metavar="GARMENT=DIR")
    p.add_argument("--picks", default="0,7,14", help="test cases (pose index of the procedural row)")
    p.add_argument("--row", default="procedural")
    p.add_argument("--out", required=True)
    a = p.parse_args()
    torch.set_num_threads(2)
    weights = dict(x.split("=", 1) for x in a.weights)
    tests = dict(x.split("=", 1) for x in a.testsets)
    picks = {int(x) for x in a.picks.split(",")}
    rows, priors = [], set()
    for g, f in weights.items():
        r, has_prior = rows_for(g, f, tests[g], picks, a.row)
        rows += r
        priors.add(has_prior)
    if len(priors) > 1:
        raise SystemExit("give files that all take a prior atlas, or none that does (the columns must line up)")
    grid = np.concatenate(rows, 0)
    head = 16
    canvas = Image.new("RGB", (grid.shape[1], grid.shape[0] + head), "white")
    canvas.paste(Image.fromarray(grid), (0, head))
    d = ImageDraw.Draw(canvas)
    labels = ["input (test view)", "read correspondence", "true correspondence", "splat (seen texels)",
              "prior (U-Net atlas)", "completed atlas", "true atlas"]
    if not priors.pop():
        labels.remove("prior (U-Net atlas)")
    s = grid.shape[1] // len(labels)
    for i, lab in enumerate(labels):
        d.text((i * s + 3, 2), lab, fill=(0, 0, 0))
    canvas.save(a.out)
    print(a.out)


if __name__ == "__main__":
    main()
