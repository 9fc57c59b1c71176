"""Sewing patterns: GarmentCode-format specifications, seam-consistent panel meshes and the texture atlas.

Stage 1 of the deepiron pipeline. It hands :class:`Pattern` and :class:`PatternMesh` to ``garmentsim``.

Example:
    >>> import patterns
    >>> shirt = patterns.load("tshirt")
    >>> mesh = patterns.mesh_pattern(shirt, resolution=0.03)
"""

from .atlas import Atlas
from .errors import DeepironError, PatternError
from .mesh import DEFAULT_RESOLUTION, PatternMesh, mesh_pattern
from .spec import Curvature, Edge, Panel, Pattern, Stitch, StitchSide, builtin_names, check_garment, load

__all__ = [
    "Atlas",
    "Curvature",
    "DEFAULT_RESOLUTION",
    "DeepironError",
    "Edge",
    "Panel",
    "Pattern",
    "PatternError",
    "PatternMesh",
    "Stitch",
    "StitchSide",
    "builtin_names",
    "check_garment",
    "load",
    "mesh_pattern",
]
