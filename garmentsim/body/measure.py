"""Anthropometric measurements of a body mesh from horizontal cross-sections (tape-measure girths)."""

from __future__ import annotations

import numpy as np


def _torso_girth(mesh, z: float, center_xy: np.ndarray) -> tuple[float, float] | None:
    """Convex-hull perimeter and x-width of the cross-section loop at height ``z`` that contains the body axis."""
    from scipy.spatial import ConvexHull

    from patterns.geometry import point_in_polygon

    s = mesh.section(plane_origin=[0, 0, z], plane_normal=[0, 0, 1])
    if s is None:
        return None
    for loop in s.discrete:
        p = loop[:, :2]
        if len(p) >= 3 and point_in_polygon(center_xy[None], p)[0]:
            h = ConvexHull(p)
            return float(h.area), float(np.ptp(p[:, 0]))
    return None


def measure(vertices: np.ndarray, faces: np.ndarray, joints: dict[str, np.ndarray] | None = None,
            step: float = 0.005) -> dict[str, float]:
    """Height, bust, waist, hip and neck girths, crotch and armpit heights of a standing body [m].

    Sections are scanned every ``step`` meters. A girth is the convex-hull perimeter of the section loop around the
    body axis (what a tape measure reads). Heights are above the lowest vertex.
    """
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    z0, z1 = float(vertices[:, 2].min()), float(vertices[:, 2].max())
    height = z1 - z0
    s = mesh.section(plane_origin=[0, 0, z0 + 0.6 * height], plane_normal=[0, 0, 1])
    if s is None:
        raise ValueError("no cross-section at 60 % of the height")
    biggest = max(s.discrete, key=lambda loop: np.linalg.norm(np.diff(loop, axis=0), axis=1).sum())
    axis = biggest[:, :2].mean(0)  # the torso's center line
    zs = np.arange(z0 + 0.30 * height, z0 + 0.92 * height, step)
    rows = []
    for z in zs:
        g = _torso_girth(mesh, z, axis)
        rows.append((z, *(g if g else (np.nan, np.nan))))
    rows = np.array(rows)
    z, girth, width = rows[:, 0], rows[:, 1], rows[:, 2]
    torso = np.isfinite(girth)
    crotch = float(z[np.argmax(torso)])  # lowest height whose section surrounds the body axis
    # armpit: where the section first takes in the arms (width jumps) above mid-torso
    up = (z > crotch + 0.25 * height) & torso
    jump = np.flatnonzero(up[1:] & (width[1:] > 1.3 * width[:-1]))
    armpit = float(z[jump[0] + 1]) if len(jump) else float("nan")
    below_arms = torso & (z < armpit - step)
    waist_band = below_arms & (z > crotch + 0.12 * height)
    waist_i = np.flatnonzero(waist_band)[np.argmin(girth[waist_band])]
    hip_band = torso & (z > crotch) & (z < z[waist_i])
    hip_i = np.flatnonzero(hip_band)[np.argmax(girth[hip_band])]
    bust_band = below_arms & (z > z[waist_i])
    bust_i = np.flatnonzero(bust_band)[np.argmax(girth[bust_band])]
    neck_band = torso & (z > armpit + 0.04 * height)
    neck_i = np.flatnonzero(neck_band)[np.argmin(girth[neck_band])] if neck_band.any() else None
    out = {
        "height": height,
        "bust_girth": float(girth[bust_i]), "bust_height": float(z[bust_i] - z0),
        "waist_girth": float(girth[waist_i]), "waist_height": float(z[waist_i] - z0),
        "hip_girth": float(girth[hip_i]), "hip_height": float(z[hip_i] - z0),
        "crotch_height": crotch - z0,
        "armpit_height": armpit - z0,
    }
    if neck_i is not None:
        out["neck_girth"] = float(girth[neck_i])
        out["neck_height"] = float(z[neck_i] - z0)
    if joints and "wrist" in joints:
        out["upper_arm_length"] = float(np.linalg.norm(joints["elbow"] - joints["shoulder"]))
        out["forearm_length"] = float(np.linalg.norm(joints["wrist"] - joints["elbow"]))
        out["arm_length"] = out["upper_arm_length"] + out["forearm_length"]
    return out


def measure_body(body) -> dict[str, float]:
    """:func:`measure` of a body's rest pose, with arm lengths from its skeleton when it has one."""
    joints = None
    if body.posable and "shoulder.L" in body.joints:
        j = body.joints
        joints = {"shoulder": body.joint_positions[j["shoulder.L"].bones[0]],
                  "elbow": body.joint_positions[j["elbow.L"].bones[0]]}
        names = body.joint_names
        wrist = "wrist.L" if "wrist.L" in names else ("left_wrist" if "left_wrist" in names else None)
        if wrist is not None:
            joints["wrist"] = body.joint_positions[names.index(wrist)]
    return measure(body.rest_vertices, body.faces, joints)
