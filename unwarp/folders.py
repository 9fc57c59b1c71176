"""Dataset, test-set and gap-bank folders: their index rows and the pattern draft they were made from.

Kept apart from :mod:`unwarp.data` so that :mod:`unwarp.protocol` and :mod:`unwarp.gapbank` can read folders
without importing the pair synthesis (which itself reads gap banks): no import circle.
"""

from __future__ import annotations

import os
from pathlib import Path

import patterns
from patterns.errors import DeepironError
from patterns.io_utils import read_jsonl

from .errors import UnwarpError

WEIGHTS_DIR = Path(__file__).parent / "weights"  # the shipped weights and their manifest


def check_pattern_hash(folder: str | os.PathLike, meta: dict, what: str, remake: str) -> None:
    """Refuse a folder made from another draft of its garment's pattern than the one installed.

    Its correspondences index that draft's atlas: read against another draft's atlas, a texel would land on the wrong
    place (or off its panel) without any error. Folders that record no ``pattern_hash`` (older ones) are not checked.

    Args:
        folder: The dataset / test set / gap bank folder (for the message). meta: Its ``meta.json``.
        what: What the folder is, e.g. ``"dataset"``. remake: The command that makes it again.
    """
    want = meta.get("pattern_hash")
    if want is None:
        return
    try:
        have = patterns.load(meta["garment"]).content_hash()
    except DeepironError:
        return  # a garment of a specification file not installed by name: nothing to compare against
    if have != want:
        raise UnwarpError(f"folder {folder}: a {what} of another draft of the '{meta['garment']}' pattern (pattern "
                          f"hash {want}, installed {have}); make it again with `{remake}`")


def dataset_rows(path: str | os.PathLike, splits=None) -> list[dict]:
    """The index rows of a dataset folder (``deepiron dataset generate``), optionally of some splits only."""
    p = Path(path)
    if not (p / "index.jsonl").is_file() or not (p / "meta.json").is_file():
        raise UnwarpError(f"folder {p}: not a deepiron dataset (no index.jsonl / meta.json)")
    return [r for r in read_jsonl(p / "index.jsonl") if splits is None or r["split"] in splits]
