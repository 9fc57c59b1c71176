"""Pattern specification, meshing, atlas and bad-input tests."""

import copy
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import patterns
from patterns import PatternError, geometry
from patterns.mesh import edge_segment_counts
from patterns.spec import Pattern


def _square_spec(curvatures=None, units=100):
    """Two 40 cm squares (cm, GarmentCode style) stitched along one side; ``curvatures`` replaces edge 2 of 'a'."""
    sq = [[0, 0], [40, 0], [40, 40], [0, 40]]
    def panel(tx):
        return {"translation": [tx, 100, 20], "rotation": [0, 0, 0], "vertices": [list(map(float, v)) for v in sq],
                "edges": [{"endpoints": [i, (i + 1) % 4]} for i in range(4)]}
    spec = {"pattern": {"panels": {"a": panel(-45), "b": panel(5)},
                        "stitches": [[{"panel": "a", "edge": 1}, {"panel": "b", "edge": 3}]],
                        "panel_order": ["a", "b"]},
            "parameters": {}, "parameter_order": [],
            "properties": {"curvature_coords": "relative", "units_in_meter": units}}
    if curvatures is not None:
        spec["pattern"]["panels"]["a"]["edges"][2]["curvature"] = curvatures
    if units != 100:
        s = units / 100
        for p in spec["pattern"]["panels"].values():
            p["vertices"] = [[x * s, y * s] for x, y in p["vertices"]]
            p["translation"] = [t * s for t in p["translation"]]
    return spec


def _write(tmp_path, spec, name="p_specification.json"):
    f = tmp_path / name
    f.write_text(json.dumps(spec) if not isinstance(spec, str) else spec)
    return f


def assert_same_pattern(p: Pattern, q: Pattern):
    assert p.panel_order == q.panel_order
    for name in p.panel_order:
        a, b = p.panels[name], q.panels[name]
        np.testing.assert_allclose(a.vertices, b.vertices, atol=1e-12)
        np.testing.assert_allclose(a.translation, b.translation, atol=1e-12)
        np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-9)
        assert a.label == b.label
        assert len(a.edges) == len(b.edges)
        for ea, eb in zip(a.edges, b.edges, strict=True):
            assert ea.endpoints == eb.endpoints and ea.label == eb.label
            assert (ea.curvature is None) == (eb.curvature is None)
            if ea.curvature is not None:
                assert ea.curvature.type == eb.curvature.type
                np.testing.assert_allclose(np.hstack([np.ravel(x) for x in ea.curvature.params]).astype(float),
                                           np.hstack([np.ravel(x) for x in eb.curvature.params]).astype(float),
                                           atol=1e-12)
    assert p.stitches == q.stitches


@pytest.mark.parametrize("name", ["tshirt", "pants"])
def test_builtin_round_trip(tmp_path, name):
    p = patterns.load(name)
    f1 = p.save(tmp_path / "a.json")
    q = patterns.load(f1)
    assert_same_pattern(p, q)
    f2 = q.save(tmp_path / "b.json")
    assert f1.read_text() == f2.read_text()  # saving is idempotent


@pytest.mark.parametrize("curv", [
    {"type": "quadratic", "params": [[0.4, 0.2]]},
    {"type": "cubic", "params": [[0.2, 0.15], [0.8, -0.1]]},
    {"type": "circle", "params": [30.0, False, True]},
    {"type": "circle", "params": [25.0, False, False]},
    [0.5, 0.2],  # legacy list form of a quadratic curve
])
def test_round_trip_every_curvature(tmp_path, curv):
    p = patterns.load(_write(tmp_path, _square_spec(curv)))
    q = patterns.load(p.save(tmp_path / "out.json"))
    assert_same_pattern(p, q)
    m = patterns.mesh_pattern(q, 0.05)
    assert len(m.faces) > 0


def test_units_and_axes_conversion(tmp_path):
    p = patterns.load(_write(tmp_path, _square_spec()))
    q = patterns.load(_write(tmp_path, _square_spec(units=1000), "mm.json"))  # same pattern in mm
    assert_same_pattern(p, q)
    a = p.panels["a"]
    np.testing.assert_allclose(a.vertices.max(0), [0.4, 0.4])  # meters
    # GarmentCode (x, y-up, z-front) = (-45, 100, 20) cm -> ours (x, -z, y) m, z-up
    np.testing.assert_allclose(a.translation, [-0.45, -0.20, 1.0])
    np.testing.assert_allclose(a.normal, [0, -1, 0], atol=1e-12)  # a GarmentCode front panel faces -y here


def test_absolute_curvature_coords(tmp_path):
    rel = _square_spec({"type": "quadratic", "params": [[0.5, 0.25]]})
    ab = copy.deepcopy(rel)
    ab["properties"]["curvature_coords"] = "absolute"
    # edge 2 of 'a' runs (40,40)->(0,40); rel (0.5, 0.25) -> abs (20, 40) + 0.25*(0,-40) = (20, 30)
    ab["pattern"]["panels"]["a"]["edges"][2]["curvature"] = {"type": "quadratic", "params": [[20.0, 30.0]]}
    assert_same_pattern(patterns.load(_write(tmp_path, rel, "r.json")), patterns.load(_write(tmp_path, ab, "a.json")))


