"""Grading a pattern from one body's measurements onto another's (patterns.grade)."""

from __future__ import annotations

import numpy as np
import pytest

import patterns
from patterns import PatternError
from patterns.grade import Measurements, grade, height_map, midline_panels, width_scale

#: GarmentCode's mean_all body (assets/bodies/mean_all.yaml, centimeters), the keys grading reads
GC_MEAN_ALL = {"height": 171.99, "head_l": 26.3262, "waist_line": 36.8913, "hips_line": 23.4837,
               "bust_line": 25.6947, "vert_bust_line": 21.1388, "bust": 99.8407, "waist": 84.3338, "hips": 103.478}


def ours(**over) -> Measurements:
    """Measurements near our default body's (meters), with overrides."""
    d = dict(height=1.56, neck_height=1.343, bust_height=1.163, waist_height=0.998, hip_height=0.773,
             bust_girth=0.782, waist_girth=0.627, hip_girth=0.897)
    d.update(over)
    return Measurements(**d)


def world_outline(panel) -> np.ndarray:
    return panel.to_world(panel.outline(0.005))


def corners(panel) -> np.ndarray:
    """(N, 3) the outline's corners, placed [m] (where the body map takes them exactly)."""
    return panel.to_world(panel.vertices)


def test_garmentcode_body_file_reads_its_own_definitions(tmp_path):
    m = Measurements.from_garmentcode({"body": GC_MEAN_ALL})
    neck = (171.99 - 26.3262) / 100
    assert m.neck_height == pytest.approx(neck)
    assert m.waist_height == pytest.approx(neck - 0.368913)  # GarmentCode's _waist_level
    assert m.hip_height == pytest.approx(neck - 0.368913 - 0.234837)
    assert m.bust_height == pytest.approx(neck - (2 * 0.211388 + 0.256947) / 3)  # its _bust_line
    assert (m.bust_girth, m.waist_girth, m.hip_girth) == pytest.approx((0.998407, 0.843338, 1.03478))
    f = tmp_path / "body.yaml"
    f.write_text("body:\n" + "".join(f"  {k}: {v}\n" for k, v in GC_MEAN_ALL.items()))
    assert Measurements.from_garmentcode(f) == m


def test_bad_measurements_get_one_clear_error(tmp_path):
    with pytest.raises(PatternError, match="centimeters"):
        ours(height=156.0)
    with pytest.raises(PatternError, match="must rise hip < waist"):
        ours(waist_height=0.70)
    with pytest.raises(PatternError, match="bust_girth must be a positive"):
        ours(bust_girth=-1.0)
    with pytest.raises(PatternError, match="lacks hips"):
        Measurements.from_garmentcode({k: v for k, v in GC_MEAN_ALL.items() if k != "hips"})
    with pytest.raises(PatternError, match="lack .*waist_girth"):
        Measurements.from_dict({"height": 1.6})
    f = tmp_path / "notes.yaml"
    f.write_text("just: [a, list\n")
    with pytest.raises(PatternError, match="not a GarmentCode body file"):
        Measurements.from_garmentcode(f)
    with pytest.raises(PatternError, match="no GarmentCode body file"):
        Measurements.from_garmentcode(tmp_path / "missing.yaml")


def test_maps_pass_through_the_landmarks():
    src = Measurements.from_garmentcode(GC_MEAN_ALL)
    tgt = ours()
    z = height_map(src, tgt)
    for a, b in [("hip_height", "hip_height"), ("waist_height", "waist_height"), ("neck_height", "neck_height")]:
        assert z(getattr(src, a)) == pytest.approx(getattr(tgt, b))
    assert z(src.neck_height + 0.1) == pytest.approx(tgt.neck_height + 0.1)  # one to one above the neck base
    assert np.all(np.diff(z(np.linspace(-0.05, 1.9, 200))) > 0)  # monotonic, so no panel folds over
    s = width_scale(src, tgt)
    assert s(src.waist_height) == pytest.approx(tgt.waist_girth / src.waist_girth)
    assert s(src.bust_height + 0.2) == pytest.approx(tgt.bust_girth / src.bust_girth)
    assert s(0.1) == pytest.approx(tgt.hip_girth / src.hip_girth)


def test_grading_onto_the_same_body_changes_nothing():
    p = patterns.load("tshirt")
    g = grade(p, ours(), ours(), source_floor=-0.839)
    for name, panel in p.panels.items():
        np.testing.assert_allclose(world_outline(g.panels[name]), world_outline(panel), atol=1e-9)
    assert g.name == "tshirt_graded" and g.properties["graded"]["target"] == ours().to_dict()
    assert p.properties.get("graded") is None  # the input is left as it was


