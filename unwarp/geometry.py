"""Atlas-space geometry: which surface point every atlas texel is, and whether a camera sees it.

Plain-array functions: the projection baselines, the oracle and the test protocol's visibility split all use them.
"""

from __future__ import annotations

import hashlib

import numpy as np


def texel_surface(uv: np.ndarray, faces: np.ndarray, res: int) -> tuple[np.ndarray, np.ndarray]:
    """Rasterize a mesh's UV layout: the triangle and barycentrics of every atlas texel center.

    Args:
        uv: (V, 2) atlas UVs of the mesh vertices (v up).
        faces: (F, 3) triangles.
        res: Atlas resolution R (texel ``(row, col)`` has its center at ``((col + .5) / R, 1 - (row + .5) / R)``).

    Returns:
        ``(face (R, R) int64 (-1 where no triangle covers the texel), bary (R, R, 3) float64)`` with
        ``point = sum_k bary[..., k] * x[faces[face, k]]``.
    """
    from matplotlib.tri import Triangulation

    uv = np.asarray(uv, np.float64)
    faces = np.asarray(faces, np.int64)
    tri = Triangulation(uv[:, 0], uv[:, 1], faces)
    c = (np.arange(res) + 0.5) / res
    u, v = np.meshgrid(c, 1.0 - c)
    face = tri.get_trifinder()(u, v).astype(np.int64)
    bary = np.zeros((res, res, 3))
    inside = face >= 0
    t = uv[faces[face[inside]]]  # (n, 3, 2)
    p = np.stack([u[inside], v[inside]], -1)
    e1, e2, ep = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0], p - t[:, 0]
    den = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    b1 = (ep[:, 0] * e2[:, 1] - ep[:, 1] * e2[:, 0]) / den
    b2 = (e1[:, 0] * ep[:, 1] - e1[:, 1] * ep[:, 0]) / den
    bary[inside] = np.stack([1 - b1 - b2, b1, b2], -1)
    return face, bary


def texel_points(vertices: np.ndarray, faces: np.ndarray, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """(R, R, 3) surface point of every texel (NaN where ``face < 0``) on a mesh with ``vertices`` (V, 3) [m]."""
    out = np.full(face.shape + (3,), np.nan)
    inside = face >= 0
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)[face[inside]]]
    out[inside] = np.einsum("nk,nkc->nc", bary[inside], tri)
    return out


def texel_normals(vertices: np.ndarray, faces: np.ndarray, face: np.ndarray) -> np.ndarray:
    """(R, R, 3) unit normal of the triangle under every texel (NaN where ``face < 0``)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-12)
    out = np.full(face.shape + (3,), np.nan)
    out[face >= 0] = fn[face[face >= 0]]
    return out


def texel_visibility(points: np.ndarray, texel_uv: np.ndarray, camera, corr_uv: np.ndarray, coverage: np.ndarray,
                     atlas_side: float, *, tolerance: float = 0.015, normals: np.ndarray | None = None,
                     min_cos: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Which texels a view sees, and where.

    A texel is visible when its surface point projects into the image onto a garment pixel (coverage >= 0.5) that
    shows the same place of the fabric: the pixel's atlas UV lies within ``tolerance`` meters of the texel's. A texel
    hidden by an arm, a fold or the far side of the garment projects onto a pixel showing something else.

    Args:
        points: (R, R, 3) texel surface points [m] (NaN outside the panels).
        texel_uv: (R, R, 2) UV of every texel center.
        camera: The view's :class:`garmentsim.camera.Camera`.
        corr_uv: (H, W, 2) atlas UV per pixel of the view (NaN where no garment).
        coverage: (H, W) garment coverage of the view.
        atlas_side: Atlas side [m] (``patterns.Atlas.side``).
        tolerance: [m] of fabric.
        normals: (R, R, 3) texel normals; with ``min_cos`` > 0, texels seen at a grazing angle (``|cos| <
            min_cos`` between the normal and the ray) are not counted as visible (their pixels smear the fabric).

    Returns:
        ``(visible (R, R) bool, pixel (R, R, 2) float (col, row) image coordinates of every texel)``.
    """
    res = points.shape[0]
    ok = np.isfinite(points[..., 0])
    px = np.full((res, res, 2), np.nan)
    r, _, f = camera.basis()
    pts = points[ok]
    front = (pts - np.asarray(camera.eye)) @ f > 1e-3
    proj = np.full((len(pts), 2), np.nan)
    proj[front] = camera.project(pts[front])
    px[ok] = proj
    h, w = coverage.shape
    col, row = np.round(px[..., 0]), np.round(px[..., 1])
    inside = ok & np.isfinite(col) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    vis = np.zeros((res, res), bool)
    ci, ri = col[inside].astype(int), row[inside].astype(int)
    seen_uv = corr_uv[ri, ci]
    d = np.linalg.norm(np.nan_to_num(seen_uv, nan=10.0) - texel_uv[inside], axis=-1) * atlas_side
    vis[inside] = (coverage[ri, ci] >= 0.5) & (d < max(tolerance, 3.0 * atlas_side / res))
    if normals is not None and min_cos > 0:
        ray = points - np.asarray(camera.eye, float)
        ray /= np.maximum(np.linalg.norm(ray, axis=-1, keepdims=True), 1e-12)
        cos = np.abs(np.nan_to_num((ray * normals).sum(-1)))
        vis &= cos >= min_cos
    return vis, px


