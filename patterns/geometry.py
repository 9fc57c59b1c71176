"""Plain-array 2D geometry of pattern edges: evaluation, arc length, resampling, polygon tests.

All functions take and return numpy arrays. Coordinates are in whatever unit the caller uses (meters inside deepiron).
Curvature parameters follow GarmentCode's conventions:

* ``quadratic`` / ``cubic``: Bezier control points in the edge's *relative* frame, ``p = start + a*e + b*perp(e)`` with
  ``e = end - start`` and ``perp(e) = (-e_y, e_x)`` (unnormalised, so ``b`` is a fraction of the edge length).
* ``circle``: ``[radius, large_arc, right]``; ``right`` is the SVG sweep flag (1 = counter-clockwise in y-up coords).
"""

from __future__ import annotations

import numpy as np

CURVE_TYPES = ("line", "quadratic", "cubic", "circle")
_DENSE = 257  # samples used to measure arc length


def rel_to_abs(start: np.ndarray, end: np.ndarray, rel: np.ndarray) -> np.ndarray:
    """Convert edge-relative points ``(..., 2)`` to absolute coordinates ``(..., 2)``."""
    start, end, rel = np.asarray(start, float), np.asarray(end, float), np.asarray(rel, float)
    e = end - start
    perp = np.array([-e[1], e[0]])
    return start + rel[..., :1] * e + rel[..., 1:2] * perp


