"""Texture seeds and their splits, and the error of bad texture input.

Every texture is a pure function of its family and seed; the seeds of the train, val and test splits lie in disjoint
ranges, so a test texture is never a training one.
"""

from __future__ import annotations

from patterns.errors import DeepironError

SEED_RANGES = {"train": (0, 1_000_000_000), "val": (1_000_000_000, 1_500_000_000),
               "test": (1_500_000_000, 2_000_000_000)}


class TextureError(DeepironError, ValueError):
    """Bad texture input: a missing or empty photo folder, an unreadable image, an unknown family or split."""


def texture_seed(split: str, index: int) -> int:
    """The seed of texture ``index`` of ``split`` ("train", "val", "test"); the splits' seed ranges are disjoint."""
    if split not in SEED_RANGES:
        raise TextureError(f"split '{split}': unknown (expected one of {', '.join(SEED_RANGES)})")
    lo, hi = SEED_RANGES[split]
    index = int(index)
    if not 0 <= index < hi - lo:
        raise TextureError(f"texture index {index}: outside split '{split}' (0 <= index < {hi - lo})")
    return lo + index


def seed_split(seed: int) -> str:
    """The split whose seed range holds ``seed``."""
    for name, (lo, hi) in SEED_RANGES.items():
        if lo <= int(seed) < hi:
            return name
    raise TextureError(f"texture seed {seed}: in no split (0 <= seed < {SEED_RANGES['test'][1]})")
