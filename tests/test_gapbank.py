"""Gap banks: the hybrid's own drapes of training poses, and the projection it is trained on (CPU, coarse meshes)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from unwarp.errors import UnwarpError


def test_training_projection_is_the_test_time_projection():
    """The torch projection of training pairs follows the rule of the NumPy one the hybrid meets at test time."""
    from unwarp import geometry as G
    from unwarp.baselines import projected_colors
    from unwarp.data import ViewBank, real_projection

    rng = np.random.default_rng(3)
    h = w = 48
    r = 24
    image = rng.random((h, w, 3)).astype(np.float32)
    yy, xx = np.mgrid[:h, :w]
    mask = (yy - 24) ** 2 + (xx - 22) ** 2 < 18**2
    shading = (0.2 + rng.random((h, w, 3))).astype(np.float16).astype(np.float32)
    px = (np.round(rng.uniform(-2, w + 2, (r, r, 2)) * 8) / 8).astype(np.float32)  # exact in float16
    visible = rng.random((r, r)) < 0.6
    col, vis = projected_colors(image, visible, px.astype(np.float64), shading, mask)
    tsh = G.sample_image(shading, px.astype(np.float64))
    bank = ViewBank(uv=torch.zeros(1, h, w, 2), coverage=torch.zeros(1, h, w), shading=torch.zeros(1, h, w, 3),
                    body_only=torch.zeros(1, h, w), body_shading=torch.zeros(1, h, w, 3), pose_ids=torch.zeros(1),
                    garment="tshirt", view_ids=torch.zeros(1), gap_visible=torch.from_numpy(visible)[None],
                    gap_px=torch.from_numpy(px).half()[None], gap_shading=torch.from_numpy(tsh).half()[None])
    img_t = torch.from_numpy(image).permute(2, 0, 1)[None]
    proj, v = real_projection(bank, torch.tensor([0]), img_t, torch.from_numpy(mask)[None], r)
    assert vis.sum() > 50 and (~vis & visible).sum() > 10  # the mask rule drops some seen texels
    assert np.array_equal(v[0, 0].numpy() > 0.5, vis)
    assert np.abs(proj[0].permute(1, 2, 0).numpy() - col).max() < 2e-3  # float16 texel shading
    # on a finer atlas, visibility is upsampled by nearest neighbour and colours stay those of seen texels
    up, vup = real_projection(bank, torch.tensor([0]), img_t, torch.from_numpy(mask)[None], 2 * r)
    assert torch.equal(vup[0, 0, ::2, ::2], v[0, 0])
    assert float(up.max()) <= 1.0 and float((up * (1 - vup)).abs().max()) == 0.0


def test_gapbank_builds_resumes_and_trains_the_hybrid(tiny_dataset, tmp_path):
    from unwarp.data import ViewBank
    from unwarp.gapbank import build_gapbank, read_index
    from unwarp.predict import LearnedPredictor
    from unwarp.train import Trainer, config_by_name, export_weights, load_checkpoint

    kw = dict(res=32, resolution=0.05, progress=False)
    with pytest.raises(UnwarpError, match="test split"):
        build_gapbank(tiny_dataset, tmp_path / "x", splits=("train", "test"), **kw)
    part = build_gapbank(tiny_dataset, tmp_path / "part", limit=1, **kw)  # "killed" after one pose
    assert len(read_index(part)) == 1
    build_gapbank(tiny_dataset, part, **kw)
    full = build_gapbank(tiny_dataset, tmp_path / "full", **kw)
    rows = read_index(full)
    assert [r["pose_id"] for r in rows] == [r["pose_id"] for r in read_index(part)] and len(rows) >= 3
    for r in rows:  # the known pose is the true one plus noise, and the resumed bank is the uninterrupted one
        f = f"views/{r['pose_id']:07d}.npz"
        with np.load(part / f) as a, np.load(full / f) as b:
            assert all(np.array_equal(a[k], b[k]) for k in b.files)
            assert b["visible"].shape == (1, 32, 32) and b["visible"].sum() > 20
    with pytest.raises(UnwarpError, match="other settings"):
        build_gapbank(tiny_dataset, full, **dict(kw, res=16))

    views = ViewBank.from_datasets(tiny_dataset, ("train", "val")).attach_gap([full])
    assert views.gap_visible.flatten(1).any(1).all()
    cfg = config_by_name("smoke", steps={"texture": 2, "image": 2, "mapper": 2, "finetune": 1}, hybrid_steps=3)
    tr = Trainer(cfg, "tshirt", None, tmp_path / "run", views=views, progress=False, gap=[full])
    b = tr.synth.batch(4, 0, projection=True)
    assert b.projected.shape == (4, 3, 64, 64) and float(b.visible.mean()) > 0.02
    tr.run(["texture", "image", "mapper", "hybrid"])
    ck = load_checkpoint(tr.ckpt_path("hybrid"))
    assert ck["gap"]["res"] == 32 and ck["gap"]["banks"] == ["full"] and ck["fusion_config"]["global_color"]
    # its predictor projects on the bank's grid, as in training
    w = export_weights(tr.ckpt_path("hybrid"), tmp_path / "hybrid16.pt")
    pred = LearnedPredictor(w)
    assert pred.meta["gap"]["res"] == 32
    from garmentsim import Pose
    from garmentsim.camera import Camera

    row = read_index(full)[0]
    img = (b.image[0].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
    cam = Camera.from_dict(dict(row["known_cameras"][0], width=64, height=64))
    out = pred.predict(img, mask=b.mask[0, 0].numpy() > 0.5, pose=Pose.from_dict(row["known_pose"]), camera=cam)
    assert out.shape == (64, 64, 3) and pred._projection.res == 32
    # a hybrid over a trained unwarper from elsewhere (exported fp16 weights of the same recipe); not over a hybrid
    mw = export_weights(tr.ckpt_path("mapper"), tmp_path / "mapper16.pt")
    other = Trainer(cfg, "tshirt", None, tmp_path / "run2", views=views, progress=False, gap=[full], hybrid_from=mw)
    other.run(["hybrid"])
    assert load_checkpoint(other.ckpt_path("hybrid"))["hybrid_base"] == str(mw)
    with pytest.raises(UnwarpError, match="not a Texture Unwarper"):
        Trainer(cfg, "tshirt", None, tmp_path / "run3", views=views, progress=False, hybrid_from=w).run(["hybrid"])
    # a hybrid run resumed on other projections is refused
    with pytest.raises(UnwarpError, match="other projections"):
        Trainer(cfg, "tshirt", None, tmp_path / "run", views=views, progress=False).run_stage("hybrid")


def test_gapbank_coverage_is_checked(tiny_dataset, tmp_path):
    from unwarp.data import ViewBank
    from unwarp.gapbank import build_gapbank

    g = build_gapbank(tiny_dataset, tmp_path / "g", res=16, resolution=0.05, limit=1, progress=False)
    views = ViewBank.from_datasets(tiny_dataset, ("train", "val"))
    with pytest.raises(UnwarpError, match="cover 1 of"):
        views.attach_gap([g])
    with pytest.raises(UnwarpError, match="not a gap bank"):
        views.attach_gap([tmp_path])



def test_fusion_sees_the_seen_colours_everywhere():
    """With global colour statistics, what the view sees changes the fusion's output far from the seen texels."""
    from unwarp.models import AtlasFusion, FusionConfig, seen_color_stats

    torch.manual_seed(0)
    proj = torch.rand(2, 3, 32, 32)
    vis = torch.zeros(2, 1, 32, 32)
    vis[..., :6, :6] = 1
    st = seen_color_stats(proj * vis, vis)
    assert torch.allclose(st[:, :3], proj[..., :6, :6].mean((2, 3)), atol=1e-6)
    assert torch.allclose(st[:, 6], torch.full((2,), 36 / 1024))
    assert torch.equal(seen_color_stats(proj, torch.zeros_like(vis)), torch.zeros(2, 7))
    r = 128  # the corner's colours reach texels 100 away only through the statistics
    proj = F.pad(proj, (0, r - 32, 0, r - 32))
    vis = F.pad(vis, (0, r - 32, 0, r - 32))
    un, am = torch.rand(2, 3, r, r), torch.ones(1, 1, r, r)
    for glob in (False, True):
        f = AtlasFusion(FusionConfig(res=r, widths=(8, 16), blocks=1, global_color=glob)).eval()
        for p in f.parameters():  # away from the zero-initialized residual branches
            p.data.add_(0.05 * torch.randn_like(p))
        with torch.no_grad():
            a = f(un, proj, vis, am)[..., 100:, 100:]
            b = f(un, proj.flip(1), vis, am)[..., 100:, 100:]  # other colours seen in the corner
        assert (not torch.allclose(a, b, atol=1e-6)) == glob
