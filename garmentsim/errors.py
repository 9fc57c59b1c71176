"""Errors of the simulation stage."""

from __future__ import annotations

from patterns.errors import DeepironError


class BodyError(DeepironError, ValueError):
    """A body model, mesh file, pose or joint name is invalid; the message names the key, joint or file."""


class SimulationError(DeepironError, RuntimeError):
    """A simulation input or setting is invalid."""
