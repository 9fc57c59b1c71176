"""Ray caster, textured rendering, pyvista cross-check, dataset generation and exports."""

import json

import numpy as np
import pytest

from garmentsim import Body, simulate
from garmentsim.camera import Camera, frame_torso
from garmentsim.cloth import SimConfig
from garmentsim.render import Scene, render_correspondence, render_textured
from garmentsim.render.dataset import CorrespondenceDataset, generate, split_of
from garmentsim.render.textures import checkerboard

from .conftest import coarse_gates
from .warp_devices import add_device_tests

FAR_BODY = (np.array([[0, 0, -50.0], [1, 0, -50], [0, 1, -50]]), np.array([[0, 1, 2]]))
FAST = SimConfig(dress_min_s=0.5, dress_max_s=0.8, pose_s=0.5, settle_max_s=0.3)


def _quad_uv_exact(device):
    v = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0.0]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    scene = Scene(*FAR_BODY, [(v, f, v[:, :2] + 0.5, np.zeros(4, int))], device=device)
    cam = Camera((0.1, -0.2, 2.0), (0.1, -0.2, 0.0), (0, 1, 0), 35.0, 64, 48)
    c = render_correspondence(scene, cam, supersample=1, ao_rays=0)
    d = cam.pixel_rays()
    hit = np.asarray(cam.eye) + (-2.0 / d[..., 2])[..., None] * d
    inside = (np.abs(hit[..., 0]) < 0.5) & (np.abs(hit[..., 1]) < 0.5)
    assert np.array_equal(c.garment_mask, inside)
    np.testing.assert_allclose(c.uv[inside], hit[inside][:, :2] + 0.5, atol=1e-5)
    np.testing.assert_allclose(c.depth[inside], 2.0, atol=1e-5)
    assert np.isnan(c.uv[~inside]).all()


def _seam_pixels_never_blend_panels(device):
    # two panels meeting along x = 0 with disjoint UV ranges (u in [0, 0.4] and [0.6, 1]); with 3x3 supersampling
    # the pixels on the seam see both: each must take one panel's UV, never a blend of the two
    left = np.array([[-0.5, -0.5, 0], [0.0, -0.5, 0], [0.0, 0.5, 0], [-0.5, 0.5, 0.0]])
    right = left + [0.5, 0.0, 0.0]
    v = np.concatenate([left, right])
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    uv = np.concatenate([np.c_[(left[:, 0] + 0.5) * 0.8, left[:, 1] + 0.5], np.c_[0.6 + right[:, 0] * 0.8,
                                                                                  right[:, 1] + 0.5]])
    scene = Scene(*FAR_BODY, [(v, f, uv, np.repeat([0, 1], 4))], device=device)
    cam = Camera((0.0067, 0.0, 2.0), (0.0067, 0.0, 0.0), (0, 1, 0), 35.0, 63, 47)  # the seam crosses pixel interiors
    c = render_correspondence(scene, cam, supersample=3, ao_rays=0)
    u = c.uv[c.garment_mask][:, 0]
    assert len(u) > 500
    assert not ((u > 0.4 + 1e-5) & (u < 0.6 - 1e-5)).any(), np.sort(u[(u > 0.4) & (u < 0.6)])[:5]
    # the seam really crosses pixels: some covered pixels have their centre within half a pixel of x = 0
    d = cam.pixel_rays()
    hit_x = cam.eye[0] + (-2.0 / d[..., 2]) * d[..., 0]
    half_px = 2.0 * np.tan(np.deg2rad(35.0) / 2) / 47
    straddle = c.garment_mask & (np.abs(hit_x) < half_px * 0.9)
    assert straddle.sum() >= 20


def _sphere_mask_depth_analytic(device):
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=5, radius=0.3)
    scene = Scene(s.vertices, s.faces, [], device=device)
    cam = Camera((0, -2.0, 0), (0, 0, 0), (0, 0, 1), 30.0, 80, 80)
    c = render_correspondence(scene, cam, supersample=2, ao_rays=0)
    d = cam.pixel_rays()
    o = np.asarray(cam.eye)
    b = d @ o
    disc = b**2 - (o @ o - 0.09)
    inside = disc > 0
    t = -b - np.sqrt(np.maximum(disc, 0))
    agree = (c.body_coverage >= 0.5) == inside
    assert agree.mean() > 0.99  # only silhouette pixels may differ
    core = inside & (disc > 0.02)
    depth = t * (d @ np.array([0, 1.0, 0]))
    np.testing.assert_allclose(c.depth[core], depth[core], atol=2e-3)  # tessellation error of the sphere
    n = (o + t[..., None] * d)[core] / 0.3
    assert (np.sum(c.normal[core] * n, axis=1) > 0.995).all()
    assert not c.garment_mask.any()


