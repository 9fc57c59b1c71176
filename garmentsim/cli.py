"""Subcommands of the simulation stage: body, simulate, preview, render, export, dataset."""

from __future__ import annotations

import argparse


def add_subcommands(sub: argparse._SubParsersAction) -> None:
    from .body import cli as body_cli
    from .cloth import cli as cloth_cli
    from .render import cli as render_cli

    body_cli.add_subcommands(sub)
    cloth_cli.add_subcommands(sub)
    render_cli.add_subcommands(sub)
