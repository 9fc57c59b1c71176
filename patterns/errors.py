"""Error types shared by every deepiron package.

Every user-facing failure raises a subclass of :class:`DeepironError` whose message names the culprit (file, panel,
edge, key, joint ...). The CLI prints that message on one line and exits with status 2.
"""

from __future__ import annotations


class DeepironError(Exception):
    """Base class of all deepiron errors that are the user's input's fault."""


class PatternError(DeepironError, ValueError):
    """A sewing-pattern specification is malformed or inconsistent.

    Args:
        reason: What is wrong.
        file: The specification file, if the pattern came from one.
        panel: The offending panel's name.
        edge: The offending edge's index within ``panel``.
    """

    def __init__(self, reason: str, *, file: str | None = None, panel: str | None = None, edge: int | None = None):
        self.reason = reason
        self.file = file
        self.panel = panel
        self.edge = edge
        where = []
        if file:
            where.append(f"file {file}")
        if panel is not None:
            where.append(f"panel '{panel}'")
        if edge is not None:
            where.append(f"edge {edge}")
        super().__init__(f"{', '.join(where)}: {reason}" if where else reason)
