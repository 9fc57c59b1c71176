"""``deepiron demo``: one image in, a textured sewing pattern and re-posed 3D garments out, offline, in minutes.

For each garment (the T-shirt and the pants by default): dress the default body and drape the garment in a sampled
test-split pose; texture it with a held-out fabric (plaid, never trained on) or a held-out photo print; render the
input image; unwarp it with every shipped method; score each prediction against the true atlas (SSIM over the
fabric); fill the sewing pattern with the default method's prediction; re-drape the garment in two new poses and
render it with every method's prediction and with the true texture; export GLB and OBJ (the default's texture).
Everything lands in ``--out`` with one ``index.html`` and one ``sheet.png`` that show it all. ``--image`` unwarps a
user's own image instead (no truth, so no score).
"""

from __future__ import annotations

import argparse
import html
import json
import time
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw

import patterns
from patterns.fill import check_texture
from patterns.io_utils import atomic_write, atomic_write_text, check_output
from patterns.progress import bar as progress_bar
from patterns.progress import quieted

from . import fill_pattern, load
from .baselines import MeanTexture
from .cli_unwarp import _read_image
from .correspondence import panel_layout, panel_of_uv, uv_picture
from .errors import UnwarpError
from .metrics import image_metrics
from .predict import shipped_manifest
from .protocol import test_pose_ids
from .splat import pixel_correspondences
from .textures import HELD_OUT_FAMILY, SEED_RANGES, PhotoBank, TextureSampler

GARMENTS = ("tshirt", "pants")
NEW_POSES = ("arm-raised", "crouch")
RESOLUTION = 0.03  # m: the demo's drapes (coarse, so the CPU run stays within minutes)
IMAGE_RES = 256


def demo_pose(garment: str, seed: int = 0):
    """A pose of the test split (never a training pose), sampled as the dataset generator samples it."""
    from garmentsim import Body, sample_pose
    from garmentsim.render.dataset import pose_seed

    pid = test_pose_ids(1 + GARMENTS.index(garment) if garment in GARMENTS else 1, seed=seed)[-1]
    return sample_pose(np.random.default_rng(pose_seed(seed, pid)), spread=0.5, body=Body.default()), pid


def demo_texture(garment: str, res: int = 256, texture=None):
    """(R, R, 3) uint8 atlas and its label: the user's file, or a held-out fabric (T-shirt: plaid) or a held-out
    photo print (pants: a test-split photo of the built-in bank)."""

    atlas = patterns.Atlas(patterns.load(garment))
    if texture is not None:

        t = check_texture(atlas, str(texture))
        return np.asarray(Image.fromarray(t).resize((res, res), Image.Resampling.BICUBIC)), Path(texture).name
    seed = SEED_RANGES["test"][0] + 7
    if garment == "pants":
        try:
            s = TextureSampler(atlas, res, families=("photo_print",), photos=PhotoBank.builtin(), photo_split="test")
            label = "held-out photo print"
        except Exception:  # noqa: BLE001 (no test photos on this machine: a held-out fabric instead)
            s, label = TextureSampler(atlas, res, families=(HELD_OUT_FAMILY,)), f"held-out fabric ({HELD_OUT_FAMILY})"
    else:
        s, label = TextureSampler(atlas, res, families=(HELD_OUT_FAMILY,)), f"held-out fabric ({HELD_OUT_FAMILY})"
    t = s.sample([seed])[0].permute(1, 2, 0).cpu().numpy()
    return (np.clip(t, 0, 1) * 255 + 0.5).astype(np.uint8), label


def atlas_ssim(pred: np.ndarray, true: np.ndarray, garment: str, res: int = 128) -> float:
    """SSIM of two atlas images over the fabric (at ``res``, as ``deepiron eval`` scores)."""

    def t(a):
        a = np.asarray(Image.fromarray(a).resize((res, res), Image.Resampling.BILINEAR)) if a.shape[0] != res else a
        return torch.from_numpy(np.array(a)).permute(2, 0, 1)[None].float() / 255

    m = torch.from_numpy(patterns.Atlas(patterns.load(garment)).mask(res))[None]
    return float(image_metrics(t(pred), t(true), {"all": m})["ssim_all"][0])


def shipped_methods(garment: str) -> list[str]:
    """The learned methods with shipped weights for ``garment``, best first (as the manifest ranks them)."""
    return list(shipped_manifest().get("ranking", {}).get(garment, []))


