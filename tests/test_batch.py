"""The batched solver: several garments stepped in the same launches give each the drape it gets alone, bit for
bit, on the same device (the dataset generator relies on it)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import warp as wp

import patterns
from garmentsim import SimulationError
from garmentsim.body import Body
from garmentsim.cloth import simulate
from garmentsim.cloth.builder import GarmentBuilder
from garmentsim.cloth.drape import simulate_many
from garmentsim.cloth.model import concatenate_models
from garmentsim.cloth.solver import BodyCollider, ClothSolver

from .conftest import coarse_gates
from .warp_devices import add_device_tests

RES = 0.05

# a T-shirt in a pose, the pants (another garment, material, group filter and phase length), a T-shirt left at rest
JOBS = [dict(garment="tshirt", pose="walk", seed=3), dict(garment="pants", pose="walk", seed=0),
        dict(garment="tshirt", pose=None, seed=1)]


@pytest.fixture(scope="module")
def body():
    return Body.default()


def _metrics(d):
    r = d.report.to_dict()
    r.pop("wall_time_s", None)
    return r


def _batch_equals_alone(device, body):
    many = simulate_many(JOBS, body, resolution=RES, device=device, gates=coarse_gates())
    for job, d in zip(JOBS, many, strict=True):
        alone = simulate(job["garment"], body, job["pose"], resolution=RES, seed=job["seed"], device=device,
                         gates=coarse_gates())
        assert np.array_equal(alone.vertices, d.vertices), job
        assert np.array_equal(alone.body_vertices, d.body_vertices), job
        assert _metrics(alone) == _metrics(d), job
        assert d.meta["batch"] == len(JOBS) and alone.meta["batch"] == 1
    # the phases really differ between samples (the batch had to run them apart), and the pose moved the body
    assert many[0].report.frames != many[1].report.frames
    assert "pose" not in many[2].report.frames
    assert not np.array_equal(many[0].body_vertices, many[2].body_vertices)
    # in another order and batch size, the same drapes
    again = simulate_many(JOBS[::-1], body, resolution=RES, device=device, gates=coarse_gates(), batch_size=2)
    for d, e in zip(many, again[::-1], strict=True):
        assert np.array_equal(d.vertices, e.vertices)


add_device_tests(globals(), _batch_equals_alone, "test_batch_equals_alone")


def test_concatenated_model_keeps_each_sample(body):
    pm_t = patterns.mesh_pattern(patterns.load("tshirt"), RES)
    pm_p = patterns.mesh_pattern(patterns.load("pants"), RES)
    mt = GarmentBuilder(pm_t, body).finalize("cpu")
    mp = GarmentBuilder(pm_p, body).finalize("cpu")
    m = concatenate_models([mt, mp, mt])
    nv, nt = mt.particle_count, mt.tri_count
    assert m.sample_count == 3 and m.sample_particles == [0, nv, nv + mp.particle_count, 2 * nv + mp.particle_count]
    assert m.particle_sample.numpy().tolist() == [0] * nv + [1] * mp.particle_count + [2] * nv
    tri = m.tri_indices.numpy()
    np.testing.assert_array_equal(tri[m.sample_faces[2]:], mt.tri_indices.numpy() + nv + mp.particle_count)
    assert m.sample_faces[1] == nt
    # each color shares no particle, across samples too; every constraint of every sample is there once
    ci, cj = m.con_i.numpy(), m.con_j.numpy()
    for a, b in zip(m.color_offsets[:-1], m.color_offsets[1:], strict=True):
        ends = np.concatenate([ci[a:b], cj[a:b]])
        assert len(np.unique(ends)) == len(ends)
    assert len(ci) == 2 * mt.con_i.shape[0] + mp.con_i.shape[0]
    # a sample's particles see their constraints in their own model's order (the Jacobi gather sums the same way)
    off, adj = m.particle_con_offsets.numpy(), m.particle_cons.numpy()
    o1, a1 = mp.particle_con_offsets.numpy(), mp.particle_cons.numpy()
    p, q = 5, 5 + nv  # particle 5 of the pants
    rest_b = m.con_rest.numpy()[adj[off[q]:off[q + 1]] >> 1]
    rest_1 = mp.con_rest.numpy()[a1[o1[p]:o1[p + 1]] >> 1]
    np.testing.assert_array_equal(rest_b, rest_1)
    # weld groups and the body-part filter stay the sample's own
    wg = m.weld_group.numpy()[nv:nv + mp.particle_count]
    w1 = mp.weld_group.numpy()
    assert np.array_equal(wg >= 0, w1 >= 0)
    assert len(np.unique(wg[wg >= 0])) == len(np.unique(w1[w1 >= 0]))
    groups = [m.group_names[g] for g in m.vertex_group.numpy()[nv:nv + mp.particle_count]]
    assert groups == [mp.group_names[g] for g in mp.vertex_group.numpy()]


def test_frozen_sample_stays_while_the_other_moves(body):
    pm = patterns.mesh_pattern(patterns.load("tshirt"), RES)
    m1 = GarmentBuilder(pm, body).finalize("cpu")
    m = concatenate_models([m1, m1])
    solver = ClothSolver(m, substeps=4)
    col = BodyCollider([body, body], m.group_names, "cpu")
    state = m.state()
    solver.set_active(False, sample=1)
    solver.sample_motion(state, 1e-6)  # reference positions
    for _ in range(3):
        solver.step(state, state, col, 1 / 60)
    q = state.particle_q.numpy()
    q0 = m.particle_q0.numpy()
    n = m1.particle_count
    assert np.array_equal(q[n:], q0[n:])  # frozen, under the same gravity
    assert np.abs(q[:n] - q0[:n]).max() > 1e-3
    moving = solver.sample_motion(state, 1e-6)
    assert moving[1].tolist() == [0, 0] and moving[0, 0] > 0
    with pytest.raises(SimulationError, match="bodies for 2 samples"):
        solver.step(state, state, BodyCollider(body, m.group_names, "cpu"), 1 / 60)


def _reused_collider_is_a_new_one(device, body):
    """A batch's collider, given back and reset, is where a new one would be and answers the same queries; the next
    call with the same bodies takes it (not a new one), and the same batched model, and gets the same drape bit for
    bit."""
    from garmentsim.cloth import drape as drape_mod

    pm = patterns.mesh_pattern(patterns.load("tshirt"), RES)
    groups = GarmentBuilder(pm, body).finalize(device).group_names
    used = BodyCollider([body, body], groups, device)
    used.full_mesh(1)
    used.move_to(body.pose("walk"), 4, sample=1)
    used.reset()
    new = BodyCollider([body, body], groups, device)
    assert np.array_equal(used.points.numpy(), new.points.numpy())
    assert not used.disp.numpy().any()
    probes = np.stack([body.rest_vertices[::97], body.rest_vertices[5::97]]) + np.float32([0.01, -0.02, 0.015])
    assert np.array_equal(_closest(used, probes, device), _closest(new, probes, device))
    with pytest.raises(SimulationError, match="reset needs 2 body vertex arrays"):
        used.reset([body.rest_vertices])

    drape_mod.clear_caches()
    first = simulate("tshirt", body, "walk", resolution=RES, device=device, gates=coarse_gates())
    (_, given_back), = drape_mod._COLLIDERS.values()
    (_, batched), = drape_mod._BATCH_MODELS.values()
    second = simulate("tshirt", body, "walk", resolution=RES, device=device, gates=coarse_gates())
    (_, again), = drape_mod._COLLIDERS.values()
    assert again is given_back  # taken, reset and given back: not built again
    (_, batched_again), = drape_mod._BATCH_MODELS.values()
    assert batched_again is batched  # the same garment, seed and material: the same (read-only) model
    assert np.array_equal(first.vertices, second.vertices)
    assert np.array_equal(first.body_vertices, second.body_vertices)
    assert _metrics(first) == _metrics(second)
    drape_mod.clear_caches()  # frees it (and the placements and dresses kept between calls)
    assert not drape_mod._COLLIDERS and not drape_mod._PLACED and not drape_mod._DRESSED
    assert not drape_mod._MODELS and not drape_mod._BATCH_MODELS
    from garmentsim.cloth.builder import _TOPOLOGY

    assert not _TOPOLOGY


add_device_tests(globals(), _reused_collider_is_a_new_one, "test_reused_collider_is_a_new_one")


def test_dataset_batched_equals_one_by_one(tmp_path, body):
    from garmentsim.render.dataset import generate

    kw = dict(poses=3, views=1, res=32, resolution=RES, supersample=1, ao_rays=0, gates=coarse_gates(), body=body)
    a = generate("tshirt", tmp_path / "one", batch_size=1, **kw)
    b = generate("tshirt", tmp_path / "three", batch_size=3, **kw)
    assert (a.poses_done, a.failed, a.samples) == (b.poses_done, b.failed, b.samples) and a.samples > 0
    rows_a = [json.loads(x) for x in (tmp_path / "one" / "index.jsonl").read_text().splitlines()]
    rows_b = [json.loads(x) for x in (tmp_path / "three" / "index.jsonl").read_text().splitlines()]
    for r in rows_a + rows_b:
        r["report"].pop("wall_time_s")
    assert rows_a == rows_b  # the same poses, cameras, lights and reports
    for name in {r["shard"] for r in rows_a}:
        with np.load(tmp_path / "one" / "shards" / name) as za, np.load(tmp_path / "three" / "shards" / name) as zb:
            assert za.files == zb.files
            for k in za.files:
                assert np.array_equal(za[k], zb[k]), k


# two poses of one dress, the same T-shirt left at rest, and the pants (a dress of their own)
DRESS_JOBS = [dict(garment="tshirt", pose="walk", seed=5), dict(garment="tshirt", pose="arm-raised", seed=5),
              dict(garment="tshirt", pose=None, seed=5), dict(garment="pants", pose="walk", seed=2)]


@pytest.fixture
def fresh_dresses():
    from garmentsim.cloth.drape import _DRESSED

    _DRESSED.clear()
    yield _DRESSED
    _DRESSED.clear()


def test_dress_cache_evicts_only_after_a_call(body, fresh_dresses, monkeypatch):
    # more distinct dresses in one call than the cache holds: every job still gets its own dress
    from garmentsim.cloth import drape

    monkeypatch.setattr(drape, "DRESS_CACHE", 2)
    jobs = [dict(garment="tshirt", pose=None, seed=s) for s in range(3)]
    many = simulate_many(jobs, body, resolution=0.08, gates=coarse_gates(), reuse_dress=True,
                         config=drape.SimConfig(dress_min_s=0.5, dress_max_s=0.5, settle_max_s=0.05))
    assert len(many) == 3 and len(fresh_dresses) == 2
    assert not np.array_equal(many[0].vertices, many[2].vertices)
    # a hit is the most recently used: asking for seed 1 again keeps it when seed 3 comes in
    simulate_many(jobs[1:2] + [dict(garment="tshirt", pose=None, seed=3)], body, resolution=0.08,
                  gates=coarse_gates(), reuse_dress=True,
                  config=drape.SimConfig(dress_min_s=0.5, dress_max_s=0.5, settle_max_s=0.05))
    assert sorted(k[4] for k in fresh_dresses) == [1, 3]


def test_simulate_reuses_a_kept_dress_when_asked(body, fresh_dresses):
    # re-draping one garment pose after pose (the demo, the pose-aware baseline): the second call starts from the
    # first call's dress and gives the drape a fresh call gives, bit for bit
    from garmentsim.cloth import drape

    cfg = drape.SimConfig(dress_min_s=0.5, dress_max_s=0.5, settle_max_s=0.05)
    kw = dict(resolution=0.08, gates=coarse_gates(), config=cfg)
    first = simulate("tshirt", body, "walk", reuse_dress=True, **kw)
    assert len(fresh_dresses) == 1
    kept = next(iter(fresh_dresses.values()))[1]
    again = simulate("tshirt", body, "t-pose", reuse_dress=True, **kw)
    assert again.meta["dress_reused"] and next(iter(fresh_dresses.values()))[1] is kept  # taken, not made again
    fresh = simulate("tshirt", body, "t-pose", **kw)
    assert not fresh.meta["dress_reused"] and len(fresh_dresses) == 1
    np.testing.assert_array_equal(again.vertices, fresh.vertices)
    assert not np.array_equal(again.vertices, first.vertices)


def test_a_blown_up_dress_fails():
    from garmentsim.cloth.drape import Dressed

    d = Dressed(key=(), q=np.full((3, 3), np.nan, np.float32), qd=np.zeros((3, 3), np.float32),
                refused=np.zeros(3, bool), ctrl=np.zeros(4, np.float32), weld_gaps=np.array([np.nan]),
                drops={"a": float("nan")}, frames=1, wall_time_s=0.0, static=False)
    assert d.failed() == ["nan"]
    d.q[:] = 0.0
    d.weld_gaps = np.array([0.004])
    d.drops = {"a": 0.01}
    assert d.failed() == ["seam_gap"]


def _reused_dress_equals_full_protocol(device, body, fresh_dresses):
    _DRESSED = fresh_dresses
    many = simulate_many(DRESS_JOBS, body, resolution=RES, device=device, gates=coarse_gates(), reuse_dress=True)
    assert len(_DRESSED) == 2  # one dress per distinct (garment, seed, material)
    for job, d in zip(DRESS_JOBS, many, strict=True):
        alone = simulate(job["garment"], body, job["pose"], resolution=RES, seed=job["seed"], device=device,
                         gates=coarse_gates())
        assert np.array_equal(alone.vertices, d.vertices), job
        assert _metrics(alone) == _metrics(d), job
        assert d.meta["dress_reused"] and not alone.meta["dress_reused"]
    assert not np.array_equal(many[0].vertices, many[1].vertices)  # the poses differ, the dress is shared
    # the cache serves a later call too, and a different seed is a different dress
    again = simulate_many(DRESS_JOBS[:1] + [dict(DRESS_JOBS[0], seed=6)], body, resolution=RES, device=device,
                          gates=coarse_gates(), reuse_dress=True)
    assert np.array_equal(again[0].vertices, many[0].vertices) and len(_DRESSED) == 3
    assert not np.array_equal(again[1].vertices, many[0].vertices)


add_device_tests(globals(), _reused_dress_equals_full_protocol, "test_reused_dress_equals_full_protocol")


def test_shared_dress_dataset(tmp_path, body, fresh_dresses, monkeypatch):
    from garmentsim.cloth import SimConfig
    from garmentsim.render.dataset import generate

    kw = dict(poses=3, views=1, res=32, resolution=RES, supersample=1, ao_rays=0, gates=coarse_gates(), body=body)
    s = generate("tshirt", tmp_path / "shared", **kw)  # a new dataset shares one dress (seeded by the dataset seed)
    rows = [json.loads(x) for x in (tmp_path / "shared" / "index.jsonl").read_text().splitlines()]
    assert s.samples > 0 and all(r["dress_reused"] and r["drape_seed"] == 0 for r in rows)
    assert json.loads((tmp_path / "shared" / "meta.json").read_text())["dress"] == "shared"
    # a pose of it is the pose simulated alone with the dress seed
    pose = rows[0]["pose"]
    from garmentsim.body import Pose

    alone = simulate("tshirt", body, Pose.from_dict(pose), resolution=RES, seed=0, gates=coarse_gates())
    want, got = alone.report.to_dict(), dict(rows[0]["report"])
    want.pop("wall_time_s"), got.pop("wall_time_s")
    assert json.loads(json.dumps(want)) == got
    # per pose: each pose dresses with its own id as the seed; a folder keeps the mode it was made with
    generate("tshirt", tmp_path / "own", dress="per_pose", **kw)
    rows = [json.loads(x) for x in (tmp_path / "own" / "index.jsonl").read_text().splitlines()]
    assert all(not r["dress_reused"] and r["drape_seed"] == r["pose_id"] for r in rows)
    assert "dress" not in json.loads((tmp_path / "own" / "meta.json").read_text())
    generate("tshirt", tmp_path / "own", **dict(kw, poses=4))  # resumed without --dress: stays per pose
    rows = [json.loads(x) for x in (tmp_path / "own" / "index.jsonl").read_text().splitlines()]
    assert all(not r["dress_reused"] for r in rows)
    with pytest.raises(SimulationError, match="made with --dress per_pose, not shared"):
        generate("tshirt", tmp_path / "own", dress="shared", **kw)
    with pytest.raises(SimulationError, match="made with --dress shared, not per_pose"):
        generate("tshirt", tmp_path / "shared", dress="per_pose", **kw)
    # a resumed shared dataset goes on with the dress seed its rows name: no new dress check
    from garmentsim.cloth import drape

    fresh_dresses.clear()
    monkeypatch.setattr(drape, "dress_garment", lambda *a, **k: pytest.fail("the dress was checked again"))
    generate("tshirt", tmp_path / "shared", **dict(kw, poses=5))
    rows = [json.loads(x) for x in (tmp_path / "shared" / "index.jsonl").read_text().splitlines()]
    assert {r["drape_seed"] for r in rows} == {0} and len({r["pose_id"] for r in rows}) > 3
    assert [k[4] for k in fresh_dresses] == [0]
    monkeypatch.undo()
    with pytest.raises(SimulationError, match="dress must be one of"):
        generate("tshirt", tmp_path / "bad", dress="twice", **kw)
    # a dress that fails a dressing gate would fail every pose: three seeds tried, then one clear error
    cfg = SimConfig(dress_min_s=0.3, dress_max_s=0.3, seam_close_s=0.02, weld_after_s=0.0, hold_s=0.2, pose_s=0.2,
                    settle_max_s=0.1)
    with pytest.raises(SimulationError, match="failed seam_gap while dressing.*seeds 0-2.*--dress per_pose"):
        generate("tshirt", tmp_path / "open", sim_config=cfg, **kw)


def test_dataset_poses_from_worker_processes(tmp_path, body, monkeypatch):
    # on a GPU, pose sampling runs in worker processes ahead of the simulation; forced here on the CPU, the same
    # dataset as sampling in this process
    from garmentsim.render import dataset
    from garmentsim.render.dataset import generate

    kw = dict(poses=4, views=1, res=32, resolution=RES, supersample=1, ao_rays=0, gates=coarse_gates(), body=body,
              batch_size=1)
    generate("tshirt", tmp_path / "here", **kw)
    used, here = [], []
    monkeypatch.setattr(dataset, "_pose_workers", lambda device, n, size: used.append(n) or 2)
    import garmentsim.cloth.drape as drape

    transition = drape.pose_transition  # the workers compute the poses' transitions too, the first batch's included
    monkeypatch.setattr(drape, "pose_transition", lambda *a: here.append(1) or transition(*a))
    generate("tshirt", tmp_path / "workers", **kw)
    assert used == [4] and here == []
    rows = [[json.loads(x) for x in (tmp_path / d / "index.jsonl").read_text().splitlines()]
            for d in ("here", "workers")]
    for r in rows[0] + rows[1]:
        r["report"].pop("wall_time_s")
    assert rows[0] == rows[1] and len(rows[0]) > 0


@wp.kernel
def _closest_body_points(ids: wp.array2d(dtype=wp.uint64), group: int, q: wp.array2d(dtype=wp.vec3),
                         out: wp.array2d(dtype=wp.vec3)):
    s, k = wp.tid()
    hit = wp.mesh_query_point_no_sign(ids[s, group], q[s, k], 2.0)
    if hit.result:
        out[s, k] = wp.mesh_eval_position(ids[s, group], hit.face, hit.u, hit.v)


def _closest(col: BodyCollider, probes: np.ndarray, device: str) -> np.ndarray:
    q = wp.array(probes, dtype=wp.vec3, device=device)
    out = wp.zeros(q.shape, dtype=wp.vec3, device=device)
    for g in range(len(col.group_names)):
        wp.launch(_closest_body_points, dim=q.shape, inputs=[col.mesh_ids, g, q], outputs=[out], device=device)
    return out.numpy()


def _collider_follows_the_bodies(device):
    """A batch's bodies moved in one pass (on CUDA: every sample's refits as one captured graph, replayed frame after
    frame) give each sample the closest body points of a collider built on the moved bodies."""
    from garmentsim import sample_pose

    body = Body.default()
    groups = [(), ("arm.R",), ("arm.L",)]
    n = 5  # a frame that moves one of five takes the per-sample refits, one that moves all the batched one
    rng = np.random.default_rng(0)
    posed = [body.pose(sample_pose(rng, spread=0.5, body=body)).astype(np.float32) for _ in range(n)]
    probes = np.stack([body.rest_vertices[rng.choice(body.n_vertices, 16)] + rng.normal(scale=0.02, size=(16, 3))
                       for _ in range(n)]).astype(np.float32)
    col = BodyCollider([body] * n, groups, device)
    frames = [posed, [body.rest_vertices.astype(np.float32)] * n, posed[::-1]]
    for f, verts in enumerate(frames):
        moved = range(n) if f != 1 else [2]  # every sample (the batched refit), then one (its own refit)
        for s in moved:
            col.target(s).assign(verts[s])
        col.update(substeps=10)
        expect = [verts[s] if s in moved else (frames[f - 1][s] if f else body.rest_vertices) for s in range(n)]
        frames[f] = expect
        fresh = BodyCollider([body] * n, groups, device, vertices=list(expect))
        got, want = _closest(col, probes, device), _closest(fresh, probes, device)
        assert np.abs(got - want).max() < 1e-6, f"frame {f}"
        assert np.abs(col.points.numpy() - np.concatenate(expect)).max() == 0.0


add_device_tests(globals(), _collider_follows_the_bodies, "test_collider_follows_the_bodies")


def test_phase_counts():
    from garmentsim.cloth.drape import SimConfig, phase_counts

    cfg = SimConfig()
    assert phase_counts(cfg, "cpu", 0.02) == ((20, 4), (20, 4))  # 2 cm and coarser: one count for every phase
    assert phase_counts(cfg, "cpu", 0.05) == ((20, 4), (20, 4))
    assert phase_counts(cfg, "cpu", 0.01) == ((20, 8), (40, 5))  # finer: the motion in smaller steps
    assert phase_counts(cfg, "cpu", 0.015) == ((20, 6), (27, 5))
    assert phase_counts(SimConfig(method="jacobi"), "cpu", 0.01) == ((20, 8), (20, 8))
    assert phase_counts(SimConfig(iterations=6), "cpu", 0.01) == ((20, 6), (20, 6))  # counts given: kept
    assert phase_counts(SimConfig(pose_substeps=30), "cpu", 0.02) == ((20, 4), (30, 4))
    assert phase_counts(SimConfig(pose_substeps=40), "cpu", 0.01) == ((20, 8), (40, 8))  # the other: the dress's
    for bad in (dict(substeps=0), dict(iterations=0), dict(pose_substeps=0), dict(pose_iterations=0)):
        with pytest.raises(SimulationError, match="at least 1"):
            phase_counts(SimConfig(**bad), "cpu", 0.01)


def test_pose_counts_of_their_own(body):
    # the pose and settle phases at their own counts: the dress runs apart first (as with reuse_dress), and each
    # drape is still the one it gets alone, bit for bit, in a batch of other garments
    from garmentsim.cloth.drape import SimConfig

    cfg = SimConfig(pose_substeps=30, pose_iterations=2)
    many = simulate_many(JOBS[:2], body, resolution=RES, gates=coarse_gates(), config=cfg)
    alone = simulate("tshirt", body, "walk", resolution=RES, seed=3, gates=coarse_gates(), config=cfg)
    assert np.array_equal(alone.vertices, many[0].vertices) and _metrics(alone) == _metrics(many[0])
    assert alone.meta["solver"] == "gauss-seidel, 30 substeps x 2 sweeps (dress: 20 x 4)"
    assert not alone.meta["dress_reused"]
    same = simulate("tshirt", body, "walk", resolution=RES, seed=3, gates=coarse_gates())
    assert same.meta["solver"] == "gauss-seidel, 20 substeps x 4 sweeps"
    # the same dress (its own counts), then another motion
    assert same.report.frames["dress"] == alone.report.frames["dress"]
    assert same.report.dress_drop_mm == alone.report.dress_drop_mm
    assert same.report.seam_gap_at_weld_mm == alone.report.seam_gap_at_weld_mm
    assert not np.array_equal(same.vertices, alone.vertices)
