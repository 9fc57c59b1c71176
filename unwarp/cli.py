"""The ``deepiron`` command line. Each package owns its subcommands; this module, at the top of the pipeline, gathers
them. Any deepiron error is printed on one line and the command exits with status 2."""

from __future__ import annotations

import argparse
import os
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
    from garmentsim import cli as garmentsim_cli

    garmentsim_cli.add_subcommands(sub)
    from . import cli_textures, cli_unwarp

    cli_textures.add_subcommands(sub)
    cli_unwarp.add_subcommands(sub)
    return parser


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


def main(argv: list[str] | None = None) -> int:
    _quiet_libraries()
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
