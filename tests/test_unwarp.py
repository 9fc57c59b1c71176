"""Texture unwarping: pairs, protocol, baselines, eval, models, training (CPU, coarse meshes, small images)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

import patterns
from unwarp.errors import UnwarpError

from .conftest import coarse_gates


@pytest.fixture(scope="session")
def tiny_testset(tmp_path_factory):
    from unwarp.protocol import build_testset

    out = tmp_path_factory.mktemp("ts") / "tshirt"
    build_testset("tshirt", out, n_poses=2, res=64, reference_resolution=0.04, progress=False, gates=coarse_gates())
    return out


def test_constant_texture_pair_is_color_times_shading(tiny_dataset):
    from unwarp.data import ViewBank, composite

    bank = ViewBank.from_datasets(tiny_dataset, ("train", "val"))
    n = 2
    color = torch.tensor([0.8, 0.4, 0.2])
    tex = color.view(1, 3, 1, 1).expand(n, 3, 32, 32).contiguous()
    bg = torch.zeros(n, 3, bank.res, bank.res)
    img, cov = composite(bank, torch.arange(n), tex, torch.zeros(n, 3), bg)
    full = cov == 1
    sh = bank.shading[:n].float().permute(0, 3, 1, 2)
    expect = (color.view(1, 3, 1, 1) * sh).clamp(0, 1)
    assert full.sum() > 50
    err = (img - expect).abs().permute(0, 2, 3, 1)[full]
    assert float(err.max()) < 1e-5


def test_pairs_are_seeded_and_framed(tiny_dataset):
    from unwarp.data import PairSynthesizer, ViewBank, garment_box
    from unwarp.textures import TextureSampler

    atlas = patterns.Atlas(patterns.load("tshirt"))
    syn = PairSynthesizer(ViewBank.from_datasets(tiny_dataset, ("train", "val")), TextureSampler(atlas, 32),
                          image_res=32)
    a, b = syn.batch(3, 5), syn.batch(3, 5)
    assert torch.equal(a.image, b.image) and torch.equal(a.texture, b.texture)
    assert not torch.equal(a.image, syn.batch(3, 6).image)
    assert a.image.shape == (3, 3, 32, 32) and a.mask.shape == (3, 1, 32, 32)
    # framed by the garment: the crop's mask touches (almost) the margin on its long side
    box = garment_box(a.mask[:, 0] > 0.5, margin=1.0)
    assert float((box[:, 2] / 32).min()) > 0.75
    with pytest.raises(UnwarpError, match="empty"):
        garment_box(torch.zeros(1, 8, 8, dtype=torch.bool))


def test_projection_recovers_visible_texels_without_gap():
    """No reality gap (the image rendered from the very drape the method simulates, same camera and lights)."""
    import garmentsim
    from garmentsim.camera import frame_torso
    from garmentsim.render import Scene, render_correspondence, render_textured
    from unwarp.baselines import ProjectionBaseline, headlight
    from unwarp.metrics import image_metrics

    res = 64
    atlas = patterns.Atlas(patterns.load("tshirt"))
    c = (np.arange(res) + 0.5) / res
    u, v = np.meshgrid(c, 1 - c)
    tex = np.stack([0.3 + 0.5 * u, 0.3 + 0.4 * v, 0.6 - 0.3 * u], -1).astype(np.float32)  # smooth
    proj = ProjectionBaseline("tshirt", res, resolution=0.05)
    body = garmentsim.Body.default()
    pose = garmentsim.named_pose("a-pose")
    drape = garmentsim.simulate("tshirt", body, pose, resolution=0.05)
    cam = frame_torso(body, drape.body_vertices, width=96, height=96)
    corr = render_correspondence(Scene.from_drapes([drape]), cam, supersample=2, ao_rays=4, lights=headlight(cam))
    image = render_textured(corr, tex)
    pred = proj.predict(image, mask=corr.coverage >= 0.5, pose=pose, camera=cam)
    vis = proj.own_view(pose, cam)["visible"] & atlas.mask(res)
    # texels at the silhouette are dropped (mask erosion); score the ones the method kept
    from scipy.ndimage import binary_erosion

    inner = torch.from_numpy(binary_erosion(vis, iterations=2))[None]
    m = image_metrics(torch.from_numpy(pred).permute(2, 0, 1)[None].float() / 255,
                      torch.from_numpy(tex).permute(2, 0, 1)[None], {"vis": inner})
    assert inner.sum() > 300
    assert float(m["psnr_vis"]) >= 35.0


def test_protocol_never_hands_the_reference_drape(tiny_testset):
    from unwarp.eval import Evaluator
    from unwarp.protocol import TestSet

    ts = TestSet(tiny_testset)
    seen = []

    class Spy:
        name = "spy"

        def predict(self, image, mask=None, pose=None, camera=None):
            seen.append((image, mask, pose, camera))
            return np.zeros((32, 32, 3), np.uint8)

    ev = Evaluator(ts, res=32, textures_per_pose=2, rows=("procedural",))
    ev.run(Spy(), limit=3, progress=False)
    assert len(seen) == 3
    for (image, mask, pose, camera), i in zip(seen, [0, 0, 1], strict=True):
        ref = ts.reference(i)
        assert isinstance(image, np.ndarray) and image.dtype == np.uint8 and mask.dtype == bool
        assert pose.to_dict() != ref.row["pose"] and pose.name.endswith("~known")
        assert camera.to_dict() != ref.row["camera"]
        # the known pose is the true one plus a few degrees, not another pose
        diffs = [np.subtract(pose.joints[j], ref.row["pose"]["joints"][j]) for j in pose.joints]
        assert 0.3 < np.abs(np.concatenate(diffs)).mean() < 6.0
    # the reference drape is rendered at another (finer) mesh and another material than the method's defaults
    assert ts.meta["reference_resolution"] != 0.02
    assert ts.cases[0]["material"]["name"].endswith("~perturbed")


def test_protocol_references_are_finer_than_what_a_method_drapes():
    # the reality gap of the mesh: the default reference drape is finer than the pipeline's default drape
    from garmentsim.cloth.drape import DEFAULT_RESOLUTION
    from unwarp.protocol import PROTOCOL

    assert PROTOCOL["reference_resolution"] < DEFAULT_RESOLUTION


def test_eval_cli_writes_every_file(tiny_testset, tmp_path):
    from PIL import Image

    photos = tmp_path / "photos" / "sub"
    photos.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for k in range(4):
        Image.fromarray(rng.integers(0, 255, (40, 50, 3), dtype=np.uint8)).save(photos / f"p{k}.png")
    out = tmp_path / "results"
    cmd = [sys.executable, "-m", "unwarp.cli", "eval", "--garment", "tshirt", "--testset", str(tiny_testset),
           "--method", "mean,oracle", "--textures-per-pose", "2", "--res", "32", "--textures",
           str(tmp_path / "photos"), "--out", str(out), "--figure-n", "2"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    data = json.loads((out / "tshirt_results.json").read_text())
    assert set(data["results"]) == {"mean", "oracle"}
    assert set(data["results"]["mean"]) == {"procedural", "held-out family", "photo"}
    for k in ("ssim_all", "ssim_visible", "ssim_occluded", "psnr_all", "ssim_novel", "psnr_novel"):
        assert np.isfinite(data["results"]["oracle"]["procedural"][k])
    # the oracle sees the true folds: it beats the mean texture on visible texels
    assert data["results"]["oracle"]["procedural"]["ssim_visible"] > data["results"]["mean"]["procedural"][
        "ssim_visible"]
    assert "| oracle |" in (out / "tshirt_results.md").read_text()
    assert (out / "tshirt_figure.png").is_file() and (out / "tshirt_figure_photo.png").is_file()
    assert (out / "tshirt_novel_pose.png").is_file()
    # no overwrite without --force, one line, exit 2
    r2 = subprocess.run(cmd, capture_output=True, text=True)
    assert r2.returncode == 2 and "exists" in r2.stderr and len(r2.stderr.strip().splitlines()) == 1


def test_bad_inputs_name_the_culprit(tmp_path):
    from unwarp.baselines import check_image
    from unwarp.data import ViewBank

    with pytest.raises(UnwarpError, match="RGB"):
        check_image(np.zeros((64, 64), np.uint8), np.ones((64, 64), bool))
    with pytest.raises(UnwarpError, match="at least 32"):
        check_image(np.zeros((16, 16, 3), np.uint8), np.ones((16, 16), bool))
    with pytest.raises(UnwarpError, match="empty"):
        check_image(np.zeros((64, 64, 3), np.uint8), np.zeros((64, 64), bool))
    with pytest.raises(UnwarpError, match="alpha"):
        check_image(np.zeros((64, 64, 3), np.uint8))
    with pytest.raises(UnwarpError, match="not a deepiron dataset"):
        ViewBank.from_datasets(tmp_path)
    r = subprocess.run([sys.executable, "-m", "unwarp.cli", "unwarp", str(tmp_path / "nope.png"), "--out",
                        str(tmp_path / "a.png")], capture_output=True, text=True)
    assert r.returncode == 2 and "nope.png" in r.stderr


# ------------------------------------------------------------------------------------------------ models, training
def test_models_shapes_and_determinism():
    from unwarp.models import DirectUNet, TextureUnwarper, unwarper_config

    for flat in (0, 64):
        cfg = unwarper_config(64, 32, widths=(8, 16), latent_ch=8, flat_dim=flat, mapper_width=16, mapper_depth=1)
        x = torch.rand(2, 4, 64, 64)
        outs = []
        for _ in range(2):
            torch.manual_seed(0)
            m = TextureUnwarper(cfg).eval()
            outs.append(m(x))
        assert outs[0].shape == (2, 3, 32, 32) and torch.equal(outs[0], outs[1])
        assert m.texture_ae(torch.rand(2, 3, 32, 32)).shape == (2, 3, 32, 32)
        assert m.image_ae(x).shape == (2, 3, 64, 64)
        assert DirectUNet(cfg)(x).shape == (2, 3, 32, 32)


def test_smoke_training_lowers_loss_and_resumes_exactly(tiny_dataset, tmp_path):
    from unwarp.data import ViewBank
    from unwarp.train import Trainer, config_by_name, load_checkpoint

    views = ViewBank.from_datasets(tiny_dataset, ("train", "val"))
    cfg = config_by_name("smoke", steps={"texture": 30, "image": 4, "mapper": 4, "finetune": 2}, lr=3e-3)
    full = Trainer(cfg, "tshirt", None, tmp_path / "full", views=views, progress=False)
    full.run(["texture"])
    ck = load_checkpoint(full.ckpt_path("texture"))
    hist = ck["history"]
    first = full._loss(full._model_for("texture").eval(), "texture", 0)[0]
    assert ck["metrics"]["loss"] < float(first.detach())
    assert ck["config"]["steps"]["texture"] == 30 and ck["stage"] == "texture" and ck["garment"] == "tshirt"
    assert ck["pattern_hash"] == patterns.load("tshirt").content_hash()  # the draft whose atlas it learned
    assert hist
    # interrupted after ~12 steps, then resumed: the same weights as the uninterrupted run
    part = Trainer(cfg, "tshirt", None, tmp_path / "part", views=views, progress=False)
    part.cfg.ckpt_every_s = 0.0
    part.run_stage("texture", max_seconds=0.0)  # one step, checkpointed, then "killed"
    assert load_checkpoint(part.ckpt_path("texture"))["step"] == 1
    part.run(["texture"])
    a = load_checkpoint(full.ckpt_path("texture"))["model"]
    b = load_checkpoint(part.ckpt_path("texture"))["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    # the later stages run from the finished one
    full.run(["image", "mapper", "finetune"])
    assert full.done("finetune")
    # the hybrid fuses whichever unwarper ended with the better training SSIM, and says which
    full.run(["hybrid"])
    hy = load_checkpoint(full.ckpt_path("hybrid"))
    ssim = {s: load_checkpoint(full.ckpt_path(s))["metrics"]["ssim"] for s in ("mapper", "finetune")}
    assert hy["hybrid_base"] == max(ssim, key=lambda s: (ssim[s], s == "finetune"))
    # shipped-style fp16 weights predict through the CLI: an RGBA image (alpha = garment) -> atlas PNG
    from PIL import Image

    from unwarp.train import export_weights

    w = export_weights(full.ckpt_path("finetune"), tmp_path / "w16.pt")
    assert all(v.dtype == torch.float16 for v in torch.load(w, weights_only=False)["model"].values())
    from unwarp.predict import LearnedPredictor

    assert LearnedPredictor(w).pattern_hash == ck["pattern_hash"]
    # a checkpoint of another draft of the pattern is not resumed into
    other = load_checkpoint(full.ckpt_path("texture"))
    other["pattern_hash"] = "0123456789abcdef"
    torch.save(other, full.ckpt_path("texture"))
    with pytest.raises(UnwarpError, match="another draft of the 'tshirt' pattern"):
        full.run_stage("texture")
    b = full.synth.batch(1, 0)
    rgba = np.concatenate([b.image[0].permute(1, 2, 0).numpy(), b.mask[0].permute(1, 2, 0).numpy()], -1)
    Image.fromarray((rgba * 255).astype(np.uint8)).save(tmp_path / "photo.png")
    r = subprocess.run([sys.executable, "-m", "unwarp.cli", "unwarp", str(tmp_path / "photo.png"), "--weights", str(w),
                        "--out", str(tmp_path / "atlas.png")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-1500:]
    assert np.asarray(Image.open(tmp_path / "atlas.png")).shape == (64, 64, 3)


def test_corrupt_checkpoint_is_refused(tmp_path):
    from unwarp.predict import LearnedPredictor
    from unwarp.train import load_checkpoint

    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x80\x04not a checkpoint")
    with pytest.raises(UnwarpError, match="corrupt"):
        load_checkpoint(bad)
    with pytest.raises(UnwarpError, match="no such"):
        LearnedPredictor(tmp_path / "missing.pt")
    torch.save({"weights": 1}, tmp_path / "foreign.pt")
    with pytest.raises(UnwarpError, match="not a deepiron"):
        load_checkpoint(tmp_path / "foreign.pt")


def test_pair_stream_workers_and_ranks_draw_different_batches(tiny_dataset):
    from unwarp.data import PairStream, PairSynthesizer, ViewBank
    from unwarp.textures import TextureSampler

    atlas = patterns.Atlas(patterns.load("tshirt"))
    syn = PairSynthesizer(ViewBank.from_datasets(tiny_dataset, ("train", "val")), TextureSampler(atlas, 32),
                          image_res=32)
    r0 = next(iter(PairStream(syn, 2, rank=0, world=2)))
    r1 = next(iter(PairStream(syn, 2, rank=1, world=2)))
    again = next(iter(PairStream(syn, 2, rank=0, world=2)))
    assert torch.equal(r0.image, again.image) and not torch.equal(r0.texture, r1.texture)
    loader = torch.utils.data.DataLoader(PairStream(syn, 2), batch_size=None)
    assert next(iter(loader)).image.shape == (2, 3, 32, 32)


def test_ssim_matches_scikit_image():
    from unwarp.metrics import ssim_map

    a = torch.rand(1, 3, 48, 48, generator=torch.Generator().manual_seed(0))
    b = (a + 0.1 * torch.randn(a.shape, generator=torch.Generator().manual_seed(1))).clamp(0, 1)
    assert torch.allclose(ssim_map(a, a), torch.ones(1, 48, 48), atol=1e-5)
    ski = pytest.importorskip("skimage.metrics")
    ref = ski.structural_similarity(a[0].permute(1, 2, 0).numpy(), b[0].permute(1, 2, 0).numpy(), channel_axis=2,
                                    data_range=1.0)
    assert abs(float(ssim_map(a, b)[0, 3:-3, 3:-3].mean()) - ref) < 1e-4



def test_chroma_term_weighs_colour_not_brightness():
    from unwarp.train import texture_loss

    g = torch.Generator().manual_seed(0)
    true = 0.25 + 0.5 * torch.rand(2, 3, 32, 32, generator=g)
    mask = torch.ones(1, 1, 32, 32)
    grey = true.mean(1, keepdim=True).expand_as(true)  # same brightness, no colour
    brighter = (true + 0.1).clamp(0, 1)  # same colour, other brightness
    _, c0 = texture_loss(true, true, mask, chroma_weight=4.0)
    _, cg = texture_loss(grey, true, mask, chroma_weight=4.0)
    _, cb = texture_loss(brighter, true, mask, chroma_weight=4.0)
    assert c0["chroma"] == 0.0 and cg["chroma"] > 0.01 and cb["chroma"] < 1e-6
    base, _ = texture_loss(grey, true, mask)
    with_c, _ = texture_loss(grey, true, mask, chroma_weight=4.0)
    assert torch.isclose(with_c - base, torch.tensor(4.0 * cg["chroma"]), atol=1e-5)
    # texels outside the mask do not count
    half = mask.clone()
    half[..., 16:] = 0
    off = true.clone()
    off[..., 16:] = grey[..., 16:]
    assert texture_loss(off, true, half, chroma_weight=4.0)[1]["chroma"] == 0.0


def test_testset_build_resumes_and_refuses_other_settings(tiny_testset):
    from unwarp.protocol import build_testset, read_cases

    before = read_cases(tiny_testset)
    build_testset("tshirt", tiny_testset, n_poses=2, res=64, reference_resolution=0.04, progress=False,
                  gates=coarse_gates())  # no-op
    assert read_cases(tiny_testset) == before
    with pytest.raises(UnwarpError, match="other settings"):
        build_testset("tshirt", tiny_testset, n_poses=2, res=96, reference_resolution=0.04, progress=False)


def test_texture_stage_draws_the_textures_of_the_pair_stream(tiny_dataset):
    """The texture autoencoder's stage skips compositing but trains on exactly the textures of the pair batches."""
    import patterns
    from unwarp.data import PairSynthesizer, ViewBank
    from unwarp.textures import TextureSampler

    views = ViewBank.from_datasets(tiny_dataset, ("train", "val"))
    atlas = patterns.Atlas(patterns.load("tshirt"))
    for pool in (0, 8):
        s = PairSynthesizer(views, TextureSampler(atlas, 32), image_res=32, pool=pool)
        for step in (0, 5):
            assert torch.equal(s.texture_batch(3, step, seed=2), s.batch(3, step, seed=2).texture)
        assert not torch.equal(s.texture_batch(3, 0, seed=2), s.texture_batch(3, 1, seed=2))


