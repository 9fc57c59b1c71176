"""The ``deepiron`` command line. Each package owns its subcommands; this module, at the top of the pipeline, gathers
them. Any deepiron error is printed on one line and the command exits with status 2; a warning of deepiron's own
code is printed on one line too (``deepiron: warning: ...``)."""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from pathlib import Path

from patterns.errors import DeepironError


def build_parser() -> argparse.ArgumentParser:
    from patterns import cli as patterns_cli

    from . import demo

    parser = argparse.ArgumentParser(prog="deepiron", description="Garment texture unwarping from one image: "
                                     "sewing patterns -> Warp cloth simulation -> texture unwarper.")
    sub = parser.add_subparsers(dest="cmd", required=True)
    demo.add_subcommands(sub)
    patterns_cli.add_subcommands(sub)
    from garmentsim import cli as garmentsim_cli

    garmentsim_cli.add_subcommands(sub)
    from . import cli_textures, cli_unwarp

    cli_textures.add_subcommands(sub)
    cli_unwarp.add_subcommands(sub)
    for path, p in leaf_parsers(parser):
        if not p.epilog:
            p.epilog = "example:\n  " + EXAMPLES.get(path, f"deepiron {path} --help")
            p.formatter_class = argparse.RawDescriptionHelpFormatter
    return parser


# one example per command, shown at the end of its --help
EXAMPLES = {
    "demo": "deepiron demo --garment tshirt --out my_demo",
    "patterns list": "deepiron patterns list",
    "patterns show": "deepiron patterns show tshirt --out tshirt.png",
    "patterns mesh": "deepiron patterns mesh tshirt --resolution 0.015 --out tshirt.obj",
    "body poses": "deepiron body poses",
    "body show": "deepiron body show --pose walk --out body.png",
    "simulate": "deepiron simulate tshirt --pose walk --out drape.npz --preview drape.png",
    "grade": "deepiron grade GarmentCode/assets/Patterns/dress_pencil_specification.json "
             "--from GarmentCode/assets/bodies/mean_all.yaml --out dress_graded_specification.json",
    "preview": "deepiron preview drape.npz --out drape.png",
    "render": "deepiron render drape.npz --texture stripes --out maps.png",
    "export": "deepiron export drape.npz --texture photo --out shirt.glb",
    "dataset generate": "deepiron dataset generate --garment tshirt --poses 2000 --views 2 --res 256 --out data/tshirt",
    "dataset show": "deepiron dataset show data/tshirt --n 16 --out grid.png",
    "textures show": "deepiron textures show --n 33 --out textures.png",
    "textures photos": "deepiron textures photos --out data/photos",
    "testset build": "deepiron testset build --garment tshirt --poses 24 --out data/test_tshirt",
    "gapbank build": "deepiron gapbank build --data data/tshirt --out data/tshirt_gap",
    "posemaps build": "deepiron posemaps build --data data/tshirt --out data/tshirt_posemaps",
    "eval": "deepiron eval --garment tshirt --testset data/test_tshirt --method mean,projection,unwarper "
            "--out results/",
    "train": "deepiron train --garment tshirt --data data/tshirt --stage all --config cpu --out runs/tshirt",
    "unwarp": "deepiron unwarp photo.png --garment tshirt --mask mask.png --pose walk --out atlas.png "
              "--pattern shirt_pattern/",
}


def leaf_parsers(parser: argparse.ArgumentParser, prefix: str = ""):
    """(``"patterns show"``, parser) for every command that runs (subcommand groups are walked into)."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield prefix.strip(), parser
        return
    for name, p in subs[0].choices.items():
        yield from leaf_parsers(p, f"{prefix} {name}")


def _quiet_libraries() -> None:
    """Keep the terminal for deepiron's own output: no Warp banner or module-load lines (DEEPIRON_VERBOSE=1 keeps
    them)."""
    if os.environ.get("DEEPIRON_VERBOSE"):
        return
    import warp as wp

    wp.config.log_level = wp.LOG_ERROR
    # Warp's native library prints a CUDA-driver notice on machines without a GPU: initialize with stderr muted
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            wp.init()
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _one_line_warnings():
    """A ``warnings.showwarning`` that prints a warning raised in deepiron's own packages as one line,
    ``deepiron: warning: ...`` (no source path or line), and hands any other to Python's own."""
    root = Path(__file__).resolve().parents[1]
    ours = tuple(str(root / name) + os.sep for name in ("patterns", "garmentsim", "unwarp"))
    python_show = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if str(Path(filename).resolve()).startswith(ours):
            print(f"deepiron: warning: {' '.join(str(message).split())}", file=sys.stderr)
        else:
            python_show(message, category, filename, lineno, file, line)

    return show


def main(argv: list[str] | None = None) -> int:
    _quiet_libraries()
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _one_line_warnings()
            args.func(args)
    except DeepironError as e:
        print(f"deepiron: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("deepiron: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
