"""Body: anny default, skinning kernel vs anny, SMPL files, static meshes, poses, framing, bad input."""

import json
import pickle
import sys
import types
import warnings

import numpy as np
import pytest
import scipy.sparse
import trimesh

from garmentsim import Body, BodyError, Pose, named_pose, sample_pose
from garmentsim.body import JOINTS, LIMITS, NAMED_POSES, PART_NAMES, slerp_rotations
from garmentsim.body.measure import measure_body
from garmentsim.camera import frame_legs, frame_torso

from .smpl_synth import JOINTS as SMPL_J
from .smpl_synth import make_smpl_dict
from .warp_devices import add_device_tests


@pytest.fixture(scope="module")
def body():
    return Body.default()


def test_default_body_is_anny_female(body):
    v = body.rest_vertices
    assert body.name == "anny" and body.metadata["phenotype"] == {"gender": 1.0}
    assert v.shape == (13718, 3) and len(body.faces) == 27420
    assert np.ptp(v[:, 2]) == pytest.approx(1.56, abs=0.01)  # z-up, meters
    tm = trimesh.Trimesh(v, body.faces, process=False)
    assert tm.is_watertight and tm.volume > 0  # outward faces
    # faces -y: the toes are in front of the heels
    feet = v[body.part_mask("foot.L")]
    assert feet[:, 1].min() < body.joint_positions[body.joint_names.index("foot.L"), 1] - 0.08
    # left is +x
    assert v[body.part_mask("hand.L"), 0].mean() > 0.3 and v[body.part_mask("hand.R"), 0].mean() < -0.3
    assert set(np.unique(body.parts)) == set(range(len(PART_NAMES)))


def test_measurements_match_docs(body):
    m = measure_body(body)
    # docs/patterns.md records these; the built-in patterns are drafted for them
    assert m["height"] == pytest.approx(1.560, abs=0.005)
    assert m["bust_girth"] == pytest.approx(0.78, abs=0.01)
    assert m["waist_girth"] == pytest.approx(0.63, abs=0.01)
    assert m["hip_girth"] == pytest.approx(0.90, abs=0.01)
    assert m["crotch_height"] == pytest.approx(0.73, abs=0.01)
    assert m["arm_length"] == pytest.approx(0.455, abs=0.01)


def _skinning_matches_anny(device):
    import anny
    import torch

    body = Body.default()
    pose = named_pose("walk")
    ours = body.pose(pose, device=device)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = anny.Anny()
    deltas = body.anny_pose_parameters(pose)
    with torch.no_grad():
        out = m(pose_parameters=deltas, phenotype_kwargs={"gender": 1.0}, pose_parameterization="local-ref")
    ref = out["vertices"][0].double().numpy()
    assert np.abs(ours - ref).max() <= 1e-3  # <= 1 mm
    assert np.abs(ours - body.rest_vertices).max() > 0.1  # the pose really moved the body


def _rest_pose_returns_rest(device):
    body = Body.default()
    np.testing.assert_allclose(body.pose(None, device=device), body.rest_vertices, atol=1e-6)
    np.testing.assert_allclose(body.pose("a-pose", device=device), body.rest_vertices, atol=1e-6)


def _synthetic_smpl_poses(device, tmp_path):
    d = make_smpl_dict()
    f = tmp_path / "model.npz"
    np.savez(f, **d)
    b = Body.from_smpl(f)
    assert b.n_vertices == len(d["v_template"]) and len(b.joint_names) == 24
    c = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    np.testing.assert_allclose(b.rest_vertices, d["v_template"] @ c.T, atol=1e-12)  # y-up -> z-up
    np.testing.assert_allclose(b.joint_positions, SMPL_J @ c.T, atol=1e-9)
    # SMPL axis-angle input: bend the left elbow 90 deg about SMPL's y axis; the wrist swings about the elbow
    aa = np.zeros((24, 3))
    aa[18] = [0, np.pi / 2, 0]
    v = b.pose_axis_angle(aa, device=device)
    wrist_sphere = d["J_regressor"][20] > 0
    elbow, wrist = SMPL_J[18], SMPL_J[20]
    r = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], float)  # +90 deg about y
    expect = (elbow + r @ (wrist - elbow)) @ c.T
    np.testing.assert_allclose(v[wrist_sphere].mean(0), expect, atol=1e-5)
    # named poses work on SMPL bodies too
    vp = b.pose("arm-raised", device=device)
    assert vp[b.part_mask("hand.R"), 2].mean() > b.rest_vertices[b.part_mask("hand.R"), 2].mean() + 0.2