def _tile(img: np.ndarray, label: str, size: int = 256) -> np.ndarray:
    im = Image.fromarray(np.asarray(img)[..., :3]).resize((size, size), Image.Resampling.BILINEAR)
    d = ImageDraw.Draw(im)
    d.rectangle((0, 0, size, 16), fill=(255, 255, 255))
    d.text((4, 3), label, fill=(0, 0, 0))
    return np.asarray(im)


def run_garment(garment: str, out: Path, *, pose=None, texture=None, image=None, mask=None, device: str = "cpu",
                force: bool = False, progress=None) -> dict:
    """The whole demo for one garment; returns its summary (paths, scores, seconds)."""
    import garmentsim
    from garmentsim.body.pose import as_pose
    from garmentsim.viz import save_image

    t0 = time.perf_counter()
    res = {"garment": garment, "files": {}, "ssim": {}}
    step = progress or (lambda msg: None)
    if image is None:
        p, pid = (as_pose(pose), None) if pose is not None else demo_pose(garment)
        res["pose"] = pose if isinstance(pose, str) else f"test pose {pid}" if pid is not None else "given"
        step(f"{garment}: drape in {res['pose']}")
        drape = garmentsim.simulate(garment, pose=p, resolution=RESOLUTION, device=_warp_device(device),
                                    reuse_dress=True)  # the re-drapes below start from its dress
        true, res["texture"] = demo_texture(garment, 256, texture)
        step(f"{garment}: render the input ({res['texture']})")
        img, msk = garmentsim.render.photo(drape, texture=true, res=IMAGE_RES, device=_warp_device(device))
        true_uv = _true_correspondence(drape, garment, device)
        known_pose = p
    else:
        img, msk, true, known_pose = image, mask, None, (as_pose(pose) if pose is not None else None)
        true_uv = None
        res["pose"], res["texture"] = (str(pose) if pose is not None else "unknown"), "the user's image"
    files = res["files"]
    files["input"] = save_image(img, out / f"{garment}_input.png", force=force)
    preds, read_uv = {}, {}
    for method in shipped_methods(garment):
        step(f"{garment}: unwarp ({method})")
        if method == "hybrid" and known_pose is None:  # the hybrid needs the pose
            continue
        pr = load(garment, method, device=device)
        if hasattr(pr, "read"):  # the dense method: keep what it read, as a picture of the whole input
            rd = pr.read(img, mask=msk, pose=known_pose)
            preds[method] = rd.atlas
            read_uv[method] = _read_correspondence(pr, rd, img.shape[:2])
            files[f"read_{method}"] = save_image(read_uv[method], out / f"{garment}_read_{method}.png", force=force)
        else:
            preds[method] = pr.predict(img, mask=msk, pose=known_pose)
        files[f"atlas_{method}"] = save_image(preds[method], out / f"{garment}_atlas_{method}.png", force=force)
        if true is not None:
            res["ssim"][method] = round(atlas_ssim(preds[method], true, garment), 3)
    if not preds:
        raise UnwarpError(f"no shipped weights for garment '{garment}'")
    best = next(iter(preds))
    res["method"] = best
    if true is not None:
        files["atlas_true"] = save_image(true, out / f"{garment}_atlas_true.png", force=force)
        res["ssim"]["mean texture (floor)"] = round(atlas_ssim(MeanTexture(garment, 256).predict(img, mask=msk),
                                                               true, garment), 3)
    step(f"{garment}: fill the sewing pattern")
    filled = fill_pattern(garment, preds[best], out / f"{garment}_pattern", force=force)
    files["pattern_png"], files["pattern_svg"] = filled.sheet, filled.svg
    renders = []
    for new in NEW_POSES:
        step(f"{garment}: re-drape in {new}")
        again = garmentsim.simulate(garment, pose=new, resolution=RESOLUTION, device=_warp_device(device),
                                    reuse_dress=True)
        row = []
        # every shipped method's atlas on the re-posed garment (the default's first), beside the true texture
        for label, tex in [(f"predicted ({m})", a) for m, a in preds.items()] + (
                [("true", true)] if true is not None else []):
            im, _ = garmentsim.render.photo(again, texture=tex, res=IMAGE_RES, azimuth=25, device=_warp_device(device))
            row.append(_tile(im, f"{new}: {label}"))
        renders += row
        files[f"redrape_{new}"] = save_image(np.concatenate(row, 1), out / f"{garment}_{new}_render.png",
                                             force=force)
        glb = garmentsim.render.export(again, out / f"{garment}_{new}.glb", texture=preds[best], force=force)
        files[f"glb_{new}"] = glb[0]
    files["obj"] = garmentsim.render.export(again, out / f"{garment}_{NEW_POSES[-1]}.obj", texture=preds[best],
                                            force=force)[0]
    step(f"{garment}: orbit of the re-posed garment")
    files["orbit"] = garmentsim.render.orbit(again, out / f"{garment}_{NEW_POSES[-1]}_orbit.gif", preds[best],
                                             frames=16, res=192, device=_warp_device(device), force=force)
    if image is None:  # the garment in the input's own pose, textured with its prediction
        files["glb_input_pose"] = garmentsim.render.export(drape, out / f"{garment}_input_pose.glb",
                                                           texture=preds[best], force=force)[0]
    tiles = [_tile(img, f"input ({res['texture']})")]
    tiles += [_tile(a, f"{m}" + (f"  SSIM {res['ssim'][m]:.3f}" if m in res["ssim"] else "")) for m, a in preds.items()]
    tiles += [_tile(u, f"read correspondence ({m})") for m, u in read_uv.items()]
    if true_uv is not None:
        tiles.append(_tile(true_uv, "true correspondence"))
    if true is not None:
        tiles.append(_tile(true, "true atlas"))
    sheet = Image.open(filled.sheet).convert("RGBA")
    bg = Image.new("RGBA", sheet.size, (255, 255, 255, 255))
    bg.alpha_composite(sheet)
    tiles.append(_tile(np.asarray(bg.convert("RGB")), "filled sewing pattern"))
    res["rows"] = [np.concatenate(tiles, 1), np.concatenate(renders, 1)]
    res["seconds"] = round(time.perf_counter() - t0, 1)
    atomic_write(out / f"{garment}_summary.json", lambda tmp: Path(tmp).write_text(json.dumps(
        {k: (v if k != "files" else {a: Path(b).name for a, b in v.items()}) for k, v in res.items() if k != "rows"},
        indent=1)))
    return res


