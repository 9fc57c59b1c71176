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


RENDER_POSES = {"tshirt": ["a-pose", "walk", "arm-raised"], "pants": ["a-pose", "walk", "crouch"]}


def render_figures():
    import tempfile

    from garmentsim import Body, simulate
    from garmentsim.camera import frame_legs, frame_torso
    from garmentsim.cloth import Drape
    from garmentsim.render import Lights, Scene, render_correspondence, render_textured
    from garmentsim.render.cli import correspondence_panels
    from garmentsim.render.compare import pyvista_render
    from garmentsim.render.textures import checkerboard, photo_print, stripes
    from garmentsim.viz import grid, save_image

    body = Body.default()
    cache = Path(tempfile.gettempdir()) / "deepiron_fig_cache"
    cache.mkdir(exist_ok=True)
    for garment, poses in RENDER_POSES.items():
        ims, labels = [], []
        for pose in poses:
            f = cache / f"{garment}_{pose}.npz"
            if f.exists():
                d = Drape.load(f)
                import patterns

                d.pattern_mesh = patterns.mesh_pattern(patterns.load(garment), d.meta["resolution"])
            else:
                d = simulate(garment, body, pose, resolution=0.02)
                d.save(f, force=True)
            frame = frame_legs if garment == "pants" else frame_torso
            cam = frame(body, d.body_vertices, azimuth=20, elevation=8, width=256, height=256)
            corr = render_correspondence(Scene.from_drapes([d]), cam, lights=Lights.default(), supersample=2,
                                         ao_rays=8)
            atlas = d.pattern_mesh.atlas
            texs = [stripes(atlas, 1024), checkerboard(atlas, 1024), photo_print(atlas, 1024)]
            row = correspondence_panels(corr) + [render_textured(corr, t) for t in texs]
            ref = pyvista_render([dict(vertices=d.body_vertices, faces=d.body_faces, color=(0.85, 0.7, 0.55)),
                                  dict(vertices=d.vertices, faces=d.faces, texture=texs[1], uv=d.uv)], cam,
                                 lighting=True)
            ims += row + [ref]
            labels += [f"{pose}: uv", "garment / body mask", "shading (Lambert + AO)", "stripes", "checks",
                       "photo print", "pyvista, same camera"]
        save_image(grid(ims, 7, labels), OUT / f"render_{garment}.png")
        print("render", garment, flush=True)


if __name__ == "__main__":
    import warp as wp

    wp.config.log_level = wp.LOG_ERROR
    which = sys.argv[1:] or ["patterns", "body"]
    for w in which:
        globals()[f"{w}_figures"]()
        print("made", w)