def test_circle_arc_geometry():
    # GarmentCode/SVG: start (0,0) end (1,0), r=1, small arc, right=1 -> bulges to the right (-y)
    pts = geometry.sample_edge([0, 0], [1, 0], "circle", (1.0, False, True), 8)
    assert pts[4, 1] == pytest.approx(-(1 - np.sqrt(3) / 2), abs=1e-9)
    np.testing.assert_allclose(np.linalg.norm(pts - [0.5, np.sqrt(3) / 2], axis=1), 1.0, atol=1e-12)
    assert geometry.edge_length([0, 0], [1, 0], "circle", (1.0, False, True)) == pytest.approx(np.pi / 3, rel=1e-4)
    big = geometry.sample_edge([0, 0], [1, 0], "circle", (1.0, True, True), 8)
    assert big[4, 1] == pytest.approx(-(np.sqrt(3) / 2 + 1), abs=1e-9)  # large arc: same side, the long way


def test_stitch_default_orientation_is_end_to_start():
    p = patterns.load("tshirt")
    m = patterns.mesh_pattern(p, 0.03)
    s = p.stitches[0]
    ia, ib = m.edge_vertices[(s.a.panel, s.a.edge)], m.edge_vertices[(s.b.panel, s.b.edge)]
    pairs = m.seam_pairs[m.seam_stitch == 0]
    assert tuple(pairs[0]) == (ia[-1], ib[0]) and tuple(pairs[-1]) == (ia[0], ib[-1])


@pytest.mark.parametrize("name", ["tshirt", "pants"])
def test_seam_counts_equal_and_partners_close_in_length(name):
    p = patterns.load(name)
    m = patterns.mesh_pattern(p, 0.015)
    for s_id, s in enumerate(p.stitches):
        ia, ib = m.edge_vertices[(s.a.panel, s.a.edge)], m.edge_vertices[(s.b.panel, s.b.edge)]
        assert len(ia) == len(ib) >= 2
        pairs = m.seam_pairs[m.seam_stitch == s_id]
        assert len(pairs) == len(ia)
        assert len(set(pairs[:, 0])) == len(pairs) and len(set(pairs[:, 1])) == len(pairs)  # one partner each
        # partners sit at the same arc-length fraction: segment lengths along both edges match within 10 %
        la = np.linalg.norm(np.diff(m.rest_2d[pairs[:, 0]], axis=0), axis=1)
        lb = np.linalg.norm(np.diff(m.rest_2d[pairs[:, 1]], axis=0), axis=1)
        np.testing.assert_allclose(la, lb, rtol=0.12)


@pytest.mark.parametrize("name", ["tshirt", "pants"])
@pytest.mark.parametrize("res", [0.01, 0.025])
def test_mesh_quality_and_area(name, res):
    p = patterns.load(name)
    m = patterns.mesh_pattern(p, res)
    assert (m.min_angles >= 20).mean() >= 0.99
    for pid, panel in enumerate(p.ordered_panels):
        tri_area = m.face_areas[m.face_panel == pid].sum()
        true_area = abs(geometry.polygon_area(panel.outline(0.0005)))
        assert tri_area == pytest.approx(true_area, rel=0.01), panel.name
    # boundary vertices are on the outline, attachment vertices exist and lie on it
    assert len(m.attachment) > 0 and np.isin(m.attachment, m.boundary).all()
    # every triangle is counter-clockwise in 2D
    a = m.rest_2d[m.faces[:, 1]] - m.rest_2d[m.faces[:, 0]]
    b = m.rest_2d[m.faces[:, 2]] - m.rest_2d[m.faces[:, 0]]
    assert (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0] > 0).all()


def test_placement_is_rigid():
    p = patterns.load("tshirt")
    m = patterns.mesh_pattern(p, 0.03)
    e = m.edges
    l2 = np.linalg.norm(m.rest_2d[e[:, 0]] - m.rest_2d[e[:, 1]], axis=1)
    l3 = np.linalg.norm(m.positions_3d[e[:, 0]] - m.positions_3d[e[:, 1]], axis=1)
    np.testing.assert_allclose(l2, l3, atol=1e-12)


