"""Known-pose maps: the own drapes of training views' known poses as the correspondence network's pose input (CPU,
coarse meshes)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from unwarp.errors import UnwarpError


def test_posemaps_build_resume_and_line_up_with_their_views(tiny_dataset, tmp_path):
    from unwarp.data import ViewBank
    from unwarp.gapbank import read_index
    from unwarp.posemaps import build_posemaps

    kw = dict(resolution=0.05, progress=False)
    with pytest.raises(UnwarpError, match="test split"):
        build_posemaps(tiny_dataset, tmp_path / "x", splits=("train", "test"), **kw)
    part = build_posemaps(tiny_dataset, tmp_path / "part", limit=1, **kw)  # "killed" after one pose
    assert len(read_index(part)) == 1
    build_posemaps(tiny_dataset, part, **kw)
    full = build_posemaps(tiny_dataset, tmp_path / "full", **kw)
    rows = read_index(full)
    assert [r["pose_id"] for r in rows] == [r["pose_id"] for r in read_index(part)] and len(rows) >= 3
    for r in rows:  # the resumed folder is the uninterrupted one
        f = f"views/{r['pose_id']:07d}.npz"
        with np.load(part / f) as a, np.load(full / f) as b:
            assert all(np.array_equal(a[k], b[k]) for k in b.files)
            assert b["uv"].shape == (1, 64, 64, 2) and b["coverage"].shape == (1, 64, 64)
            on = b["coverage"][0] >= 128
            assert on.sum() > 100
            assert (b["normal"][0][on][:, 2] > 0).mean() > 0.95  # normals face the camera
            assert (b["uv"][0][~on] == -1).all() and (b["uv"][0][on] >= 0).all()
    with pytest.raises(UnwarpError, match="other settings"):
        build_posemaps(tiny_dataset, full, **dict(kw, resolution=0.06))

    views = ViewBank.from_datasets(tiny_dataset, ("train", "val")).attach_pose_maps([full])
    assert bool(views.pose_has.all())
    # the known pose is the true one plus noise: its drape covers about, not exactly, the view's garment
    true, known = views.coverage >= 128, views.pose_cov >= 128
    iou = ((true & known).flatten(1).sum(1) / (true | known).flatten(1).sum(1)).numpy()
    assert (iou > 0.5).all() and (iou < 0.995).any(), iou
    with pytest.raises(UnwarpError, match="not a pose-map folder"):
        ViewBank.from_datasets(tiny_dataset, ("train",)).attach_pose_maps([tmp_path / "x"])


def test_dense_trains_with_the_pose_input_and_reads_with_and_without_a_pose(tiny_dataset, tmp_path):
    import patterns
    from unwarp.correspondence import CorrespondenceConfig, CorrespondenceNet, layout_of_atlas
    from unwarp.data import ViewBank
    from unwarp.dense import DensePredictor
    from unwarp.gapbank import read_index
    from unwarp.posemaps import build_posemaps, unpack_maps
    from unwarp.train import load_checkpoint
    from unwarp.train_dense import DenseTrainer, config_by_name, export_dense

    maps = build_posemaps(tiny_dataset, tmp_path / "maps", resolution=0.05, progress=False)
    views = ViewBank.from_datasets(tiny_dataset, ("train", "val"))
    cfg = config_by_name("smoke")
    tr = DenseTrainer(cfg, "tshirt", None, tmp_path / "run", views=views, progress=False, pose_maps=[maps])
    assert tr.ccfg.pose_ch == 6
    b = tr.synth.dense_batch(8, 0, tr.lut)
    assert b.pose.shape == (8, 6, 64, 64)
    given = b.pose.flatten(1).abs().amax(1) > 0
    assert given.any() and float(b.pose[:, 2].max()) == 1.0  # coverage channel
    # the image stream does not depend on the pose maps; a pose dropped is all zeros
    plain = DenseTrainer(cfg, "tshirt", None, tmp_path / "plain", views=views, progress=False).synth.dense_batch(
        8, 0, tr.lut)
    assert plain.pose is None and torch.equal(plain.image, b.image)
    tr.synth.pose_drop = 1.0
    assert float(tr.synth.dense_batch(8, 0, tr.lut).pose.abs().max()) == 0.0
    tr.synth.pose_drop = cfg.pose_drop
    tr.run()
    ck = load_checkpoint(tr.ckpt_path("corr"))
    assert ck["model_config"]["pose_ch"] == 6 and ck["pose_maps"]["folders"] == ["maps"]
    with pytest.raises(UnwarpError, match="pose_ch"):  # resuming without the maps
        DenseTrainer(cfg, "tshirt", None, tmp_path / "run", views=views, progress=False).run_stage("corr")

    f = export_dense(tmp_path / "run", tmp_path / "d.pt")
    pred = DensePredictor(f, use_pose=True)
    assert pred.corr.cfg.pose_ch == 6 and load_checkpoint(f)["pose_maps"]["drop"] == cfg.pose_drop
    # a test image of a training view: its bank maps stand in for the predictor's own drape (its cost is seconds)
    row = read_index(maps)[0]
    with np.load(maps / "views" / f"{row['pose_id']:07d}.npz") as z:
        m = unpack_maps(z["uv"][0], z["coverage"][0], z["normal"][0])
    i = int(np.flatnonzero(views.pose_ids.numpy() == row["pose_id"])[0])
    img = (tr.synth.dense_batch(8, 0, tr.lut).full_image[0].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
    mask = views.coverage[i].numpy() >= 128
    asked = []
    pred.prior.maps = lambda pose, camera, shape: asked.append(shape) or m
    from garmentsim.camera import Camera

    cam = Camera.from_dict(row["known_cameras"][0])
    with_pose = pred.read(img, mask=mask, pose=row["known_pose"], camera=cam)
    without = pred.read(img, mask=mask)
    assert asked == [(64, 64)]
    assert with_pose.atlas.shape == without.atlas.shape
    assert not np.array_equal(with_pose.correspondence.logits.numpy(), without.correspondence.logits.numpy())
    given = pred.read(img, mask=mask, pose_maps=m)  # the caller's own maps: no drape
    assert asked == [(64, 64)] and np.array_equal(given.atlas, with_pose.atlas)
    with pytest.raises(UnwarpError, match="pose_maps are 32x32"):
        pred.read(img, mask=mask, pose_maps={k: v[::2, ::2] for k, v in m.items()})
    # no pose: the same as zero pose channels; a network without them refuses a pose input
    net = CorrespondenceNet(CorrespondenceConfig(layout_of_atlas(patterns.Atlas(patterns.load("tshirt"))).n_panels,
                                                 64, (8, 8, 16, 16)))
    with pytest.raises(UnwarpError, match="no known-pose input"):
        net(torch.zeros(1, 3, 64, 64), torch.zeros(1, 6, 64, 64))


def test_a_network_without_the_pose_input_warm_starts_one_with_it_unchanged(tiny_dataset, tmp_path):
    from unwarp.correspondence import CorrespondenceNet
    from unwarp.data import ViewBank
    from unwarp.posemaps import build_posemaps
    from unwarp.train import load_checkpoint
    from unwarp.train_dense import DenseTrainer, config_by_name

    views = ViewBank.from_datasets(tiny_dataset, ("train", "val"))
    cfg = config_by_name("smoke")
    base = DenseTrainer(cfg, "tshirt", None, tmp_path / "base", views=views, progress=False)
    base.run(["corr"])
    maps = build_posemaps(tiny_dataset, tmp_path / "maps", resolution=0.05, progress=False)
    tr = DenseTrainer(cfg, "tshirt", None, tmp_path / "warm", views=views, progress=False, pose_maps=[maps],
                      init=base.ckpt_path("corr"))
    tr.synth.pose_drop = 0.0
    model = tr._model("corr")
    tr.warm_start(model, "corr")
    old = CorrespondenceNet(base.ccfg)
    old.load_state_dict({k: v.float() for k, v in load_checkpoint(base.ckpt_path("corr"))["model"].items()})
    b = tr.synth.dense_batch(4, 0, tr.lut)
    model.eval(), old.eval()
    with torch.no_grad():
        assert torch.allclose(model(b.image, b.pose), old(b.image), atol=1e-5)
    assert tr.init_info["tensors"] == len(old.state_dict())


def test_the_cli_says_one_line_for_a_pose_map_folder_of_the_test_split(tiny_dataset, tmp_path, capsys):
    from tests.test_bad_inputs import _one_error

    _one_error(capsys, ["posemaps", "build", "--data", tiny_dataset, "--out", tmp_path / "m", "--splits", "test"],
               "test split")
    _one_error(capsys, ["posemaps", "build", "--data", tmp_path / "none", "--out", tmp_path / "m"], "none")