for _f in (_quad_uv_exact, _seam_pixels_never_blend_panels, _sphere_mask_depth_analytic):
    add_device_tests(globals(), _f, "test" + _f.__name__)


@pytest.fixture(scope="module")
def body():
    return Body.default()


@pytest.fixture(scope="module")
def drape(body):
    return simulate("tshirt", body, "walk", resolution=0.03, config=FAST)


def test_textured_render_matches_pyvista(body, drape):
    from garmentsim.render.compare import compare_with_pyvista

    cam = frame_torso(body, drape.body_vertices, width=240, height=300, azimuth=25)
    r = compare_with_pyvista(drape, cam)
    assert r["iou"] >= 0.98
    assert r["pixels"] > 5000
    assert r["uv_color_error_mean"] < 0.01  # the texture lands in the same places (u -> red, v -> green)


def test_render_textured_composites(body, drape):
    cam = frame_torso(body, drape.body_vertices, width=96, height=120)
    corr = render_correspondence(Scene.from_drapes([drape]), cam, supersample=2, ao_rays=2)
    atlas = drape.pattern_mesh.atlas
    img = render_textured(corr, checkerboard(atlas, 512), body_color=(0, 0, 1.0), background=(0, 1.0, 0))
    assert img.shape == (120, 96, 3) and img.dtype == np.uint8
    g = corr.garment_mask & (corr.coverage == 1)
    bg = (corr.coverage == 0) & (corr.body_only_coverage == 0)
    assert (img[bg] == [0, 255, 0]).all()
    body_px = corr.body_mask & (corr.body_only_coverage == 1) & (corr.coverage == 0)
    assert (img[body_px][:, 0] == 0).all() and (img[body_px][:, 2] > 0).all()
    checks = img[g].astype(int).sum(1)
    assert checks.std() > 40  # both check colors are visible on the garment


def test_dataset_generate_resume_shards(body, tmp_path):
    out = tmp_path / "ds"
    kw = dict(poses=3, views=2, res=48, resolution=0.05, body=body, sim_config=FAST, shard_size=2, ao_rays=0,
              gates=coarse_gates())
    s1 = generate("tshirt", out, stop_after=2, **kw)  # "killed" after 2 poses: the last shard buffer is lost
    rows1 = [json.loads(x) for x in (out / "index.jsonl").read_text().splitlines()]
    assert s1.poses_done + s1.failed == 2
    s2 = generate("tshirt", out, **kw)  # resume
    rows = [json.loads(x) for x in (out / "index.jsonl").read_text().splitlines()]
    fails = [json.loads(x) for x in (out / "failures.jsonl").read_text().splitlines()] \
        if (out / "failures.jsonl").exists() else []
    ids = [r["id"] for r in rows]
    assert len(ids) == len(set(ids))  # nothing duplicated
    assert {r["pose_id"] for r in rows} | {f["pose_id"] for f in fails} == {0, 1, 2}  # nothing lost
    assert set(r["id"] for r in rows1) <= set(ids)
    assert len(rows) == 2 * len({r["pose_id"] for r in rows})
    assert s2.poses_skipped >= 1
    # index integrity: every row points at an existing shard row with the stored shapes
    ds = CorrespondenceDataset(out)
    for i in range(len(ds)):
        corr, row = ds[i]
        assert corr.uv.shape == (48, 48, 2) and corr.coverage.max() > 0.5
        assert row["split"] == split_of(row["pose_id"], 0)
        assert "report" in row and row["camera"]["width"] == 48
    # a second run skips everything
    s3 = generate("tshirt", out, **kw)
    assert s3.samples == 0 and len((out / "index.jsonl").read_text().splitlines()) == len(rows)