def _true_correspondence(drape, garment: str, device: str) -> np.ndarray:
    """(H, W, 3) uint8 picture of the demo input's true correspondence (u, v, panel as colour), rendered with the
    camera ``garmentsim.render.photo`` frames it with."""
    from garmentsim.render import Scene, render_correspondence
    from garmentsim.render.photo import default_camera

    cam = default_camera(garment, drape.body_vertices, res=IMAGE_RES)
    corr = render_correspondence(Scene.from_drapes([drape], _warp_device(device)), cam)
    uv = torch.from_numpy(np.asarray(corr.uv, np.float32))
    _, _, lut = panel_layout(garment).tensors("cpu")
    panel = torch.where(torch.from_numpy(np.asarray(corr.coverage) >= 0.5), panel_of_uv(uv, lut), -1)
    return uv_picture(uv[None], panel[None])[0]


def _read_correspondence(predictor, reading, size) -> np.ndarray:
    """(H, W, 3) uint8 picture of what a dense predictor read, over the whole input image."""
    d = pixel_correspondences(reading.correspondence, predictor.lo, predictor.hi, region=(0, 0, size[1], size[0]))
    return uv_picture(d["uv"], d["panel"])[0]


def _warp_device(device: str) -> str:
    return "cuda:0" if device.startswith("cuda") else "cpu"


def write_sheet(results: list[dict], out: Path, *, force: bool = False) -> tuple[Path, Path]:
    """One PNG sheet and one index.html page of every garment's rows."""
    from garmentsim.viz import save_image

    rows = [r for res in results for r in res["rows"]]
    w = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, w - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    sheet = save_image(np.concatenate(rows, 0), out / "sheet.png", force=force)
    page = check_output(out / "index.html", force)
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>deepiron demo</title>",
             "<style>body{font-family:sans-serif;margin:24px}img{max-width:100%;border:1px solid #ddd}"
             "td,th{padding:2px 10px;text-align:left}</style></head><body>",
             "<h1>deepiron demo: one image in, a textured sewing pattern and re-posed garments out</h1>",
             f"<p><img src='{sheet.name}'></p>"]
    for res in results:
        g = res["garment"]
        parts.append(f"<h2>{html.escape(g)}</h2><p>pose: {html.escape(str(res['pose']))}; texture: "
                     f"{html.escape(str(res['texture']))}; {res['seconds']} s</p>")
        if res["ssim"]:
            parts.append("<table><tr><th>prediction</th><th>SSIM vs true atlas</th></tr>" + "".join(
                f"<tr><td>{html.escape(k)}</td><td>{v:.3f}</td></tr>" for k, v in res["ssim"].items()) + "</table>")
        parts.append("<ul>" + "".join(f"<li><a href='{Path(p).relative_to(out).as_posix()}'>{html.escape(k)}</a></li>"
                                      for k, p in res["files"].items()) + "</ul>")
    parts.append("<p>Scores and their protocol: docs/results.md. Made by <code>deepiron demo</code>.</p></body></html>")
    atomic_write_text(page, "\n".join(parts))
    return sheet, page


