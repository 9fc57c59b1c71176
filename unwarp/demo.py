"""``deepiron demo``: run the whole pipeline on its embedded defaults, as far as it exists.

Each stage either runs for real and writes its outputs under ``--out``, or is reported as missing. Nothing is faked.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def _stage_patterns(out: Path, force: bool) -> list[str]:
    import patterns
    from patterns.mesh import write_obj
    from patterns.plot import draw_pattern

    lines = []
    for name in patterns.builtin_names():
        pat = patterns.load(name)
        pm = patterns.mesh_pattern(pat)
        png = draw_pattern(pat, out / f"{name}_pattern.png", mesh=pm, force=force)
        obj = write_obj(pm, out / f"{name}_placed.obj", force=force)[0]
        lines.append(f"{name}: {len(pat.panels)} panels, {len(pat.stitches)} seams, {pm.n_vertices} vertices -> "
                     f"{png.name}, {obj.name}")
    return lines


def _stage_body(out: Path, force: bool) -> list[str]:
    from garmentsim import Body, named_pose
    from garmentsim.viz import BODY_COLOR, grid, render_views, save_image

    body = Body.default()
    names = ["a-pose", "walk", "arm-raised", "crouch"]
    ims = [render_views([dict(vertices=body.pose(named_pose(n)), faces=body.faces, color=BODY_COLOR)],
                        views=("front",), size=(260, 400), target=(0, -0.05, -0.05), distance=3.6) for n in names]
    png = save_image(grid(ims, len(ims), names), out / "body_poses.png", force=force)
    return [f"{body.name}: {body.n_vertices} vertices, {len(body.joint_names)} bones, poses {', '.join(names)} -> "
            f"{png.name}"]


def _stage_drape(out: Path, force: bool) -> list[str]:
    from garmentsim import Body, simulate
    from garmentsim.cloth.cli import drape_image
    from garmentsim.viz import save_image

    body = Body.default()
    lines = []
    for garment, res in (("tshirt", 0.03), ("pants", 0.025)):
        d = simulate(garment, body, "walk", resolution=res, progress=True)
        npz = d.save(out / f"{garment}_walk_drape.npz", force=force)
        png = save_image(drape_image(d), out / f"{garment}_walk_drape.png", force=force)
        secs = sum(v for v in d.report.wall_time_s.values())
        lines.append(f"{garment} in pose walk: {len(d.vertices)} vertices, {secs:.1f} s, {d.report.summary()} -> "
                     f"{npz.name}, {png.name}")
    return lines


def _stage_render(out: Path, force: bool) -> list[str]:
    import numpy as np

    import patterns
    from garmentsim import Body
    from garmentsim.camera import frame_legs, frame_torso
    from garmentsim.cloth import Drape
    from garmentsim.render import Scene, render_correspondence, render_textured
    from garmentsim.render.cli import correspondence_panels, texture_image
    from garmentsim.render.export import export
    from garmentsim.viz import save_image

    body = Body.default()
    lines = []
    for garment in ("tshirt", "pants"):
        f = out / f"{garment}_walk_drape.npz"
        if not f.exists():
            raise FileNotFoundError(f)
        drape = Drape.load(f)
        atlas = patterns.Atlas(patterns.load(garment))
        frame = frame_legs if garment == "pants" else frame_torso
        cam = frame(body, drape.body_vertices, azimuth=20, width=256, height=256)
        corr = render_correspondence(Scene.from_drapes([drape]), cam)
        texs = [texture_image(t, atlas) for t in ("stripes", "checks", "photo")]
        png = save_image(np.concatenate(correspondence_panels(corr) + [render_textured(corr, t) for t in texs], 1),
                         out / f"{garment}_walk_render.png", force=force)
        glb = export(drape, out / f"{garment}_walk_photo.glb", texture=texs[2], force=force)[0]
        lines.append(f"{garment}: uv, mask, shading, stripes, checks, photo -> {png.name}; textured {glb.name}")
    return lines


# (name, description, runner or None while the stage does not exist yet)
STAGES = [
    ("patterns", "sewing patterns, panel meshes and texture atlas", _stage_patterns),
    ("body", "posable anny body (garmentsim.body)", _stage_body),
    ("drape", "Warp cloth simulation: dress and pose (garmentsim.cloth)", _stage_drape),
    ("render", "ray-cast correspondences, textured renders and exports (garmentsim.render)", _stage_render),
    ("unwarp", "texture unwarper with shipped weights: image -> atlas texture (unwarp; trained weights not shipped "
               "yet, see docs/results.md)", None),
]


def run_demo(out: str | Path = "deepiron_demo", *, force: bool = False) -> dict[str, str]:
    """Run every existing stage; return ``{stage: "ok" | "missing"}``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    status = {}
    for name, desc, runner in STAGES:
        if runner is None:
            print(f"[{name}] missing: {desc}")
            status[name] = "missing"
            continue
        t = time.perf_counter()
        lines = runner(out, force)
        print(f"[{name}] ok ({time.perf_counter() - t:.1f} s): {desc}")
        for line in lines:
            print(f"    {line}")
        status[name] = "ok"
    missing = [k for k, v in status.items() if v == "missing"]
    print(f"outputs in {out}/" + (f"; stages still missing: {', '.join(missing)}" if missing else ""))
    return status


def add_subcommands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the pipeline on its built-in defaults (the stages that exist)")
    p.add_argument("--out", default="deepiron_demo", help="output folder (default ./deepiron_demo)")
    p.add_argument("--force", action="store_true", help="overwrite outputs of an earlier demo")
    p.set_defaults(func=lambda a: run_demo(a.out, force=a.force))
