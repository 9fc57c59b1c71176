"""Fit a pattern's 3D panel placement to our body.

Built-in patterns (their ``properties`` carry a ``deepiron`` entry) are drafted and placed for the default body and
are used as they are. A foreign placement (a GarmentCode file, placed for GarmentCode's own body: another height,
origin at the floor) is moved by landmarks, never scaled (pattern sizes are physical): tops by the neck base, bottoms
by the waist, centered on the body axis; then every panel is pushed along its normal until it clears the body.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from . import kernels as K

GC_TOP_MIN_Z = 1.25  # m: a GarmentCode garment reaching above this (floor at 0) is a top


def body_landmarks(body) -> dict[str, float]:
    """Heights [m] of the neck base and waist and the torso axis (x, y) of a body in its rest pose."""
    v = body.rest_vertices
    z0, h = v[:, 2].min(), np.ptp(v[:, 2])
    if body.posable and "neck" in body.joints and "hip.L" in body.joints:
        neck = body.joint_positions[body.joints["neck"].bones[0]][2]
        hip = body.joint_positions[body.joints["hip.L"].bones[0]][2]
        spine = body.joint_positions[body.joints["spine"].bones[-1]][2]
        waist = hip + 0.45 * (spine - hip)
    else:
        neck, waist = z0 + 0.82 * h, z0 + 0.62 * h
    torso = v[(v[:, 2] > waist) & (v[:, 2] < neck)]
    axis = 0.5 * (torso.min(0) + torso.max(0))[:2] if len(torso) else np.zeros(2)
    return {"neck": float(neck), "waist": float(waist), "axis_x": float(axis[0]), "axis_y": float(axis[1]),
            "floor": float(z0)}


def is_foreign(pattern) -> bool:
    return "deepiron" not in (pattern.properties or {})


def clear_panels(pm, positions: np.ndarray, body, clearance: float = 0.025, step: float = 0.01,
                 max_steps: int = 40) -> np.ndarray:
    """Push each panel along its outward normal until all its vertices are ``clearance`` [m] outside the body."""
    mesh = body.to_warp_mesh("cpu")
    out = positions.copy()
    center = body.rest_vertices.mean(0)
    for pid, name in enumerate(pm.panel_names):
        sel = pm.vertex_panel == pid
        n = pm.pattern.panels[name].normal
        c = out[sel].mean(0)
        if np.dot(c - center, n) < 0:
            n = -n
        n = n - np.array([0.0, 0.0, n[2]])  # move horizontally only
        if np.linalg.norm(n) < 1e-6:
            continue
        n /= np.linalg.norm(n)
        for _ in range(max_steps):
            q = wp.array(out[sel].astype(np.float32), dtype=wp.vec3, device="cpu")
            sd = wp.zeros(int(sel.sum()), dtype=wp.float32, device="cpu")
            wp.launch(K.body_signed_distance, dim=q.shape[0], inputs=[q, mesh.id, 1.0], outputs=[sd], device="cpu")
            if sd.numpy().min() >= clearance:
                break
            out[sel] += step * n
    return out


#: Names of panels that may reach the midline but are attached to the garment's body, not part of it
ATTACHED_NAMES = ("collar", "lapel", "hood")


def core_panels(pm, positions: np.ndarray, axis_x: float, tol: float = 0.03) -> np.ndarray:
    """(P,) bool: panels that reach the body's midline (bodices, skirt and pants pieces), except collars, lapels and
    hoods: a back collar reaches the midline too, and taken as the bodice's top it would put the bodice a collar's
    height too low."""
    out = np.zeros(len(pm.panel_names), bool)
    for pid, name in enumerate(pm.panel_names):
        x = positions[pm.vertex_panel == pid, 0]
        attached = any(k in name.lower() for k in ATTACHED_NAMES)
        out[pid] = not attached and x.min() <= axis_x + tol and x.max() >= axis_x - tol
    return out


def attach_to_core(pm, positions: np.ndarray, core: np.ndarray) -> np.ndarray:
    """Move every other panel (sleeves, cuffs, collars) sideways and vertically so that its vertices stitched to the
    core panels sit where their partners are; depth (y) is kept. Panels attached only to moved panels follow. A hood
    (a panel of the head region) moves only vertically: its panels hang at the sides of the head where the pattern
    puts them (a sideways move would bring a side panel, flat, to the middle of the neckline it is sewn to, and
    across the body's axis)."""
    from .report import panel_region

    pos = positions.copy()
    placed = core.copy()
    vp = pm.vertex_panel
    pairs = pm.seam_pairs
    for _ in range(len(pm.panel_names)):
        moved = False
        for pid in np.flatnonzero(~placed):
            a, b = pairs[:, 0], pairs[:, 1]
            mine_a = (vp[a] == pid) & placed[vp[b]]
            mine_b = (vp[b] == pid) & placed[vp[a]]
            own = np.concatenate([a[mine_a], b[mine_b]])
            partner = np.concatenate([b[mine_a], a[mine_b]])
            if len(own) == 0:
                continue
            d = pos[partner].mean(0) - pos[own].mean(0)
            d[1] = 0.0
            name = pm.panel_names[pid]
            if panel_region(name, pm.pattern.panels[name].label) == "head":
                d[0] = 0.0
            pos[vp == pid] += d
            placed[pid] = moved = True
        if not moved:
            break
    return pos


def fit_placement(pm, body) -> np.ndarray:
    """(V, 3) initial positions of a :class:`PatternMesh` on ``body``."""
    pos = pm.positions_3d.copy()
    if not is_foreign(pm.pattern):
        return pos
    lm = body_landmarks(body)
    lo, hi = pos.min(0), pos.max(0)
    shift = np.array([lm["axis_x"] - 0.5 * (lo[0] + hi[0]), lm["axis_y"] - 0.5 * (lo[1] + hi[1]), 0.0])
    pos = pos + shift
    core = core_panels(pm, pos, lm["axis_x"])
    if not core.any():
        core[:] = True
    top = pos[np.isin(pm.vertex_panel, np.flatnonzero(core)), 2].max()
    if top >= GC_TOP_MIN_Z:  # a top: the highest point of its bodice (the neck side points) to our neck base
        pos[:, 2] += lm["neck"] + 0.01 - top
    else:  # a bottom: the waistline to our waist
        pos[:, 2] += lm["waist"] - top
    pos = attach_to_core(pm, pos, core)
    return clear_panels(pm, pos, body)
