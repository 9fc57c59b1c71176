"""Truthful progress: every stage that may take more than ~2 s says so before it starts, on one line of stderr.

``announce("compiling the cloth kernels")`` prints ``deepiron: compiling the cloth kernels`` unless progress is
quiet (``set_quiet(True)``, ``deepiron demo --quiet``, or ``DEEPIRON_QUIET=1`` for any command). Counted work
uses tqdm bars (:func:`bar`), which are quiet then too.
"""

from __future__ import annotations

import os
import sys
import time

_STATE = {"quiet": None}


def quiet() -> bool:
    """Whether progress lines and bars are off."""
    if _STATE["quiet"] is None:
        return os.environ.get("DEEPIRON_QUIET", "") not in ("", "0")
    return bool(_STATE["quiet"])


def set_quiet(value: bool | None) -> None:
    """Turn progress off (True), on (False), or back to ``$DEEPIRON_QUIET`` (None)."""
    _STATE["quiet"] = value


class quieted:  # noqa: N801 (used as a context manager)
    """``with quieted(flag):`` progress is off inside when ``flag`` (else unchanged), restored after."""

    def __init__(self, flag: bool = True):
        self.flag = flag

    def __enter__(self):
        self.saved = _STATE["quiet"]
        if self.flag:
            _STATE["quiet"] = True
        return self

    def __exit__(self, *exc):
        _STATE["quiet"] = self.saved
        return False


def announce(msg: str) -> None:
    """One line on stderr saying what starts now (nothing when quiet). A live tqdm bar is kept intact."""
    if quiet():
        return
    try:
        from tqdm import tqdm

        tqdm.write(f"deepiron: {msg}", file=sys.stderr)
    except ImportError:  # pragma: no cover (tqdm is a dependency)
        print(f"deepiron: {msg}", file=sys.stderr, flush=True)


def bar(total: int, desc: str, unit: str = "step", **kw):
    """A tqdm bar over ``total`` items that is disabled when quiet."""
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=quiet(), **kw)


class Stopwatch:
    """``with Stopwatch() as t: ...; t.seconds``: wall time of a block."""

    def __enter__(self):
        self.t0 = time.perf_counter()
        self.seconds = 0.0
        return self

    def __exit__(self, *exc):
        self.seconds = time.perf_counter() - self.t0
        return False
