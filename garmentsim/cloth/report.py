"""``DrapeReport``: quality measurements of a simulated garment and the gates a usable drape must pass.

Every gate is a measurement that a bad drape makes fail (``tests/test_report.py`` feeds the report drapes known to
be bad, one defect each):

- ``penetration`` / ``deep_penetration``: how deep cloth vertices sit inside the body (the sign comes from the
  winding number, so no search radius can hide a deep vertex).
- ``seam_gap``: the largest seam-pair gap that physics left, measured *before* the weld engages (a seam still open
  then is not welded and stays open) and again at the end.
- ``strain`` / ``stretch_tail`` / ``torn_edge``: the 95th and the 99.9th percentile of edge stretch, and the worst
  edge (the tail is where a torn hem corner or a caught edge shows; no fabric stretches 40 % under gravity).
- ``body_crossing`` / ``self_intersection``: cloth edges through the body with both ends outside it (a limb poking
  through the cloth between vertices) and cloth edges through the cloth, per 1,000 edges. GarmentCodeData rejects a
  drape above 35 body-crossing edges or 300 self-intersections on its 1 cm meshes (``default_sim_props.yaml``:
  ``max_body_collisions``, ``max_self_collisions``); our T-shirt meshed at 1 cm has 29,004 edges, so the limits
  are 1.2 and 10.3 per 1,000 edges at any resolution.
- ``placement``: each panel ends near the body part its label (or, for a GarmentCode file without labels, its
  name) names: torso panels around the torso, sleeves around their arm, legs around their leg, a hood behind the
  head.
- ``inside_out``: no panel faces the body with its outside; a panel sewn to the garment's body panels wrong side to
  right side (GarmentCode's ``right_wrong`` stitches: a lapel) is turned over by design and must face the body with
  its outside.
- ``slid``: no panel sank more than 8 cm while the garment was put on in the rest pose (a top sliding off the
  shoulders, a hood falling onto a shoulder, a skirt falling off the waist).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field

import numpy as np
import warp as wp

from . import kernels as K

#: Default gates: name -> (report field, maximum allowed).
GATES = {
    "penetration": ("penetration_p99_mm", 2.0),
    "deep_penetration": ("penetration_max_mm", 10.0),
    "seam_gap": ("seam_gap_max_mm", 3.0),
    "strain": ("stretch_p95", 0.05),
    "stretch_tail": ("stretch_p999", 0.20),
    "torn_edge": ("stretch_max", 0.40),
    "body_crossing": ("body_crossing_per_kedge", 1.2),
    "self_intersection": ("self_intersections_per_kedge", 10.3),
    "placement": ("misplaced_panel_count", 0),
    "inside_out": ("inside_out_panel_count", 0),
    "slid": ("dress_drop_max_mm", 80.0),
}
#: An edge stretched above this counts in :attr:`DrapeReport.overstretched_edges`.
OVERSTRETCH = 0.20

#: Body parts (``garmentsim.body.PART_NAMES``) a panel of each region may lie nearest to, and the parts of which at
#: least :data:`OWN_PART_FRACTION` of a limb panel's vertices must lie nearest to (its own limb, not the torso).
REGION_PARTS = {
    "torso": ("torso", "upperarm.L", "upperarm.R", "thigh.L", "thigh.R"),
    "arm.L": ("upperarm.L", "forearm.L", "hand.L", "torso"),
    "arm.R": ("upperarm.R", "forearm.R", "hand.R", "torso"),
    "leg.L": ("thigh.L", "shin.L", "foot.L", "torso"),
    "leg.R": ("thigh.R", "shin.R", "foot.R", "torso"),
    "lower": ("torso", "thigh.L", "thigh.R", "shin.L", "shin.R", "foot.L", "foot.R"),
    "head": ("head", "torso"),
    "collar": ("torso", "head"),  # round the neck, where the head's part meets the torso's
}
REGION_OWN = {"arm.L": ("upperarm.L", "forearm.L", "hand.L"), "arm.R": ("upperarm.R", "forearm.R", "hand.R"),
              "leg.L": ("thigh.L", "shin.L", "foot.L"), "leg.R": ("thigh.R", "shin.R", "foot.R"), "head": ("head",)}
#: A panel is placed when at least this fraction of its vertices lie nearest its region's parts ...
REGION_FRACTION = 0.6
#: ... and (limbs, hoods) this fraction nearest its own limb.
OWN_PART_FRACTION = 0.2
#: A panel is inside out when fewer than this fraction of its faces (by area) face away from the body.
OUTWARD_FRACTION = 0.5


def panel_region(name: str, label: str | None) -> str | None:
    """The body region a panel is made for, from its label (``torso``, ``arm.L``, ``leg.R``, ...) or, for a
    GarmentCode file without labels, its name (``left_sleeve_f`` -> ``arm.L``, ``hood_right`` -> ``head``,
    ``right_collar_front`` -> ``collar``, ``skirt_front`` -> ``lower``); ``None`` when neither says (the panel is
    not checked)."""
    lab = (label or "").strip()
    if lab in REGION_PARTS:
        return lab
    n = name.lower()
    side = "L" if ("left" in n or n.endswith("_l") or "_l_" in n) else "R" if (
        "right" in n or n.endswith("_r") or "_r_" in n) else None
    if "hood" in n or "collar" in n or "lapel" in n:
        return "head" if "hood" in n else "collar"
    if any(k in n for k in ("sleeve", "cuff", "arm")):
        return f"arm.{side}" if side else None
    if any(k in n for k in ("pant", "leg", "trouser", "short")):
        return f"leg.{side}" if side else "lower"
    if any(k in n for k in ("skirt", "wb", "waistband")):
        return "lower"
    if any(k in n for k in ("torso", "bodice", "front", "back", "top", "shirt")):
        return "torso"
    return None


#: Regions of a garment's body panels (those a turned-over panel is sewn to).
BODY_REGIONS = ("torso", "lower", "leg.L", "leg.R")


def turned_panels(pattern) -> set[str]:
    """Panels turned over by design: each is not a body panel (:data:`BODY_REGIONS`) and is sewn to body panels by
    ``right_wrong`` stitches only (its wrong side to their right side, as GarmentCode sews a lapel onto the front
    neckline), so worn as designed it faces the body with its outside."""
    region = {n: panel_region(n, p.label) for n, p in pattern.panels.items()}
    rw: dict[str, list[bool]] = {}
    for st in pattern.stitches:
        for me, other in ((st.a.panel, st.b.panel), (st.b.panel, st.a.panel)):
            if region[me] not in BODY_REGIONS and region[other] in BODY_REGIONS:
                rw.setdefault(me, []).append(bool(st.right_wrong))
    return {n for n, flags in rw.items() if all(flags)}


@dataclass
class DrapeReport:
    """Quality of a drape. Lengths in millimeters, strain as a fraction.

    Attributes:
        penetration_max_mm, penetration_p99_mm: depth of cloth vertices inside the body.
        body_crossing_edges: cloth edges with both ends outside the body whose segment passes through it.
        self_intersections: cloth edges crossing a non-adjacent cloth triangle.
        edge_count: mesh edges (the per-1,000-edge rates below divide by it).
        body_crossing_per_kedge, self_intersections_per_kedge: the two counts per 1,000 edges (the gated values).
        seam_gap_max_mm: largest gap between seam partners, before the weld engaged or at the end (whichever is
            larger). seam_gap_at_weld_mm: the largest gap when the weld engaged (``nan``: not measured).
        open_seam_pairs: seam pairs whose gap was above the seam gate when the weld engaged (left unwelded).
        stretch_p50, stretch_p95, stretch_p999, stretch_max: edge stretch ``max(|e| / |e_rest| - 1, 0)``
            (compression shows up as buckling, which real fabric does too).
        overstretched_edges: edges stretched above :data:`OVERSTRETCH`.
        strain_p50, strain_p95, strain_max: absolute edge strain ``| |e| / |e_rest| - 1 |``.
        panels: per panel: its region, the fraction of its vertices nearest the region's parts (``on_region``) and
            nearest its own limb (``on_own``), the area fraction of its faces facing away from the body
            (``outward``), and ``turned`` (True) for a panel turned over by design (:func:`turned_panels`).
        misplaced_panels, inside_out_panels: names of the panels failing those checks (and their counts, gated).
        dress_drop_mm: per panel, how far it sank while dressing (median over its vertices; ``nan``: not
            measured). dress_drop_max_mm: the largest of them (gated).
        finite: no NaN or inf in the positions.
        frames, wall_time_s: per phase (dress, pose, settle).
        static: per phase, whether it ended static (True) or at its frame cap.
        failed: names of the failed gates (empty: the drape passes).
    """

    penetration_max_mm: float = 0.0
    penetration_p99_mm: float = 0.0
    body_crossing_edges: int = 0
    self_intersections: int = 0
    edge_count: int = 0
    body_crossing_per_kedge: float = 0.0
    self_intersections_per_kedge: float = 0.0
    seam_gap_max_mm: float = 0.0
    seam_gap_at_weld_mm: float = math.nan
    open_seam_pairs: int = 0
    stretch_p50: float = 0.0
    stretch_p95: float = 0.0
    stretch_p999: float = 0.0
    stretch_max: float = 0.0
    overstretched_edges: int = 0
    strain_p50: float = 0.0
    strain_p95: float = 0.0
    strain_max: float = 0.0
    panels: dict = field(default_factory=dict)
    misplaced_panels: list = field(default_factory=list)
    inside_out_panels: list = field(default_factory=list)
    misplaced_panel_count: int = 0
    inside_out_panel_count: int = 0
    dress_drop_mm: dict = field(default_factory=dict)
    dress_drop_max_mm: float = 0.0
    finite: bool = True
    frames: dict = field(default_factory=dict)
    wall_time_s: dict = field(default_factory=dict)
    static: dict = field(default_factory=dict)
    failed: list = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return not self.failed

    def to_dict(self) -> dict:
        return asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, d: dict) -> DrapeReport:
        known = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in d.items() if k in known})  # reports saved before a field was added load

    def summary(self) -> str:
        s = (f"penetration p99 {self.penetration_p99_mm:.2f} mm (max {self.penetration_max_mm:.1f}), "
             f"seam gap {self.seam_gap_max_mm:.2f} mm ({self.open_seam_pairs} open), stretch p95 "
             f"{self.stretch_p95 * 100:.2f} % p99.9 {self.stretch_p999 * 100:.1f} % (max {self.stretch_max * 100:.1f} "
             f"%, {self.overstretched_edges} edges > {OVERSTRETCH * 100:.0f} %), body-crossing edges "
             f"{self.body_crossing_edges}, self-intersections {self.self_intersections} (of {self.edge_count} edges)")
        if self.misplaced_panels:
            s += f", misplaced: {', '.join(self.misplaced_panels)}"
        if self.inside_out_panels:
            s += f", inside out: {', '.join(self.inside_out_panels)}"
        if self.dress_drop_mm:
            worst = max(self.dress_drop_mm, key=self.dress_drop_mm.get)
            s += f", sank {self.dress_drop_max_mm / 10:.1f} cm dressing ({worst})"
        return s + (f"; FAILED: {', '.join(self.failed)}" if self.failed else "; passes the gates")


def seam_gaps(q: np.ndarray, seam_pairs: np.ndarray) -> np.ndarray:
    """(S,) distances [m] between the seam partners ``seam_pairs`` (S, 2) of positions ``q`` (V, 3)."""
    if len(seam_pairs) == 0:
        return np.zeros(0)
    return np.linalg.norm(q[seam_pairs[:, 0]] - q[seam_pairs[:, 1]], axis=1)


def face_normals(q: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (F, 3) and areas (F,) [m^2] of triangles ``faces`` (F, 3) of positions ``q`` (V, 3)."""
    import trimesh

    tri = q[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(n, axis=1)
    return trimesh.util.unitize(n), area


def check_panels(q: np.ndarray, pattern_mesh, faces: np.ndarray, vertex_part: np.ndarray, face_closest: np.ndarray,
                 part_names) -> dict:
    """Per panel: region, fraction of vertices nearest its region's and its own limb's parts, outward area fraction.

    Args:
        q: (V, 3) cloth positions [m]. pattern_mesh: its :class:`patterns.PatternMesh` (panels, labels).
        faces: (F, 3) cloth triangles. vertex_part: (V,) index into ``part_names`` of each vertex's nearest body
            part (-1: none). face_closest: (F, 3) closest body point of each face centroid [m]. part_names: the
            body's part names.
    """
    normals, area = face_normals(q, faces)
    away = np.einsum("ij,ij->i", normals, q[faces].mean(1) - face_closest) > 0
    face_panel = pattern_mesh.vertex_panel[faces[:, 0]]
    idx = {n: i for i, n in enumerate(part_names)}
    turned = turned_panels(pattern_mesh.pattern)
    out = {}
    for pid, name in enumerate(pattern_mesh.panel_names):
        sel = pattern_mesh.vertex_panel == pid
        fsel = face_panel == pid
        region = panel_region(name, pattern_mesh.pattern.panels[name].label)
        a = area[fsel]
        rec = {"region": region, "outward": float((a * away[fsel]).sum() / max(a.sum(), 1e-12))}
        if name in turned:
            rec["turned"] = True
        if region is not None and sel.any():
            parts = vertex_part[sel]
            rec["on_region"] = float(np.isin(parts, [idx[p] for p in REGION_PARTS[region]]).mean())
            if region in REGION_OWN:
                rec["on_own"] = float(np.isin(parts, [idx[p] for p in REGION_OWN[region]]).mean())
        out[name] = rec
    return out


def measure_drape(q: np.ndarray, model, body_mesh, *, body_face_part: np.ndarray | None = None,
                  weld_gaps: np.ndarray | None = None, dress_drops: dict | None = None,
                  gates: dict | None = None) -> DrapeReport:
    """Measure a drape against its gates.

    Args:
        q: (V, 3) cloth positions [m].
        model: The :class:`ClothModel` (edges, rest lengths, seams, faces, its pattern mesh).
        body_mesh: The body's closed ``wp.Mesh`` at its current pose.
        body_face_part: (F_body,) index into ``garmentsim.body.PART_NAMES`` of each body face; without it the
            placement gate is not measured (a static mesh body has no parts).
        weld_gaps: (S,) seam-pair gaps [m] when the weld engaged (:func:`seam_gaps`), if the drape welded.
        dress_drops: Per panel, how far [m] it sank while dressing (``garmentsim.cloth.drape.panel_drops``).
        gates: Gate limits (default :data:`GATES`).
    """
    from ..body.body import PART_NAMES

    gates = GATES if gates is None else gates
    dev = body_mesh.device  # the model may live elsewhere (a batch builds its samples' models on the host)
    rep = DrapeReport()
    rep.finite = bool(np.all(np.isfinite(q)))
    rep.edge_count = int(len(model.edges))
    if not rep.finite:
        rep.failed = ["nan"] + list(gates.keys())
        for f in ("penetration_max_mm", "penetration_p99_mm", "seam_gap_max_mm", "strain_p50", "strain_p95",
                  "strain_max", "stretch_p50", "stretch_p95", "stretch_p999", "stretch_max"):
            setattr(rep, f, math.inf)
        return rep
    n = len(q)
    qa = wp.array(q.astype(np.float32), dtype=wp.vec3, device=dev)
    sd = wp.zeros(n, dtype=wp.float32, device=dev)
    face = wp.zeros(n, dtype=wp.int32, device=dev)
    wp.launch(K.query_body_surface, dim=n, inputs=[qa, body_mesh.id], outputs=[sd, face, wp.zeros_like(qa)],
              device=dev)
    sd_np = sd.numpy()
    depth = np.maximum(-sd_np, 0.0) * 1000.0
    rep.penetration_max_mm = float(depth.max())
    rep.penetration_p99_mm = float(np.percentile(depth, 99))
    # edges through the body with both ends outside it (an end inside is the penetration gates' business)
    e = model.edges
    edges = wp.array(e.astype(np.int32), dtype=wp.int32, device=dev)
    hits = wp.zeros(len(e), dtype=wp.int32, device=dev)
    none = wp.full((1, 3), -1, dtype=wp.int32, device=dev)
    wp.launch(K.count_segment_hits, dim=len(e), inputs=[qa, edges, body_mesh.id, none], outputs=[hits], device=dev)
    outside = sd_np > 0.0
    rep.body_crossing_edges = int((hits.numpy().astype(bool) & outside[e[:, 0]] & outside[e[:, 1]]).sum())
    tri = wp.array(model.faces.astype(np.int32), dtype=wp.int32, device=dev)
    cloth = wp.Mesh(points=qa, indices=tri.flatten())
    wp.launch(K.count_segment_hits, dim=len(e), inputs=[qa, edges, cloth.id, tri], outputs=[hits], device=dev)
    rep.self_intersections = int(hits.numpy().sum())
    k = max(rep.edge_count, 1) / 1000.0
    rep.body_crossing_per_kedge = rep.body_crossing_edges / k
    rep.self_intersections_per_kedge = rep.self_intersections / k
    # seams: what physics left before the weld, and at the end
    sp = model.seam_pairs_np
    final = seam_gaps(q, sp)
    gap = float(final.max()) if len(final) else 0.0
    if weld_gaps is not None and len(weld_gaps):
        rep.seam_gap_at_weld_mm = float(np.max(weld_gaps) * 1000.0)
        rep.open_seam_pairs = int((weld_gaps * 1000.0 > gates.get("seam_gap", ("", 3.0))[1]).sum())
        gap = max(gap, float(np.max(weld_gaps)))
    rep.seam_gap_max_mm = gap * 1000.0
    # stretch and its tail
    signed = np.linalg.norm(q[e[:, 0]] - q[e[:, 1]], axis=1) / model.edge_rest - 1.0
    for prefix, v in (("strain", np.abs(signed)), ("stretch", np.maximum(signed, 0.0))):
        setattr(rep, f"{prefix}_p50", float(np.percentile(v, 50)))
        setattr(rep, f"{prefix}_p95", float(np.percentile(v, 95)))
        setattr(rep, f"{prefix}_max", float(v.max()))
    rep.stretch_p999 = float(np.percentile(np.maximum(signed, 0.0), 99.9))
    rep.overstretched_edges = int((signed > OVERSTRETCH).sum())
    # worn as designed: each panel near its body part, its outside away from the body
    faces = model.faces
    fq = wp.array(q[faces].mean(1).astype(np.float32), dtype=wp.vec3, device=dev)
    fsd = wp.zeros(len(faces), dtype=wp.float32, device=dev)
    fface = wp.zeros(len(faces), dtype=wp.int32, device=dev)
    fcp = wp.zeros(len(faces), dtype=wp.vec3, device=dev)
    wp.launch(K.query_body_surface, dim=len(faces), inputs=[fq, body_mesh.id], outputs=[fsd, fface, fcp], device=dev)
    face_np = face.numpy()
    vpart = np.full(n, -1, np.int64)
    if body_face_part is not None:
        ok = face_np >= 0
        vpart[ok] = np.asarray(body_face_part)[face_np[ok]]
    pm = model.pattern_mesh
    rep.panels = check_panels(q, pm, faces, vpart, fcp.numpy().astype(np.float64), PART_NAMES)
    for name, rec in rep.panels.items():
        if body_face_part is not None and "on_region" in rec:
            bad = rec["on_region"] < REGION_FRACTION or rec.get("on_own", 1.0) < OWN_PART_FRACTION
            if rec["region"] == "head" and not bad:  # a hood hangs behind the head (the body faces -y)
                head = np.asarray(body_face_part) == PART_NAMES.index("head")
                sel = pm.vertex_panel == pm.panel_names.index(name)
                bad = bool(head.any()) and q[sel, 1].mean() < _head_center_y(body_mesh, head)
            if bad:
                rep.misplaced_panels.append(name)
        if (rec["outward"] < OUTWARD_FRACTION) != rec.get("turned", False):  # a turned panel faces the body
            rep.inside_out_panels.append(name)
    if dress_drops:
        rep.dress_drop_mm = {k: v * 1000.0 for k, v in dress_drops.items()}
        rep.dress_drop_max_mm = max(rep.dress_drop_mm.values())
    rep.misplaced_panel_count = len(rep.misplaced_panels)
    rep.inside_out_panel_count = len(rep.inside_out_panels)
    rep.failed = [name for name, (attr, limit) in gates.items() if getattr(rep, attr) > limit]
    return rep


def _head_center_y(body_mesh, head_faces: np.ndarray) -> float:
    pts = body_mesh.points.numpy()
    idx = body_mesh.indices.numpy().reshape(-1, 3)[head_faces]
    return float(pts[idx.ravel(), 1].mean())


def body_face_parts(body) -> np.ndarray | None:
    """(F,) part index of each body face (its first vertex's part), or ``None`` for a body without a part
    segmentation (a static mesh: every vertex is "torso")."""
    parts = getattr(body, "parts", None)
    if parts is None or len(np.unique(parts)) < 2:
        return None
    return np.asarray(parts)[np.asarray(body.faces)[:, 0]].astype(np.int64)


@dataclass
class SeamJunction:
    """Where sewn panel corners meet (a seam group of panel-outline corners), and the angles they bring.

    Attributes:
        vertices: the pattern-mesh vertices sewn together there.
        panels: their panels.
        angles: (n,) each vertex's angle in its flat panel [deg].
        total: the angle the sewn surface gets there [deg].
        expected: 180 on the garment's edge (a straight waistline, hem or neckline), 360 inside (a flat surface).
    """

    vertices: list
    panels: list
    angles: list
    total: float
    expected: float

    @property
    def excess(self) -> float:
        """``total - expected`` [deg]: 0 where the sewn garment is flat there; far from 0, the cloth must stretch
        or buckle around the point whatever the simulator does (a notch in a waistline, a cone under an arm)."""
        return self.total - self.expected


def seam_junctions(pattern_mesh, *, min_excess: float = 0.0) -> list[SeamJunction]:
    """Angle sums at the points where seams meet panel corners, from the flat pattern alone, worst first.

    Pattern drafting makes seams meet hems, waistlines and armholes at right angles so that the sewn corners add up
    to a straight edge (180 degrees) or a flat point (360 degrees). Where they do not, the drape cannot be flat there:
    the report's stretch tail concentrates at such points.

    Args:
        pattern_mesh: The :class:`patterns.PatternMesh`.
        min_excess: Only junctions with ``|excess|`` above this [deg].
    """
    from .builder import seam_groups

    pm = pattern_mesh
    r, f = pm.rest_2d, pm.faces.astype(np.int64)
    angle = np.zeros(pm.n_vertices)
    for k in range(3):
        a, b, c = f[:, k], f[:, (k + 1) % 3], f[:, (k + 2) % 3]
        u, w = r[b] - r[a], r[c] - r[a]
        cos = (u * w).sum(1) / np.maximum(np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1), 1e-30)
        np.add.at(angle, a, np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    seams = pm.seam_pairs.astype(np.int64).reshape(-1, 2)
    group, offsets, members = seam_groups(seams, pm.n_vertices)
    # mesh boundary edges (one face); one whose far end is on no seam is an unsewn edge of the garment
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(e, axis=0, return_counts=True)
    border = uniq[count == 1]
    out = []
    for g in range(len(offsets) - 1):
        m = members[offsets[g]:offsets[g + 1]]
        ang = angle[m]
        if (ang > 179.0).all() and (ang < 181.0).all():
            continue  # a seam's interior: straight edges sewn together
        open_edge = False
        for v in m:
            nb = border[(border[:, 0] == v) | (border[:, 1] == v)].ravel()
            open_edge |= bool((group[nb[nb != v]] < 0).any())
        expected = 180.0 if open_edge else 360.0
        j = SeamJunction(vertices=[int(v) for v in m], panels=[pm.panel_names[pm.vertex_panel[v]] for v in m],
                         angles=[float(a) for a in ang], total=float(ang.sum()), expected=expected)
        if abs(j.excess) > min_excess:
            out.append(j)
    return sorted(out, key=lambda j: -abs(j.excess))
