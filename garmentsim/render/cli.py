"""``deepiron render``, ``deepiron export`` and ``deepiron dataset generate | show``."""

from __future__ import annotations

import argparse

from ..errors import SimulationError

TEXTURES = ("checks", "stripes", "photo")


def texture_image(name: str, atlas, res: int = 1024):
    from PIL import Image

    from . import textures

    if name == "checks":
        return textures.checkerboard(atlas, res)
    if name == "stripes":
        return textures.stripes(atlas, res)
    if name == "photo":
        return textures.photo_print(atlas, res)
    try:
        import numpy as np

        return np.asarray(Image.open(name).convert("RGB"))
    except (OSError, ValueError):
        raise SimulationError(f"texture '{name}': neither {', '.join(TEXTURES)} nor a readable image file") from None


def _atlas_of(drape):
    import patterns

    return patterns.Atlas(patterns.load(drape.meta.get("garment", "tshirt")))


def add_subcommands(sub: argparse._SubParsersAction) -> None:
    from ..cloth.drape import DEFAULT_RESOLUTION

    r = sub.add_parser("render", help="ray-cast a drape: correspondence maps and a textured image")
    r.add_argument("drape", help="drape .npz")
    r.add_argument("--out", required=True, help="output PNG (uv | mask | shading | textured)")
    r.add_argument("--texture", default="checks", help=f"{', '.join(TEXTURES)} or an atlas image file")
    r.add_argument("--res", type=int, default=512)
    r.add_argument("--azimuth", type=float, default=0.0)
    r.add_argument("--device", default="cpu")
    r.add_argument("--force", action="store_true")
    r.set_defaults(func=_render)

    e = sub.add_parser("export", help="export a drape as textured OBJ+MTL+PNG or GLB")
    e.add_argument("drape")
    e.add_argument("--out", required=True, help=".obj or .glb")
    e.add_argument("--texture", default="checks")
    e.add_argument("--with-body", action="store_true")
    e.add_argument("--force", action="store_true")
    e.set_defaults(func=_export)

    d = sub.add_parser("dataset", help="correspondence datasets: generate, show")
    ds = d.add_subparsers(dest="dataset_cmd", required=True)
    g = ds.add_parser("generate", help="simulate poses and render correspondences (resumable)")
    g.add_argument("--garment", default="tshirt")
    g.add_argument("--poses", type=int, required=True)
    g.add_argument("--views", type=int, default=2,
                   help="cameras a pose, spread around the body, each within 35 deg of its sector's centre (2: front "
                        "and back only; 4: the sides too, as the test protocol's views)")
    g.add_argument("--res", type=int, default=256)
    g.add_argument("--out", required=True)
    g.add_argument("--device", default="cpu")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--shard", default="0/1", help="i/N: this job's share of the poses")
    g.add_argument("--resolution", type=float, default=DEFAULT_RESOLUTION,
                   help=f"garment mesh edge length [m] (default {DEFAULT_RESOLUTION})")
    g.add_argument("--start", type=int, default=0, help="first pose id (default 0)")
    g.add_argument("--splits", default=None, help="comma-separated splits to simulate (e.g. train,val); default all")
    g.add_argument("--batch", type=int, default=None,
                   help="poses simulated together in one batched solver (default: 16 on a GPU, 1 on the CPU)")
    g.add_argument("--dress", choices=("shared", "per_pose"), default=None,
                   help="one dress at rest for every pose (shared, the default for a new dataset) or one per pose; a "
                        "resumed dataset keeps its own")
    g.add_argument("--refine-from", type=float, default=None, metavar="M",
                   help="coarse-to-fine drapes: dress and pose on a mesh of this edge length [m], settle the "
                        "--resolution mesh from it (deepiron simulate --refine-from); kept in the folder's meta.json")
    g.add_argument("--material-jitter", action="store_true",
                   help="each pose drapes its own variation of the garment's fabric (stiffness x [0.4, 2.5], "
                        "density x [0.7, 1.3], friction x [0.5, 1.5]); kept in the folder's meta.json")
    g.add_argument("--ray", action="store_true", help="one Ray task per pose shard (pip install '.[cluster]')")
    g.add_argument("--address", default=None, help="Ray cluster address with --ray ('auto': a running cluster)")
    g.add_argument("--jobs", type=int, default=None, help="shards with --ray (default: the cluster's CPUs)")
    g.add_argument("--gpus-per-job", type=float, default=0.0, help="GPUs per Ray task (then device cuda:0 in it)")
    g.set_defaults(func=_generate)
    s = ds.add_parser("show", help="grid of samples textured with a checkerboard")
    s.add_argument("path")
    s.add_argument("--n", type=int, default=16)
    s.add_argument("--split", default=None)
    s.add_argument("--out", required=True)
    s.add_argument("--force", action="store_true")
    s.set_defaults(func=_show)


