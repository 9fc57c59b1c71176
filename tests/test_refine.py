"""Coarse-to-fine drapes (SimConfig.refine_from): the lift onto the finer mesh, and the drape settled from it."""

import numpy as np
import pytest

import patterns
from garmentsim import Body, SimulationError, simulate
from garmentsim.cloth import SimConfig
from garmentsim.cloth.refine import lift_mesh, pattern_barycentric

FAST = SimConfig(dress_min_s=0.8, dress_max_s=1.2, pose_s=1.0, settle_max_s=0.5)


@pytest.fixture(scope="module")
def meshes():
    p = patterns.load("tshirt")
    return patterns.mesh_pattern(p, 0.05), patterns.mesh_pattern(p, 0.03)


def _affine(pm, seed=0):
    """Per panel, an affine map of the pattern coordinates into 3D: (V, 3) [m]."""
    rng = np.random.default_rng(seed)
    out = np.zeros((len(pm.rest_2d), 3))
    for pid in range(len(pm.panel_names)):
        sel = pm.vertex_panel == pid
        a, b = rng.normal(size=(2, 3)), rng.normal(size=3)
        out[sel] = pm.rest_2d[sel] @ a + b
    return out


def test_a_mesh_lifted_onto_itself_is_unchanged(meshes):
    coarse, _ = meshes
    q = np.random.default_rng(1).normal(size=(len(coarse.rest_2d), 3))
    np.testing.assert_allclose(lift_mesh(coarse, q, coarse), q, atol=1e-9)


def test_lift_reproduces_an_affine_map_of_each_panel(meshes):
    coarse, fine = meshes
    lifted = lift_mesh(coarse, _affine(coarse), fine)
    truth = _affine(fine)
    err = np.linalg.norm(lifted - truth, axis=1)
    inside = np.setdiff1d(np.arange(len(err)), fine.boundary)
    assert err[inside].max() < 1e-9  # inside the outline every panel's map is exact
    # on the outline only curved edges cut by the coarse chords move (a few mm on these unit-scale maps)
    assert np.median(err[fine.boundary]) < 1e-9 and err.max() < 0.05
    face, w = pattern_barycentric(coarse.rest_2d, coarse.faces, coarse.face_panel, fine.rest_2d, fine.vertex_panel)
    assert (coarse.face_panel[face] == fine.vertex_panel).all()  # each vertex stays on its own panel
    assert (w >= 0).all() and np.allclose(w.sum(1), 1.0)


def test_lift_refuses_a_mesh_of_another_pattern(meshes):
    coarse, _ = meshes
    other = patterns.mesh_pattern(patterns.load("pants"), 0.05)
    with pytest.raises(SimulationError, match="different patterns"):
        lift_mesh(coarse, np.zeros((len(coarse.rest_2d), 3)), other)


def test_refined_drape_settles_the_fine_mesh_in_the_pose():
    body = Body.default()
    cfg = SimConfig(**{**FAST.__dict__, "refine_from": 0.04})
    d = simulate("tshirt", body, "walk", resolution=0.03, config=cfg)
    fine = patterns.mesh_pattern(patterns.load("tshirt"), 0.03)
    assert len(d.vertices) == len(fine.rest_2d)
    assert d.meta["refined_from"]["resolution"] == 0.04
    r = d.report
    assert r.passed, r.summary()
    assert set(r.frames) == {"dress", "pose", "coarse settle", "settle"} and r.frames["settle"] >= 1
    np.testing.assert_allclose(d.body_vertices, body.pose("walk"), atol=1e-4)  # settled on the posed body
    assert r.seam_gap_max_mm <= 3.0  # its own seams, measured on the fine mesh before they were welded
    # the fine mesh hangs where the coarse drape hung: within a few centimeters everywhere
    c = simulate("tshirt", body, "walk", resolution=0.04, config=FAST)
    lifted = lift_mesh(c.pattern_mesh, c.vertices, d.pattern_mesh)
    assert np.median(np.linalg.norm(d.vertices - lifted, axis=1)) < 0.01
    # not coarser than the requested mesh: the requested mesh runs the whole protocol
    n = simulate("tshirt", body, None, resolution=0.05, config=SimConfig(**{**FAST.__dict__, "refine_from": 0.05}))
    assert "refined_from" not in n.meta and "coarse settle" not in n.report.frames


@pytest.mark.parametrize("bad", [0.0, -0.02, float("nan"), float("inf")])
def test_refine_from_must_be_a_positive_length(bad):
    with pytest.raises(SimulationError, match="refine_from"):
        simulate("tshirt", None, None, resolution=0.05, config=SimConfig(refine_from=bad))


def test_a_refined_drape_that_fails_a_gate_is_made_by_the_fine_protocol():
    from garmentsim.cloth.report import GATES

    body = Body.default()
    gates = dict(GATES, strain=("stretch_p95", -1.0))  # a gate no drape passes
    cfg = SimConfig(**{**FAST.__dict__, "refine_from": 0.05})
    d = simulate("tshirt", body, None, resolution=0.04, config=cfg, gates=gates)
    assert "strain" in d.meta["refined_from"]["fell_back"] and d.meta["refined_from"]["refined_s"] > 0
    assert "coarse settle" not in d.report.frames  # the fine protocol's own drape
    fine = simulate("tshirt", body, None, resolution=0.04, config=FAST, gates=gates)
    assert np.array_equal(d.vertices, fine.vertices)
    kept = simulate("tshirt", body, None, resolution=0.04, gates=gates,
                    config=SimConfig(**{**cfg.__dict__, "refine_fallback": False}))
    assert "coarse settle" in kept.report.frames and "fell_back" not in kept.meta["refined_from"]
    assert "strain" in kept.report.failed


def test_a_dataset_of_refined_drapes_keeps_the_setting(tmp_path):
    import json

    from garmentsim.errors import SimulationError
    from garmentsim.render.dataset import generate
    from tests.conftest import coarse_gates

    kw = dict(poses=1, views=1, res=32, resolution=0.03, body=Body.default(), ao_rays=0, gates=coarse_gates())
    generate("tshirt", tmp_path / "ds", sim_config=SimConfig(**{**FAST.__dict__, "refine_from": 0.04}), **kw)
    assert json.loads((tmp_path / "ds" / "meta.json").read_text())["refine_from"] == 0.04
    rows = [json.loads(x) for x in (tmp_path / "ds" / "index.jsonl").read_text().splitlines()]
    fails = (tmp_path / "ds" / "failures.jsonl")
    recs = rows + ([json.loads(x) for x in fails.read_text().splitlines()] if fails.exists() else [])
    assert recs and all(r["refined_from"]["resolution"] == 0.04 for r in rows)
    # settled from the coarse drape, or (where that failed a gate) made by the fine protocol, and said which
    assert all(("coarse settle" in r["report"]["frames"]) != ("fell_back" in r["refined_from"]) for r in rows)
    with pytest.raises(SimulationError, match="other settings"):  # resumed without it: refused, never mixed
        generate("tshirt", tmp_path / "ds", sim_config=FAST, **dict(kw, poses=2))
