"""Regenerate the pictures in docs/ (run from the repository root: ``python docs/figures.py [patterns|body] ...``)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

OUT = Path(__file__).parent / "images"


def patterns_figures():
    import patterns
    from garmentsim import Body
    from garmentsim.viz import render_views, save_image
    from patterns.plot import draw_pattern

    body = Body.default()
    for name in patterns.builtin_names():
        p = patterns.load(name)
        m = patterns.mesh_pattern(p, 0.015)
        draw_pattern(p, OUT / f"{name}_pattern.png", mesh=m, dpi=90)
        layers = [dict(vertices=body.rest_vertices, faces=body.faces, color="#d9b38c"),
                  dict(vertices=m.positions_3d, faces=m.faces, scalars=m.vertex_panel.astype(float), cmap="tab10",
                       clim=(0, 9), opacity=0.85),
                  dict(segments=m.positions_3d[m.seam_pairs][::2], color="red", line_width=1)]
        img = render_views(layers, views=("front", "side"), size=(420, 600), target=(0, -0.05, 0.0), distance=3.4)
        save_image(img, OUT / f"{name}_placement.png")


def body_figures():
    from garmentsim import Body, sample_pose
    from garmentsim.body import NAMED_POSES
    from garmentsim.viz import grid, render_views, save_image

    body = Body.default()
    ims, labels = [], []
    for n in NAMED_POSES:
        ims.append(render_views([dict(vertices=body.pose(n), faces=body.faces, color="#d9b38c")],
                                views=("front", "side"), size=(230, 360), target=(0, -0.05, -0.05), distance=3.6))
        labels.append(n)
    save_image(grid(ims, 5, labels), OUT / "body_named_poses.png")
    ims, labels = [], []
    for seed in range(8):
        p = sample_pose(np.random.default_rng(seed), spread=0.7, body=body)
        ims.append(render_views([dict(vertices=body.pose(p), faces=body.faces, color="#c9a37c")],
                                views=("front", "side"), size=(230, 360), target=(0, -0.05, -0.05), distance=3.6))
        labels.append(f"sample_pose(default_rng({seed}), spread=0.7)")
    save_image(grid(ims, 4, labels), OUT / "body_sampled_poses.png")
    img = render_views([dict(vertices=body.rest_vertices, faces=body.faces, scalars=body.parts.astype(float),
                             cmap="tab20", clim=(0, 19))], views=("front", "back"), size=(360, 560))
    save_image(img, OUT / "body_parts.png")


DRAPE_POSES = {"tshirt": ["a-pose", "walk", "t-pose", "arm-raised", "hands-on-hips", "crouch", "twist"],
               "pants": ["a-pose", "walk", "wide-stance", "crouch", "twist", "arms-forward"]}


def drape_figures():
    from garmentsim import Body, simulate
    from garmentsim.cloth.cli import drape_image
    from garmentsim.viz import grid, save_image

    body = Body.default()
    for garment, poses in DRAPE_POSES.items():
        ims, labels = [], []
        for pose in poses:
            d = simulate(garment, body, pose, resolution=0.02)
            ims.append(drape_image(d, views=("front", "back"), size=(300, 440)))
            labels.append(f"{pose}: {'pass' if d.report.passed else 'FAIL ' + ','.join(d.report.failed)}")
            print(garment, pose, d.report.summary(), flush=True)
        save_image(grid(ims, 4 if garment == "tshirt" else 3, labels), OUT / f"drape_{garment}.png")


if __name__ == "__main__":
    import warp as wp

    wp.config.log_level = wp.LOG_ERROR
    which = sys.argv[1:] or ["patterns", "body"]
    for w in which:
        globals()[f"{w}_figures"]()
        print("made", w)