@pytest.mark.parametrize("name", ["tshirt", "pants"])
def test_atlas_equal_scale_and_mapping(name):
    p = patterns.load(name)
    m = patterns.mesh_pattern(p, 0.03)
    atlas = m.atlas
    # equal scale: UV distances / pattern distances is one constant over all panels
    e = m.edges
    d2 = np.linalg.norm(m.rest_2d[e[:, 0]] - m.rest_2d[e[:, 1]], axis=1)
    duv = np.linalg.norm(m.uv[e[:, 0]] - m.uv[e[:, 1]], axis=1)
    np.testing.assert_allclose(duv / d2, 1 / atlas.side, rtol=1e-9)
    assert (m.uv >= 0).all() and (m.uv <= 1).all()
    # front/back (the largest panels) take the most atlas area
    res = 256
    ids = atlas.panel_id_image(res)
    areas = np.bincount(ids[ids >= 0].ravel(), minlength=len(p.panels))
    largest = np.argsort([-abs(geometry.polygon_area(q.outline(0.002))) for q in p.ordered_panels])[:2]
    assert set(np.argsort(-areas)[:2]) == set(largest)
    # panels do not overlap and keep a gutter: each panel dilated by a third of the gutter never meets another
    from scipy.ndimage import binary_dilation

    px = max(int(atlas.gutter / atlas.side * res / 3), 1)
    for k in range(len(p.panels)):
        grown = binary_dilation(ids == k, iterations=px)
        assert not ((ids >= 0) & (ids != k) & grown).any(), f"panel {k} is within {px} px of another"
    # pixel -> (panel, pattern xy) -> uv lands back in the same pixel
    rows, cols = np.nonzero(ids >= 0)
    pid, xy = atlas.pixel_to_pattern(rows, cols, res)
    inside = pid >= 0
    assert inside.mean() > 0.999 and (pid[inside] == ids[rows, cols][inside]).all()
    for i, name_ in enumerate(p.panel_order):
        sel = pid == i
        uv = atlas.to_uv(name_, xy[sel])
        np.testing.assert_allclose(uv, atlas.pixel_uv(rows[sel], cols[sel], res), atol=1e-9)


def test_atlas_is_deterministic():
    a1 = patterns.Atlas(patterns.load("tshirt"))
    a2 = patterns.Atlas(patterns.load("tshirt"))
    assert a1.side == a2.side and all(np.array_equal(a1.offsets[k], a2.offsets[k]) for k in a1.offsets)


# ------------------------------------------------------------------ bad input
def _expect(tmp_path, spec, *fragments):
    f = _write(tmp_path, spec)
    with pytest.raises(PatternError) as ei:
        patterns.load(f)
    msg = str(ei.value)
    assert str(f) in msg
    for frag in fragments:
        assert frag in msg, msg
    return msg


def test_bad_malformed_json(tmp_path):
    _expect(tmp_path, '{"pattern": {"panels": ', "malformed JSON")


def test_bad_unknown_curvature(tmp_path):
    _expect(tmp_path, _square_spec({"type": "spline", "params": [[0.5, 0.1]]}), "panel 'a'", "edge 2", "spline")


def test_bad_not_closed(tmp_path):
    s = _square_spec()
    s["pattern"]["panels"]["b"]["edges"][1]["endpoints"] = [1, 3]
    _expect(tmp_path, s, "panel 'b'", "edge 1", "not closed")


def test_bad_self_intersecting(tmp_path):
    s = _square_spec()
    s["pattern"]["panels"]["a"]["vertices"] = [[0, 0], [40, 0], [0, 40], [40, 40]]  # bow-tie
    s["pattern"]["stitches"] = []
    _expect(tmp_path, s, "panel 'a'", "self-intersects")


def test_bad_missing_panel_or_edge(tmp_path):
    s = _square_spec()
    s["pattern"]["stitches"][0][1]["panel"] = "ghost"
    _expect(tmp_path, s, "ghost", "missing panel")
    s = _square_spec()
    s["pattern"]["stitches"][0][1]["edge"] = 7
    _expect(tmp_path, s, "panel 'b'", "edge 7", "missing edge")


def test_bad_edge_stitched_twice(tmp_path):
    s = _square_spec()
    s["pattern"]["stitches"].append([{"panel": "a", "edge": 1}, {"panel": "b", "edge": 1}])
    _expect(tmp_path, s, "panel 'a'", "edge 1", "stitched twice")


def test_bad_length_mismatch(tmp_path):
    s = _square_spec()
    s["pattern"]["panels"]["b"]["vertices"] = [[0, 0], [40, 0], [40, 12], [0, 12]]  # 40 cm gathered onto 12
    _expect(tmp_path, s, "panel 'a'", "edge 1", "gather of more than 3x")


def test_gathered_stitch_meshes_with_own_rest_lengths(tmp_path):
    # 40 cm of 'a' gathered onto 25 cm of 'b' (a skirt onto a waistband): same vertex count, each side its own
    # spacing; the drape closes the seam and gathers the longer side (buckling, not stretching)
    s = _square_spec()
    s["pattern"]["panels"]["b"]["vertices"] = [[0, 0], [40, 0], [40, 25], [0, 25]]
    p = patterns.load(_write(tmp_path, s))
    m = patterns.mesh_pattern(p, 0.03)
    ia, ib = m.edge_vertices[("a", 1)], m.edge_vertices[("b", 3)]
    assert len(ia) == len(ib)
    la = np.linalg.norm(np.diff(m.rest_2d[ia], axis=0), axis=1).sum()
    lb = np.linalg.norm(np.diff(m.rest_2d[ib], axis=0), axis=1).sum()
    assert la == pytest.approx(0.40, rel=1e-6) and lb == pytest.approx(0.25, rel=1e-6)


