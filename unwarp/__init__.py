"""Texture unwarping: one image of a person wearing a garment -> the garment's texture on its sewing pattern.

``textures`` (procedural fabrics and photo prints in atlas space), ``data`` (training pairs synthesized on the fly),
``protocol`` and ``eval`` (the test protocol with its reality gap, and ``deepiron eval``), ``baselines`` (projection,
mean, oracle), ``models`` and ``train`` (the Texture Unwarper, trained in stages), ``predict`` (:func:`load`).
"""

import patterns
from patterns.fill import write_filled_pattern

from .errors import UnwarpError

__all__ = ["UnwarpError", "fill_pattern", "load"]


def load(garment: str = "tshirt", method: str | None = None, **kw):
    """A texture predictor with ``predict(image, mask=None, pose=None, camera=None) -> (R, R, 3) uint8``; see
    :func:`unwarp.predict.load`."""
    from .predict import load as _load

    return _load(garment, method, **kw)


def fill_pattern(garment, atlas, out, *, dpi: float | None = None, force: bool = False):
    """Write the garment's sewing pattern filled with a predicted ``atlas`` into folder ``out``: one PNG per panel
    cut to its outline, the whole pattern as PNG and true-size SVG, and its GarmentCode JSON with the texture beside
    it (see :func:`patterns.fill.write_filled_pattern`). ``garment``: a name, specification file or
    :class:`patterns.Pattern`."""

    pattern = garment if isinstance(garment, patterns.Pattern) else patterns.load(garment)
    return write_filled_pattern(patterns.Atlas(pattern), atlas, out, dpi=dpi, force=force)
