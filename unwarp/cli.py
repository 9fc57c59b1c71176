"""The ``deepiron`` command line. Each package owns its subcommands; this module, at the top of the pipeline, gathers
them. Any deepiron error is printed on one line and the command exits with status 2."""

from __future__ import annotations

import argparse
import sys

from patterns.errors import DeepironError


def build_parser() -> argparse.ArgumentParser:
    from patterns import cli as patterns_cli

    from . import demo

    parser = argparse.ArgumentParser(prog="deepiron", description="Garment texture unwarping from one image: "
                                     "sewing patterns -> Warp cloth simulation -> texture unwarper.")
    sub = parser.add_subparsers(dest="cmd", required=True)
    demo.add_subcommands(sub)
    patterns_cli.add_subcommands(sub)
    try:
        from garmentsim import cli as garmentsim_cli
    except ImportError:  # garmentsim has no CLI yet
        garmentsim_cli = None
    if garmentsim_cli is not None:
        garmentsim_cli.add_subcommands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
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