def abs_to_rel(start: np.ndarray, end: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rel_to_abs`: absolute points ``(..., 2)`` to edge-relative coordinates ``(..., 2)``."""
    start, end, pts = np.asarray(start, float), np.asarray(end, float), np.asarray(pts, float)
    e = end - start
    perp = np.array([-e[1], e[0]])
    ll = float(e @ e)
    d = pts - start
    return np.stack([d @ e / ll, d @ perp / ll], axis=-1)


def arc_center(start: np.ndarray, end: np.ndarray, radius: float, large_arc: bool, right: bool):
    """Center, radius, start angle and signed sweep of a GarmentCode/SVG circular arc.

    Returns:
        ``(center (2,), radius, theta0, dtheta)``; the arc is ``center + r*(cos, sin)(theta0 + t*dtheta)``, t in [0,1].
        A radius shorter than half the chord is enlarged to it, as SVG does.
    """
    start, end = np.asarray(start, float), np.asarray(end, float)
    chord = end - start
    d = float(np.linalg.norm(chord))
    r = max(float(radius), d / 2)
    mid = (start + end) / 2
    h = np.sqrt(max(r * r - d * d / 4, 0.0))
    u = chord / d
    left = np.array([-u[1], u[0]])
    center = mid + h * left if bool(large_arc) != bool(right) else mid - h * left
    a0 = np.arctan2(*(start - center)[::-1])
    a1 = np.arctan2(*(end - center)[::-1])
    dtheta = a1 - a0
    if right:  # counter-clockwise, increasing angle
        dtheta = dtheta % (2 * np.pi)
    else:
        dtheta = -((-dtheta) % (2 * np.pi))
    return center, r, a0, dtheta


def eval_edge(start, end, kind: str, params, t: np.ndarray) -> np.ndarray:
    """Evaluate an edge curve at parameters ``t`` (N,) in [0, 1]; returns points (N, 2)."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    t = np.asarray(t, float)[:, None]
    if kind == "line":
        return start + t * (end - start)
    if kind == "quadratic":
        c = rel_to_abs(start, end, np.asarray(params[0], float))
        return (1 - t) ** 2 * start + 2 * (1 - t) * t * c + t**2 * end
    if kind == "cubic":
        c1 = rel_to_abs(start, end, np.asarray(params[0], float))
        c2 = rel_to_abs(start, end, np.asarray(params[1], float))
        return (1 - t) ** 3 * start + 3 * (1 - t) ** 2 * t * c1 + 3 * (1 - t) * t**2 * c2 + t**3 * end
    if kind == "circle":
        center, r, a0, da = arc_center(start, end, params[0], params[1], params[2])
        a = a0 + t[:, 0] * da
        return center + r * np.stack([np.cos(a), np.sin(a)], axis=-1)
    raise ValueError(f"unknown curve type {kind!r}")


def edge_length(start, end, kind: str, params) -> float:
    """Arc length of an edge (same unit as the coordinates)."""
    p = eval_edge(start, end, kind, params, np.linspace(0, 1, _DENSE))
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def sample_edge(start, end, kind: str, params, n_segments: int) -> np.ndarray:
    """Sample an edge at ``n_segments + 1`` points equally spaced in arc length, endpoints exact.

    Returns:
        (n_segments + 1, 2) points from ``start`` to ``end``.
    """
    start, end = np.asarray(start, float), np.asarray(end, float)
    n_segments = max(int(n_segments), 1)
    if kind == "line":
        pts = eval_edge(start, end, kind, params, np.linspace(0, 1, n_segments + 1))
    else:
        tt = np.linspace(0, 1, _DENSE)
        p = eval_edge(start, end, kind, params, tt)
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        t = np.interp(np.linspace(0, s[-1], n_segments + 1), s, tt)
        pts = eval_edge(start, end, kind, params, t)
    pts[0], pts[-1] = start, end
    return pts


def polygon_area(pts: np.ndarray) -> float:
    """Signed area of a closed polygon (N, 2); positive when counter-clockwise."""
    x, y = pts[:, 0], pts[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def segments_intersect(p: np.ndarray) -> list[tuple[int, int]]:
    """Pairs of non-adjacent segments of the closed polyline ``p`` (N, 2) that cross or touch.

    Segment ``i`` runs from ``p[i]`` to ``p[(i+1) % N]``. Adjacent segments (sharing a vertex) are not tested.
    """
    n = len(p)
    a, b = p, np.roll(p, -1, axis=0)
    i, j = np.triu_indices(n, k=2)
    keep = ~((i == 0) & (j == n - 1))
    i, j = i[keep], j[keep]

    def orient(p0, p1, q):
        return (p1[:, 0] - p0[:, 0]) * (q[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (q[:, 0] - p0[:, 0])

    scale = np.abs(p).max() + 1e-12
    eps = 1e-12 * scale * scale
    d1 = orient(a[i], b[i], a[j])
    d2 = orient(a[i], b[i], b[j])
    d3 = orient(a[j], b[j], a[i])
    d4 = orient(a[j], b[j], b[i])
    cross = (d1 * d2 < -eps) & (d3 * d4 < -eps)
    return [(int(x), int(y)) for x, y in zip(i[cross], j[cross], strict=True)]


def point_in_polygon(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd test of points (N, 2) against a closed polygon (M, 2); returns a bool mask (N,)."""
    x, y = pts[:, 0:1], pts[:, 1:2]
    x0, y0 = poly[None, :, 0], poly[None, :, 1]
    x1, y1 = np.roll(poly[:, 0], -1)[None], np.roll(poly[:, 1], -1)[None]
    with np.errstate(divide="ignore", invalid="ignore"):
        crosses = ((y0 > y) != (y1 > y)) & (x < (x1 - x0) * (y - y0) / (y1 - y0) + x0)
    return (crosses.sum(axis=1) % 2) == 1


def rasterize_polygon(poly: np.ndarray, height: int, width: int) -> np.ndarray:
    """Pixels whose centers lie inside a closed polygon (even-odd rule), by scanlines.

    Args:
        poly: (M, 2) polygon in pixel coordinates ``(x = column, y = row)``; pixel (r, c) has its center at (c, r).
        height, width: Image size.

    Returns:
        (height, width) bool mask, consistent with :func:`point_in_polygon` at pixel centers.
    """
    mask = np.zeros((height, width), bool)
    x0, y0 = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    r_lo = max(int(np.floor(poly[:, 1].min())), 0)
    r_hi = min(int(np.ceil(poly[:, 1].max())), height - 1)
    if r_hi < r_lo:
        return mask
    rows = np.arange(r_lo, r_hi + 1, dtype=float)[:, None]
    crosses = (y0[None] > rows) != (y1[None] > rows)
    with np.errstate(divide="ignore", invalid="ignore"):
        xs = np.where(crosses, (x1 - x0)[None] * (rows - y0[None]) / (y1 - y0)[None] + x0[None], np.inf)
    xs.sort(axis=1)
    cols = np.arange(width, dtype=float)
    for i, r in enumerate(range(r_lo, r_hi + 1)):
        x = xs[i][np.isfinite(xs[i])]
        for a, b in zip(x[0::2], x[1::2], strict=False):
            mask[r, (cols > a) & (cols < b)] = True
    return mask
