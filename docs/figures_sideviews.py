"""Front, back and side views of validation poses read by dense files: a composited validation pair of each view of a
4-view dataset (view 0 the front, 2 the back, 1 and 3 the sides), its true atlas UV, and the UV each file reads
(with the true mask, no pose, ``mask_share`` 0: the network's own reading; black: read as background).

    python docs/figures_sideviews.py --data data/pants_val4 --weights unwarp/weights/pants_dense.pt --poses 2 \
        --out docs/images/dense_sideviews_pants.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw

import patterns
from garmentsim.viz import with_column_titles
from unwarp.correspondence import layout_of_atlas, panel_of_uv, uv_picture
from unwarp.data import SKIN_TONES, ViewBank, composite, random_backgrounds
from unwarp.dense import DensePredictor
from unwarp.splat import pixel_correspondences
from unwarp.textures import TextureSampler, texture_seed


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True, help="a dataset of 4 views a pose (deepiron dataset generate --views 4)")
    ap.add_argument("--weights", nargs="+", required=True, metavar="NAME=FILE or FILE")
    ap.add_argument("--split", default="val")
    ap.add_argument("--poses", type=int, default=2)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    torch.set_num_threads(2)
    views = ViewBank.from_datasets([a.data], (a.split,))
    atlas = patterns.Atlas(patterns.load(views.garment))
    lo, hi, lut = layout_of_atlas(atlas).tensors("cpu")
    named = [w.split("=", 1) if "=" in w else (Path(w).stem, w) for w in a.weights]
    preds = [(n, DensePredictor(f, mask_share=0)) for n, f in named]
    sampler = TextureSampler(atlas, 256)
    gen = torch.Generator().manual_seed(5)
    pids = sorted(set(views.pose_ids.tolist()))[:a.poses]
    rows = []
    for k, pid in enumerate(pids):
        idx = [int(i) for i in torch.nonzero(views.pose_ids == pid).flatten()]
        idx.sort(key=lambda i: int(views.view_ids[i]))
        n = len(idx)  # one validation texture, skin and background for all the views of a pose
        tex = sampler.sample([texture_seed("val", k)]).expand(n, -1, -1, -1)
        skin = SKIN_TONES[k % len(SKIN_TONES)][None].expand(n, 3)
        bg = random_backgrounds(1, views.res, views.res, gen, "cpu").expand(n, -1, -1, -1)
        imgs, _ = composite(views, torch.tensor(idx), tex.float(), skin.float(), bg.float())
        for j, v in enumerate(idx):
            img = (imgs[j].permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8)
            t_uv = views.uv[v].float()
            on = views.coverage[v] >= 128
            cells = [img, uv_picture(t_uv, torch.where(on, panel_of_uv(t_uv, lut), -1))]
            for _, p in preds:
                rd = p.read(img, mask=on.numpy())
                d = pixel_correspondences(rd.correspondence, p.lo.cpu(), p.hi.cpu(), region=(0, 0, *img.shape[1::-1]))
                cells.append(uv_picture(d["uv"][0].cpu(), d["panel"][0].cpu()))
            row = np.concatenate(cells, 1)
            im = Image.fromarray(row)
            ImageDraw.Draw(im).text((4, 4), f"pose {pid} view {int(views.view_ids[v])}", fill="white")
            rows.append(np.asarray(im))
    titles = ["image", "true UV"] + [f"read: {n}" for n, _ in preds]
    Image.fromarray(with_column_titles(np.concatenate(rows, 0), titles)).save(a.out)
    print(a.out)


if __name__ == "__main__":
    main()