def test_edges_shorter_than_half_the_spacing_are_not_resolved(tmp_path):
    # a square with one corner rounded by a 5.7 mm curve (as GarmentCode rounds its seam junctions): split in two at a
    # 2 cm mesh it made boundary edges of a third of a centimetre, kept whole a 5.7 mm edge among 2 cm ones; below
    # half the spacing it is no segment (its ends are one outline vertex), below one spacing one segment
    s = _square_spec({"type": "quadratic", "params": [[0.5, 0.3]]})
    a = s["pattern"]["panels"]["a"]
    a["vertices"] = [[0, 0], [40, 0], [40, 39.6], [39.6, 40], [0, 40]]
    a["edges"] = [{"endpoints": [i, (i + 1) % 5]} for i in range(5)]
    a["edges"][2]["curvature"] = {"type": "quadratic", "params": [[0.5, 0.3]]}  # the rounded corner
    a["edges"][4]["curvature"] = {"type": "quadratic", "params": [[0.5, 0.05]]}  # a 40 cm curve
    p = patterns.load(_write(tmp_path, s))
    assert 0.0056 < p.panels["a"].edge_length(2) < 0.0060
    c2, c1, c05 = (edge_segment_counts(p, h) for h in (0.02, 0.01, 0.005))
    assert (c2[("a", 2)], c1[("a", 2)], c05[("a", 2)]) == (0, 1, 2)
    assert c2[("a", 4)] == 21 and c2[("a", 0)] == 20
    for h in (0.02, 0.01, 0.005):
        m = patterns.mesh_pattern(p, h)
        e = m.edge_vertices[("a", 2)]
        assert len(e) == c2[("a", 2)] + 1 if h == 0.02 else len(e) >= 2
        bnd = m.rest_2d[m.boundary[m.vertex_panel[m.boundary] == 0]]
        seg = np.linalg.norm(bnd - np.roll(bnd, -1, axis=0), axis=1)
        assert seg.min() >= 0.5 * h - 1e-9, (h, seg.min())
    m = patterns.mesh_pattern(p, 0.02)
    (v,) = m.edge_vertices[("a", 2)]
    assert m.edge_vertices[("a", 3)][0] == v  # the next edge starts at the unresolved one's vertex, the middle of
    assert np.allclose(m.rest_2d[v], [0.398, 0.398])  # its ends


def test_a_stitch_of_two_unresolved_edges_becomes_one_seam_pair(tmp_path):
    # GarmentCode's junction stitches: 4-5 mm edges between two longer stitches, sewn to each other
    s = _square_spec()
    for name in ("a", "b"):
        q = s["pattern"]["panels"][name]
        q["vertices"] = [[0, 0], [40, 0], [40, 20], [40, 20.45], [40, 40], [0, 40]] if name == "a" else \
            [[0, 0], [40, 0], [40, 40], [0, 40], [0, 20.4], [0, 20]]
        q["edges"] = [{"endpoints": [i, (i + 1) % 6]} for i in range(6)]
    s["pattern"]["stitches"] = [[{"panel": "a", "edge": 1}, {"panel": "b", "edge": 5}],
                                [{"panel": "a", "edge": 2}, {"panel": "b", "edge": 4}],
                                [{"panel": "a", "edge": 3}, {"panel": "b", "edge": 3}]]
    p = patterns.load(_write(tmp_path, s))
    m2, m08 = patterns.mesh_pattern(p, 0.02), patterns.mesh_pattern(p, 0.008)
    assert len(m2.edge_vertices[("a", 2)]) == len(m2.edge_vertices[("b", 4)]) == 1
    pairs = m2.seam_pairs[m2.seam_stitch == 1]  # one pair, at the middle of both edges
    assert pairs.shape == (1, 2) and np.allclose(m2.rest_2d[pairs[0]], [[0.40, 0.20225], [0.0, 0.202]])
    assert len(m08.edge_vertices[("a", 2)]) == 2  # a finer mesh resolves it
    assert len(m2.seam_pairs) == len(m2.edge_vertices[("a", 1)]) + len(m2.edge_vertices[("a", 3)]) + 1
    e = m2.edges
    assert np.linalg.norm(m2.rest_2d[e[:, 0]] - m2.rest_2d[e[:, 1]], axis=1).min() > 0.005


def test_unresolved_edges_mesh_a_mirrored_panel_as_its_mirror_image(tmp_path):
    # the run's vertex is the middle of its ends, whichever way round the outline runs: a panel and its mirror image
    # (its edges in the opposite order, as GarmentCode's left and right panels) give mirrored outlines, so their
    # seams get mirrored misfits (with the run's end kept instead, they did not)
    s = _square_spec()
    a = s["pattern"]["panels"]["a"]
    a["vertices"] = [[0, 0], [40, 0], [40, 20], [40, 20.45], [40, 40], [0, 40]]
    a["edges"] = [{"endpoints": [i, (i + 1) % 6]} for i in range(6)]
    b = s["pattern"]["panels"]["b"]
    b["vertices"] = [[-x, y] for x, y in a["vertices"]][::-1]
    b["edges"] = [{"endpoints": [i, (i + 1) % 6]} for i in range(6)]
    s["pattern"]["stitches"] = []
    m = patterns.mesh_pattern(patterns.load(_write(tmp_path, s)), 0.02)
    out = [m.rest_2d[m.boundary[m.vertex_panel[m.boundary] == k]] for k in (0, 1)]
    mirrored = out[1] * [-1, 1]
    assert len(out[0]) == len(out[1])
    assert max(np.min(np.linalg.norm(out[0] - q, axis=1)) for q in mirrored) < 1e-9
    assert np.allclose(out[0][np.argmin(np.abs(out[0][:, 1] - 0.202) + np.abs(out[0][:, 0] - 0.40))], [0.40, 0.20225])


