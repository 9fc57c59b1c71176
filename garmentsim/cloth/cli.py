"""``deepiron simulate``, ``deepiron grade`` and ``deepiron preview``."""

from __future__ import annotations

import argparse

from ..errors import SimulationError


def add_subcommands(sub: argparse._SubParsersAction) -> None:
    from ..body.cli import add_body_arguments
    from .drape import DEFAULT_RESOLUTION

    p = sub.add_parser("simulate", help="dress a garment on the body, pose it, settle (Warp cloth simulation)")
    p.add_argument("garment", help="tshirt, pants or a GarmentCode specification JSON")
    p.add_argument("--pose", default="walk", help="named pose or pose JSON (default walk; a-pose stays at rest)")
    p.add_argument("--out", required=True, help="output drape .npz")
    p.add_argument("--preview", default=None, help="also write a front/back/side PNG")
    p.add_argument("--resolution", type=float, default=DEFAULT_RESOLUTION,
                   help=f"mesh edge length [m] (default {DEFAULT_RESOLUTION})")
    p.add_argument("--material", default=None, help="cotton_jersey or denim (default by garment)")
    p.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--method", default="auto", choices=["auto", "gauss-seidel", "jacobi"],
                   help="constraint solver (default auto: Gauss-Seidel on the CPU, Jacobi on CUDA)")
    p.add_argument("--iterations", type=int, default=None,
                   help="constraint sweeps per substep in every phase (default by method and mesh; given, the pose "
                   "phase's smaller steps on meshes finer than 2 cm are off)")
    p.add_argument("--refine-from", type=float, default=None, metavar="M",
                   help="coarse-to-fine: dress and pose on a mesh of this edge length [m] (e.g. 0.02), then settle "
                        "the --resolution mesh from it in the pose (a 1 cm drape in about a quarter of the time; "
                        "where that drape fails a gate, the fine protocol makes it)")
    p.add_argument("--grade-from", default=None, metavar="BODY_YAML",
                   help="grade the garment from the body it was drafted for onto this body first: a GarmentCode body "
                        "file (GarmentCode's own garments: its assets/bodies/mean_all.yaml)")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    add_body_arguments(p)
    p.set_defaults(func=_simulate)

    g = sub.add_parser("grade", help="grade a pattern from the body it was drafted for onto this body; write the "
                                     "graded GarmentCode specification JSON")
    g.add_argument("garment", help="tshirt, pants or a GarmentCode specification JSON")
    g.add_argument("--from", dest="grade_from", required=True, metavar="BODY_YAML",
                   help="the body it was drafted for: a GarmentCode body file (GarmentCode's own garments: its "
                        "assets/bodies/mean_all.yaml)")
    g.add_argument("--out", required=True, help="output *_specification.json")
    g.add_argument("--force", action="store_true", help="overwrite an existing output")
    add_body_arguments(g)
    g.set_defaults(func=_grade)

    v = sub.add_parser("preview", help="show a drape: pyvista window, or --out PNG offscreen")
    v.add_argument("drape", help="drape .npz from deepiron simulate")
    v.add_argument("--out", default=None, help="write a PNG instead of opening a window")
    v.add_argument("--views", default="front,back,side")
    v.add_argument("--force", action="store_true")
    v.set_defaults(func=_preview)


def _device(name: str) -> str:
    import warp as wp

    name = "cuda:0" if name == "cuda" else name
    try:
        wp.get_device(name)
    except (RuntimeError, ValueError):
        raise SimulationError(f"device '{name}' is not available (devices: "
                              f"{', '.join(str(d) for d in wp.get_devices())})") from None
    return name


def drape_image(drape, views=("front", "back", "side"), size=(380, 560)):
    from ..viz import BODY_COLOR, render_views

    garment_z = drape.vertices[:, 2]
    target = (0.0, float(drape.vertices[:, 1].mean()), float(0.5 * (garment_z.min() + garment_z.max())))
    dist = 1.9 * float(max(garment_z.max() - garment_z.min(), 0.6)) + 0.8
    return render_views([dict(vertices=drape.body_vertices, faces=drape.body_faces, color=BODY_COLOR),
                         dict(vertices=drape.vertices, faces=drape.faces, scalars=drape.vertex_panel.astype(float),
                              cmap="tab10", clim=(0, 9))],
                        views=views, size=size, target=target, distance=dist,
                        titles=[f"{drape.meta.get('garment', '')} {drape.pose.name} ({v})" for v in views])


