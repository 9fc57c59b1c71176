"""The drape report's gates, fed drapes known to be bad: each defect must fail exactly its gate."""

import copy
import dataclasses

import numpy as np
import pytest
import warp as wp

import patterns
from garmentsim import Body, simulate
from garmentsim.body.body import PART_NAMES
from garmentsim.cloth import GarmentBuilder, SimConfig
from garmentsim.cloth import kernels as K
from garmentsim.cloth.report import body_face_parts, measure_drape, panel_region, turned_panels

FAST = SimConfig(dress_min_s=0.8, dress_max_s=1.2, pose_s=1.0, settle_max_s=0.5)


@pytest.fixture(scope="module")
def good():
    """A coarse T-shirt dressed on the default body: it passes every gate (the baseline each defect breaks)."""
    body = Body.default()
    d = simulate("tshirt", body, None, resolution=0.03, config=FAST)
    assert d.report.passed, d.report.summary()
    model = GarmentBuilder(d.pattern_mesh, body, positions=d.vertices).finalize("cpu")
    return d, model, body_face_parts(body)


def _mesh(v, f):
    return wp.Mesh(points=wp.array(np.asarray(v, np.float32), dtype=wp.vec3),
                   indices=wp.array(np.asarray(f, np.int32).ravel(), dtype=wp.int32))


def _surface(q, mesh):
    n = len(q)
    sd, face, cp = wp.zeros(n, dtype=wp.float32), wp.zeros(n, dtype=wp.int32), wp.zeros(n, dtype=wp.vec3)
    wp.launch(K.query_body_surface, dim=n, inputs=[wp.array(q.astype(np.float32), dtype=wp.vec3), mesh.id],
              outputs=[sd, face, cp])
    return sd.numpy(), face.numpy(), cp.numpy()


def _measure(good, q=None, model=None, body_v=None, body_f=None, parts=None):
    d, m, fp = good
    mesh = _mesh(d.body_vertices if body_v is None else body_v, d.body_faces if body_f is None else body_f)
    return measure_drape(d.vertices if q is None else q, m if model is None else model, mesh,
                         body_face_part=fp if parts is None else parts)


def _panel(d, name):
    return d.pattern_mesh.vertex_panel == d.pattern_mesh.panel_names.index(name)


def test_good_drape_passes_every_gate(good):
    r = _measure(good)
    assert r.passed, r.summary()
    assert r.edge_count == len(good[1].edges) and not r.misplaced_panels and not r.inside_out_panels
    assert r.body_crossing_edges == 0  # the body offset covers the 3 cm edges' sagitta (docs/drape.md)
    assert set(r.panels) == set(good[0].pattern_mesh.panel_names)


def test_vertex_two_cm_inside_fails_penetration(good):
    d = good[0]
    q = d.vertices.copy()
    mesh = _mesh(d.body_vertices, d.body_faces)
    sd, _, cp = _surface(q, mesh)
    front = np.flatnonzero(_panel(d, "front"))
    v0 = front[np.argmin(np.abs(q[front, 2] - 0.25) + np.abs(q[front, 0]))]  # mid-chest
    inward = (cp[v0] - q[v0]) / np.linalg.norm(cp[v0] - q[v0])
    # a smooth dent (sigma 6 cm) whose deepest vertex is 2 cm inside: no edge tears, only penetration
    w = np.exp(-np.sum((q - q[v0]) ** 2, 1) / (2 * 0.06**2))
    q += (sd[v0] + 0.02) * w[:, None] * inward
    r = _measure(good, q)
    assert set(r.failed) == {"penetration", "deep_penetration"}, r.summary()
    assert r.penetration_max_mm == pytest.approx(20.0, abs=1.5)