def test_default_config_is_the_devices_recipe():
    import argparse

    from unwarp.train import add_arguments, config_by_name, resolve_config_name

    p = argparse.ArgumentParser()
    add_arguments(p)
    a = p.parse_args(["--data", "d", "--out", "o"])
    assert a.config == "default"
    assert resolve_config_name("default", "cpu") == "cpu" and resolve_config_name("default", "cuda") == "gpu"
    assert resolve_config_name("smoke", "cuda") == "smoke"
    assert config_by_name(resolve_config_name("default", "cpu")) == config_by_name("cpu")
    with pytest.raises(UnwarpError, match="unknown training config 'nope'"):
        config_by_name("nope")


def test_folders_of_another_pattern_draft_are_refused(tiny_dataset, tiny_testset, tmp_path):
    """A dataset or test set made from another draft of the garment indexes that draft's atlas: refused by name."""
    import shutil

    from unwarp.data import ViewBank
    from unwarp.protocol import TestSet

    assert len(ViewBank.from_datasets([tiny_dataset])) > 0 and len(TestSet(tiny_testset)) > 0  # the installed draft
    for src, what, open_it in ((tiny_dataset, "dataset", lambda p: ViewBank.from_datasets([p])),
                               (tiny_testset, "test set", TestSet)):
        dst = tmp_path / what.replace(" ", "_")
        shutil.copytree(src, dst)
        meta = json.loads((dst / "meta.json").read_text())
        assert meta["pattern_hash"] == patterns.load("tshirt").content_hash()
        meta["pattern_hash"] = "0123456789abcdef"
        (dst / "meta.json").write_text(json.dumps(meta))
        with pytest.raises(UnwarpError, match=rf"{dst}: a {what} of another draft of the 'tshirt' pattern"):
            open_it(dst)