def _render(args) -> None:
    import numpy as np

    from patterns.io_utils import check_output

    from ..camera import frame_legs, frame_torso
    from ..cloth import Drape
    from ..cloth.cli import _device
    from ..viz import save_image
    from . import Scene, render_correspondence, render_textured

    out = check_output(args.out, args.force)
    drape = Drape.load(args.drape)
    from ..body import Body

    body = Body.default()
    frame = frame_legs if drape.meta.get("garment") == "pants" else frame_torso
    cam = frame(body, drape.body_vertices, azimuth=args.azimuth, width=args.res, height=args.res)
    corr = render_correspondence(Scene.from_drapes([drape], _device(args.device)), cam)
    tex = render_textured(corr, texture_image(args.texture, _atlas_of(drape)))
    save_image(np.concatenate(correspondence_panels(corr) + [tex], axis=1), out)
    print(f"wrote {out}: uv, mask, shading, textured ({args.texture})")


def correspondence_panels(corr) -> list:
    """uv as color, garment/body mask, shading: three (H, W, 3) uint8 pictures."""
    import numpy as np

    h, w = corr.coverage.shape
    uv = np.zeros((h, w, 3), np.uint8)
    ok = ~np.isnan(corr.uv[..., 0])
    uv[ok, 0] = (corr.uv[ok, 0] * 255).astype(np.uint8)
    uv[ok, 1] = (corr.uv[ok, 1] * 255).astype(np.uint8)
    uv[ok, 2] = 80
    mask = np.zeros((h, w, 3), np.uint8)
    mask[corr.body_mask] = (70, 110, 200)
    mask[corr.garment_mask] = (240, 240, 240)
    sh = (np.clip(corr.shading, 0, 1) * 255).astype(np.uint8)
    return [uv, mask, sh]


def _export(args) -> None:
    from ..cloth import Drape
    from .export import export

    drape = Drape.load(args.drape)
    outs = export(drape, args.out, texture=texture_image(args.texture, _atlas_of(drape)), with_body=args.with_body,
                  force=args.force)
    print("wrote " + ", ".join(map(str, outs)))


def _generate(args) -> None:
    import patterns
    from patterns.mesh import check_resolution

    from ..cloth.cli import _device
    from ..cloth.drape import DEFAULT_RESOLUTION, SimConfig, check_refine_from
    from .dataset import check_settings, generate

    try:
        i, n = (int(x) for x in args.shard.split("/"))
    except ValueError:
        raise SimulationError(f"--shard must look like i/N, got '{args.shard}'") from None
    # every setting is checked before a folder is made, a Ray cluster started or a body built
    if args.poses < 1:
        raise SimulationError(f"--poses must be at least 1, got {args.poses}")
    splits = tuple(args.splits.split(",")) if args.splits else None
    check_settings(poses=args.poses, views=args.views, res=args.res, start=args.start, shard=(i, n), splits=splits,
                   dress=args.dress, batch_size=args.batch)
    check_resolution(patterns.load(args.garment), args.resolution, default=DEFAULT_RESOLUTION)
    if args.ray and args.jobs is not None and args.jobs < 1:
        raise SimulationError(f"--jobs must be at least 1, got {args.jobs}")
    check_refine_from(args.refine_from, "--refine-from")
    sim = SimConfig(refine_from=args.refine_from) if args.refine_from is not None else None
    device = _device(args.device)
    if args.ray:
        if (i, n) != (0, 1):
            raise SimulationError("--ray makes its own shards: leave --shard out")
        from .distributed import generate_ray

        print(generate_ray(args.garment, args.out, poses=args.poses, jobs=args.jobs, address=args.address,
                           gpus_per_job=args.gpus_per_job, views=args.views, res=args.res, device=device,
                           seed=args.seed, resolution=args.resolution, splits=splits, start=args.start,
                           batch_size=args.batch, dress=args.dress, sim_config=sim,
                           material_jitter=args.material_jitter))
        return
    summary = generate(args.garment, args.out, poses=args.poses, views=args.views, res=args.res, device=device,
                       seed=args.seed, shard=(i, n), resolution=args.resolution, progress=True, splits=splits,
                       start=args.start, batch_size=args.batch, dress=args.dress, sim_config=sim,
                       material_jitter=args.material_jitter)
    print(summary)


def _show(args) -> None:
    import numpy as np

    from patterns import Atlas, load

    from ..viz import grid, save_image
    from . import render_textured
    from .dataset import CorrespondenceDataset
    from .textures import checkerboard

    ds = CorrespondenceDataset(args.path, args.split)
    if len(ds) == 0:
        raise SimulationError(f"folder {args.path}: no samples{' in split ' + args.split if args.split else ''}")
    tex = checkerboard(Atlas(load(ds.meta["garment"])), 1024)
    idx = np.linspace(0, len(ds) - 1, min(args.n, len(ds))).astype(int)
    ims, labels = [], []
    for i in idx:
        corr, row = ds[i]
        ims.append(render_textured(corr, tex))
        labels.append(f"{row['id']} {row['split']}")
    print(f"wrote {save_image(grid(ims, int(np.ceil(np.sqrt(len(ims)))), labels), args.out, force=args.force)}")