def _skinning_kernel_is_linear_blend(device):
    from garmentsim.body.skinning import Skinner

    body = Body.default()
    t = body.transforms("crouch")
    out = Skinner(body, device).skin(t).numpy()
    np.testing.assert_allclose(out, body._skin_np(t), atol=2e-6)


def _batch_skinning_equals_one_by_one(device):
    import warp as wp

    from garmentsim.body.skinning import BatchSkinner, Skinner

    body = Body.default()
    sk = Skinner(body, device)
    seqs = [np.stack([body.transforms(p) for p in ("walk", "crouch", "twist")]),
            np.zeros((0, 4, 4)), np.stack([body.transforms(p) for p in ("arm-raised", "a-pose")])]
    n = body.n_vertices
    batch = BatchSkinner(sk, seqs, [0, n, 2 * n])
    out = wp.zeros(3 * n, dtype=wp.vec3, device=device)
    out.fill_(wp.vec3(7.0, 7.0, 7.0))
    batch.skin(np.array([2, -1, 1]), out)
    got = out.numpy()
    assert np.array_equal(got[:n], sk.skin(seqs[0][2]).numpy())  # the same bits as skinning it alone
    assert np.array_equal(got[2 * n:], sk.skin(seqs[2][1]).numpy())
    assert (got[n:2 * n] == 7.0).all()  # frame -1: left as it was
    batch.skin(np.array([0, -1, -1]), out)
    assert np.array_equal(out.numpy()[:n], sk.skin(seqs[0][0]).numpy())
    assert np.array_equal(out.numpy()[2 * n:], got[2 * n:])


for _f in (_skinning_matches_anny, _rest_pose_returns_rest, _synthetic_smpl_poses, _skinning_kernel_is_linear_blend,
           _batch_skinning_equals_one_by_one):
    add_device_tests(globals(), _f, "test" + _f.__name__)


def test_smpl_pkl_with_chumpy_and_sparse_regressor(tmp_path):
    d = make_smpl_dict()
    fake = types.ModuleType("chumpy")
    fake_ch = types.ModuleType("chumpy.ch")

    class Ch:  # what chumpy pickles: an object whose state holds the array under 'x'
        def __init__(self, x):
            self.x = x

    Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
    fake_ch.Ch = Ch
    sys.modules["chumpy"], sys.modules["chumpy.ch"] = fake, fake_ch
    try:
        d2 = dict(d, shapedirs=Ch(d["shapedirs"]), v_template=Ch(d["v_template"]),
                  J_regressor=scipy.sparse.csc_matrix(d["J_regressor"]))
        f = tmp_path / "model.pkl"
        with open(f, "wb") as fh:
            pickle.dump(d2, fh, protocol=2)
    finally:
        del sys.modules["chumpy"], sys.modules["chumpy.ch"]
    b = Body.from_smpl(f, betas=[1.0, -0.5])
    expect = d["v_template"] + d["shapedirs"] @ np.pad([1.0, -0.5], (0, 8))
    np.testing.assert_allclose(b.rest_vertices, expect @ np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]).T,
                               atol=1e-12)


@pytest.mark.parametrize("key", ["v_template", "weights", "kintree_table"])
def test_smpl_missing_key(tmp_path, key):
    d = make_smpl_dict()
    del d[key]
    np.savez(tmp_path / "m.npz", **d)
    with pytest.raises(BodyError, match=key):
        Body.from_smpl(tmp_path / "m.npz")


def test_smpl_ill_shaped_key(tmp_path):
    d = make_smpl_dict()
    d["weights"] = d["weights"][:, :10]
    np.savez(tmp_path / "m.npz", **d)
    with pytest.raises(BodyError, match="weights"):
        Body.from_smpl(tmp_path / "m.npz")
    with pytest.raises(BodyError, match="no such"):
        Body.from_smpl(tmp_path / "missing.npz")


