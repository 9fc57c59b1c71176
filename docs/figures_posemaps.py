"""The known-pose maps beside the views they are a prior for: a composited validation pair, the true atlas UV of the
view's drape, the UV and the normal of the own drape of the view's noisy known pose (a pose-map folder), and where
the two drapes' garments differ.

    python docs/figures_posemaps.py --data data/pants_val --maps data/pants_val_posemaps --n 3 \
        --out docs/images/dense_posemaps.png
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from PIL import Image

import patterns
from garmentsim.viz import with_column_titles
from unwarp.correspondence import layout_of_atlas, panel_of_uv, uv_picture
from unwarp.data import PairSynthesizer, ViewBank
from unwarp.textures import TextureSampler

TITLES = ("image", "true UV", "known-pose UV", "known-pose normal", "garment: both / true only / known only")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--maps", nargs="+", required=True)
    ap.add_argument("--split", default="val")
    ap.add_argument("--n", type=int, default=4)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    views = ViewBank.from_datasets([a.data], (a.split,)).attach_pose_maps(a.maps)
    atlas = patterns.Atlas(patterns.load(views.garment))
    _, _, lut = layout_of_atlas(atlas).tensors("cpu")
    synth = PairSynthesizer(views, TextureSampler(atlas, 128), image_res=views.res, augment=0.0, pool=0)
    b = synth.dense_batch(a.n, 0, lut, seed=5, texture_split="val", reframe=False)
    rows = []
    for i in range(a.n):
        v = int(b.view_idx[i])
        img = (b.full_image[i].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
        t_uv, k_uv = views.uv[v].float(), views.pose_uv[v].float()
        t_on, k_on = views.coverage[v] >= 128, views.pose_cov[v] >= 128
        t_pic = uv_picture(t_uv, torch.where(t_on, panel_of_uv(t_uv, lut), -1))
        k_pic = uv_picture(k_uv, torch.where(k_on, panel_of_uv(k_uv, lut), -1))
        n = views.pose_normal[v].float().numpy() / 127
        n_pic = ((n * 0.5 + 0.5) * k_on.numpy()[..., None] * 255).astype(np.uint8)
        diff = np.zeros(img.shape, np.uint8)
        tn, kn = t_on.numpy(), k_on.numpy()
        diff[tn & kn] = (150, 150, 150)
        diff[tn & ~kn] = (230, 60, 60)
        diff[~tn & kn] = (60, 110, 230)
        rows.append(np.concatenate([img, t_pic, k_pic, n_pic, diff], 1))
    Image.fromarray(with_column_titles(np.concatenate(rows, 0), TITLES)).save(a.out)
    print(a.out)


if __name__ == "__main__":
    main()
