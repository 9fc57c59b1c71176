"""The texture atlas: every panel of a garment laid out, true shape and equal scale, in one square image.

This atlas image is the "unwarped texture" the unwarper predicts. UV (0, 0) is the bottom-left corner and v points up
(the OBJ/glTF convention); image row 0 is the top. Pixel ``(row, col)`` of an ``R x R`` image has its center at
``u = (col + 0.5) / R``, ``v = 1 - (row + 0.5) / R``.
"""

from __future__ import annotations

import numpy as np

from . import geometry
from .spec import Pattern

DEFAULT_GUTTER = 0.02  # m between panels and to the atlas border


class Atlas:
    """Deterministic shelf packing of a pattern's panels into a square of side :attr:`side` meters.

    Every panel keeps its shape and orientation and the same scale (texels per meter), so a print has one size across
    panels. Panels are placed largest first (front and back bodices take the most space), left to right on shelves.

    Attributes:
        pattern: The pattern laid out.
        gutter: Gap between panels and to the border [m].
        side: Side length of the square atlas in pattern meters; ``uv = (p_atlas) / side``.
        offsets: panel name -> (2,) translation from panel-local coordinates to atlas meters.
    """

    def __init__(self, pattern: Pattern, *, gutter: float = DEFAULT_GUTTER):
        self.pattern = pattern
        self.gutter = float(gutter)
        self._outline = {p.name: p.outline(0.005) for p in pattern.ordered_panels}
        self.side, self.offsets = self._pack()

    # ------------------------------------------------------------------ layout
    def _shelf(self, side: float):
        g = self.gutter
        boxes = {n: (o.min(0), o.max(0)) for n, o in self._outline.items()}
        order = sorted(boxes, key=lambda n: (-np.prod(boxes[n][1] - boxes[n][0]), self.pattern.panel_order.index(n)))
        x, y_top, shelf_h = g, side - g, 0.0
        offsets = {}
        for n in order:
            lo, hi = boxes[n]
            w, h = hi - lo
            if x + w + g > side + 1e-12:  # new shelf
                x, y_top, shelf_h = g, y_top - shelf_h - g, 0.0
            if x + w + g > side + 1e-12 or y_top - h < g - 1e-12:
                return None
            offsets[n] = np.array([x, y_top - h]) - lo
            x += w + g
            shelf_h = max(shelf_h, h)
        return offsets

    def _pack(self):
        boxes = [o.max(0) - o.min(0) for o in self._outline.values()]
        lo = max(max(b.max() for b in boxes) + 2 * self.gutter, np.sqrt(sum(b.prod() for b in boxes)))
        hi = lo
        while self._shelf(hi) is None:
            hi *= 1.25
        for _ in range(40):  # bisection on the side length
            mid = 0.5 * (lo + hi)
            if self._shelf(mid) is None:
                lo = mid
            else:
                hi = mid
        return hi, self._shelf(hi)

    # ------------------------------------------------------------------ mappings
    def to_uv(self, panel: str, pts2d: np.ndarray) -> np.ndarray:
        """Panel-local points (N, 2) [m] -> atlas UV (N, 2)."""
        return (np.asarray(pts2d, float) + self.offsets[panel]) / self.side

    def uv_of(self, pattern_mesh) -> np.ndarray:
        """(V, 2) UVs of the vertices of a :class:`PatternMesh` of this pattern."""
        uv = np.zeros((pattern_mesh.n_vertices, 2))
        for pid, name in enumerate(pattern_mesh.panel_names):
            sel = pattern_mesh.vertex_panel == pid
            uv[sel] = self.to_uv(name, pattern_mesh.rest_2d[sel])
        return uv

    def layout_positions(self, pattern_mesh) -> np.ndarray:
        """(V, 2) atlas positions in meters of a PatternMesh's vertices (the flat layout)."""
        return self.uv_of(pattern_mesh) * self.side

    def texels_per_meter(self, resolution: int) -> float:
        """Scale of an ``resolution x resolution`` atlas image, the same for every panel."""
        return resolution / self.side

    def panel_id_image(self, resolution: int) -> np.ndarray:
        """Rasterize the layout: (R, R) int16 panel index (into ``pattern.panel_order``) per pixel, -1 outside."""
        ids = np.full((resolution, resolution), -1, np.int16)
        for pid, name in enumerate(self.pattern.panel_order):
            uv = self.to_uv(name, self._outline[name])
            xy = np.stack([uv[:, 0] * resolution - 0.5, (1 - uv[:, 1]) * resolution - 0.5], axis=1)
            ids[geometry.rasterize_polygon(xy, resolution, resolution) & (ids < 0)] = pid
        return ids

    def mask(self, resolution: int) -> np.ndarray:
        """(R, R) bool: pixels covered by fabric."""
        return self.panel_id_image(resolution) >= 0

    def pixel_uv(self, rows: np.ndarray, cols: np.ndarray, resolution: int) -> np.ndarray:
        """UV (N, 2) of pixel centers."""
        return np.stack([(np.asarray(cols) + 0.5) / resolution, 1 - (np.asarray(rows) + 0.5) / resolution], axis=1)

    def pixel_to_pattern(self, rows: np.ndarray, cols: np.ndarray, resolution: int):
        """Map atlas pixels back to (panel, pattern coordinate).

        Returns:
            ``(panel_index (N,) int, xy (N, 2) panel-local coordinates [m])``; panel_index is -1 (and xy NaN) for
            pixels outside every panel.
        """
        uv = self.pixel_uv(rows, cols, resolution)
        p = uv * self.side
        pid = np.full(len(p), -1, np.int64)
        xy = np.full((len(p), 2), np.nan)
        for i, name in enumerate(self.pattern.panel_order):
            local = p - self.offsets[name]
            inside = geometry.point_in_polygon(local, self._outline[name]) & (pid < 0)
            pid[inside] = i
            xy[inside] = local[inside]
        return pid, xy


def panel_color_texture(atlas: Atlas, resolution: int = 512) -> np.ndarray:
    """(R, R, 3) uint8 texture with one color per panel and a 5 cm grid, white outside: a default atlas image."""
    ids = atlas.panel_id_image(resolution)
    palette = (np.array([[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
                         [140, 86, 75], [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207]]))
    img = np.full((resolution, resolution, 3), 255, np.uint8)
    inside = ids >= 0
    img[inside] = palette[ids[inside] % len(palette)]
    step = max(int(round(0.05 * atlas.texels_per_meter(resolution))), 2)
    grid = np.zeros((resolution, resolution), bool)
    grid[::step, :] = True
    grid[:, ::step] = True
    img[inside & grid] = (img[inside & grid] * 0.6).astype(np.uint8)
    return img