def test_narrower_body_narrows_the_body_panels_only():
    p = patterns.load("tshirt")
    big = ours(bust_girth=0.782 / 0.8, waist_girth=0.627 / 0.8, hip_girth=0.897 / 0.8)
    g = grade(p, big, ours(), source_floor=-0.839)
    core = midline_panels(p)
    assert sum(core.values()) >= 2 and not all(core.values())  # front and back; the sleeves are not
    allx = np.concatenate([world_outline(q)[:, 0] for n, q in p.panels.items() if core[n]])
    axis = 0.5 * (allx.min() + allx.max())
    for name, panel in p.panels.items():
        a, b = corners(panel), corners(g.panels[name])
        if core[name]:  # widths 0.8x about the axis, heights kept
            np.testing.assert_allclose(b[:, 0] - axis, 0.8 * (a[:, 0] - axis), atol=1e-6)
            np.testing.assert_allclose(b[:, 2], a[:, 2], atol=1e-9)
        else:  # the sleeves keep their shape and size (the height ratio is 1)
            assert panel.edge_length(0) == pytest.approx(g.panels[name].edge_length(0))
            np.testing.assert_allclose(g.panels[name].vertices, panel.vertices, atol=1e-12)
    patterns.mesh_pattern(g, 0.03)  # the graded pattern meshes (its stitches are gathers within MAX_GATHER)


def test_shorter_body_shortens_through_the_height_map():
    p = patterns.load("pants")
    tall = ours(height=1.72, neck_height=1.45, bust_height=1.25, waist_height=1.10, hip_height=0.86)
    floor = -0.839  # the pants are placed on our default body, whose floor is there
    g = grade(p, tall, ours(), source_floor=floor)
    z = height_map(tall, ours())
    for name, panel in p.panels.items():
        a, b = corners(panel), corners(g.panels[name])
        np.testing.assert_allclose(b[:, 2], floor + z(a[:, 2] - floor), atol=1e-6)
    # the pants get shorter by about the hip-to-floor ratio
    top_a = max(world_outline(q)[:, 2].max() for q in p.panels.values())
    top_b = max(world_outline(q)[:, 2].max() for q in g.panels.values())
    low_a = min(world_outline(q)[:, 2].min() for q in p.panels.values())
    low_b = min(world_outline(q)[:, 2].min() for q in g.panels.values())
    assert (top_b - low_b) < 0.93 * (top_a - low_a)


def test_grade_to_body_reads_a_garmentcode_body_and_our_body(tmp_path):
    from garmentsim import Body
    from garmentsim.cloth.fit import body_measurements, grade_to_body

    body = Body.default()
    m = body_measurements(body)
    assert 1.4 < m.height < 1.8 and m.waist_girth < m.bust_girth < m.hip_girth + 0.1
    f = tmp_path / "mean_all.yaml"
    f.write_text("body:\n" + "".join(f"  {k}: {v}\n" for k, v in GC_MEAN_ALL.items()))
    g = grade_to_body("tshirt", body, f)
    front = g.panels[next(n for n, c in midline_panels(g).items() if c)]
    orig = patterns.load("tshirt").panels[front.name]
    # GarmentCode's body is bigger: the body panels get narrower (bust 78 cm against 100 cm, hips 90 against 103)
    # and shorter (neck base to hips 57 cm against 60)
    a, b = corners(orig), corners(front)
    upper = a[:, 2] > np.median(a[:, 2])
    assert np.ptp(b[:, 0]) < 0.9 * np.ptp(a[:, 0])  # the hem: our hips over GarmentCode's, 0.87
    assert np.ptp(b[upper, 0]) < 0.8 * np.ptp(a[upper, 0])  # the chest, between waist and bust: about 0.75
    assert np.ptp(corners(front)[:, 2]) < 0.97 * np.ptp(corners(orig)[:, 2])
    same = grade_to_body("tshirt", body, body)
    np.testing.assert_allclose(world_outline(same.panels[front.name]), world_outline(orig), atol=1e-9)


def test_a_sleeve_scales_as_one_piece_by_the_height_ratio():
    p = patterns.load("tshirt")
    short = ours()
    tall = ours(height=1.56 / 0.9)  # only the height differs: the sleeves scale by 0.9, the body panels keep theirs
    g = grade(p, tall, short)
    f, b = "sleeve_l_front", "sleeve_l_back"
    # the sleeve's own underarm seam: its two edges stay face to face, their gap and lengths 0.9x
    st = next(s for s in p.stitches if {s.a.panel, s.b.panel} == {f, b})
    for pat, k in ((p, 1.0), (g, 0.9)):
        qa, qb = pat.panels[st.a.panel], pat.panels[st.b.panel]
        ea = qa.to_world(qa.sample_edge(st.a.edge, 4))
        eb = qb.to_world(qb.sample_edge(st.b.edge, 4))[::-1]
        gap = np.linalg.norm(ea - eb, axis=1)
        if k == 1.0:
            gap0, len0 = gap, qa.edge_length(st.a.edge)
        else:
            np.testing.assert_allclose(gap, 0.9 * gap0, atol=1e-9)
            assert qa.edge_length(st.a.edge) == pytest.approx(0.9 * len0)
    np.testing.assert_allclose(corners(g.panels["front"]), corners(p.panels["front"]), atol=1e-12)