def test_runs_of_short_edges(tmp_path):
    # a run of short edges as long as half a spacing or more (a curve drawn as short straight edges) keeps a segment
    # each; a run shorter in all becomes one vertex
    s = _square_spec()
    a = s["pattern"]["panels"]["a"]
    arc = [[20 + 20 * np.cos(t), 40 + 20 * np.sin(t)] for t in np.linspace(0, np.pi, 41)]  # 40 edges of 1.6 cm
    a["vertices"] = [[0, 0], [40, 0]] + [[float(x), float(y)] for x, y in arc[:-1]] + [[0, 40]]
    a["edges"] = [{"endpoints": [i, (i + 1) % len(a["vertices"])]} for i in range(len(a["vertices"]))]
    s["pattern"]["stitches"] = []
    p = patterns.load(_write(tmp_path, s))
    c = edge_segment_counts(p, 0.04)  # every arc edge is shorter than half the spacing (2 cm)
    arc_edges = range(2, 42)
    assert all(c[("a", k)] == 1 for k in arc_edges)
    m = patterns.mesh_pattern(p, 0.04)
    area = abs(geometry.polygon_area(p.panels["a"].vertices))
    assert m.face_areas[m.face_panel == 0].sum() == pytest.approx(area, rel=1e-9)


def test_a_panel_smaller_than_the_mesh_is_refused(tmp_path):
    s = _square_spec()
    s["pattern"]["panels"]["b"]["vertices"] = [[0, 0], [0.2, 0], [0.2, 0.2], [0, 0.2]]
    s["pattern"]["stitches"] = []
    p = patterns.load(_write(tmp_path, s))
    with pytest.raises(PatternError, match="panel 'b' is smaller than the mesh resolution"):
        patterns.mesh_pattern(p, 0.02)
    s["pattern"]["panels"]["b"]["vertices"] = [[0, 0], [10, 0], [10, 0.002], [0, 0.002]]
    p = patterns.load(_write(tmp_path, s))
    with pytest.raises(PatternError, match="panel 'b' is thinner than the mesh resolution"):
        patterns.mesh_pattern(p, 0.02)


def test_bad_degenerate_edge(tmp_path):
    s = _square_spec()
    s["pattern"]["panels"]["a"]["vertices"] = [[0, 0], [40, 0], [40, 40], [40, 40]]
    s["pattern"]["panels"]["a"]["edges"] = [{"endpoints": [i, (i + 1) % 4]} for i in range(4)]
    s["pattern"]["stitches"] = []
    _expect(tmp_path, s, "panel 'a'", "edge 2", "zero length")