def test_deep_vertex_is_inside_whatever_the_depth(good):
    # the sign comes from the winding number: a point 12 cm deep (beyond any search radius) is still inside
    d = good[0]
    mesh = _mesh(d.body_vertices, d.body_faces)
    torso = d.body_vertices[np.asarray(Body.default().parts) == PART_NAMES.index("torso")]
    center = 0.5 * (torso.min(0) + torso.max(0))
    sd, _, _ = _surface(np.array([center, center + [0, 0, 5.0]]), mesh)
    assert sd[0] < -0.05 and sd[1] > 4.0


def test_seam_held_one_cm_open_fails_seam_gap(good):
    d, m, _ = good
    q = d.vertices.copy()
    sel = _panel(d, "sleeve_l_front")
    n = np.cross(q[m.faces[:, 1]] - q[m.faces[:, 0]], q[m.faces[:, 2]] - q[m.faces[:, 0]])
    fsel = sel[m.faces[:, 0]]
    out = n[fsel].sum(0) / np.linalg.norm(n[fsel].sum(0))  # the panel's outward side
    q[sel] += 0.01 * out  # the whole panel, rigidly: its seams open by 1 cm and no edge stretches
    r = _measure(good, q)
    assert set(r.failed) == {"seam_gap"}, r.summary()
    assert 9.0 < r.seam_gap_max_mm < 12.0