def test_cli_grades_from_a_garmentcode_body(tmp_path, capsys):
    from unwarp.cli import main

    bad = tmp_path / "notes.yaml"
    bad.write_text("shopping: [milk, eggs]\n")
    assert main(["simulate", "tshirt", "--out", str(tmp_path / "x.npz"), "--grade-from", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a GarmentCode body" in err[0] and "lacks height" in err[0]
    assert not (tmp_path / "x.npz").exists()
    body = tmp_path / "mean_all.yaml"
    body.write_text("body:\n" + "".join(f"  {k}: {v}\n" for k, v in GC_MEAN_ALL.items()))
    out = tmp_path / "graded.npz"
    assert main(["simulate", "tshirt", "--out", str(out), "--pose", "a-pose", "--resolution", "0.06",
                 "--grade-from", str(body)]) == 0
    from garmentsim import Drape

    d = Drape.load(out)
    assert d.meta["garment"] == "tshirt_graded"
    # deepiron grade writes the graded pattern; it loads again, graded, and is never overwritten without --force
    spec = tmp_path / "graded_specification.json"
    assert main(["grade", "tshirt", "--from", str(body), "--out", str(spec)]) == 0
    assert "graded from a 172 cm body" in capsys.readouterr().out
    again = patterns.load(spec)
    assert again.properties["graded"]["source"]["height"] == pytest.approx(1.7199)
    direct = grade_to_body_default("tshirt", body)
    for name, panel in direct.panels.items():
        np.testing.assert_allclose(corners(again.panels[name]), corners(panel), atol=1e-6)
    assert main(["grade", "tshirt", "--from", str(body), "--out", str(spec)]) == 2
    assert "exists" in capsys.readouterr().err


def test_grading_onto_another_body_puts_the_garment_on_it():
    from garmentsim import Body
    from garmentsim.cloth.fit import body_landmarks, body_measurements, fit_placement, grade_to_body

    tall = Body.from_anny({"height": 0.9})
    lm, m = body_landmarks(tall), body_measurements(tall)
    assert lm["floor"] < body_landmarks(Body.default())["floor"] - 0.1  # it stands lower: our frames differ
    g = grade_to_body("pants", tall, Body.default())  # our pants, drafted for the default body, onto a tall one
    pm = patterns.mesh_pattern(g, 0.05)
    pos = fit_placement(pm, tall)
    top, hem = pos[:, 2].max() - lm["floor"], pos[:, 2].min() - lm["floor"]
    src = body_measurements(Body.default())
    orig = patterns.mesh_pattern(patterns.load("pants"), 0.05).positions_3d[:, 2] - body_landmarks(Body.default())[
        "floor"]
    # the waistband goes where the default body's waist maps to on the tall body, the hem as far above its floor
    z = height_map(src, m)
    assert top == pytest.approx(float(z(orig.max())), abs=0.01)
    assert hem == pytest.approx(float(z(orig.min())), abs=0.01) and hem < 0.2
    assert abs(top - m.waist_height) < abs(orig.max() - m.waist_height)


def test_graded_garmentcode_top_keeps_its_graded_height_on_a_short_body(tmp_path):
    from garmentsim import Body
    from garmentsim.cloth.fit import body_landmarks, fit_placement, grade_to_body

    # our T-shirt as GarmentCode would place it: floor at z = 0, for a body 12 cm taller than ours
    p = patterns.load("tshirt")
    for panel in p.panels.values():
        panel.translation = panel.translation + np.array([0.0, 0.0, 0.839 + 0.12])
    p.properties.pop("deepiron")
    f = p.save(tmp_path / "gc_tshirt_specification.json")
    short = Body.from_anny({"height": 0.3})
    lm = body_landmarks(short)
    source = ours(height=1.68, neck_height=1.435, bust_height=1.283, waist_height=1.118, hip_height=0.893)
    g = grade_to_body(f, short, source)
    pm = patterns.mesh_pattern(g, 0.05)
    pos = fit_placement(pm, short)
    # the shirt's top ends at the short body's neck base, not at its waist: a top graded below GarmentCode's 1.25 m
    # is not taken for a bottom
    top = pos[:, 2].max()
    assert abs(top - lm["neck"]) < 0.05, (top, lm)


def grade_to_body_default(garment, body_file):
    from garmentsim import Body
    from garmentsim.cloth.fit import grade_to_body

    return grade_to_body(garment, Body.default(), body_file)