def test_testset_build_records_left_out_poses_and_does_not_retry_them(tmp_path, monkeypatch):
    """A pose whose reference drape fails every try is written to left_out.jsonl with what each try failed; a resumed
    build does not simulate it again, and a test set with no finished case is refused by name."""
    import garmentsim
    from unwarp.protocol import TestSet, build_testset

    never = dict(coarse_gates(), torn_edge=("stretch_max", 0.0))  # every drape has an edge stretched a little
    out = tmp_path / "ts"
    build_testset("tshirt", out, n_poses=1, res=32, reference_resolution=0.05, progress=False, gates=never)
    rows = [json.loads(x) for x in (out / "left_out.jsonl").read_text().splitlines()]
    assert len(rows) == 1 and len(rows[0]["tries"]) == 4
    assert all("torn_edge" in t["failed"] and t["stretch_max"] > 0.0 for t in rows[0]["tries"])
    assert not (out / "cases.jsonl").exists() or not (out / "cases.jsonl").read_text().strip()

    def no_simulation(*a, **k):
        raise AssertionError("a left-out pose was simulated again")

    monkeypatch.setattr(garmentsim, "simulate", no_simulation)  # build_testset imports it from garmentsim
    build_testset("tshirt", out, n_poses=1, res=32, reference_resolution=0.05, progress=False, gates=never)
    with pytest.raises(UnwarpError, match="no finished cases"):
        TestSet(out)
