"""Fit a pattern's 3D panel placement to our body.

Built-in patterns (their ``properties`` carry a ``deepiron`` entry) are drafted and placed for the default body. A
foreign placement (a GarmentCode file, placed for GarmentCode's own body: another height, origin at the floor) is
moved by landmarks, never scaled here (pattern sizes are physical; :func:`grade_to_body` grades them): tops by the
neck base, bottoms by the waist, centered on the body axis; the body panels are brought in to the body, then every
panel is pushed along its normal until it clears the body. For both, each leg's panels are then slid sideways below
their crotch point until their hem is centered over the body's leg (:func:`center_legs`): a flat leg panel hangs
straight down, the body's legs stand apart, and an inseam hem corner left beside the calf closes round it.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from patterns.grade import reaches_midline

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
                 max_steps: int = 40, snug: np.ndarray | None = None) -> np.ndarray:
    """Push each panel along its outward normal until all its vertices are ``clearance`` [m] outside the body; the
    panels flagged in ``snug`` ((P,) bool) are first brought in along it until they are (to within ``step``)."""
    mesh = body.to_warp_mesh("cpu")
    out = positions.copy()
    center = body.rest_vertices.mean(0)

    def min_distance(pts):
        q = wp.array(pts.astype(np.float32), dtype=wp.vec3, device="cpu")
        sd = wp.zeros(len(pts), dtype=wp.float32, device="cpu")
        wp.launch(K.body_signed_distance, dim=len(pts), inputs=[q, mesh.id, 1.0], outputs=[sd], device="cpu")
        return float(sd.numpy().min())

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
        if snug is not None and snug[pid]:
            for _ in range(max_steps):
                if min_distance(out[sel] - step * n) < clearance:
                    break
                out[sel] -= step * n
        for _ in range(max_steps):
            if min_distance(out[sel]) >= clearance:
                break
            out[sel] += step * n
    return out


def core_panels(pm, positions: np.ndarray, axis_x: float, tol: float = 0.03) -> np.ndarray:
    """(P,) bool: panels that reach the body's midline (bodices, skirt and pants pieces), except collars, lapels and
    hoods: a back collar reaches the midline too, and taken as the bodice's top it would put the bodice a collar's
    height too low."""
    return np.array([reaches_midline(name, positions[pm.vertex_panel == pid, 0], axis_x, tol)
                     for pid, name in enumerate(pm.panel_names)], bool)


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


def center_legs(pm, positions: np.ndarray, body, band: float = 0.01) -> np.ndarray:
    """Slide each leg's panels (the panels of region ``leg.L`` / ``leg.R``, :func:`report.panel_region`) sideways
    below their crotch (the height of their vertex nearest the body's midline, where the crotch curve crosses it:
    2-6 cm below the crotch point, by mesh and side), in proportion to the depth below it, so that
    the middle of their hem (the vertices within ``band`` [m] of their lowest point) comes over the middle of the
    body's leg at that height (the leg's own parts, in x): a shear in the frontal plane, the same for the front and
    back panels of a leg (their inseams stay face to face), the hips and waist as drafted. Positions (V, 3) [m] in,
    moved positions out; a body without leg parts, or a leg whose hem does not reach 10 cm below its crotch, is left
    as it is. The placement's edges change length by at most half the shear's slope (4 % for our pants on our body;
    the dress relaxes it while the seams close, gravity off).

    The flat panels of a pattern hang straight down, 40 cm apart in front of and behind the legs, while the body's
    legs stand apart (our default body: the calf's middle is 4.8 cm inside the middle of the pants' hem): the inseam
    hem corners then hang 2.8 cm inside the calf, and a seam pair that strays while closing closes round the calf
    (at 1 cm, 8 of 30 random poses dressed with a hem inseam left open). A rigid turn of the leg about the crotch
    point centers the hem as well but tilts the waistband, whose held corners then close to 2.8 mm (the limit is
    3 mm)."""
    from ..body.body import PART_NAMES
    from .report import REGION_OWN, panel_region

    out = positions.copy()
    axis_x = body_landmarks(body)["axis_x"]
    for region in ("leg.L", "leg.R"):
        pids = [i for i, n in enumerate(pm.panel_names) if panel_region(n, pm.pattern.panels[n].label) == region]
        if not pids:
            continue
        sel = np.isin(pm.vertex_panel, pids)
        p = out[sel]
        z_hem = p[:, 2].min()
        hem = p[p[:, 2] < z_hem + band]
        parts = [PART_NAMES.index(x) for x in REGION_OWN[region]]
        leg = body.rest_vertices[np.isin(body.parts, parts)]
        ring = leg[np.abs(leg[:, 2] - z_hem) < band]
        pivot = p[np.argmin(np.abs(p[:, 0] - axis_x))]
        if len(ring) < 3 or pivot[2] - z_hem < 0.1:
            continue
        shift = 0.5 * (hem[:, 0].min() + hem[:, 0].max()) - 0.5 * (ring[:, 0].min() + ring[:, 0].max())
        p[:, 0] -= shift * np.clip((pivot[2] - p[:, 2]) / (pivot[2] - z_hem), 0.0, None)
        out[sel] = p
    return out


def body_measurements(body):
    """:class:`patterns.grade.Measurements` of a body in its rest pose, from ``garmentsim.body.measure``'s
    tape-measure sections (the waist where the torso is narrowest, the neck where the neck is: 2.8 cm above the neck
    joint on the default body, which reads GarmentCode's garments best: with the neck joint their tops start 5-8 cm
    low and one dress slides off)."""
    from patterns.grade import Measurements

    from ..body.measure import measure
    from ..errors import BodyError

    try:
        m = measure(body.rest_vertices, body.faces, body.joints)
    except (ValueError, IndexError) as e:
        raise BodyError(f"cannot measure body '{body.name}' for grading (torso sections not found: {e})") from None
    if "neck_height" not in m:
        raise BodyError(f"cannot measure body '{body.name}' for grading: no neck found")
    return Measurements.from_dict(m)


def grade_to_body(pattern, body, source):
    """``pattern`` graded from the body it was drafted for onto ``body`` (:func:`patterns.grade.grade`).

    Args:
        pattern: A :class:`patterns.Pattern` (or anything :func:`patterns.load` takes).
        body: The :class:`Body` to grade onto (measured in its rest pose).
        source: The body the pattern was drafted for: :class:`patterns.grade.Measurements`, another :class:`Body`,
            or a GarmentCode body file (``assets/bodies/mean_all.yaml`` for GarmentCode's own files).

    A GarmentCode file stands with its floor at 0, and so does its graded copy: :func:`fit_placement` then places it
    by its landmarks, as any GarmentCode file, deciding top or bottom in the graded heights. A built-in pattern is
    placed on our default body, so its floor is the default body's, whatever ``source`` says it was drafted for; its
    graded copy stands on ``body``'s floor.
    """
    import patterns
    from patterns.grade import Measurements, grade

    from ..body.body import Body

    pattern = patterns.load(pattern)
    if not isinstance(source, Measurements):
        source = body_measurements(source) if hasattr(source, "rest_vertices") else Measurements.from_garmentcode(
            source)
    if is_foreign(pattern):  # floor at 0 before and after; the fit then places it on the body by its landmarks
        return grade(pattern, source, body_measurements(body))
    # ours stands on the default body's floor; graded, on the target's (the fit keeps built-in placements)
    return grade(pattern, source, body_measurements(body), source_floor=body_landmarks(Body.default())["floor"],
                 target_floor=body_landmarks(body)["floor"])


def turn_over_panels(pm, positions: np.ndarray, body, offset: float = 0.03) -> np.ndarray:
    """Place each panel turned over by design (:func:`~garmentsim.cloth.report.turned_panels`, a lapel) as worn:
    folded over about the line of its vertices stitched to the body panels (reflected across it in its own plane, so
    that its outside faces the body), ``offset`` [m] outside the panels it is sewn to. GarmentCode places a lapel
    flat in front of the neckline, right side out, and the dress phase must then fold it over; which way it folds
    was a coin toss (1 of 4 seeds of ``standing_lapel`` turned both lapels). A panel whose stitched vertices do not
    lie on a line (within a quarter of the mesh spacing, RMS) is left as placed: folding it about a curved seam would
    move the seam off its partner.

    Args:
        pm: The pattern mesh. positions: (V, 3) [m], the other panels placed. body: The body (its rest centroid: the
            side the sewn-to body panels face away from).

    Returns:
        (V, 3) positions [m].
    """
    from .report import BODY_REGIONS, panel_region, turned_panels

    turned = turned_panels(pm.pattern)
    if not turned:
        return positions
    pos = positions.copy()
    vp, pairs = pm.vertex_panel, pm.seam_pairs
    center = body.rest_vertices.mean(0)
    body_panel = np.array([panel_region(n, pm.pattern.panels[n].label) in BODY_REGIONS for n in pm.panel_names], bool)
    for pid, name in enumerate(pm.panel_names):
        if name not in turned:
            continue
        a, b = pairs[:, 0], pairs[:, 1]
        mine_a, mine_b = (vp[a] == pid) & body_panel[vp[b]], (vp[b] == pid) & body_panel[vp[a]]
        own = np.concatenate([a[mine_a], b[mine_b]])
        partner = np.concatenate([b[mine_a], a[mine_b]])
        own_u = np.unique(own)
        if len(own_u) < 2:  # no seam line to fold about (its stitches fell below the mesh resolution): as placed
            continue
        sel = vp == pid
        pts = pos[sel]
        normal = np.linalg.svd(pts - pts.mean(0), full_matrices=False)[2][2]  # the panel's plane
        # outward: as the body panels it is sewn to face (their centroid far from the body's axis; a lapel's own
        # centroid is near the neck, where "away from the body's mean vertex" can point inwards)
        psel = np.isin(vp, np.unique(vp[partner]))
        pc = pos[psel].mean(0)
        pn = np.linalg.svd(pos[psel] - pc, full_matrices=False)[2][2]
        pn = pn if np.dot(pc - center, pn) >= 0 else -pn
        normal = normal if np.dot(normal, pn) >= 0 else -normal
        line0 = pos[own_u].mean(0)
        sv = np.linalg.svd(pos[own_u] - line0, full_matrices=False)
        u = sv[2][0] - np.dot(sv[2][0], normal) * normal
        if np.linalg.norm(u) < 1e-9 or (len(own_u) > 2 and sv[1][1] > 0.25 * pm.resolution * np.sqrt(len(own_u))):
            continue  # a seam across the panel's plane, or a curved one (a fold about it would move the seam)
        u /= np.linalg.norm(u)
        r = pts - line0
        w = r - np.outer(r @ u, u) - np.outer(r @ normal, normal)  # in the plane, across the line
        pts = pts - 2.0 * w
        # depth: offset outside the stitched partners, along the panel's outward normal
        depth = np.dot(pos[partner].mean(0) - pts[np.isin(np.flatnonzero(sel), own)].mean(0), normal)
        pos[sel] = pts + (depth + offset) * normal
    return pos


def top_threshold(pattern) -> float:
    """Height [m] above which a GarmentCode garment's bodice reaches if it is a top: :data:`GC_TOP_MIN_Z` on
    GarmentCode's body, where that height maps to once the pattern is graded onto another (a graded top on a short
    body reaches lower, and would otherwise be taken for a bottom and put on at the waist)."""
    graded = (pattern.properties or {}).get("graded")
    if not graded:
        return GC_TOP_MIN_Z
    from patterns.grade import Measurements, height_map

    zmap = height_map(Measurements.from_dict(graded["source"]), Measurements.from_dict(graded["target"]))
    z0, z1 = float(graded.get("source_floor", 0.0)), float(graded.get("target_floor", 0.0))
    return z1 + float(zmap(GC_TOP_MIN_Z - z0))


def fit_placement(pm, body) -> np.ndarray:
    """(V, 3) initial positions of a :class:`PatternMesh` on ``body``."""
    pos = pm.positions_3d.copy()
    if not is_foreign(pm.pattern):
        return center_legs(pm, pos, body)
    lm = body_landmarks(body)
    lo, hi = pos.min(0), pos.max(0)
    shift = np.array([lm["axis_x"] - 0.5 * (lo[0] + hi[0]), lm["axis_y"] - 0.5 * (lo[1] + hi[1]), 0.0])
    pos = pos + shift
    core = core_panels(pm, pos, lm["axis_x"])
    if not core.any():
        core[:] = True
    top = pos[np.isin(pm.vertex_panel, np.flatnonzero(core)), 2].max()
    if top >= top_threshold(pm.pattern):  # a top: the highest point of its bodice (the neck side points) to our neck
        pos[:, 2] += lm["neck"] + 0.01 - top
    else:  # a bottom: the waistline to our waist
        pos[:, 2] += lm["waist"] - top
    pos = attach_to_core(pm, pos, core)
    # the core panels brought in to the clearance first: GarmentCode places them round its own, bigger body
    pos = clear_panels(pm, center_legs(pm, pos, body), body, snug=core)
    turned = turn_over_panels(pm, pos, body)
    return pos if turned is pos else clear_panels(pm, turned, body)