def demo_steps(garments, *, user_image: bool = False) -> int:
    """The demo's step count: per garment, drape and render the input (not for a user's image), one step per
    shipped method, fill the pattern, one re-drape per new pose, the orbit."""
    return sum((0 if user_image else 2) + len(shipped_methods(g)) + 1 + len(NEW_POSES) + 1 for g in garments)


def run_demo(out: str | Path = "deepiron_demo", *, garments=GARMENTS, pose=None, texture=None, image=None,
             mask=None, device: str = "cpu", force: bool = False, quiet: bool = False) -> list[dict]:
    """Run the demo (see the module docstring); returns each garment's summary. ``quiet`` keeps the output to the
    final lines (no bar, no stage announcements)."""
    with quieted(quiet):
        return _run_demo(out, garments=garments, pose=pose, texture=texture, image=image, mask=mask, device=device,
                         force=force)


def _run_demo(out, *, garments, pose, texture, image, mask, device, force) -> list[dict]:
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not force:
        check_output(out / "index.html", force)  # one clear line: the folder holds an earlier demo
    out.mkdir(parents=True, exist_ok=True)
    img = msk = None
    if image is not None:
        img = _read_image(image, "image")
        msk = _read_image(mask, "mask") if mask else None
        if msk is None and img.ndim == 3 and img.shape[2] == 4:
            msk = img[..., 3] > 127
        img = img[..., :3]
    # per garment: drape and render the input (not for a user's image), one step per shipped method, fill the
    # pattern, one re-drape per new pose, the orbit
    total = demo_steps(garments, user_image=img is not None)
    bar = progress_bar(total, desc="deepiron demo", unit="step")
    done = {"n": 0}

    def step(msg):  # a step starts, so the one before it is done: the bar counts finished steps
        if done["n"]:
            bar.update(1)
        done["n"] += 1
        bar.set_postfix_str(msg)

    results = [run_garment(g, out, pose=pose, texture=texture, image=img, mask=msk, device=device, force=force,
                           progress=step) for g in garments]
    bar.update(1)  # the last step
    bar.close()
    if done["n"] != total:  # a bar that ends at 17 of 16 is a bug of demo_steps
        raise AssertionError(f"the demo ran {done['n']} steps, its bar counted {total}")
    sheet, page = write_sheet(results, out, force=force)
    for r in results:
        scores = ("SSIM " + ", ".join(f"{k} {v:.3f}" for k, v in r["ssim"].items())) if r["ssim"] else \
            "no true atlas to score against"
        print(f"{r['garment']}: {r['pose']}, {r['texture']}: {scores} ({r['seconds']} s)")
    print(f"{page}  (sheet: {sheet})")
    return results


def add_subcommands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="image -> unwarped texture -> filled sewing pattern -> re-posed garments",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="example: deepiron demo --garment tshirt --out my_demo")
    p.add_argument("--garment", default=None, help="tshirt or pants (default: both)")
    p.add_argument("--pose", default=None, help="pose name or JSON of the input (default: a sampled test pose)")
    p.add_argument("--texture", default=None, help="atlas texture PNG to dress the input with (default: held out)")
    p.add_argument("--image", default=None, help="unwarp your own image (RGBA, or RGB with --mask) instead")
    p.add_argument("--mask", default=None, help="garment mask of --image")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--out", default="deepiron_demo", help="output folder (default ./deepiron_demo)")
    p.add_argument("--force", action="store_true", help="overwrite outputs of an earlier demo")
    p.add_argument("--quiet", action="store_true", help="print only the final lines (scores and the page's path)")
    p.set_defaults(func=lambda a: run_demo(a.out, garments=(a.garment,) if a.garment else GARMENTS, pose=a.pose,
                                           texture=a.texture, image=a.image, mask=a.mask, device=a.device,
                                           force=a.force, quiet=a.quiet))
