"""What the confidence gate sees: bodies alone and dressed views of validation poses, read with no mask by dense
files. For each file, the reading used (the framing the search and the re-reads end on) with its garment
probability over it (red: read as garment, brighter where surer), the mean garment probability of those pixels
(:func:`unwarp.dense.garment_confidence`) and the verdict of the file's gate (its own ``min_confidence``; for a
file without one, as files trained before 2026-12-25, the shipped files' :data:`unwarp.dense.MIN_CONFIDENCE`).

    python docs/figures_gate.py --data data/tshirt_val4 --weights unwarp/weights/tshirt_dense.pt --bodies 4 \
        --dressed 2 --out docs/images/dense_gate_tshirt.png
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw

from garmentsim.viz import with_column_titles
from unwarp.data import ViewBank
from unwarp.dense import MIN_CONFIDENCE, DensePredictor, garment_confidence
from unwarp.errors import UnwarpError

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bare_bodies import bare_images, dressed_images  # noqa: E402


@torch.no_grad()
def reading_cell(pred: DensePredictor, img: np.ndarray, gate: float) -> np.ndarray:
    """(S, S, 3) uint8: the framed reading with its garment probability in red, and the gate's verdict."""
    x = torch.from_numpy(img).permute(2, 0, 1)[None].float().div(255)
    s = pred.image_res
    try:
        logits, framed, n, _ = pred._frame_from_coverage(x, lambda b: (None, None))
    except UnwarpError:  # not even MIN_COVERAGE_PX garment pixels anywhere
        cell = Image.fromarray(np.full((s, s, 3), 40, np.uint8))
        ImageDraw.Draw(cell).text((4, 4), "no garment read: refused", fill="white")
        return np.asarray(cell)
    fg = 1 - logits[:, :pred.layout.n_panels + 1].float().softmax(1)[0, 0]
    conf = float(garment_confidence(logits, pred.layout.n_panels)[0])
    base = framed[0].permute(1, 2, 0).float().clamp(0, 1) * 0.6
    red = torch.tensor([1.0, 0.1, 0.1])
    a = (fg * (fg > 0.5))[..., None]
    out = ((1 - a) * base + a * red * (0.4 + 0.6 * fg[..., None])).clamp(0, 1)
    cell = Image.fromarray((out.numpy() * 255 + 0.5).astype(np.uint8))
    verdict = "accepted" if conf >= gate else "refused"
    ImageDraw.Draw(cell).text((4, 4), f"{int(n)} px, confidence {conf:.2f}: {verdict}", fill="white")
    return np.asarray(cell)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True, help="a dataset with validation views (4 a pose)")
    ap.add_argument("--weights", nargs="+", required=True, metavar="NAME=FILE or FILE")
    ap.add_argument("--bodies", type=int, default=4, help="bodies alone (skin tones of the training palette)")
    ap.add_argument("--dressed", type=int, default=2)
    ap.add_argument("--seed", type=int, default=6)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    torch.set_num_threads(2)
    views = ViewBank.from_datasets([a.data], ("val",))
    named = [w.split("=", 1) if "=" in w else (Path(w).stem, w) for w in a.weights]
    preds = [(n, DensePredictor(f, min_confidence=0)) for n, f in named]
    gates = [float(p.meta.get("min_confidence", 0.0)) or MIN_CONFIDENCE[views.garment] for _, p in preds]
    images = bare_images(views, a.bodies, "skin", a.seed) + dressed_images(views, views.garment, a.dressed, a.seed)
    rows = []
    for k, img in enumerate(images):
        cells = [np.asarray(Image.fromarray(img).resize((preds[0][1].image_res,) * 2))]
        cells += [reading_cell(p, img, g) for (_, p), g in zip(preds, gates, strict=True)]
        row = Image.fromarray(np.concatenate(cells, 1))
        ImageDraw.Draw(row).text((4, 4), "body alone" if k < a.bodies else "dressed", fill="white")
        rows.append(np.asarray(row))
    titles = ["image (no mask given)"] + [f"reading used: {n} (gate {g:.2f})"
                                          for (n, _), g in zip(preds, gates, strict=True)]
    Image.fromarray(with_column_titles(np.concatenate(rows, 0), titles)).save(a.out)
    print(a.out)


if __name__ == "__main__":
    main()
