"""``deepiron testset build``, ``deepiron gapbank build``, ``deepiron eval``, ``deepiron train`` and
``deepiron unwarp``."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

import patterns
from patterns.io_utils import atomic_write, check_output

from .errors import UnwarpError
from .eval import ALL_ROWS, ROWS


def add_subcommands(sub: argparse._SubParsersAction) -> None:
    t = sub.add_parser("testset", help="test sets of the evaluation protocol (reference drapes with a reality gap)")
    ts = t.add_subparsers(dest="testset_cmd", required=True)
    b = ts.add_parser("build", help="simulate the reference drapes and test views of the test poses (resumable)")
    b.add_argument("--garment", default="tshirt")
    b.add_argument("--poses", type=int, default=24)
    b.add_argument("--res", type=int, default=256)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--out", required=True)
    b.set_defaults(func=_build)

    g = sub.add_parser("gapbank", help="the hybrid's own drapes of a training set's known poses (real reality gaps)")
    gs = g.add_subparsers(dest="gapbank_cmd", required=True)
    gb = gs.add_parser("build", help="simulate the own drape of every training pose's known pose, per view (resumable)")
    gb.add_argument("--data", required=True, help="dataset folder (`deepiron dataset generate`)")
    gb.add_argument("--out", required=True)
    gb.add_argument("--splits", default="train,val")
    gb.add_argument("--res", type=int, default=None, help="texel grid (default 128)")
    gb.add_argument("--resolution", type=float, default=None, help="own drapes' mesh edge [m] (pipeline default)")
    gb.add_argument("--poses", type=int, default=None, help="stop after this many new poses")
    gb.add_argument("--seed", type=int, default=0)
    gb.add_argument("--device", default="cpu", help="Warp device")
    gb.add_argument("--batch", type=int, default=None, help="poses simulated together (default 16 on a GPU, 1 CPU)")
    gb.set_defaults(func=_gapbank)

    pm = sub.add_parser("posemaps", help="known-pose maps of a training set's views (the dense method's pose input)")
    ps = pm.add_subparsers(dest="posemaps_cmd", required=True)
    pb = ps.add_parser("build", help="drape every training pose's known pose and render its maps per view "
                                     "(resumable)")
    pb.add_argument("--data", required=True, help="dataset folder (`deepiron dataset generate`)")
    pb.add_argument("--out", required=True)
    pb.add_argument("--splits", default="train,val")
    pb.add_argument("--resolution", type=float, default=None, help="own drapes' mesh edge [m] (pipeline default)")
    pb.add_argument("--poses", type=int, default=None, help="stop after this many new poses")
    pb.add_argument("--seed", type=int, default=0)
    pb.add_argument("--device", default="cpu", help="Warp device")
    pb.add_argument("--batch", type=int, default=None, help="poses simulated together (default 16 on a GPU, 1 CPU)")
    pb.set_defaults(func=_posemaps)

    e = sub.add_parser("eval", help="score texture predictors on a test set (JSON, markdown table, figure grid)")
    e.add_argument("--garment", default="tshirt")
    e.add_argument("--testset", default=None,
                   help="folder made by `deepiron testset build` (default data/test_<garment>)")
    e.add_argument("--method", default="mean,projection,oracle",
                   help="comma list of mean, projection, oracle, unwarper, unet, hybrid, or NAME=CHECKPOINT.pt "
                        "(NAME=CHECKPOINT.pt:cm colour-matches its atlases)")
    e.add_argument("--n", type=int, default=None, help="pairs per row (default: all, textures-per-pose x poses)")
    e.add_argument("--textures-per-pose", type=int, default=21)
    e.add_argument("--textures", default=None, help="photo folder: adds the photo-print row (its test photos)")
    e.add_argument("--res", type=int, default=256, help="atlas resolution of the scores")
    e.add_argument("--rows", default=",".join(ROWS),
                   help=f"comma list of {', '.join(ALL_ROWS)} (photo needs --textures)")
    e.add_argument("--out", required=True)
    e.add_argument("--figure-n", type=int, default=6)
    e.add_argument("--device", default="cpu")
    e.add_argument("--force", action="store_true")
    e.set_defaults(func=_eval)

    tr = sub.add_parser("train", help="train the Texture Unwarper in stages (or an ablation); resumable")
    from .train import add_arguments

    add_arguments(tr)
    tr.set_defaults(func=_train)

    u = sub.add_parser("unwarp", help="one image of a person wearing the garment -> the garment's atlas texture")
    u.add_argument("image")
    u.add_argument("--garment", default="tshirt")
    u.add_argument("--mask", default=None,
                   help="garment mask image (default: the image's alpha; dense: else read from the image)")
    u.add_argument("--pose", default=None, help="the image's pose: a name or pose JSON (hybrid, projection)")
    u.add_argument("--camera", default=None,
                   help="camera JSON (hybrid, projection; default: the framing garmentsim.render.photo uses)")
    u.add_argument("--method", default=None,
                   help="dense | dense-fill | hybrid | unwarper | unet | projection | mean (default: the method of "
                        "--weights, else the garment's first shipped method: dense; hybrid and unwarper ship no "
                        "weights)")
    u.add_argument("--pattern", default=None, metavar="DIR",
                   help="also write the sewing pattern filled with the atlas (panel PNGs, sheet PNG + SVG, JSON)")
    u.add_argument("--dpi", type=float, default=None, help="print scale of --pattern (default: the atlas's)")
    u.add_argument("--weights", default=None, help="a checkpoint instead of the shipped weights")
    u.add_argument("--read", default=None, metavar="DIR",
                   help="dense: also write what was read (uv.png, coverage.png, confidence.png, splat.png, framed.png, "
                        "prior.png: the U-Net atlas the completion took)")
    u.add_argument("--device", default="cpu")
    u.add_argument("--out", required=True)
    u.add_argument("--force", action="store_true")
    u.set_defaults(func=_unwarp)


def _build(a) -> None:
    from .protocol import build_testset

    out = build_testset(a.garment, a.out, n_poses=a.poses, seed=a.seed, res=a.res)
    from .protocol import read_cases

    print(f"{out}: {len(read_cases(out))} test poses")


def _gapbank(a) -> None:
    from .gapbank import GAP_RES, build_gapbank, read_index

    out = build_gapbank(a.data, a.out, splits=tuple(x.strip() for x in a.splits.split(",") if x.strip()),
                        res=a.res or GAP_RES, resolution=a.resolution, seed=a.seed, device=a.device,
                        batch_size=a.batch, limit=a.poses)
    print(f"{out}: {len(read_index(out))} poses")


def _posemaps(a) -> None:
    from .gapbank import read_index
    from .posemaps import build_posemaps

    out = build_posemaps(a.data, a.out, splits=tuple(x.strip() for x in a.splits.split(",") if x.strip()),
                         resolution=a.resolution, seed=a.seed, device=a.device, batch_size=a.batch, limit=a.poses)
    print(f"{out}: {len(read_index(out))} poses")


def make_methods(spec: str, garment: str, res: int, cache_dir, device: str = "cpu"):
    from .baselines import MeanTexture, ProjectionBaseline
    from .predict import LearnedPredictor, dense_method, shipped_weights
    from .train import load_checkpoint

    out = []
    for item in [s.strip() for s in spec.split(",") if s.strip()]:
        name, _, path = item.partition("=")
        if path:
            path, _, opt = path.partition(":")  # NAME=FILE.pt:cm -> colour-matched
            if opt not in ("", "cm"):
                raise UnwarpError(f"method '{item}': the only option after ':' is 'cm' (colour match)")
            if load_checkpoint(path).get("kind") == "DenseUnwarper":
                if opt:
                    raise UnwarpError(f"method '{item}': a dense file takes no ':cm'")
                p = dense_method(path, name, device=device, cache_dir=cache_dir)
            else:
                p = LearnedPredictor(path, device=device, name=name, color_match=opt == "cm")
            if p.garment != garment:
                raise UnwarpError(f"file {path}: weights of garment '{p.garment}', evaluating '{garment}'")
            out.append(p)
        elif name == "mean":
            out.append(MeanTexture(garment, res))
        elif name == "projection":
            out.append(ProjectionBaseline(garment, res, cache_dir=cache_dir))
        elif name == "oracle":
            out.append("oracle")
        elif name.split("-")[0] == "dense":
            out.append(dense_method(shipped_weights(garment, "dense"), name, device=device,
                                    cache_dir=cache_dir))
        elif name in ("unwarper", "unet", "hybrid"):
            out.append(LearnedPredictor(shipped_weights(garment, name), device=device, name=name,
                                        unwarper_only=name == "unwarper"))
        else:
            raise UnwarpError(f"unknown method '{name}' (mean, projection, oracle, dense, unwarper, unet, hybrid, "
                              "NAME=FILE.pt; dense and a dense file's NAME take options -fill (no completion "
                              "network), -learned (no explicit copy), -nopose (no pose prior), -ref (the U-Net's "
                              "colours), -detailS (the copy's detail scale, texels; -detail0: the plain copy) and "
                              "-maskS (trust a given mask the reading covers less than S of))")

    installed = patterns.load(garment).content_hash()
    for m in out:
        if getattr(m, "pattern_hash", None) not in (None, installed):
            print(f"note: {m.name} was trained on another draft of the {garment} pattern (pattern hash "
                  f"{m.pattern_hash}, installed {installed}): its atlas is that draft's", file=sys.stderr)
    return out


def _eval(a) -> None:
    from .eval import Evaluator, figure, markdown_table, novel_pose_figure, save_results
    from .textures import PhotoBank

    patterns.check_garment(a.garment)
    out = Path(a.out)
    for f in (out / f"{a.garment}_results.json", out / f"{a.garment}_results.md", out / f"{a.garment}_figure.png",
              out / f"{a.garment}_novel_pose.png"):
        check_output(f, a.force)
    a.testset = a.testset or f"data/test_{a.garment}"
    if not Path(a.testset).is_dir():
        raise UnwarpError(f"folder {a.testset}: no test set; make one with `deepiron testset build --garment "
                          f"{a.garment} --out {a.testset}`")
    photos = PhotoBank(a.textures) if a.textures else None
    ev = Evaluator(a.testset, res=a.res, textures_per_pose=a.textures_per_pose, photos=photos,
                   rows=tuple(r.strip() for r in a.rows.split(",") if r.strip()))
    if ev.garment != a.garment:
        raise UnwarpError(f"test set {a.testset} is for garment '{ev.garment}', not '{a.garment}'")
    methods = make_methods(a.method, a.garment, a.res, Path(a.testset) / "method_cache", a.device)
    results, kept = {}, {}
    for m in methods:
        name = m if isinstance(m, str) else m.name
        summary, _, k = ev.run(m, limit=a.n, keep=a.figure_n)
        results[name] = summary
        kept[name] = k
        for row, s in summary.items():
            print(f"{name:>12} {row:>16}: SSIM all {s['ssim_all']:.3f} vis {s['ssim_visible']:.3f} occ "
                  f"{s['ssim_occluded']:.3f} | novel-pose SSIM {s['ssim_novel']:.3f} ({s['n']} pairs)")
    command = "deepiron " + " ".join(shlex.quote(x) for x in sys.argv[1:])
    files = save_results(results, out, a.garment, command, force=a.force)
    rows = list(next(iter(kept.values())))
    figs = []
    for row in rows:
        fk = {m: kept[m][row] for m in kept}
        tag = row.replace(" ", "-")
        figs.append(figure(ev, fk, out / (f"{a.garment}_figure.png" if row == rows[0] else
                                          f"{a.garment}_figure_{tag}.png"), force=a.force))
    figs.append(novel_pose_figure(ev, {m: kept[m][rows[0]] for m in kept}, out / f"{a.garment}_novel_pose.png",
                                  force=a.force))
    print(markdown_table(results, a.garment))
    print(f"wrote {files['json']}, {files['markdown']}, " + ", ".join(map(str, figs)))


def _train(a) -> None:
    from .train import run_from_args

    run_from_args(a)


def _open_image(path, what: str):
    """The PIL image of ``path``, its size checked against :func:`unwarp.baselines.check_image_size` before any
    pixel is decoded."""
    from PIL import Image, UnidentifiedImageError

    from .baselines import check_image_size

    p = Path(path)
    if not p.is_file():
        raise UnwarpError(f"file {p}: no such {what}")
    bomb = Image.MAX_IMAGE_PIXELS
    Image.MAX_IMAGE_PIXELS = None  # deepiron's own limit, below, with one line instead of PIL's warning or error
    try:
        im = Image.open(p)
    except (UnidentifiedImageError, OSError) as e:
        raise UnwarpError(f"file {p}: unreadable {what} ({e})") from None
    finally:
        Image.MAX_IMAGE_PIXELS = bomb
    check_image_size(*im.size, what=f"file {p}: the {what}")
    return im


def _pixels(im, size: tuple[int, int], what: str) -> np.ndarray:
    """The pixels of an opened image at ``size`` (w, h), downscaled as they are decoded (area filter; a JPEG's
    decoder skips to about that size first): RGB or RGBA for an image, grey for a mask."""
    from PIL import Image

    if im.size != tuple(size):
        im.draft(im.mode, size)
    try:
        im.load()
    except OSError as e:
        raise UnwarpError(f"file {im.filename}: unreadable {what} ({e})") from None
    if what == "mask":
        bands = [im.convert("L")]
    else:
        im = im.convert("RGBA" if im.mode in ("RGBA", "LA", "P", "PA") else "RGB")
        bands = list(im.split())  # each band on its own: PIL would premultiply the colours by the alpha
    if bands[0].size != tuple(size):
        bands = [b.resize(size, Image.Resampling.BOX) for b in bands]
    out = np.stack([np.asarray(b) for b in bands], -1)
    return out[..., 0] if what == "mask" else out


def _read_image(path, what: str) -> np.ndarray:
    """The pixels of an image or mask file (``deepiron demo --image``), its size checked and at most the working
    size (:func:`unwarp.baselines.working_size`)."""
    from .baselines import working_size

    im = _open_image(path, what)
    return _pixels(im, working_size(*im.size), what)


def _write_reading(rd, folder: Path, force: bool) -> None:
    """The intermediates of a dense prediction as PNGs in ``folder``."""
    from PIL import Image

    folder.mkdir(parents=True, exist_ok=True)
    c = rd.correspondence
    u8 = lambda x: (np.clip(x, 0, 1) * 255 + 0.5).astype(np.uint8)  # noqa: E731
    w = rd.weight / max(float(rd.weight.max()), 1e-6)
    pics = {"uv": rd.uv_picture(), "coverage": u8(c.coverage[0].cpu().numpy()),
            "confidence": u8(c.confidence[0].cpu().numpy() * (c.panel[0] >= 0).cpu().numpy()), "splat": rd.splat,
            "splat_weight": u8(np.sqrt(w)), "framed": rd.framed}
    if rd.prior is not None:  # the completion's prior atlas (the U-Net's guess)
        pics["prior"] = rd.prior
    for name, im in pics.items():
        p = check_output(folder / f"{name}.png", force)
        atomic_write(p, lambda tmp, im=im: Image.fromarray(im).save(tmp, format="PNG"))
    print(f"{folder}: what was read ({', '.join(f'{k}.png' for k in pics)}; framed by the {rd.mask_from})")


def _unwarp(a) -> None:
    from PIL import Image

    from .baselines import working_size
    from .predict import load, resolve_method

    # every argument is checked before a pixel is decoded or a network built
    method = resolve_method(a.garment, a.method, a.weights)
    if method == "projection" and not a.pose:
        raise UnwarpError("method 'projection' needs the image's pose (--pose NAME or a pose JSON)")
    if a.read and not method.startswith("dense"):
        raise UnwarpError(f"--read: method '{method}' reads no correspondences (use --method dense)")
    pose = cam = None
    if a.pose:
        from garmentsim.body.pose import as_pose

        pose = as_pose(a.pose)
    im = _open_image(a.image, "image")
    mk = _open_image(a.mask, "mask") if a.mask else None
    if mk is not None and mk.size != im.size:
        raise UnwarpError(f"file {a.mask}: the mask is {mk.size[0]}x{mk.size[1]} pixels but the image {a.image} is "
                          f"{im.size[0]}x{im.size[1]}")
    size = working_size(*im.size)
    if a.camera:

        from garmentsim.camera import Camera

        try:
            cam = Camera.from_dict(json.loads(Path(a.camera).read_text()))
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
            raise UnwarpError(f"file {a.camera}: not a camera JSON ({e})") from None
        if (cam.width, cam.height) != im.size:
            raise UnwarpError(f"file {a.camera}: the camera is {cam.width}x{cam.height} pixels but the image "
                              f"{a.image} is {im.size[0]}x{im.size[1]}")
        cam = replace(cam, width=size[0], height=size[1])
    out = check_output(a.out, a.force)
    if a.pattern:
        from patterns.fill import write_filled_pattern  # noqa: F401 (fail on a missing dependency before the work)
    if size != im.size:
        print(f"note: {a.image} is {im.size[0]}x{im.size[1]} pixels: unwarped at {size[0]}x{size[1]}",
              file=sys.stderr)
    img = _pixels(im, size, "image")
    mask = _pixels(mk, size, "mask") if mk is not None else None
    pred = load(a.garment, method, device=a.device, weights=a.weights)
    # without a pose the hybrid falls back to its Texture Unwarper (its warning: one line, unwarp.cli): named so
    used = "unwarper" if getattr(pred, "kind", None) == "HybridUnwarper" and pose is None else pred.name
    if hasattr(pred, "read"):
        rd = pred.read(img, mask=mask, pose=pose, camera=cam)
        atlas = rd.atlas
        if a.read:
            _write_reading(rd, Path(a.read), a.force)
    else:
        atlas = pred.predict(img, mask=mask, pose=pose, camera=cam)
    atomic_write(out, lambda tmp: Image.fromarray(atlas).save(tmp))
    print(f"{out}: {atlas.shape[1]}x{atlas.shape[0]} atlas of the {a.garment} ({used})")
    if a.pattern:
        from . import fill_pattern

        f = fill_pattern(a.garment, atlas, a.pattern, dpi=a.dpi, force=a.force)
        print(f"{f.svg.parent}: filled sewing pattern ({len(f.panels)} panels, {f.sheet.name}, {f.svg.name})")