def test_dataset_material_jitter_drapes_each_pose_in_its_own_fabric(body, tmp_path):
    from garmentsim.cloth.materials import MATERIAL_JITTER, get_material
    from garmentsim.errors import SimulationError

    kw = dict(poses=2, views=1, res=32, resolution=0.05, body=body, sim_config=FAST, ao_rays=0, gates=coarse_gates())
    generate("tshirt", tmp_path / "j", material_jitter=True, **kw)
    rows = [json.loads(x) for x in (tmp_path / "j" / "index.jsonl").read_text().splitlines()]
    assert rows, "no pose passed"
    base = get_material(None, "tshirt")
    lo, hi = MATERIAL_JITTER["stiffness_factor"]
    for r in rows:
        m = r["material"]
        assert m["name"] == f"{base.name}~jittered" and m["stretch_stiffness"] != base.stretch_stiffness
        assert lo <= m["bend_stiffness"] / base.bend_stiffness <= hi
    if len(rows) > 1:
        assert rows[0]["material"] != rows[1]["material"]  # a fabric of its own per pose
    meta = json.loads((tmp_path / "j" / "meta.json").read_text())
    assert meta["material_jitter"]["stiffness_factor"] == [lo, hi]
    # the same dataset again: the same fabrics (seeded by the dataset seed and the pose id)
    generate("tshirt", tmp_path / "k", material_jitter=True, **kw)
    again = [json.loads(x) for x in (tmp_path / "k" / "index.jsonl").read_text().splitlines()]
    assert [r["material"] for r in again] == [r["material"] for r in rows]
    # a resumed dataset keeps its setting
    with pytest.raises(SimulationError, match="other settings"):
        generate("tshirt", tmp_path / "j", **kw)


def test_dataset_shards_are_disjoint(body, tmp_path):
    kw = dict(poses=4, views=1, res=32, resolution=0.05, body=body, sim_config=FAST, ao_rays=0, gates=coarse_gates())
    generate("tshirt", tmp_path / "a", shard=(0, 2), **kw)
    generate("tshirt", tmp_path / "b", shard=(1, 2), **kw)

    def poses(p):
        ok = [json.loads(x)["pose_id"] for x in (p / "index.jsonl").read_text().splitlines()] \
            if (p / "index.jsonl").exists() else []
        bad = [json.loads(x)["pose_id"] for x in (p / "failures.jsonl").read_text().splitlines()] \
            if (p / "failures.jsonl").exists() else []
        return set(ok) | set(bad)

    a, b = poses(tmp_path / "a"), poses(tmp_path / "b")
    assert a == {0, 2} and b == {1, 3} and not a & b


def test_splits_by_pose():
    s = [split_of(i) for i in range(2000)]
    frac = {k: s.count(k) / len(s) for k in ("train", "val", "test")}
    assert 0.75 < frac["train"] < 0.85 and 0.07 < frac["val"] < 0.13 and 0.07 < frac["test"] < 0.13
    # the split of a pose id never changes (a change would move test poses into training)
    assert [split_of(i) for i in range(12)] == ["val"] + ["train"] * 10 + ["test"]


def test_export_obj_glb_and_cli(drape, tmp_path, capsys):
    import trimesh

    from garmentsim.render.export import export
    from unwarp.cli import main

    outs = export(drape, tmp_path / "shirt.obj", with_body=True)
    assert [p.suffix for p in outs] == [".obj", ".mtl", ".png", ".obj"]
    assert "map_Kd shirt.png" in (tmp_path / "shirt.mtl").read_text()
    m = trimesh.load(tmp_path / "shirt.obj", process=False)
    # the file's UVs are the drape's (the atlas = pattern coordinates), vertex for vertex, v up as OBJ has it
    np.testing.assert_allclose(m.visual.uv, drape.uv, atol=1e-6)
    np.testing.assert_allclose(m.vertices, drape.vertices, atol=1e-6)
    export(drape, tmp_path / "shirt.glb")
    g = trimesh.load(tmp_path / "shirt.glb", force="mesh", process=False)
    assert len(g.faces) == len(drape.faces)
    np.testing.assert_allclose(g.visual.uv, drape.uv, atol=1e-6)  # trimesh flips glTF's top-left v back
    f = drape.save(tmp_path / "d.npz")
    assert main(["render", str(f), "--out", str(tmp_path / "r.png"), "--res", "64", "--texture", "stripes"]) == 0
    assert main(["export", str(f), "--out", str(tmp_path / "shirt.obj")]) == 2  # exists, no --force
    assert main(["render", str(f), "--out", str(tmp_path / "r2.png"), "--texture", "nope.png"]) == 2
    assert "nope.png" in capsys.readouterr().err


def test_dataset_show_cli(body, tmp_path):
    from unwarp.cli import main

    generate("tshirt", tmp_path / "ds", poses=1, views=2, res=40, resolution=0.05, body=body, sim_config=FAST,
             gates=coarse_gates(),
             ao_rays=0)
    assert main(["dataset", "show", str(tmp_path / "ds"), "--n", "4", "--out", str(tmp_path / "g.png")]) == 0
    from PIL import Image

    grid = np.asarray(Image.open(tmp_path / "g.png").convert("RGB"), float)
    assert grid.std() > 10  # views drawn, not a blank sheet


