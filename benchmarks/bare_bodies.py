"""How often ``dense`` refuses an image of a body alone, and how often it reads a garment that is there.

The issue asks that an image with no garment (blank, or a body alone) get a clear ``UnwarpError`` from the read
coverage. One fixed image in the tests says little; this reads many, made from a dataset's validation views (never
the test sets): each view's body as the renderer draws it behind the garment (its own coverage and shading), in a
skin tone of the training palette (``--tones skin``) or any colour (``--tones any``), on the training backgrounds,
with no garment; and, as the other side of the line, the same views with their garment (validation-seed
textures, the training compositor), which must not be refused. No mask and no pose are given: the coverage decides.

    deepiron dataset generate --garment tshirt --poses 200 --views 4 --res 256 --resolution 0.03 --splits val \\
        --out data/tshirt_val4
    python benchmarks/bare_bodies.py --garment tshirt --data data/tshirt_val4 --weights unwarp/weights/tshirt_dense.pt

Prints, per file, the share of bodies refused and of dressed views accepted, and the garment pixels read on the
bodies it accepted (of the framed 256² reading); ``--out`` writes them as JSON.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

import patterns
from patterns.io_utils import atomic_write_text
from unwarp.correspondence import layout_of_atlas
from unwarp.data import SKIN_TONES, PairSynthesizer, ViewBank, random_backgrounds
from unwarp.dense import DensePredictor
from unwarp.errors import UnwarpError
from unwarp.textures import TextureSampler


def bare_images(views: ViewBank, n: int, tones: str, seed: int = 5) -> list[np.ndarray]:
    """``n`` images (H, W, 3) uint8 of the views' bodies alone (no garment) on random backgrounds."""
    gen = torch.Generator().manual_seed(seed)
    n = min(n, views.body_only.shape[0])
    idx = torch.randperm(views.body_only.shape[0], generator=gen)[:n]
    bgs = random_backgrounds(n, views.res, views.res, gen, "cpu")
    if tones == "skin":
        tone = SKIN_TONES[torch.randint(0, len(SKIN_TONES), (n,), generator=gen)]
    else:
        tone = 0.35 + 0.5 * torch.rand(n, 3, generator=gen)
    out = []
    for k, i in enumerate(idx.tolist()):
        bo = views.body_only[i].float()[None] / 255
        bsh = views.body_shading[i].float().permute(2, 0, 1)
        im = (bo * tone[k][:, None, None] * bsh + (1 - bo) * bgs[k]).clamp(0, 1)
        out.append((im.permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8))
    return out


def dressed_images(views: ViewBank, garment: str, n: int, seed: int = 5) -> list[np.ndarray]:
    """``n`` composited validation pairs (H, W, 3) uint8 that show the garment (validation-seed textures)."""
    atlas = patterns.Atlas(patterns.load(garment))
    synth = PairSynthesizer(views, TextureSampler(atlas, 256), image_res=256, pool=0)
    _, _, lut = layout_of_atlas(atlas).tensors("cpu")
    out = []
    step = 0
    while len(out) < n:
        b = synth.dense_batch(8, step, lut, seed=seed, texture_split="val", reframe=False)
        for i in range(b.full_image.shape[0]):
            if bool((b.panel[i] > 0).any()):  # a pair drawn with no garment (a body alone) is not a dressed view
                out.append((b.full_image[i].permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8))
        step += 1
    return out[:n]


def refusals(pred: DensePredictor, images: list[np.ndarray]) -> tuple[int, list[int]]:
    """(images refused with "no garment", garment pixels read on each accepted one)."""
    counts: list[int] = []
    frame = pred._frame_from_coverage

    def counted(img, add):
        out = frame(img, add)
        counts.append(int(out[2]))
        return out

    pred._frame_from_coverage = counted
    refused = 0
    try:
        for im in images:
            try:
                pred.read(im)
            except UnwarpError as e:
                if "no garment" not in str(e):
                    raise
                refused += 1
    finally:
        pred._frame_from_coverage = frame
    return refused, counts


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--garment", default="tshirt")
    ap.add_argument("--data", nargs="+", required=True, help="dataset folder(s) with a validation split")
    ap.add_argument("--split", default="val")
    ap.add_argument("--weights", nargs="+", required=True, help="dense files, read on the same images")
    ap.add_argument("--n", type=int, default=48, help="images of each kind")
    ap.add_argument("--tones", default="skin,any", help="skin tones of the bodies: skin (the palette), any")
    ap.add_argument("--seed", type=int, default=5, help="which bodies, tones, backgrounds and textures")
    ap.add_argument("--min-confidence", type=float, default=None,
                    help="DensePredictor(min_confidence=...): default the module's MIN_CONFIDENCE; 0: no such gate")
    ap.add_argument("--out", default=None, help="JSON of the shares")
    a = ap.parse_args()
    views = ViewBank.from_datasets(a.data, (a.split,))
    bare = {t: bare_images(views, a.n, t, a.seed) for t in a.tones.split(",") if t}  # --tones '': dressed only
    dressed = dressed_images(views, a.garment, a.n, a.seed)
    gate = {} if a.min_confidence is None else dict(min_confidence=a.min_confidence)
    res = {}
    for f in a.weights:
        pred = DensePredictor(f, **gate)
        r = {}
        for t, ims in bare.items():
            k, counts = refusals(pred, ims)
            r[f"bodies_{t}"] = dict(refused=k, of=len(ims), share=k / len(ims), read_px_accepted=sorted(counts))
        k, _ = refusals(pred, dressed)
        r["dressed"] = dict(refused=k, of=len(dressed), accepted_share=1 - k / len(dressed))
        res[f] = r
        line = ", ".join(f"bodies ({t.split('_')[1]} tones) refused {v['refused']}/{v['of']}"
                         for t, v in r.items() if t != "dressed")
        print(f"{f}: {line}; dressed views accepted {len(dressed) - k}/{len(dressed)}", flush=True)
    if a.out:
        atomic_write_text(a.out, json.dumps(dict(garment=a.garment, data=a.data, n=a.n, seed=a.seed,
                                                 min_confidence=pred.min_confidence, results=res), indent=1))


if __name__ == "__main__":
    main()
