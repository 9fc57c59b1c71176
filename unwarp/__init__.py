"""Texture unwarping: one image of a person wearing a garment -> the garment's texture on its sewing pattern.

``textures`` (procedural fabrics and photo prints in atlas space), ``data`` (training pairs synthesized on the fly),
``protocol`` and ``eval`` (the test protocol with its reality gap, and ``deepiron eval``), ``baselines`` (projection,
mean, oracle), ``models`` and ``train`` (the Texture Unwarper, trained in stages), ``predict`` (:func:`load`).
"""

from .errors import UnwarpError

__all__ = ["UnwarpError", "load"]


def load(garment: str = "tshirt", method: str = "unwarper", **kw):
    """A texture predictor with ``predict(image, mask=None, pose=None, camera=None) -> (R, R, 3) uint8``; see
    :func:`unwarp.predict.load`."""
    from .predict import load as _load

    return _load(garment, method, **kw)
