"""Errors of the unwarping stage."""

from __future__ import annotations

from patterns.errors import DeepironError


class UnwarpError(DeepironError, ValueError):
    """A bad input to the unwarper (image, mask, dataset, test set, checkpoint); the message names the culprit."""
