"""Subcommands of the simulation stage (body; drape and render as they land)."""

from __future__ import annotations

import argparse


def add_subcommands(sub: argparse._SubParsersAction) -> None:
    from .body import cli as body_cli

    body_cli.add_subcommands(sub)