def texel_uv_grid(res: int) -> np.ndarray:
    """(R, R, 2) UV of the texel centers of an ``R x R`` atlas (v up, row 0 the top)."""
    c = (np.arange(res) + 0.5) / res
    u, v = np.meshgrid(c, 1.0 - c)
    return np.stack([u, v], -1)


def sample_image(image: np.ndarray, px: np.ndarray) -> np.ndarray:
    """Bilinear lookup of an (H, W, C) float image at pixel coordinates (..., 2) ``(col, row)``; NaN -> 0."""
    h, w = image.shape[:2]
    x = np.clip(np.nan_to_num(px[..., 0]), 0, w - 1)
    y = np.clip(np.nan_to_num(px[..., 1]), 0, h - 1)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    top = image[y0, x0] * (1 - fx) + image[y0, x1] * fx
    bot = image[y1, x0] * (1 - fx) + image[y1, x1] * fx
    return top * (1 - fy) + bot * fy


def harmonic_fill(image: np.ndarray, known: np.ndarray, regions: np.ndarray) -> np.ndarray:
    """Fill unknown pixels of each region with the harmonic (Laplace) interpolation of its known pixels.

    Args:
        image: (R, R, C) float values (used where ``known``).
        known: (R, R) bool.
        regions: (R, R) int region id per pixel (-1: outside every region, never filled or used). Neighbors in
            another region are not coupled (each sewing-pattern panel is filled on its own). A region without known
            pixels gets the mean of all known pixels.

    Returns:
        (R, R, C) float: ``image`` where known, the fill elsewhere inside the regions, 0 outside.

    The sparse factorization depends only on ``known`` and ``regions``; it is cached, so filling many images with
    the same visibility (every texture of one test view) costs one factorization.
    """
    img = np.asarray(image, np.float64)
    out = np.where(known[..., None], img, 0.0)
    inside = known & (regions >= 0)
    glob = img[inside].mean(0) if inside.any() else np.full(img.shape[-1], 0.5)
    for rid, rows, cols, solve, nb_r, nb_c, nb_k in _fill_systems(known, regions):
        if solve is None:  # no known pixel in the region
            out[regions == rid] = glob
            continue
        b = np.zeros((len(rows), img.shape[-1]))
        np.add.at(b, nb_k, img[nb_r, nb_c])
        out[rows, cols] = solve(b + 1e-6 * glob[None])
    return out


_FILL_CACHE: dict = {}


def _fill_systems(known: np.ndarray, regions: np.ndarray):
    """Per region: ``(id, rows, cols, solve, nb_rows, nb_cols, nb_index)``, the factorized Laplace system of its
    unknown pixels and the known neighbors feeding its right-hand side (cached by the masks' bytes)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    key = hashlib.sha1(np.packbits(known).tobytes() + regions.astype(np.int16).tobytes()).hexdigest()
    if key in _FILL_CACHE:
        return _FILL_CACHE[key]
    systems = []
    for rid in np.unique(regions[regions >= 0]):
        reg = regions == rid
        unk = reg & ~known
        if not unk.any():
            continue
        if not (reg & known).any():
            systems.append((rid, None, None, None, None, None, None))
            continue
        idx = -np.ones(reg.shape, np.int64)
        idx[unk] = np.arange(unk.sum())
        rows, cols = np.nonzero(unk)
        n = len(rows)
        a_r, a_c = [], []
        nb_r, nb_c, nb_k = [], [], []
        deg = np.zeros(n)
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            rr, cc = rows + dr, cols + dc
            ok = (rr >= 0) & (rr < reg.shape[0]) & (cc >= 0) & (cc < reg.shape[1])
            ok[ok] = reg[rr[ok], cc[ok]]
            deg += ok
            nb_unknown = ok.copy()
            nb_unknown[ok] = unk[rr[ok], cc[ok]]
            a_r.append(np.nonzero(nb_unknown)[0])
            a_c.append(idx[rr[nb_unknown], cc[nb_unknown]])
            nb_known = ok & ~nb_unknown
            nb_r.append(rr[nb_known])
            nb_c.append(cc[nb_known])
            nb_k.append(np.nonzero(nb_known)[0])
        deg = np.maximum(deg, 1) + 1e-6  # a component of unknowns with no known neighbor is pulled to the mean
        vals = np.concatenate([-np.ones(sum(len(x) for x in a_r)), deg])
        a = sp.csc_matrix((vals, (np.concatenate(a_r + [np.arange(n)]), np.concatenate(a_c + [np.arange(n)]))),
                          shape=(n, n))
        lu = spla.splu(a)
        systems.append((rid, rows, cols, lu.solve, np.concatenate(nb_r), np.concatenate(nb_c), np.concatenate(nb_k)))
    if len(_FILL_CACHE) > 64:
        _FILL_CACHE.clear()
    _FILL_CACHE[key] = systems
    return systems
