"""``dense`` without a mask on test images whose garment is small in the frame (a whole-body photo's framing).

Each test image (the fixed test set's procedural row, as ``deepiron eval``) is padded on every side with the
median colour of its border pixels (:func:`pad_frame`: a plain backdrop, no second person) so that its side grows by
``--scale``; the garment then spans ``1 / scale`` of the frame it had. ``dense`` reads it without a mask and
without a pose, and the atlas is scored against the true texture as the eval scores it (SSIM all / visible /
occluded at ``--res``), beside the same image read without a mask unpadded and with its true mask. The protocol's
visible texels are those of the unpadded view.

    python benchmarks/small_in_frame.py --garment tshirt --testset data/test_tshirt --limit 48 --scales 1,2,4
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from unwarp.dense import DensePredictor
from unwarp.errors import UnwarpError
from unwarp.eval import Evaluator


def pad_frame(img: np.ndarray, ph: int, pw: int) -> np.ndarray:
    """``img`` (H, W, 3) in a larger frame: ``ph`` rows above and below, ``pw`` columns left and right, of the
    median colour of its border pixels (a plain backdrop; padding with the edge pixels would draw the garment out
    into bands wherever it touches the border)."""
    h, w = img.shape[:2]
    out = np.empty((h + 2 * ph, w + 2 * pw, 3), img.dtype)
    out[:] = np.median(np.concatenate([img[0], img[-1], img[:, 0], img[:, -1]]), 0).astype(img.dtype)
    out[ph:ph + h, pw:pw + w] = img
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--garment", default="tshirt")
    ap.add_argument("--testset", required=True)
    ap.add_argument("--weights", default=None, help="a dense file (default: the shipped one)")
    ap.add_argument("--limit", type=int, default=48, help="test pairs of the procedural row")
    ap.add_argument("--scales", default="1,2,4", help="frame sides / the image's side")
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    torch.manual_seed(0)
    pred = DensePredictor(a.weights or f"unwarp/weights/{a.garment}_dense.pt", use_pose=False)
    ev = Evaluator(a.testset, res=a.res, rows=("procedural",))
    scales = [float(s) for s in a.scales.split(",")]
    cases = list(ev.cases("procedural", limit=a.limit))
    ways = {"mask": []} | {f"no mask, x{s:g}": [] for s in scales}
    failed = {k: 0 for k in ways}
    for c in cases:
        img = c.input.image
        ways["mask"].append(pred.predict(img, mask=c.input.mask))
        for s in scales:
            h, w = img.shape[:2]
            ph, pw = int(round(h * (s - 1) / 2)), int(round(w * (s - 1) / 2))
            big = pad_frame(img, ph, pw)
            try:
                ways[f"no mask, x{s:g}"].append(pred.predict(big))
            except UnwarpError:  # no garment found: scored as the atlas' grey
                failed[f"no mask, x{s:g}"] += 1
                ways[f"no mask, x{s:g}"].append(np.full_like(ways["mask"][-1], 128))
    out = {}
    for k, preds in ways.items():
        m = ev.score(np.stack(preds), cases)
        out[k] = {n: round(float(np.mean(m[f"ssim_{n}"])), 4) for n in ("all", "visible", "occluded")}
        out[k]["no garment found"] = failed[k]
        print(f"{a.garment} {k:14s} SSIM all {out[k]['all']:.4f}  visible {out[k]['visible']:.4f}  occluded "
              f"{out[k]['occluded']:.4f}  (no garment found: {failed[k]} of {len(cases)})", flush=True)
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(dict(garment=a.garment, testset=a.testset, pairs=len(cases), scales=scales, scores=out), fh,
                      indent=1)


if __name__ == "__main__":
    main()
