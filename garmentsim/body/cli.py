"""``deepiron body ...`` subcommands."""

from __future__ import annotations

import argparse

from ..errors import BodyError


def add_body_arguments(p: argparse.ArgumentParser) -> None:
    """The options every command that takes a body shares."""
    p.add_argument("--body", default="anny", help="'anny' (default), an SMPL model file (.npz/.pkl) or a mesh file")
    p.add_argument("--phenotype", default="", help="anny phenotype overrides, e.g. 'weight=0.7,height=0.4'")
    p.add_argument("--betas", default="", help="SMPL shape coefficients, comma separated")
    p.add_argument("--up", default="z", choices=("y", "z"), help="up axis of a mesh file")
    p.add_argument("--units", default="m", choices=("m", "cm", "mm"), help="units of a mesh file")


def body_from_args(args):
    from . import Body

    if args.body == "anny":
        pheno = {}
        for item in filter(None, args.phenotype.split(",")):
            k, _, v = item.partition("=")
            try:
                pheno[k.strip()] = float(v)
            except ValueError:
                raise BodyError(f"--phenotype: '{item}' is not key=value") from None
        return Body.from_anny(pheno)
    if args.body.endswith((".npz", ".pkl")):
        try:
            betas = [float(x) for x in args.betas.split(",") if x.strip()] or None
        except ValueError:
            raise BodyError(f"--betas: '{args.betas}' is not a comma separated list of numbers") from None
        return Body.from_smpl(args.body, betas)
    return Body.from_mesh(args.body, up=args.up, units=args.units)


def add_subcommands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("body", help="the posable body: poses, pictures")
    ps = p.add_subparsers(dest="body_cmd", required=True)
    ps.add_parser("poses", help="list the named poses").set_defaults(func=_poses)
    s = ps.add_parser("show", help="offscreen picture of the posed body")
    s.add_argument("--pose", default="a-pose", help="named pose or a pose JSON file")
    s.add_argument("--out", required=True, help="output PNG")
    s.add_argument("--views", default="front,side", help="comma separated: front, back, side, three-quarter")
    s.add_argument("--parts", action="store_true", help="color the body parts")
    s.add_argument("--force", action="store_true", help="overwrite an existing output")
    add_body_arguments(s)
    s.set_defaults(func=_show)


def _poses(args) -> None:
    from .pose import NAMED_POSES

    for name, joints in NAMED_POSES.items():
        desc = ", ".join(f"{j} {tuple(int(a) for a in v)}" for j, v in joints.items()) or "rest pose"
        print(f"{name:14s} {desc}")


def _show(args) -> None:
    from patterns.io_utils import check_output

    from ..viz import BODY_COLOR, VIEWS, render_views, save_image
    from .pose import as_pose

    out = check_output(args.out, args.force)
    views = [v.strip() for v in args.views.split(",") if v.strip()]
    for v in views:
        if v not in VIEWS:
            raise BodyError(f"unknown view '{v}' (views: {', '.join(VIEWS)})")
    pose = as_pose(args.pose)  # before the body is built
    body = body_from_args(args)
    verts = body.pose(pose)
    layer = dict(vertices=verts, faces=body.faces)
    if args.parts:
        layer.update(scalars=body.parts.astype(float), cmap="tab20", clim=(0, 19))
    else:
        layer.update(color=BODY_COLOR)
    img = render_views([layer], views=views, titles=[f"{body.name} {pose.name} ({v})" for v in views])
    save_image(img, out, force=True)
    print(f"wrote {out}: {body.name}, pose {pose.name}, {body.n_vertices} vertices")
