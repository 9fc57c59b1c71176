"""Choose the ``dense`` copy's detail scale on validation pairs, never on the test sets: training views of a
dataset, composited with textures of the validation seeds (:class:`unwarp.data.PairSynthesizer`, the training
augmentation), read with the true mask and no pose; SSIM over the atlas and over the texels the splat copies.

    python benchmarks/detail_sweep.py --garment tshirt --data data/tshirt_cpu \\
        --weights unwarp/weights/tshirt_dense.pt --sigmas 0,1,2,4,8 --n 96
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch
import torch.nn.functional as F

import patterns
from unwarp.correspondence import layout_of_atlas
from unwarp.data import PairSynthesizer, ViewBank
from unwarp.metrics import image_metrics
from unwarp.predict import DensePredictor
from unwarp.textures import TextureSampler


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--garment", default="tshirt")
    ap.add_argument("--data", required=True)
    ap.add_argument("--weights", required=True)
    ap.add_argument("--sigmas", default="0,1,2,4,8")
    ap.add_argument("--n", type=int, default=96)
    ap.add_argument("--res", type=int, default=128, help="atlas resolution of the scores (as deepiron eval)")
    ap.add_argument("--out", default=None, help="JSON of the scores")
    a = ap.parse_args()
    torch.manual_seed(0)
    atlas = patterns.Atlas(patterns.load(a.garment))
    views = ViewBank.from_datasets([a.data], ("train",))
    layout = layout_of_atlas(atlas)
    _, _, lut = layout.tensors("cpu")
    pred = DensePredictor(a.weights)
    synth = PairSynthesizer(views, TextureSampler(atlas, pred.atlas_res), image_res=pred.image_res, pool=0)
    sigmas = [float(s) for s in a.sigmas.split(",")]
    m = torch.from_numpy(atlas.mask(a.res))[None]
    scores = {s: {"all": [], "copied": []} for s in sigmas}
    done = 0
    while done < a.n:
        b = synth.dense_batch(8, 10_000 + done, lut, seed=99, texture_split="val", reframe=False)
        cov = views.coverage[b.view_idx.cpu()].float() / 255 >= 0.5
        for i in range(len(b.image)):
            img = (b.full_image[i].permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8)
            pred.detail_sigma = 0.0
            r = pred.read(img, mask=cov[i].numpy())
            true = F.interpolate(b.texture[i:i + 1], size=(a.res, a.res), mode="area")
            seen = torch.from_numpy(r.weight)[None, None] > 1e-6
            seen = F.interpolate(seen.float(), size=(a.res, a.res), mode="area")[:, 0] > 0.5
            for s in sigmas:
                pred.detail_sigma = s
                at = pred.read(img, mask=cov[i].numpy()).atlas
                at = torch.from_numpy(at).permute(2, 0, 1)[None].float() / 255
                at = F.interpolate(at, size=(a.res, a.res), mode="area")
                k = image_metrics(at, true, {"all": m, "copied": seen & m})
                scores[s]["all"].append(float(k["ssim_all"][0]))
                scores[s]["copied"].append(float(k["ssim_copied"][0]))
            done += 1
            if done >= a.n:
                break
    res = {s: {k: round(float(np.mean(v)), 4) for k, v in d.items()} for s, d in scores.items()}
    for s, d in res.items():
        print(f"sigma {s:4.1f}: SSIM all {d['all']:.4f}  copied texels {d['copied']:.4f}  ({done} pairs)")
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(dict(garment=a.garment, weights=a.weights, n=done, scores=res), fh, indent=1)


if __name__ == "__main__":
    main()
