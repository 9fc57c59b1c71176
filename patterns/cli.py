"""``deepiron patterns ...`` subcommands."""

from __future__ import annotations

import argparse

from . import builtin_names, load, mesh_pattern
from .mesh import DEFAULT_RESOLUTION, check_resolution, write_obj

GARMENT_HELP = "built-in garment name (" + ", ".join(builtin_names()) + ") or a GarmentCode specification JSON"


def add_subcommands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("patterns", help="sewing patterns: list, picture, mesh")
    ps = p.add_subparsers(dest="patterns_cmd", required=True)

    ps.add_parser("list", help="list the built-in garments").set_defaults(func=_list)

    s = ps.add_parser("show", help="picture of the panels (seams numbered pairwise) and the atlas layout")
    s.add_argument("garment", help=GARMENT_HELP)
    s.add_argument("--out", required=True, help="output PNG")
    s.add_argument("--resolution", type=float, default=None, help="also draw the mesh at this edge length [m]")
    s.add_argument("--force", action="store_true", help="overwrite an existing output")
    s.set_defaults(func=_show)

    m = ps.add_parser("mesh", help="mesh the panels and write an OBJ with atlas UVs")
    m.add_argument("garment", help=GARMENT_HELP)
    m.add_argument("--resolution", type=float, default=DEFAULT_RESOLUTION,
                   help=f"target edge length [m] (default {DEFAULT_RESOLUTION})")
    m.add_argument("--out", required=True, help="output OBJ (3D placement); its MTL and atlas PNG go beside it")
    m.add_argument("--flat", action="store_true", help="write the flat 2D layout instead of the 3D placement")
    m.add_argument("--force", action="store_true", help="overwrite an existing output")
    m.set_defaults(func=_mesh)


def _list(args) -> None:
    for name in builtin_names():
        p = load(name)
        print(f"{name:8s} {len(p.panels)} panels, {len(p.stitches)} stitches: {', '.join(p.panel_order)}")


def _show(args) -> None:
    from .plot import draw_pattern

    pattern = load(args.garment)
    mesh = mesh_pattern(pattern, args.resolution) if args.resolution is not None else None
    out = draw_pattern(pattern, args.out, mesh=mesh, force=args.force)
    print(f"wrote {out}")


def _mesh(args) -> None:
    pattern = load(args.garment)
    check_resolution(pattern, args.resolution, default=DEFAULT_RESOLUTION)
    pm = mesh_pattern(pattern, args.resolution)
    outs = write_obj(pm, args.out, flat=args.flat, force=args.force)
    print(f"wrote {', '.join(map(str, outs))}: {pm.n_vertices} vertices, {len(pm.faces)} triangles, "
          f"{len(pm.seam_pairs)} seam pairs")
