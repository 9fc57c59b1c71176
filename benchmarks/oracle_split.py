"""What holds ``dense`` below the oracle on the texels an image shows: the read UV, or the read shading?

On validation pairs (views of a dataset's validation poses composited with validation-seed textures, as
``benchmarks/detail_sweep.py``; never the test sets), the framed image is splatted four ways, each through the same
completion network, prior U-Net and detail copy as :class:`unwarp.dense.DensePredictor`:

- ``read``: the correspondence network's UV and shading (the method);
- ``true_shading``: its UV, the renderer's true shading (the light read right);
- ``true_uv``: the renderer's true panel and UV, the network's shading (where each pixel sits, read right);
- ``truth``: both true (the oracle's splat, completed).

Scores: SSIM over the atlas and over the texels the true UV shows (``seen``: one texel set for all four ways), at
``--res`` (128, as ``deepiron eval``). The splat here runs at the framed 256^2 image (the method's own runs at the
input's full resolution), so ``read`` is not the product's number; the four rows compare with one another.

    python benchmarks/oracle_split.py --garment tshirt --data data/tshirt_val \\
        --weights unwarp/weights/tshirt_dense.pt --n 128 --out results/oracle_split_tshirt.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch
import torch.nn.functional as F

import patterns
from unwarp.correspondence import decode
from unwarp.data import PairSynthesizer, ViewBank
from unwarp.dense import DensePredictor, detail_copy
from unwarp.metrics import image_metrics
from unwarp.splat import splat_pixels
from unwarp.textures import ATLAS_BACKGROUND, TextureSampler

WAYS = ("read", "true_shading", "true_uv", "truth")
MIN_GARMENT_PX = 500  # framed pixels: a pair with fewer shows a body alone and is not scored


@torch.no_grad()
def split(weights: str, views: ViewBank, atlas, n: int, res: int, batch: int = 8) -> dict:
    """Mean SSIM (all texels, seen texels) of each way on ``n`` validation pairs (see the module docstring)."""
    pred = DensePredictor(weights, use_pose=False)
    lo, hi, lut = pred.lo, pred.hi, pred.lut
    synth = PairSynthesizer(views, TextureSampler(atlas, pred.atlas_res), image_res=pred.image_res, pool=0)
    m = torch.from_numpy(atlas.mask(res))[None]
    scores = {w: {"all": [], "seen": []} for w in WAYS}
    done = pairs = 0
    while done < n:
        b = synth.dense_batch(batch, 20_000 + done, lut, seed=77, texture_split="val", reframe=False)
        k = min(batch, n - done)
        img, garment = b.image[:k], b.panel[:k] > 0
        logits = pred.corr(img.contiguous(memory_format=pred.memory_format)).float()
        rd = decode(logits, lo, hi)
        truth = dict(panel=torch.where(garment, b.panel[:k] - 1, torch.full_like(b.panel[:k], -1)),
                     uv=b.uv[:k], shading=b.shading[:k], confidence=torch.ones_like(rd["confidence"]))
        prior = None
        if pred.prior_net is not None:
            prior = pred.prior_net(b.full_image[:k], b.full_mask[:k] >= 0.5)
        tex = F.interpolate(b.texture[:k], size=(res, res), mode="area")
        outs, seen = {}, None
        for way in WAYS:
            d = dict(rd)
            if way in ("true_uv", "truth"):
                d.update(panel=truth["panel"], uv=truth["uv"], confidence=truth["confidence"])
            if way in ("true_shading", "truth"):
                d["shading"] = truth["shading"]
            colour, weight = splat_pixels(img, d, pred.atlas_res, ok=garment, lut=lut)
            if way == "truth":  # the texels the true UV shows: one texel set for every way
                seen = F.interpolate((weight > 1e-6).float(), size=(res, res), mode="area")[:, 0] > 0.5
            out = pred.comp(colour, weight, prior).float()
            out = torch.where(pred.comp.atlas_mask, detail_copy(colour, weight, out, pred.detail_sigma), out)
            out = torch.where(pred.atlas_mask, out, torch.full_like(out, ATLAS_BACKGROUND))
            outs[way] = F.interpolate(out, size=(res, res), mode="area")
        keep = garment.flatten(1).sum(1) >= MIN_GARMENT_PX  # not the pairs of a body alone (one in sixteen)
        for way, out in outs.items():
            masks = {"all": m.expand(int(keep.sum()), -1, -1), "seen": (seen & m)[keep]}
            sc = image_metrics(out[keep], tex[keep], masks)
            scores[way]["all"] += [float(x) for x in sc["ssim_all"]]
            scores[way]["seen"] += [float(x) for x in sc["ssim_seen"]]
        pairs += int(keep.sum())
        done += k
    out = {w: {s: round(float(np.mean(v)), 4) for s, v in d.items()} for w, d in scores.items()}
    return dict(pairs=pairs, **out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--garment", default="tshirt")
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="val")
    ap.add_argument("--weights", required=True)
    ap.add_argument("--n", type=int, default=128)
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    torch.manual_seed(0)
    atlas = patterns.Atlas(patterns.load(a.garment))
    views = ViewBank.from_datasets([a.data], (a.split,))
    out = split(a.weights, views, atlas, a.n, a.res)
    for w in WAYS:
        d = out[w]
        print(f"{a.garment} {w:13s} SSIM all {d['all']:.4f}  seen texels {d['seen']:.4f}  ({out['pairs']} pairs)",
              flush=True)
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(dict(garment=a.garment, data=a.data, split=a.split, n=a.n, weights=a.weights, scores=out),
                      fh, indent=1)


if __name__ == "__main__":
    main()