def _simulate(args) -> None:
    from patterns.io_utils import check_output

    from ..body.cli import body_from_args
    from ..viz import save_image
    from .drape import SimConfig, check_jobs, check_refine_from, simulate

    if args.iterations is not None and args.iterations < 1:
        raise SimulationError(f"--iterations must be at least 1, got {args.iterations}")
    check_refine_from(args.refine_from, "--refine-from")
    # every argument is checked before the body is built and the garment meshed (minutes for a new body)
    job = check_jobs([dict(garment=args.garment, pose=args.pose, material=args.material)], args.resolution)[0]
    device = _device(args.device)
    source = _body_file(args.grade_from) if args.grade_from else None
    out = check_output(args.out, args.force)
    prev = check_output(args.preview, args.force) if args.preview else None
    body = body_from_args(args)
    garment = job["garment"]
    if source is not None:
        from .fit import grade_to_body

        garment = grade_to_body(garment, body, source)
    drape = simulate(garment, body, args.pose, resolution=args.resolution, material=args.material, device=device,
                     seed=args.seed, progress=True, config=SimConfig(method=args.method, iterations=args.iterations,
                                                     refine_from=args.refine_from))
    drape.save(out, force=True)
    if prev:
        save_image(drape_image(drape), prev)
    r = drape.report
    frames = ", ".join(f"{k} {v}" for k, v in r.frames.items())
    secs = sum(v for k, v in r.wall_time_s.items())
    coarse = drape.meta.get("refined_from")
    via = f"; settled from a {100 * coarse['resolution']:g} cm drape" if coarse else ""
    if coarse and coarse.get("fell_back"):
        via = (f"; the drape settled from {100 * coarse['resolution']:g} cm failed {', '.join(coarse['fell_back'])}, "
               "so the fine protocol made it")
    print(f"wrote {out}{' and ' + str(prev) if prev else ''}: {len(drape.vertices)} vertices, frames {frames}, "
          f"{secs:.1f} s on {drape.meta['device']} ({drape.meta.get('solver', '')}{via})")
    print(r.summary())


def _grade(args) -> None:
    import patterns
    from patterns.io_utils import check_output

    from ..body.cli import body_from_args
    from .fit import grade_to_body

    pattern, source = patterns.load(args.garment), _body_file(args.grade_from)  # both before the body is built
    out = check_output(args.out, args.force)
    graded = grade_to_body(pattern, body_from_args(args), source)
    graded.save(out, force=True)
    src, tgt = graded.properties["graded"]["source"], graded.properties["graded"]["target"]
    print(f"wrote {out}: {graded.name}, {len(graded.panels)} panels, graded from a {src['height'] * 100:.0f} cm body "
          f"(bust {src['bust_girth'] * 100:.0f} cm) onto a {tgt['height'] * 100:.0f} cm one "
          f"(bust {tgt['bust_girth'] * 100:.0f} cm)")


def _body_file(path):
    """The measurements of a GarmentCode body file (``--grade-from``, ``--from``), read before any body is built."""
    from patterns.grade import Measurements

    return Measurements.from_garmentcode(path)


def _preview(args) -> None:
    from ..viz import save_image
    from .drape import Drape

    drape = Drape.load(args.drape)
    views = tuple(v.strip() for v in args.views.split(",") if v.strip())
    if args.out:
        print(f"wrote {save_image(drape_image(drape, views), args.out, force=args.force)}")
        return
    import pyvista as pv

    from ..viz import BODY_COLOR, polydata

    pl = pv.Plotter()
    pl.add_mesh(polydata(drape.body_vertices, drape.body_faces), color=BODY_COLOR, smooth_shading=True)
    cloth = polydata(drape.vertices, drape.faces)
    cloth["panel"] = drape.vertex_panel.astype(float)
    pl.add_mesh(cloth, scalars="panel", cmap="tab10", clim=(0, 9), smooth_shading=True, show_scalar_bar=False)
    pl.add_text(drape.report.summary(), font_size=8)
    pl.show()
