"""Coarse-to-fine drapes: a drape of a coarse mesh of a pattern carried onto a finer mesh of the same pattern.

Both meshes are meshes of the same flat panels, so every fine vertex has a place in the coarse mesh of its panel
(a triangle and barycentric weights in the 2D pattern coordinates); the coarse drape's 3D positions, interpolated
there, put the fine mesh where the coarse one hangs. Plain arrays in, plain arrays out.
"""

from __future__ import annotations

import igl
import numpy as np

from ..errors import SimulationError


def pattern_barycentric(coarse_rest_2d: np.ndarray, coarse_faces: np.ndarray, coarse_face_panel: np.ndarray,
                        fine_rest_2d: np.ndarray, fine_vertex_panel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where each fine vertex sits in the coarse mesh of its own panel.

    Args:
        coarse_rest_2d: (Vc, 2) panel-local pattern coordinates of the coarse mesh [m].
        coarse_faces: (Fc, 3) int coarse triangles. coarse_face_panel: (Fc,) int panel of each coarse triangle.
        fine_rest_2d: (Vf, 2) panel-local pattern coordinates of the fine mesh [m].
        fine_vertex_panel: (Vf,) int panel of each fine vertex (the same panel numbering as the coarse mesh).

    Returns:
        ``(face, weights)``: (Vf,) int64 the coarse triangle of each fine vertex (the one that contains it, or the
        nearest for a vertex just outside the coarse outline: a curved edge's coarse chords cut the curve), and
        (Vf, 3) float64 its barycentric weights there (non-negative, summing to 1).

    Raises:
        SimulationError: a fine vertex whose panel has no coarse triangle.
    """
    c2 = np.asarray(coarse_rest_2d, np.float64)
    cf = np.asarray(coarse_faces, np.int64)
    cfp = np.asarray(coarse_face_panel)
    f2 = np.asarray(fine_rest_2d, np.float64)
    fvp = np.asarray(fine_vertex_panel)
    face = np.zeros(len(f2), np.int64)
    weights = np.zeros((len(f2), 3))
    v3 = np.c_[c2, np.zeros(len(c2))]
    for pid in np.unique(fvp):
        sel = np.flatnonzero(fvp == pid)
        tri = np.flatnonzero(cfp == pid)
        if not len(tri):
            raise SimulationError(f"panel {int(pid)} has no triangle in the coarse mesh")
        pts = np.c_[f2[sel], np.zeros(len(sel))]
        _, idx, closest = igl.point_mesh_squared_distance(pts, v3, cf[tri])
        t = tri[np.asarray(idx, np.int64)]
        # inside: the point itself; outside: its nearest point on the triangle
        w = igl.barycentric_coordinates(np.asarray(closest, np.float64), *(v3[cf[t, k]] for k in range(3)))
        w = np.clip(w, 0.0, None)
        face[sel], weights[sel] = t, w / w.sum(1, keepdims=True)
    return face, weights


def lift_positions(coarse_positions: np.ndarray, coarse_faces: np.ndarray, face: np.ndarray,
                   weights: np.ndarray) -> np.ndarray:
    """(Vf, 3) the fine vertices' positions interpolated from the coarse positions ((Vc, 3) [m]) with
    :func:`pattern_barycentric`'s ``face`` (Vf,) and ``weights`` (Vf, 3)."""
    corners = np.asarray(coarse_positions, np.float64)[np.asarray(coarse_faces, np.int64)[face]]  # (Vf, 3, 3)
    return np.einsum("vk,vkd->vd", weights, corners)


def lift_mesh(coarse_pm, coarse_positions: np.ndarray, fine_pm) -> np.ndarray:
    """The coarse :class:`patterns.PatternMesh`'s positions ((Vc, 3) [m]) carried onto ``fine_pm`` of the same
    pattern: (Vf, 3) float64 [m]."""
    if list(coarse_pm.panel_names) != list(fine_pm.panel_names):
        raise SimulationError("the coarse and fine meshes are of different patterns (their panels differ)")
    face, w = pattern_barycentric(coarse_pm.rest_2d, coarse_pm.faces, coarse_pm.face_panel, fine_pm.rest_2d,
                                  fine_pm.vertex_panel)
    return lift_positions(coarse_positions, coarse_pm.faces, face, w)