def test_static_mesh_body(tmp_path):
    s = trimesh.creation.icosphere(subdivisions=2, radius=40.0)  # cm, y-up
    s.vertices[:, 1] += 100.0
    f = tmp_path / "scan.obj"
    s.export(f)
    b = Body.from_mesh(f, up="y", units="cm")
    assert not b.posable
    assert b.rest_vertices[:, 2].max() == pytest.approx(1.4, abs=1e-6)  # y-up 140 cm -> z-up 1.4 m
    np.testing.assert_allclose(b.pose(None), b.rest_vertices)
    with pytest.raises(BodyError, match="static"):
        b.pose("walk")
    half = trimesh.Trimesh(s.vertices, s.faces[: len(s.faces) // 2])
    half.export(tmp_path / "open.ply")
    with pytest.warns(UserWarning, match="watertight"):
        Body.from_mesh(tmp_path / "open.ply", units="cm")
    with pytest.raises(BodyError, match="watertight"):
        Body.from_mesh(tmp_path / "open.ply", units="cm", require_watertight=True)


def test_mesh_body_in_wrong_units_or_axis_is_refused(tmp_path):
    s = trimesh.creation.box(extents=(0.4, 0.3, 1.7))  # a 1.7 m tall z-up "body" (box), in meters
    s.export(tmp_path / "m.obj")
    with pytest.raises(BodyError, match=r"0.017 m tall.*likely in m \(units='m'\)"):
        Body.from_mesh(tmp_path / "m.obj", units="cm")
    with pytest.raises(BodyError, match=r"0.3 m tall.*another axis \(up='z'\?\)"):
        Body.from_mesh(tmp_path / "m.obj", up="y")  # y-up reading of a z-up file: 0.3 m tall
    s.apply_scale(1000.0)
    s.export(tmp_path / "mm.obj")
    with pytest.raises(BodyError, match=r"1.7e\+03 m tall.*likely in mm"):
        Body.from_mesh(tmp_path / "mm.obj")
    assert np.ptp(Body.from_mesh(tmp_path / "mm.obj", units="mm").rest_vertices[:, 2]) == pytest.approx(1.7)
    tiny = trimesh.creation.icosphere(radius=0.1)
    tiny.export(tmp_path / "ball.obj")
    assert Body.from_mesh(tmp_path / "ball.obj", check_height=False).n_vertices == len(tiny.vertices)


def test_bad_mesh_files(tmp_path):
    (tmp_path / "empty.obj").write_text("")
    with pytest.raises(BodyError, match="empty.obj"):
        Body.from_mesh(tmp_path / "empty.obj")
    (tmp_path / "junk.stl").write_bytes(b"\x00\x01garbage" * 10)
    with pytest.raises(BodyError, match="junk.stl"):
        Body.from_mesh(tmp_path / "junk.stl")
    with pytest.raises(BodyError, match="nope.obj"):
        Body.from_mesh(tmp_path / "nope.obj")


def test_slerp_endpoints_exact(body):
    r0 = body.joint_rotations("walk")
    r1 = body.joint_rotations("arm-raised")
    assert np.array_equal(slerp_rotations(r0, r1, 0.0), r0)
    assert np.array_equal(slerp_rotations(r0, r1, 1.0), r1)
    np.testing.assert_allclose(body.transforms_between("walk", "arm-raised", 1.0), body.transforms("arm-raised"))
    mid = slerp_rotations(r0, r1, 0.5)
    np.testing.assert_allclose(np.einsum("jab,jcb->jac", mid, mid), np.tile(np.eye(3), (len(mid), 1, 1)),
                               atol=1e-12)


def test_slerp_of_the_moving_joints_is_the_full_slerp(body):
    # only the joints whose rotations differ are slerped (most of anny's bones never move); the others keep theirs,
    # and the moving ones get the bits the slerp of every joint gives them
    from garmentsim.body.pose import _slerp

    r0, r1 = body.joint_rotations(None), body.joint_rotations("walk")
    ts = np.linspace(0.0, 1.0, 7)[1:-1]
    got = slerp_rotations(r0, r1, ts)
    full = _slerp(r0, r1, ts)
    moving = ~np.all(np.abs(r0 - r1) < 1e-12, axis=(1, 2))
    assert 0 < moving.sum() < len(moving) // 2
    assert np.array_equal(got[:, moving], full[:, moving])
    assert np.array_equal(got[:, ~moving], np.broadcast_to(r0[~moving], got[:, ~moving].shape))


def test_named_poses_within_limits_and_clear(body):
    assert len(NAMED_POSES) >= 10
    for name in NAMED_POSES:
        p = named_pose(name)
        assert p.violations() == [], name
        assert body.pose_is_clear(body.pose(p)), name


def test_interpenetration_detects_crossed_legs(body):
    crossed = Pose({"hip.L": (0, -25, 0), "hip.R": (0, -25, 0)})
    assert max(body.interpenetration(body.pose(crossed)).values()) > 20
    counts = body.interpenetration(body.pose(Pose({"shoulder.L": (-20, 8, 70), "elbow.L": (110, 0, 0)})))
    assert counts["arm.L-torso"] > 20  # hand pushed deep into the hip


def test_interpenetration_box_filter_counts_as_every_vertex(body):
    # the bounding-box prefilter is exact: the same counts as the winding number of every query vertex
    import igl
    import trimesh

    for pose in (Pose({"hip.L": (0, -25, 0), "hip.R": (0, -25, 0)}),
                 Pose({"shoulder.L": (-20, 8, 70), "elbow.L": (110, 0, 0)})):
        v = body.pose(pose)
        n = trimesh.Trimesh(v, body.faces, process=False).vertex_normals
        brute = {key: 0 if faces is None else int(
            (igl.fast_winding_number(v, faces, np.ascontiguousarray(v[q] - 0.01 * n[q])) > 0.5).sum())
                 for key, q, faces, _ in body._interpenetration_checks}
        assert body.interpenetration(v) == brute and sum(brute.values()) > 20, (pose.joints, brute)


def test_sampler_reproducible_and_clear(body):
    a = sample_pose(np.random.default_rng(7), spread=0.6, body=body)
    b = sample_pose(np.random.default_rng(7), spread=0.6, body=body)
    c = sample_pose(np.random.default_rng(8), spread=0.6, body=body)
    assert a.joints == b.joints and a.joints != c.joints
    assert a.violations() == [] and body.pose_is_clear(body.pose(a))
    assert set(a.joints) == set(JOINTS)
    for j, (lo, hi) in ((j, LIMITS[j][0]) for j in ("spine", "shoulder.L", "elbow.L", "hip.L", "knee.L")):
        assert lo <= a.joints[j][0] <= hi


def test_pose_json_round_trip(tmp_path):
    p = named_pose("walk")
    q = Pose.from_json(p.to_json())
    assert q.joints == p.joints and q.name == p.name
    f = p.save(tmp_path / "walk.json")
    assert Pose.load(f).joints == p.joints
    assert json.loads(f.read_text())["units"] == "deg"


def test_bad_pose_inputs():
    with pytest.raises(BodyError, match="wrist.X"):
        Pose({"wrist.X": (0, 0, 0)})
    with pytest.raises(BodyError, match="moonwalk"):
        named_pose("moonwalk")
    with pytest.raises(BodyError, match="elbow.L"):
        Pose({"elbow.L": (1, 2)})
    with pytest.raises(BodyError, match="gender2"):
        Body.from_anny({"gender2": 0.5})


def test_out_of_limit_angles_clamp_or_raise(body):
    p = Pose({"knee.L": (170, 0, 0)})
    with pytest.warns(UserWarning, match="knee.L"):
        q = p.clamped()
    assert q.joints["knee.L"][0] == 140
    with pytest.raises(BodyError, match="knee.L"):
        p.clamped(strict=True)
    with pytest.warns(UserWarning):
        v = body.pose(p)
    np.testing.assert_allclose(v, body.pose(q), atol=1e-6)


def test_framing_helpers(body):
    v = body.pose("walk")
    for cam, sel in ((frame_torso(body, v, width=128, height=160), body.part_mask("torso")),
                     (frame_legs(body, v, width=128, height=160), body.part_mask("leg.L", "leg.R"))):
        px = cam.project(v[sel])
        assert (px[:, 0] > -0.5).all() and (px[:, 0] < cam.width - 0.5).all()
        assert (px[:, 1] > -0.5).all() and (px[:, 1] < cam.height - 0.5).all()
        assert np.ptp(px[:, 1]) > 0.6 * cam.height  # the region fills the frame
        assert cam.eye[1] < -0.5  # looking at the front


def test_body_cli(tmp_path, capsys):
    from unwarp.cli import main

    assert main(["body", "poses"]) == 0
    assert "walk" in capsys.readouterr().out
    out = tmp_path / "b.png"
    assert main(["body", "show", "--pose", "walk", "--out", str(out), "--views", "front"]) == 0
    assert out.stat().st_size > 1000
    assert main(["body", "show", "--pose", "walk", "--out", str(out)]) == 2  # exists, no --force
    assert main(["body", "show", "--pose", "moonwalk", "--out", str(tmp_path / "c.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("deepiron: error:") and "moonwalk" in err[-1]


# ------------------------------------------------------------------ the shipped default body and its cache
def test_shipped_default_body_equals_a_fresh_anny_build():
    """The package's default-body arrays are anny's own: rebuilt here from the installed anny, they agree."""
    import importlib.metadata

    from garmentsim.body.body import BODY_ARRAYS, DEFAULT_PHENOTYPE, SHIPPED_DIR, _extract_anny, anny_key

    pheno = tuple(sorted((k, float(v)) for k, v in DEFAULT_PHENOTYPE.items()))
    shipped = SHIPPED_DIR / f"anny_{anny_key(pheno)}.npz"
    assert shipped.is_file(), "the default body is not shipped"
    z = dict(np.load(shipped))
    assert str(z["anny_version"]) == importlib.metadata.version("anny"), "rebuild the shipped body for this anny"
    fresh = _extract_anny(dict(pheno))
    for k in BODY_ARRAYS:
        if k == "anny_version":
            continue
        a, b = fresh[k], z[k]
        assert a.shape == b.shape and a.dtype == b.dtype, k
        if a.dtype.kind == "f":
            np.testing.assert_allclose(a, b, atol=1e-6, err_msg=k)
        else:
            np.testing.assert_array_equal(a, b, err_msg=k)


def test_default_body_loads_without_building(monkeypatch, tmp_path):
    """With an empty cache folder the default body comes from the package: anny is never asked to build."""
    import garmentsim.body.body as bb

    monkeypatch.setenv("DEEPIRON_CACHE", str(tmp_path))
    bb._anny_body.cache_clear()
    monkeypatch.setattr(bb, "_extract_anny", lambda pheno: pytest.fail("built the default body from anny"))
    try:
        b = Body.default()
    finally:
        bb._anny_body.cache_clear()
    assert b.name == "anny" and len(b.skin_rest) > 10000 and not any(tmp_path.iterdir())


@pytest.mark.parametrize("damage", ["truncate", "garbage", "missing_array"])
def test_damaged_body_cache_is_rebuilt_with_one_line(monkeypatch, tmp_path, capsys, damage):
    """A truncated or corrupted cache file is never loaded: it is rebuilt (here by a stand-in builder) and
    replaced, and one line says so."""
    import garmentsim.body.body as bb

    shipped = next(bb.SHIPPED_DIR.glob("anny_*.npz"))
    good = dict(np.load(shipped))
    pheno = (("gender", 0.5),)  # not the shipped body: it goes through the cache
    f = tmp_path / f"anny_{bb.anny_key(pheno)}.npz"
    if damage == "truncate":
        f.write_bytes(shipped.read_bytes()[:20000])
    elif damage == "garbage":
        f.write_bytes(b"PK\x03\x04" + bytes(range(256)) * 40)
    else:
        np.savez(f, **{k: v for k, v in good.items() if k != "bind"})
    calls = []
    monkeypatch.setenv("DEEPIRON_CACHE", str(tmp_path))
    monkeypatch.setattr(bb, "_extract_anny", lambda p: calls.append(p) or {k: v for k, v in good.items()
                                                                           if k != "anny_version"})
    bb._anny_body.cache_clear()
    try:
        b = bb._anny_body(pheno, True)
    finally:
        bb._anny_body.cache_clear()
    err = capsys.readouterr().err
    assert calls == [dict(pheno)], "the damaged file was loaded instead of rebuilt"
    assert err.count("cannot be read") == 1 and str(f) in err
    assert len(b.skin_rest) == len(good["skin_rest"])
    assert set(np.load(f).files) >= set(bb.BODY_ARRAYS)  # replaced by a whole file


def _build_in_process(args):
    """A process of the lock test: build_once with a stand-in builder that takes a while and counts its calls."""
    import time as _t
    from pathlib import Path as _P

    from patterns.io_utils import build_once

    path, log = args

    def build():
        with open(log, "a") as fh:
            fh.write("built\n")
        _t.sleep(1.0)
        return np.arange(1000.0)

    a = build_once(path, build, load=lambda p: np.load(p), save=lambda tmp, x: np.save(tmp, x))
    return float(a.sum()), _P(path).is_file()


def test_build_once_builds_once_across_processes(tmp_path):
    """Four processes started together on an empty cache: all get the object, the builder runs once."""
    import multiprocessing as mp

    path, log = str(tmp_path / "thing.npy"), str(tmp_path / "log.txt")
    with mp.get_context("spawn").Pool(4) as pool:
        out = pool.map(_build_in_process, [(path, log)] * 4)
    assert out == [(float(np.arange(1000.0).sum()), True)] * 4
    assert open(log).read().count("built") == 1