def test_simulate_and_dataset_cli(tmp_path, capsys):
    from unwarp.cli import main

    out = tmp_path / "d.npz"
    assert main(["simulate", "tshirt", "--pose", "t-pose", "--resolution", "0.05", "--out", str(out),
                 "--preview", str(tmp_path / "d.png")]) == 0
    text = capsys.readouterr().out
    from garmentsim.cloth import Drape

    assert "wrote" in text and Drape.load(out).report.summary() in text  # the saved drape's own report
    assert out.exists() and (tmp_path / "d.png").stat().st_size > 1000
    assert main(["simulate", "tshirt", "--out", str(out)]) == 2  # exists, no --force
    assert main(["dataset", "generate", "--garment", "tshirt", "--poses", "1", "--views", "1", "--res", "32",
                 "--resolution", "0.05", "--out", str(tmp_path / "ds")]) == 0
    assert "samples" in capsys.readouterr().out
    assert main(["dataset", "generate", "--poses", "1", "--shard", "2/2", "--out", str(tmp_path / "ds2")]) == 2


def test_dataset_interrupted_shard_write_resumes(body, tmp_path, monkeypatch):
    # the shard writer dies inside a write (disk full, a kill): no partial shard stays, no row points at it, the
    # error reaches the caller, and a rerun makes exactly the dataset an uninterrupted run makes
    import garmentsim.render.dataset as dataset

    kw = dict(poses=3, views=1, res=32, resolution=0.05, body=body, sim_config=FAST, shard_size=1, ao_rays=0,
              gates=coarse_gates())
    ref = tmp_path / "ref"
    generate("tshirt", ref, **kw)
    out = tmp_path / "ds"
    real = dataset._write_bytes
    calls = {"n": 0}

    def dies_on_second(path, data):
        calls["n"] += 1
        if calls["n"] == 2:
            with open(path, "wb") as fh:
                fh.write(data[: len(data) // 2])  # half a shard
            raise OSError("disk full")
        real(path, data)

    monkeypatch.setattr(dataset, "_write_bytes", dies_on_second)
    with pytest.raises(OSError, match="disk full"):
        generate("tshirt", out, **kw)
    monkeypatch.setattr(dataset, "_write_bytes", real)
    names = {p.name for p in (out / "shards").iterdir()}
    rows = [json.loads(x) for x in (out / "index.jsonl").read_text().splitlines()]
    assert {r["shard"] for r in rows} <= names and not any(n.startswith(".") for n in names)  # no temp left
    assert len(rows) < len((ref / "index.jsonl").read_text().splitlines())
    generate("tshirt", out, **kw)  # resume
    got = sorted((json.loads(x) for x in (out / "index.jsonl").read_text().splitlines()), key=lambda r: r["id"])
    want = sorted((json.loads(x) for x in (ref / "index.jsonl").read_text().splitlines()), key=lambda r: r["id"])
    assert [r["id"] for r in got] == [r["id"] for r in want]
    a, b = CorrespondenceDataset(out), CorrespondenceDataset(ref)
    by_id = {b[i][1]["id"]: b[i][0] for i in range(len(b))}
    for i in range(len(a)):
        corr, row = a[i]
        np.testing.assert_array_equal(corr.uv, by_id[row["id"]].uv)


def test_kernel_compile_is_announced_once(tmp_path, monkeypatch, capsys):
    """A kernel module whose binary is not in Warp's cache is announced before it compiles; once cached, it is not."""
    import importlib
    import sys

    import warp as wp

    from garmentsim import kernel_cache

    (tmp_path / "tiny_kernels_mod.py").write_text(
        "import warp as wp\n\n\n@wp.kernel\ndef add_one(a: wp.array(dtype=float)):\n    a[wp.tid()] += 1.0\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(wp.config, "kernel_cache_dir", str(tmp_path / "cache"))
    monkeypatch.setattr(kernel_cache, "_LOADED", set())
    mod = importlib.import_module("tiny_kernels_mod")
    try:
        assert kernel_cache.is_cached(mod, "cpu") is False
        kernel_cache.ensure_loaded(mod, "cpu")
        assert kernel_cache.is_cached(mod, "cpu") is True
        assert capsys.readouterr().err.count("compiling the tiny_kernels_mod kernels") == 1
        kernel_cache._LOADED.clear()
        kernel_cache.ensure_loaded(mod, "cpu")  # cached now: loads silently
        assert "compiling" not in capsys.readouterr().err
        a = wp.zeros(3, dtype=float, device="cpu")
        wp.launch(mod.add_one, dim=3, inputs=[a], device="cpu")
        assert a.numpy().tolist() == [1.0, 1.0, 1.0]
    finally:
        sys.modules.pop("tiny_kernels_mod", None)
