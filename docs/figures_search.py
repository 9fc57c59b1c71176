"""The window-search figure of docs/unwarp.md: a test image padded with its border's colour to four times its side (the
garment at a quarter of the frame it had, a whole-body framing), read by `dense` without a mask. Per garment: the
padded frame with the box the search framed (red), the framed image the network read, the read correspondence, the
atlas read without a mask, the atlas read from the unpadded image with its true mask, and the truth.

    python docs/figures_search.py --testsets tshirt=data/test_tshirt pants=data/test_pants \\
        --case 9 --out docs/images/dense_search.png
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw

from unwarp.dense import DensePredictor
from unwarp.eval import Evaluator

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from small_in_frame import pad_frame  # noqa: E402 (the benchmark's frame: the same padding as its scores)

CELL = 192
TITLES = ("padded frame, found box", "read (framed)", "read UV", "no mask, padded", "true mask, unpadded", "truth")


def cell(a: np.ndarray) -> Image.Image:
    return Image.fromarray(a).convert("RGB").resize((CELL, CELL), Image.BILINEAR)


def row(garment: str, testset: str, case: int, scale: int) -> list[Image.Image]:
    pred = DensePredictor(f"unwarp/weights/{garment}_dense.pt", use_pose=False)
    ev = Evaluator(testset, res=128, textures_per_pose=1, rows=("procedural",))
    c = next(x for k, x in enumerate(ev.cases("procedural")) if k == case)
    img = c.input.image
    h, w = img.shape[:2]
    ph, pw = h * (scale - 1) // 2, w * (scale - 1) // 2
    big = pad_frame(img, ph, pw)
    rd = pred.read(big)
    cx, cy, side = (float(v) for v in rd.correspondence.box[0].cpu())
    frame = cell(big)
    f = CELL / big.shape[1]
    ImageDraw.Draw(frame).rectangle([(cx - side / 2) * f, (cy - side / 2) * f, (cx + side / 2) * f,
                                     (cy + side / 2) * f], outline=(230, 30, 30), width=2)
    masked = pred.predict(img, mask=c.input.mask)
    truth = (np.clip(c.texture, 0, 1) * 255 + 0.5).astype(np.uint8)
    return [frame, cell(rd.framed), cell(rd.uv_picture()), cell(rd.atlas), cell(masked), cell(truth)]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--testsets", nargs="+", required=True, metavar="GARMENT=DIR")
    p.add_argument("--case", type=int, default=0, help="the procedural row's test pair")
    p.add_argument("--scale", type=int, default=4)
    p.add_argument("--out", required=True)
    a = p.parse_args()
    torch.manual_seed(0)
    rows = [row(g, d, a.case, a.scale) for g, d in (x.split("=", 1) for x in a.testsets)]
    top = 18
    sheet = Image.new("RGB", (CELL * len(TITLES), top + CELL * len(rows)), "white")
    draw = ImageDraw.Draw(sheet)
    for j, t in enumerate(TITLES):
        draw.text((j * CELL + 4, 3), t, fill=(0, 0, 0))
    for i, r in enumerate(rows):
        for j, im in enumerate(r):
            sheet.paste(im, (j * CELL, top + i * CELL))
    sheet.save(a.out)
    print(a.out)


if __name__ == "__main__":
    main()
