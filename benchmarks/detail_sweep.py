"""Choose the ``dense`` copy's detail scale, or between weight files, on validation pairs, never on the test sets:
views of a dataset's validation poses (``--split val``) composited with textures of the validation seeds
(:class:`unwarp.data.PairSynthesizer`, the training augmentation), read with the true mask and no pose; SSIM over
the atlas and over the texels the splat copies.

    deepiron dataset generate --garment tshirt --poses 200 --views 2 --res 256 --resolution 0.03 --splits val \\
        --out data/tshirt_val                                    # 16 validation poses, about 1 min here
    python benchmarks/detail_sweep.py --garment tshirt --data data/tshirt_val \\
        --weights unwarp/weights/tshirt_dense.pt --sigmas 0,1,2,4,8 --n 64

``--prior-grey``: for a file whose completion takes the U-Net's atlas, also score it with that input replaced by a
uniform grey (the U-Net says nothing): how much the completion leans on its prior (a dependency, not an ablation
of training without it).

``--pose-maps DIR``: known-pose maps of the validation views (``deepiron posemaps build --data data/tshirt_val
--splits train,val``): each pair is read with its view's maps (a file whose network takes them; a file without
reads them as its panel prior), and a file that takes them is also scored without them (``nopose``).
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
from unwarp.posemaps import unpack_maps
from unwarp.predict import DensePredictor, LearnedPredictor
from unwarp.textures import TextureSampler
from unwarp.train import load_checkpoint


def sweep(weights: str, views: ViewBank, atlas, lut, sigmas: list[float], n: int, res: int,
          colour_ref: str | None = None, prior_grey: bool = False, hidden_prior: float = 0.0,
          use_pose: bool = False, mask_share: float | None = None) -> dict:
    """Mean SSIM (all texels, copied texels) of one dense file at each detail scale on ``n`` validation pairs
    (``colour_ref``: a U-Net file that sets the copied colours' brightness, the ``dense-ref`` ablation)."""
    ref = None if colour_ref is None else LearnedPredictor(colour_ref)
    kw = {} if mask_share is None else {"mask_share": mask_share}
    pred = DensePredictor(weights, colour_ref=ref, hidden_prior=hidden_prior, **kw)
    if prior_grey:
        if pred.prior_net is None:
            raise SystemExit(f"{weights}: its completion takes no prior atlas (--prior-grey)")
        pred._prior_fn = lambda x: torch.full((x.shape[0], 3, 8, 8), 0.5)  # resized to the atlas by the completion
    synth = PairSynthesizer(views, TextureSampler(atlas, pred.atlas_res), image_res=pred.image_res, pool=0)
    m = torch.from_numpy(atlas.mask(res))[None]
    scores = {s: {"all": [], "copied": [], "hidden": []} for s in sigmas}
    done = 0
    while done < n:
        b = synth.dense_batch(8, 10_000 + done, lut, seed=99, texture_split="val", reframe=False)
        cov = views.coverage[b.view_idx.cpu()].float() / 255 >= 0.5
        for i in range(len(b.image)):
            img = (b.full_image[i].permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8)
            maps = None
            if use_pose:
                v = int(b.view_idx[i])
                if not bool(views.pose_has[v]):
                    raise SystemExit(f"view {v}: no pose maps")
                maps = unpack_maps(views.pose_uv[v].numpy(), views.pose_cov[v].numpy(), views.pose_normal[v].numpy())
            true = F.interpolate(b.texture[i:i + 1], size=(res, res), mode="area")
            seen = None
            for s in sigmas:
                pred.detail_sigma = s
                r = pred.read(img, mask=cov[i].numpy(), pose_maps=maps)
                if seen is None:
                    seen = torch.from_numpy(r.weight)[None, None] > 1e-6
                    seen = F.interpolate(seen.float(), size=(res, res), mode="area")[:, 0] > 0.5
                at = torch.from_numpy(r.atlas).permute(2, 0, 1)[None].float() / 255
                at = F.interpolate(at, size=(res, res), mode="area")
                k = image_metrics(at, true, {"all": m, "copied": seen & m, "hidden": ~seen & m})
                for name in scores[s]:
                    scores[s][name].append(float(k[f"ssim_{name}"][0]))
            done += 1
            if done >= n:
                break
    return {s: {k: round(float(np.mean(v)), 4) for k, v in d.items()} for s, d in scores.items()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--garment", default="tshirt")
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="val", help="the dataset split whose views are read (default val)")
    ap.add_argument("--weights", nargs="+", required=True, help="dense files, scored on the same pairs")
    ap.add_argument("--sigmas", default="0,1,2,4,8")
    ap.add_argument("--n", type=int, default=64)
    ap.add_argument("--colour-ref", default=None, metavar="UNET.pt",
                    help="the copied colours' brightness from this U-Net (the dense-ref ablation)")
    ap.add_argument("--prior-grey", action="store_true", help="the completion's prior atlas replaced by grey")
    ap.add_argument("--hidden-prior", default="0", help="shares of the prior U-Net's atlas in the hidden texels")
    ap.add_argument("--pose-maps", nargs="+", default=None, help="known-pose maps of the views (see above)")
    ap.add_argument("--mask-share", default=None,
                    help="DensePredictor's mask_share values to score (comma-separated; default: its default)")
    ap.add_argument("--res", type=int, default=128, help="atlas resolution of the scores (as deepiron eval)")
    ap.add_argument("--out", default=None, help="JSON of the scores")
    a = ap.parse_args()
    torch.manual_seed(0)
    atlas = patterns.Atlas(patterns.load(a.garment))
    views = ViewBank.from_datasets([a.data], (a.split,))
    if a.pose_maps:
        views = views.attach_pose_maps(a.pose_maps)
    _, _, lut = layout_of_atlas(atlas).tensors("cpu")
    sigmas = [float(s) for s in a.sigmas.split(",")]
    out = {}
    for w in a.weights:
        takes_pose = bool(a.pose_maps) and load_checkpoint(w)["corr_config"].get("pose_ch", 0) > 0
        for hp in (float(x) for x in a.hidden_prior.split(",")):
            key = w if hp == 0 else f"{w} hidden_prior={hp}"
            runs = [(key, bool(a.pose_maps))] + ([(f"{key} nopose", False)] if takes_pose else [])
            shares = [None] if a.mask_share is None else [float(x) for x in a.mask_share.split(",")]
            for (k0, use), ms in ((r, ms) for r in runs for ms in shares):
                k = k0 if ms is None else f"{k0} mask_share={ms}"
                out[k] = sweep(w, views, atlas, lut, sigmas, a.n, a.res, a.colour_ref, a.prior_grey, hp, use, ms)
                for s, d in out[k].items():
                    print(f"{k}: sigma {s:4.1f}: SSIM all {d['all']:.4f}  copied texels {d['copied']:.4f}  hidden "
                          f"{d['hidden']:.4f}  ({a.n} pairs, {len(views)} views)", flush=True)
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(dict(garment=a.garment, data=a.data, split=a.split, n=a.n, colour_ref=a.colour_ref,
                           pose_maps=a.pose_maps, mask_share=a.mask_share,
                           prior_grey=a.prior_grey, hidden_prior=a.hidden_prior,
                           scores=out), fh, indent=1)


if __name__ == "__main__":
    main()