def test_bad_input_cli_one_line_exit_2(tmp_path, capsys):
    from unwarp.cli import main

    f = _write(tmp_path, _square_spec({"type": "spline", "params": [[0.5, 0.1]]}))
    assert main(["patterns", "mesh", str(f), "--out", str(tmp_path / "x.obj")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "spline" in err and "Traceback" not in err
    assert main(["patterns", "show", "no_such_garment", "--out", str(tmp_path / "x.png")]) == 2


# ------------------------------------------------------------------ random polygons
@st.composite
def star_polygons(draw):
    n = draw(st.integers(3, 14))
    angles = np.sort(np.array(draw(st.lists(st.floats(0, 2 * np.pi, allow_nan=False), min_size=n, max_size=n,
                                            unique=True))))
    gaps = np.diff(np.concatenate([angles, [angles[0] + 2 * np.pi]]))
    if gaps.min() < 0.05 or gaps.max() > np.pi - 0.05:
        angles = np.linspace(0, 2 * np.pi, n, endpoint=False) + angles[0]
    radii = np.array(draw(st.lists(st.floats(0.3, 1.0), min_size=n, max_size=n)))
    return np.stack([np.cos(angles) * radii, np.sin(angles) * radii], axis=1) * 0.3  # up to 30 cm


_CLUSTER = np.array([0, 3.0, 3.094, 3.188, 3.282]), np.array([1, 0.3, 0.3, 0.3, 0.3])  # two long edges, three short


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(star_polygons())
@example(poly=np.stack([np.cos(_CLUSTER[0]), np.sin(_CLUSTER[0])], axis=1) * _CLUSTER[1][:, None] * 0.3)
def test_random_simple_polygons_mesh(poly):
    n = len(poly)
    spec = {"pattern": {"panels": {"p": {"vertices": (poly * 100).tolist(),
                                         "edges": [{"endpoints": [i, (i + 1) % n]} for i in range(n)]}},
                        "stitches": []},
            "properties": {"units_in_meter": 100}}
    try:
        pat = Pattern.from_spec(spec)
    except PatternError as e:  # a degenerate draw is reported as such, never crashes elsewhere
        assert "zero" in str(e) or "self-intersects" in str(e)
        return
    # an edge shorter than half the spacing is not resolved (its ends become one outline vertex): the mesh covers
    # its outline exactly, and that outline differs from the polygon by at most those edges' slivers
    lengths = np.array([pat.panels["p"].edge_length(i) for i in range(n)])
    counts = np.array([edge_segment_counts(pat, 0.03)[("p", i)] for i in range(n)])
    area = abs(geometry.polygon_area(pat.panels["p"].vertices))
    slivers = 0.03 * lengths[counts == 0].sum()
    try:
        m = patterns.mesh_pattern(pat, 0.03)
    except PatternError as e:  # refused only when what is left of the outline cannot hold a mesh
        assert ("smaller than" in str(e) and counts.sum() < 3) or ("thinner than" in str(e) and
                                                                   area < 0.01 * 0.03**2 + slivers), str(e)
        return
    assert len(m.faces) > 0
    outline = abs(geometry.polygon_area(m.rest_2d[m.boundary]))
    assert m.face_areas.sum() == pytest.approx(outline, rel=1e-6)
    assert abs(outline - area) <= slivers + 1e-9 * area
    assert (m.min_angles > 0).all()


def _gc_shirt_half():
    """Two torso panels as GarmentCode writes them (cm, y-up): a clockwise back panel with rotation 0, curved edges
    in relative coordinates, and a rotated sleeve."""
    back = {"translation": [0.0, 94.66, -20.0], "rotation": [0.0, 0.0, 0.0],
            "vertices": [[0.0, 0.0], [0.0, 40.58], [12.8474, 45.8967], [17.2284, 44.1553], [17.2892, 43.41],
                         [26.2219, 26.1402], [26.2219, 0.0]],
            "edges": [{"endpoints": [0, 1]},
                      {"endpoints": [1, 2], "curvature": {"type": "quadratic", "params": [[0.15, -0.1]]}},
                      {"endpoints": [2, 3]},
                      {"endpoints": [3, 4], "curvature": {"type": "cubic", "params": [[0.336, 0.0004],
                                                                                      [0.67, 0.0003]]}},
                      {"endpoints": [4, 5], "curvature": {"type": "cubic", "params": [[0.4935, -0.2068],
                                                                                      [0.7926, -0.3511]]}},
                      {"endpoints": [5, 6]}, {"endpoints": [6, 0]}]}
    front = {"translation": [0.0, 94.57, 25.0], "rotation": [0.0, 0.0, 0.0],
             "vertices": [[0.0, 0.0], [28.6905, 0.0], [28.6905, 26.2295], [27.938, 26.2129], [17.2284, 44.2445],
                          [12.8474, 45.986], [0.0, 31.7582]],
             "edges": [{"endpoints": [0, 1]}, {"endpoints": [1, 2]},
                       {"endpoints": [2, 3], "curvature": {"type": "cubic", "params": [[0.3428, 0.0088],
                                                                                       [0.676, 0.0087]]}},
                       {"endpoints": [3, 4], "curvature": {"type": "cubic", "params": [[0.1937, 0.3225],
                                                                                       [0.5004, 0.1823]]}},
                       {"endpoints": [4, 5]},
                       {"endpoints": [5, 6], "curvature": {"type": "quadratic", "params": [[0.5, 0.3]]}},
                       {"endpoints": [6, 0]}]}
    sleeve = {"translation": [53.57, 111.11, 17.5], "rotation": [0.0, 0.0, -50.483],
              "vertices": [[0.0, 0.0], [-31.2048, 0.0], [-22.7649, -21.259], [0.0, -21.259]],
              "edges": [{"endpoints": [0, 1]},
                        {"endpoints": [1, 2], "curvature": {"type": "cubic", "params": [[0.3974, -0.1498],
                                                                                        [0.6592, 0.0259]]}},
                        {"endpoints": [2, 3]}, {"endpoints": [3, 0]}]}
    return {"pattern": {"panels": {"left_btorso": back, "left_ftorso": front, "left_sleeve_f": sleeve},
                        "stitches": [[{"panel": "left_ftorso", "edge": 4}, {"panel": "left_btorso", "edge": 2}],
                                     [{"panel": "left_ftorso", "edge": 1}, {"panel": "left_btorso", "edge": 5}]],
                        "panel_order": ["left_btorso", "left_ftorso", "left_sleeve_f"]},
            "parameters": {}, "parameter_order": [],
            "properties": {"curvature_coords": "relative", "normalize_panel_translation": False,
                           "normalized_edge_loops": True, "units_in_meter": 100}}


def test_garmentcode_file_loads_meshes_round_trips(tmp_path):
    f = _write(tmp_path, _gc_shirt_half(), "shirt_mean_specification.json")
    p = patterns.load(f)
    assert p.name == "shirt_mean"
    assert geometry.polygon_area(p.panels["left_btorso"].vertices) < 0  # clockwise outline accepted as is
    m = patterns.mesh_pattern(p, 0.02)
    assert (m.min_angles >= 20).mean() >= 0.99
    for pid, panel in enumerate(p.ordered_panels):
        assert m.face_areas[m.face_panel == pid].sum() == pytest.approx(
            abs(geometry.polygon_area(panel.outline(0.0005))), rel=0.01)
    # the sleeve is rotated -50.483 deg about GarmentCode's z (= our -y); its first edge points down-left
    e = p.panels["left_sleeve_f"].to_world([[0, 0], [-0.312048, 0]])
    d = (e[1] - e[0]) / np.linalg.norm(e[1] - e[0])
    a = np.deg2rad(-50.483)
    np.testing.assert_allclose(d, [-np.cos(a), 0, -np.sin(a)], atol=1e-9)
    q = patterns.load(p.save(tmp_path / "again_specification.json"))
    assert_same_pattern(p, q)


def test_resolution_beyond_memory_is_refused_before_meshing():
    from patterns.mesh import estimate_vertex_count, max_mesh_vertices

    p = patterns.load("tshirt")
    n = patterns.mesh_pattern(p, 0.03).n_vertices
    assert 0.9 * n < estimate_vertex_count(p, 0.03) < 1.1 * n  # within 10 %, as docs/patterns.md says
    with pytest.raises(PatternError, match=r"resolution 0.0001 m: the tshirt mesh would have about [\d,]+ vertices"):
        patterns.mesh_pattern(p, 0.0001)  # refused up front (meshing it would run for minutes)
    assert estimate_vertex_count(p, 0.0001) > max_mesh_vertices()


def _mirrored(panel: dict) -> dict:
    """A GarmentCode panel's mirror image across the body's midline (x -> -x), as its files draw right halves."""
    out = json.loads(json.dumps(panel))
    out["translation"][0] = -out["translation"][0]
    out["vertices"] = [[-x, y] for x, y in out["vertices"]]
    for e in out["edges"]:
        if "curvature" in e:
            e["curvature"]["params"] = [[t, -o] for t, o in e["curvature"]["params"]]
    if "rotation" in out:
        out["rotation"] = [out["rotation"][0], -out["rotation"][1], -out["rotation"][2]]
    return out


def _gc_hoody():
    """A GarmentCode-style hooded top: the shirt's torso halves on both sides, and a hood of two side panels in
    the body's sagittal planes at the sides of the head (rotated +-90 degrees about the vertical), each sewn to its
    side's front neckline."""
    half = _gc_shirt_half()["pattern"]["panels"]
    hood = {"translation": [10.8, 149.4, -11.6], "rotation": [0.0, 90.0, 0.0],
            "vertices": [[0.0, 0.0], [-22.0, 0.0], [-22.0, 36.0], [0.0, 36.0]],
            "edges": [{"endpoints": [0, 1]}, {"endpoints": [1, 2]}, {"endpoints": [2, 3]}, {"endpoints": [3, 0]}]}
    panels = {"left_btorso": half["left_btorso"], "left_ftorso": half["left_ftorso"], "left_hood": hood,
              "right_btorso": _mirrored(half["left_btorso"]), "right_ftorso": _mirrored(half["left_ftorso"]),
              "right_hood": _mirrored(hood)}
    stitches = []
    for side in ("left", "right"):
        stitches += [[{"panel": f"{side}_ftorso", "edge": 4}, {"panel": f"{side}_btorso", "edge": 2}],
                     [{"panel": f"{side}_ftorso", "edge": 1}, {"panel": f"{side}_btorso", "edge": 5}],
                     [{"panel": f"{side}_ftorso", "edge": 5}, {"panel": f"{side}_hood", "edge": 0}]]
    stitches += [[{"panel": "left_ftorso", "edge": 6}, {"panel": "right_ftorso", "edge": 6}],
                 [{"panel": "left_btorso", "edge": 0}, {"panel": "right_btorso", "edge": 0}],
                 [{"panel": "left_hood", "edge": 2}, {"panel": "right_hood", "edge": 2}]]
    spec = _gc_shirt_half()
    spec["pattern"] = {"panels": panels, "stitches": stitches, "panel_order": list(panels)}
    return spec


def test_garmentcode_hood_stays_at_the_sides_of_the_head(tmp_path):
    # the fit moves a hood only vertically (to its neckline's height): moved sideways to its neckline's middle, the
    # right panel of GarmentCode's hoody crossed the body's axis, was cleared off the head to the left, and the hood
    # fell onto the left shoulder
    from garmentsim import Body
    from garmentsim.cloth.fit import attach_to_core, body_landmarks, core_panels, fit_placement
    from garmentsim.cloth.report import panel_region

    p = patterns.load(_write(tmp_path, _gc_hoody(), "hoody_specification.json"))
    assert panel_region("left_hood", p.panels["left_hood"].label) == "head"
    m = patterns.mesh_pattern(p, 0.03)
    body = Body.default()
    core = core_panels(m, m.positions_3d, 0.0)
    assert [n for n, c in zip(m.panel_names, core, strict=True) if not c] == ["left_hood", "right_hood"]
    moved = attach_to_core(m, m.positions_3d, core)
    for side in ("left", "right"):
        sel = m.vertex_panel == m.panel_names.index(f"{side}_hood")
        np.testing.assert_allclose(moved[sel, :2], m.positions_3d[sel, :2])  # x and depth kept
        pairs = m.seam_pairs[np.isin(m.seam_stitch, [k for k, st in enumerate(p.stitches)
                                                    if {st.a.panel, st.b.panel} == {f"{side}_ftorso",
                                                                                   f"{side}_hood"}])]
        own, partner = (pairs[:, 1], pairs[:, 0]) if sel[pairs[0, 1]] else (pairs[:, 0], pairs[:, 1])
        assert moved[own, 2].mean() == pytest.approx(moved[partner, 2].mean(), abs=1e-9)  # at its neckline's height
    pos = fit_placement(m, body)
    lm = body_landmarks(body)
    x = {n: pos[m.vertex_panel == i, 0].mean() - lm["axis_x"] for i, n in enumerate(m.panel_names)}
    assert x["left_hood"] > 0.08 and x["right_hood"] < -0.08, x  # each on its own side of the head


def test_garmentcode_back_collar_is_not_the_bodice_top(tmp_path):
    # a back collar reaches the midline like a bodice; taken for the bodice's top it put GarmentCode's open jacket a
    # collar's height too low, and the jacket slid to the hips
    from garmentsim import Body
    from garmentsim.cloth.fit import body_landmarks, core_panels, fit_placement

    spec = _gc_shirt_half()
    collar = {"translation": [0.0, 141.0, -20.0], "rotation": [0.0, 0.0, 0.0],
              "vertices": [[-7.0, 0.0], [7.0, 0.0], [7.0, 6.0], [-7.0, 6.0]],
              "edges": [{"endpoints": [0, 1]}, {"endpoints": [1, 2]}, {"endpoints": [2, 3]}, {"endpoints": [3, 0]}]}
    spec["pattern"]["panels"]["collar_back"] = collar
    spec["pattern"]["panel_order"].append("collar_back")
    p = patterns.load(_write(tmp_path, spec, "jacket_specification.json"))
    m = patterns.mesh_pattern(p, 0.03)
    core = core_panels(m, m.positions_3d, 0.0)
    assert dict(zip(m.panel_names, core.tolist(), strict=True)) == {
        "left_btorso": True, "left_ftorso": True, "left_sleeve_f": False, "collar_back": False}
    body = Body.default()
    pos = fit_placement(m, body)
    bodice = np.isin(m.vertex_panel, [m.panel_names.index("left_btorso"), m.panel_names.index("left_ftorso")])
    assert pos[bodice, 2].max() == pytest.approx(body_landmarks(body)["neck"] + 0.01, abs=1e-9)


def test_a_job_folder_resumes_only_with_its_settings_and_version(tmp_path):
    from patterns.io_utils import DeepironError, claim_folder

    meta = tmp_path / "job" / "meta.json"
    meta.parent.mkdir()
    claim_folder(meta, {"res": 64, "poses": (1, 2)}, version="0.1.0", what="dataset")
    claim_folder(meta, {"res": 64, "poses": (1, 2)}, version="0.1.0", what="dataset")  # a resume: accepted
    assert json.loads(meta.read_text())["code_version"] == "0.1.0"
    with pytest.raises(DeepironError, match=r"other settings \{'res': \(64, 32\)\}"):
        claim_folder(meta, {"res": 32, "poses": (1, 2)}, version="0.1.0", what="dataset")
    with pytest.raises(DeepironError, match="made by version 0.1.0, and this is 0.2.0"):
        claim_folder(meta, {"res": 64, "poses": (1, 2)}, version="0.2.0", what="dataset")
    old = tmp_path / "old" / "meta.json"  # a folder from before the version was stored: resumes
    old.parent.mkdir()
    old.write_text(json.dumps({"res": 64, "poses": [1, 2]}))
    claim_folder(old, {"res": 64, "poses": (1, 2)}, version="0.2.0", what="dataset")
    old.write_text(json.dumps({"res": 64, "poses": [1, 2], "refine_from": 0.02}))  # a setting this job lacks
    with pytest.raises(DeepironError, match=r"other settings \{'refine_from': \(0.02, None\)\}"):
        claim_folder(old, {"res": 64, "poses": (1, 2)}, version="0.2.0", what="dataset")


def test_the_package_version_is_the_one_pyproject_gives():
    import pathlib
    import tomllib

    import garmentsim

    pyproject = pathlib.Path(__file__).parents[1] / "pyproject.toml"
    assert garmentsim.__version__ == tomllib.loads(pyproject.read_text())["project"]["version"]