def test_one_edge_stretched_half_fails_torn_edge(good):
    d, m, _ = good
    q = d.vertices.copy()
    e = m.edges
    front = _panel(d, "front")
    inner = np.flatnonzero(front[e[:, 0]] & front[e[:, 1]] & ~np.isin(e, m.seam_pairs_np).any(1))
    k = inner[len(inner) // 2]
    a, b = e[k]
    target = 1.5 * m.edge_rest[k]
    cur = q[b] - q[a]
    q[b] = q[a] + cur / np.linalg.norm(cur) * target
    r = _measure(good, q)
    assert "torn_edge" in r.failed and set(r.failed) <= {"torn_edge", "stretch_tail"}, r.summary()
    assert r.stretch_max == pytest.approx(0.5, abs=0.02)


def test_limb_poking_through_the_sleeve_fails_body_crossing(good):
    d, m, fp = good
    q = d.vertices.copy()
    mesh = _mesh(d.body_vertices, d.body_faces)
    sd, _, cp = _surface(q, mesh)
    sleeve = np.flatnonzero(_panel(d, "sleeve_l_front"))
    v = sleeve[np.argmin(sd[sleeve])]
    n = (q[v] - cp[v]) / np.linalg.norm(q[v] - cp[v])
    t1 = np.cross(n, [0.0, 0.0, 1.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    # a blade 8 cm wide and 1 mm thin from inside the arm to 1.5 cm outside the cloth, between cloth vertices
    for shift in np.linspace(0.0, 0.012, 13):
        c = cp[v] + t2 * shift
        corners = np.array([c + sa * 0.04 * t1 + sb * 0.0005 * t2 + h * n
                            for h in (-0.01, sd[v] + 0.015) for sa in (-1, 1) for sb in (-1, 1)])
        if not (np.abs((q - c) @ t2) < 0.001).any():
            break
    box = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],
                    [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    nb = len(d.body_vertices)
    bv = np.concatenate([d.body_vertices, corners])
    bf = np.concatenate([d.body_faces, box + nb])
    parts = np.concatenate([fp, np.full(len(box), PART_NAMES.index("upperarm.L"))])
    r = _measure(good, q, body_v=bv, body_f=bf, parts=parts)
    assert set(r.failed) == {"body_crossing"}, r.summary()
    assert r.penetration_max_mm == 0.0 and r.body_crossing_edges >= 4


def test_panel_on_the_wrong_limb_fails_placement(good):
    d, m, _ = good
    # the pattern says the left sleeve; it was sewn (and draped) on the right arm
    pm = copy.deepcopy(d.pattern_mesh)
    pm.pattern.panels["sleeve_r_front"].label = "arm.L"
    wrong = dataclasses.replace(m, pattern_mesh=pm)
    r = _measure(good, model=wrong)
    assert set(r.failed) == {"placement"} and r.misplaced_panels == ["sleeve_r_front"], r.summary()
    assert r.panels["sleeve_r_front"]["on_own"] < 0.05


def test_mirrored_panel_fails_inside_out(good):
    d, m, _ = good
    faces = m.faces.copy()
    sel = _panel(d, "back")[faces[:, 0]]
    faces[sel] = faces[sel][:, ::-1]  # the panel's outside now faces the body
    r = _measure(good, model=dataclasses.replace(m, faces=faces))
    assert set(r.failed) == {"inside_out"} and r.inside_out_panels == ["back"], r.summary()


def test_panel_turned_over_by_design_must_face_the_body_with_its_outside(good):
    # GarmentCode sews a lapel onto the front neckline wrong side to right side: worn as designed it lies turned over,
    # its outside towards the body. A sleeve sewn so to the bodice: as draped (not turned) it fails, turned it passes
    d, m, _ = good
    pm = copy.deepcopy(d.pattern_mesh)
    pm.pattern.stitches = [dataclasses.replace(st, right_wrong=True) if {st.a.panel, st.b.panel} == {"front",
                           "sleeve_r_front"} else st for st in pm.pattern.stitches]
    assert turned_panels(pm.pattern) == {"sleeve_r_front"} and turned_panels(d.pattern_mesh.pattern) == set()
    r = _measure(good, model=dataclasses.replace(m, pattern_mesh=pm))
    assert set(r.failed) == {"inside_out"} and r.inside_out_panels == ["sleeve_r_front"], r.summary()
    assert r.panels["sleeve_r_front"]["turned"] and "turned" not in r.panels["front"]
    faces = m.faces.copy()
    sel = _panel(d, "sleeve_r_front")[faces[:, 0]]
    faces[sel] = faces[sel][:, ::-1]  # turned over
    r = _measure(good, model=dataclasses.replace(m, pattern_mesh=pm, faces=faces))
    assert r.passed, r.summary()


def test_seam_open_when_the_weld_engages_is_not_welded():
    # seams given no time to close: the weld refuses them, and the report says open instead of 0 mm
    cfg = SimConfig(dress_min_s=0.3, dress_max_s=0.3, seam_close_s=0.02, weld_after_s=0.0, hold_s=0.2, pose_s=0.2,
                    settle_max_s=0.1)
    d = simulate("tshirt", Body.default(), None, resolution=0.05, config=cfg)
    r = d.report
    assert r.open_seam_pairs > 0 and "seam_gap" in r.failed, r.summary()
    assert r.seam_gap_at_weld_mm > 3.0


def test_count_segment_hits_and_exclusions():
    # a unit cube; one segment through it, one beside it, one ending on a triangle it is skipped for
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],
                  [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    mesh = _mesh(v, f)
    q = np.array([[0.5, 0.5, -1], [0.5, 0.5, 2], [2, 2, -1], [2, 2, 2]], np.float32)
    hits = wp.zeros(2, dtype=wp.int32)
    seg = wp.array(np.array([[0, 1], [2, 3]], np.int32), dtype=wp.int32)
    wp.launch(K.count_segment_hits, dim=2, inputs=[wp.array(q, dtype=wp.vec3), seg, mesh.id,
                                                   wp.full((1, 3), -1, dtype=wp.int32)], outputs=[hits])
    assert hits.numpy().tolist() == [1, 0]


@pytest.mark.parametrize("name,label,region", [
    ("front", "torso", "torso"), ("sleeve_l_back", "arm.L", "arm.L"), ("left_sleeve_f", None, "arm.L"),
    ("right_sleeve_b", "", "arm.R"), ("hood_left", None, "head"), ("skirt_front", None, "lower"),
    ("pant_l_front", None, "leg.L"), ("wb_back", None, "lower"), ("right_collar_front", None, "collar"),
    ("mystery", None, None)])
def test_panel_region_from_label_or_name(name, label, region):
    assert panel_region(name, label) == region


def test_garment_that_slid_down_while_dressing_fails_slid(good):
    d, m, fp = good
    mesh = _mesh(d.body_vertices, d.body_faces)
    ok = {n: 0.01 for n in d.pattern_mesh.panel_names}
    assert measure_drape(d.vertices, m, mesh, body_face_part=fp, dress_drops=ok).passed
    fell = dict(ok, back=0.15)  # the back panel sank 15 cm while the garment was put on
    r = measure_drape(d.vertices, m, mesh, body_face_part=fp, dress_drops=fell)
    assert set(r.failed) == {"slid"} and r.dress_drop_max_mm == pytest.approx(150.0), r.summary()
    # simulate measures it: the good drape sank by its slack only
    assert d.report.dress_drop_mm and d.report.dress_drop_max_mm < 30.0


def test_body_offset_covers_the_edge_sagitta():
    # 4 mm (the fabric) at 2 cm edges and finer, more on coarser meshes, capped at 1.5 x the thickness
    from garmentsim.cloth.solver import body_offset

    body = Body.default()
    import patterns

    off = {}
    for res in (0.02, 0.03, 0.05):
        pm = patterns.mesh_pattern(patterns.load("tshirt"), res)
        off[res] = body_offset(GarmentBuilder(pm, body).finalize("cpu"))
    assert off[0.02] == pytest.approx(0.004) and 0.0045 < off[0.03] < 0.006 and off[0.05] == pytest.approx(0.006)


def test_seam_junctions_find_corners_that_cannot_lie_flat():
    from garmentsim.cloth.report import seam_junctions
    from patterns.spec import Pattern

    def two_panels(shear_cm: float):
        # p0 a square; p1 a square whose top-left corner is moved sideways: sewn along p0's right edge and p1's left
        # edge, the two top corners meet at 90 + (90 + atan(shear / side)) degrees on the garment's top edge
        s = 30.0
        panels = {"p0": {"translation": [-35, 0, 15], "rotation": [-90, 0, 0],
                         "vertices": [[0, 0], [s, 0], [s, s], [0, s]],
                         "edges": [{"endpoints": [i, (i + 1) % 4]} for i in range(4)]},
                  "p1": {"translation": [5, 0, 15], "rotation": [-90, 0, 0],
                         "vertices": [[0, 0], [s, 0], [s, s], [shear_cm, s]],
                         "edges": [{"endpoints": [i, (i + 1) % 4]} for i in range(4)]}}
        stitches = [[{"panel": "p0", "edge": 1}, {"panel": "p1", "edge": 3}]]
        spec = {"pattern": {"panels": panels, "stitches": stitches},
                "properties": {"units_in_meter": 100, "deepiron": {"test": True}}}
        return patterns.mesh_pattern(Pattern.from_spec(spec), 0.05)

    assert seam_junctions(two_panels(0.0), min_excess=1.0) == []  # right angles: a straight top edge
    bad = seam_junctions(two_panels(10.0), min_excess=1.0)
    # the sheared edge meets the top at 90 + 18.4 degrees and the bottom at 90 - 18.4: a notch and a point
    assert len(bad) == 2 and all(j.expected == 180.0 and sorted(j.panels) == ["p0", "p1"] for j in bad)
    shear = np.degrees(np.arctan2(10.0, 30.0))
    assert sorted(j.excess for j in bad) == [pytest.approx(-shear, abs=0.5), pytest.approx(shear, abs=0.5)]
    # the built-in pants (draft 2): the waistline's side-seam corners add up to 205 degrees at this mesh (draft 1's
    # added up to 265, where its torn-edge samples tore), and no other corner on an edge is 20 degrees off
    pants = seam_junctions(patterns.mesh_pattern(patterns.load("pants"), 0.02), min_excess=20.0)
    sides = [j for j in pants if j.expected == 180.0]
    assert len(sides) == 2 and all(j.total == pytest.approx(205.0, abs=3.0) for j in sides)
    assert all(sorted(j.panels) in (["back_l", "front_l"], ["back_r", "front_r"]) for j in sides)
