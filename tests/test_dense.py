"""The ``dense`` method: correspondence targets, the splat, training and resuming, the predictor and its errors."""

import subprocess
import sys

import numpy as np
import pytest
import torch

from unwarp.correspondence import Correspondence2D, decode, layout_of_atlas, logits_of_truth, panel_of_uv
from unwarp.errors import UnwarpError
from unwarp.metrics import image_metrics
from unwarp.splat import push_pull_fill, splat


@pytest.fixture(scope="module")
def views256(tmp_path_factory):
    """Two T-shirt views at 256^2 (a 5 cm mesh): a garment pixel covers less than one texel of a 64^2 atlas."""
    from garmentsim.render.dataset import generate
    from tests.conftest import coarse_gates

    out = tmp_path_factory.mktemp("ds256") / "tshirt"
    generate("tshirt", out, poses=2, views=1, res=256, resolution=0.05, supersample=1, ao_rays=0,
             gates=coarse_gates())
    return out


def _synth(folder, atlas_res=64, image_res=128, pool=0):
    import patterns
    from unwarp.data import PairSynthesizer, ViewBank
    from unwarp.textures import TextureSampler

    atlas = patterns.Atlas(patterns.load("tshirt"))
    views = ViewBank.from_datasets(folder, ("train", "val"))
    # fabrics whose detail a 64^2 atlas resolves (its finest stripes are at the atlas' Nyquist limit)
    tex = TextureSampler(atlas, atlas_res, families=("dots", "plaid", "camo"))
    return PairSynthesizer(views, tex, image_res=image_res, augment=0.0, pool=pool), layout_of_atlas(atlas)


def test_framed_targets_name_the_panel_their_uv_lies_on(views256):
    synth, layout = _synth(views256)
    lo, hi, lut = layout.tensors("cpu")
    b = synth.dense_batch(4, 0, lut, seed=3)
    g = b.panel > 0
    assert g.any() and (~g).any()
    # nearest at seams: every garment pixel's UV lies on the panel it is labelled with, none straddles a seam
    assert bool((panel_of_uv(b.uv, lut)[g] == b.panel[g] - 1).all())
    assert bool((b.uv[~g] == -1).all())


def test_bare_share_sets_the_pairs_with_a_body_alone_and_the_default_stream_is_unchanged(views256):
    from unwarp.data import BARE_SHARE

    synth, layout = _synth(views256)
    lo, hi, lut = layout.tensors("cpu")
    assert synth.bare_share == BARE_SHARE
    ref = synth.dense_batch(16, 0, lut, seed=3)
    synth.bare_share = 0.0
    none = synth.dense_batch(16, 0, lut, seed=3)
    synth.bare_share = 0.75
    many = synth.dense_batch(16, 0, lut, seed=3)
    bare = lambda b: ~(b.panel > 0).flatten(1).any(1)  # noqa: E731  (pairs whose every target is background)
    assert int(bare(none).sum()) == 0
    assert 8 <= int(bare(many).sum()) <= 16
    # a bare pair shows the body alone, lit by its own shading, the torso too (not a skin-coloured garment: the
    # garment's shading and silhouette are gone); its targets say no garment anywhere
    b = bare(many) & ~bare(none)
    assert bool(b.any()) and bool((many.uv[b] == -1).all())
    assert not torch.equal(many.image[b], none.image[b])
    for i in torch.nonzero(b)[:, 0].tolist():
        v = int(many.view_idx[i])
        body = synth.views.body_only[v] == 255
        bsh = synth.views.body_shading[v].float()
        img = many.full_image[i].permute(1, 2, 0)
        ok = body & (bsh.min(-1).values > 0.1) & (img.max(-1).values < 0.99)  # lit, not clipped
        under = ok & (synth.views.coverage[v] == 255)  # the torso the garment covered
        assert int(under.sum()) > 100
        skin = img[ok] / bsh[ok]  # one colour over the whole body: the skin
        assert float((skin - skin.median(0).values).abs().max()) < 0.02
    # the other pairs are the same pairs: the share changes which are bare, not the stream
    keep = ~bare(many) & ~bare(ref)
    assert bool(keep.any()) and torch.equal(many.image[keep], ref.image[keep])
    with pytest.raises(UnwarpError, match="bare_share"):
        type(synth)(synth.views, synth.textures, bare_share=1.0)


def test_splat_through_true_uv_recovers_the_seen_texels_and_a_shift_does_not(views256):
    synth, layout = _synth(views256, image_res=256)
    lo, hi, lut = layout.tensors("cpu")
    b = synth.dense_batch(8, 0, lut, seed=3, reframe=False)
    keep = (b.panel > 0).flatten(1).any(1)  # drop a pair drawn without a garment
    scores = []
    for shift in (0.0, 3 / 64):
        uv = b.uv.clone()
        uv[..., 0] = torch.where(b.panel > 0, uv[..., 0] + shift, uv[..., 0])
        lg = logits_of_truth(uv, b.panel, b.shading, lo, hi)
        d = decode(lg, lo, hi)
        c = Correspondence2D(d["coverage"], d["panel"], d["uv"], d["shading"], d["confidence"], b.box,
                             tuple(b.full_image.shape[-2:]), lg)
        interior = synth.views.coverage[b.view_idx] >= 250  # pixels not mixed with the background at the silhouette
        colour, weight = splat(b.full_image, c, lo, hi, 64, lut=lut, mask=interior)
        seen = (weight[:, 0] > 1.0) & (b.atlas_mask[:, 0] > 0)  # texels the image shows (a pixel or more)
        # unseen texels filled (so the SSIM window at the edge of what was seen compares fabric with fabric)
        filled = push_pull_fill(colour, weight, b.atlas_mask[0, 0] > 0)
        m = image_metrics(filled, b.texture, {"seen": seen})
        scores.append(float(m["ssim_seen"][keep].mean()))
        if shift == 0:
            assert float(seen[keep].float().mean() / b.atlas_mask.mean()) > 0.15  # a view shows a good part
            off = b.atlas_mask[0, 0] == 0
            assert bool(((filled - 0.5).abs() < 1e-6)[:, :, off].all())
    assert scores[0] >= 0.9, scores
    assert scores[1] < scores[0] - 0.15, scores


def test_dense_training_resumes_to_the_same_weights_and_exports(views256, tmp_path):
    from unwarp.train_dense import DenseTrainer, config_by_name, export_dense

    def run(out, stop_after=None):
        cfg = config_by_name("smoke")
        tr = DenseTrainer(cfg, "tshirt", views256, out, progress=False)
        if stop_after is not None:
            tr.cfg.steps = dict(tr.cfg.steps)
            tr.run_stage("corr", max_seconds=-1.0)  # stops (checkpointed) after one step, as a kill would
        tr.run()
        return tr

    a = run(tmp_path / "a")
    b = run(tmp_path / "b", stop_after=1)
    for s in ("corr", "completion"):
        ca = torch.load(a.ckpt_path(s), weights_only=False)
        cb = torch.load(b.ckpt_path(s), weights_only=False)
        assert ca["step"] == cb["step"] == ca["total_steps"]
        assert ca["kind"] in ("DenseCorrespondence", "DenseCompletion") and ca["pattern_hash"]
        for k in ca["model"]:
            assert torch.equal(ca["model"][k], cb["model"][k]), (s, k)
    f = export_dense(tmp_path / "a", tmp_path / "d.pt")
    ck = torch.load(f, weights_only=False)
    assert ck["kind"] == "DenseUnwarper" and all(v.dtype != torch.float32 for v in ck["model"].values())
    from patterns.errors import DeepironError

    with pytest.raises(DeepironError, match="exists"):
        export_dense(tmp_path / "a", tmp_path / "d.pt")
    # a run that ended in its completion stage ships its corr with an earlier file's completion network
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "corr.pt").write_bytes(b.ckpt_path("corr").read_bytes())
    mixed = torch.load(export_dense(tmp_path / "c", tmp_path / "m.pt", completion_from=f), weights_only=False)
    assert set(mixed["model"]) == set(ck["model"])
    assert all(torch.equal(mixed["model"][k], ck["model"][k]) for k in ck["model"])  # a's and b's are the same
    assert mixed["steps"] == ck["steps"] and mixed["init"]["completion"]["file"] == str(f)
    with pytest.raises(UnwarpError, match="not an exported dense file"):
        export_dense(tmp_path / "c", tmp_path / "n.pt", completion_from=b.ckpt_path("corr"))


def _test_image(views256, texture_family="plaid", res=128):
    """A composited 256^2 test image of view 0 with a texture of the family, its mask and true texture."""
    import patterns
    from unwarp.data import ViewBank, composite, random_backgrounds
    from unwarp.textures import TextureSampler, texture_seed

    atlas = patterns.Atlas(patterns.load("tshirt"))
    views = ViewBank.from_datasets(views256, ("train", "val"))
    tex = TextureSampler(atlas, res, families=(texture_family,)).sample([texture_seed("test", 7)])
    gen = torch.Generator().manual_seed(5)
    bg = random_backgrounds(1, views.res, views.res, gen, "cpu")
    img, cov = composite(views, torch.tensor([0]), tex, torch.tensor([[0.8, 0.6, 0.45]]), bg)
    u8 = (img[0].permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8)
    return u8, (cov[0] >= 0.5).numpy(), tex, views, atlas


def _body_alone(views256, view: int = 0, tone=(0.8, 0.6, 0.45), seed: int = 5):
    """A view of ``views256`` without its garment (by default the composited test view of :func:`_test_image`): the
    body as the renderer draws it behind the garment (its own coverage and shading), in skin ``tone`` (RGB in [0, 1])
    on the background of ``seed``; (H, W, 3) uint8."""
    from unwarp.data import ViewBank, random_backgrounds

    views = ViewBank.from_datasets(views256, ("train", "val"))
    gen = torch.Generator().manual_seed(seed)
    bg = random_backgrounds(1, views.res, views.res, gen, "cpu")[0]
    bo = views.body_only[view].float()[None] / 255
    bsh = views.body_shading[view].float().permute(2, 0, 1)
    img = (bo * torch.as_tensor(tone, dtype=torch.float32)[:, None, None] * bsh + (1 - bo) * bg).clamp(0, 1)
    return (img.permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8)


def _shipped(method):
    from unwarp.predict import WEIGHTS_DIR

    if not (WEIGHTS_DIR / f"tshirt_{method}.pt").is_file():
        pytest.skip(f"no shipped tshirt_{method}.pt")
    import unwarp

    return unwarp.load("tshirt", method)


def _visible_scores(views256):
    """Visible-texel SSIM of the shipped dense and U-Net weights on one fixed rendered plaid image."""
    from unwarp import geometry as G

    dense, unet = _shipped("dense"), _shipped("unet")
    img, mask, tex, views, atlas = _test_image(views256, "plaid")
    # the texels the view sees: where its true UV lands
    uv = views.uv[0].float()
    ok = (views.coverage[0] >= 250) & (uv[..., 0] >= 0)
    r, c = ((1 - uv[..., 1][ok]) * 128).long().clamp(0, 127), (uv[..., 0][ok] * 128).long().clamp(0, 127)
    seen = torch.zeros(128, 128, dtype=torch.bool)
    seen[r, c] = True
    seen &= torch.from_numpy(atlas.mask(128))
    assert G is not None and seen.sum() > 500
    scores = {}
    for name, p in (("dense", dense), ("unet", unet)):
        a = p.predict(img, mask=mask)
        t = torch.from_numpy(np.asarray(a)).permute(2, 0, 1)[None].float() / 255
        if t.shape[-1] != 128:
            t = torch.nn.functional.interpolate(t, size=(128, 128), mode="bilinear", antialias=True)
        scores[name] = float(image_metrics(t, tex, {"v": seen[None]})["ssim_v"][0])
    return scores


def test_shipped_dense_reads_the_plaid_the_unet_paints_over(views256):
    scores = _visible_scores(views256)
    assert scores["dense"] > scores["unet"], scores


@pytest.mark.xfail(strict=True, reason="a known miss of the shipped weights (docs/results.md): on this image the "
                                       "dense atlas is plaid but blurred and too light, 0.55 against the U-Net's "
                                       "0.48 (the morning's files 0.51); the issue's target is +0.10")
def test_shipped_dense_beats_the_unet_by_a_tenth_on_seen_plaid(views256):
    scores = _visible_scores(views256)
    assert scores["dense"] >= scores["unet"] + 0.1, scores


def test_dense_predicts_without_mask_or_pose_and_refuses_an_image_without_garment(views256):
    dense = _shipped("dense")
    img, mask, *_ = _test_image(views256, "stripes")
    a = dense.predict(img)
    assert a.shape == (dense.atlas_res, dense.atlas_res, 3) and a.dtype == np.uint8
    rd = dense.read(img)
    assert rd.mask_from == "coverage" and rd.weight.max() > 0 and rd.uv_picture().shape[-1] == 3
    # the read coverage agrees with the true garment mask
    from unwarp.splat import pixel_correspondences

    lo, hi, _ = dense.layout.tensors("cpu")
    d = pixel_correspondences(rd.correspondence, lo, hi, region=(0, 0, 256, 256))
    read = (d["panel"][0] >= 0).numpy()
    assert (read & mask).sum() / (read | mask).sum() > 0.8
    with pytest.raises(UnwarpError, match="no garment"):
        dense.predict(np.full((256, 256, 3), 128, np.uint8))
    # the body alone: the same view with the garment taken off (the body the renderer draws behind it, lit)
    bare = _body_alone(views256)
    with pytest.raises(UnwarpError, match="no garment"):
        dense.predict(bare)
    # given a mask, the garment is there even where the network sees none: its panels are read inside the mask
    rd = dense.read(bare, mask=mask)
    assert rd.atlas.shape == (dense.atlas_res, dense.atlas_res, 3) and "network read no garment" in rd.mask_from
    assert rd.weight.sum() > 0


def test_dense_finds_a_garment_small_in_a_large_frame_without_a_mask(views256):
    """A garment at a quarter of the frame's side (a whole-body photo) is below the scales the network reads in the
    letterboxed whole image: the search of windows finds it, and the atlas is the one read with its mask."""
    dense = _shipped("dense")
    img, mask, *_ = _test_image(views256, "stripes")
    ref = dense.predict(img, mask=mask).astype(float)
    c = 4 * 256  # the garment (about 150 px) at 15 % of the frame's side, off centre
    big = np.empty((c, c, 3), np.uint8)
    big[:] = img[0, 0]
    big[600:856, 120:376] = img
    rd = dense.read(big)
    assert rd.mask_from == "coverage"
    cx, cy, side = (float(v) for v in rd.correspondence.box[0])
    assert 120 < cx < 376 and 600 < cy < 856 and side < 256, (cx, cy, side)
    assert np.abs(rd.atlas.astype(float) - ref).mean() < 3


def test_cli_unwarp_says_one_line_and_exits_2_on_an_image_without_garment(tmp_path):
    _shipped("dense")
    from PIL import Image

    p = tmp_path / "blank.png"
    Image.fromarray(np.full((200, 160, 3), 90, np.uint8)).save(p)
    r = subprocess.run([sys.executable, "-m", "unwarp.cli", "unwarp", str(p), "--garment", "tshirt", "--method",
                        "dense", "--out", str(tmp_path / "a.png")], capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "no garment" in lines[0], r.stderr
    assert not (tmp_path / "a.png").exists()


def test_a_stage_finished_early_keeps_its_plan_on_record(views256, tmp_path):
    from unwarp.train_dense import DenseTrainer, config_by_name, export_dense, finish_early

    tr = DenseTrainer(config_by_name("smoke"), "tshirt", views256, tmp_path / "r", progress=False)
    tr.run_stage("corr", max_seconds=-1.0)  # one step of three, checkpointed
    assert not tr.done("corr")
    with pytest.raises(UnwarpError, match="needs stage 'corr' finished"):
        tr.frozen_corr()
    ck = finish_early(tmp_path / "r", "corr")
    assert ck["step"] == ck["total_steps"] == 1 and ck["planned_steps"] == 3
    tr.run(["completion"])
    f = torch.load(export_dense(tmp_path / "r", tmp_path / "d.pt"), weights_only=False)
    assert f["steps"]["corr"] == 1 and f["planned_steps"]["corr"] == 3
    with pytest.raises(UnwarpError, match="already finished"):
        finish_early(tmp_path / "r", "corr")


def test_colour_gain_brings_the_splat_mean_to_the_reference():
    from unwarp.dense import colour_gain

    colour = torch.full((1, 3, 8, 8), 0.4)
    weight = torch.zeros(1, 1, 8, 8)
    weight[..., :4, :] = 1.0
    ref = torch.full((1, 3, 8, 8), 0.3)
    ref[..., 4:, :] = 0.9  # where nothing was seen: no say
    ref[:, 1] = 0.1  # the green channel far darker: the factor is clamped at its bound
    g = colour_gain(colour, weight, ref)
    np.testing.assert_allclose(g.numpy(), [[0.75, 0.5, 0.75]], atol=1e-6)
    assert torch.equal(colour_gain(colour, torch.zeros_like(weight), ref), torch.ones(1, 3))  # nothing seen


class _GreyRef:
    """A colour reference that paints every texel mid grey."""

    garment = "tshirt"

    def __init__(self, level):
        self.level = level

    def predict_batch(self, images, masks):
        return torch.full((len(images), 3, 128, 128), self.level)


def test_dense_with_a_colour_reference_copies_at_its_brightness(views256):
    from unwarp.predict import dense_method

    dense = _shipped("dense")
    img, mask, *_ = _test_image(views256, "stripes")
    plain = dense.read(img, mask=mask)
    seen = plain.weight > 0
    base = float((plain.splat.astype(float) / 255)[seen].mean())
    for level in (0.7 * base, 0.55 * base):  # within the factor's bounds (a brightening clips at white)
        dense.colour_ref = _GreyRef(level)
        try:
            rd = dense.read(img, mask=mask)
        finally:
            dense.colour_ref = None
        splat_mean = (rd.splat.astype(float) / 255)[seen].mean(0)  # per channel, over the seen texels
        assert np.abs(splat_mean - level).max() < 0.05, (level, splat_mean)
        # the stripes the image shows stay: the copied texels are the plain ones rescaled
        a, b = (x.splat.astype(float)[seen].ravel() for x in (plain, rd))
        assert np.corrcoef(a, b)[0, 1] > 0.9
    ref = dense_method(_shipped_path("dense"), "dense-ref")
    assert ref.colour_ref is not None and ref.colour_ref.garment == "tshirt"
    assert ref.predict(img, mask=mask).shape == (ref.atlas_res, ref.atlas_res, 3)


def _shipped_path(method):
    from unwarp.predict import WEIGHTS_DIR

    return WEIGHTS_DIR / f"tshirt_{method}.pt"


def test_folded_batchnorms_give_the_same_outputs():
    from unwarp.correspondence import UNet, fold_batchnorms

    torch.manual_seed(0)
    net = UNet(3, 5, (8, 16, 24), blocks=1)
    for m in net.modules():  # norms with statistics of their own, as after training
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    net.eval()
    folded = fold_batchnorms(net)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules())  # the original keeps its norms
    x = torch.rand(2, 3, 32, 32)
    with torch.no_grad():
        a, b = net(x), folded(x)
    assert torch.allclose(a, b, atol=1e-4), (a - b).abs().max()
    net.train()
    with torch.no_grad():  # in training mode the norms use the batch's statistics: not what was folded
        assert not torch.allclose(net(x), b, atol=1e-3)


def test_channels_last_and_folded_norms_read_the_same_atlas(views256):
    from unwarp.dense import DensePredictor
    from unwarp.predict import WEIGHTS_DIR

    path = WEIGHTS_DIR / "tshirt_dense.pt"
    if not path.is_file():
        pytest.skip("no shipped tshirt_dense.pt")
    img, mask, *_ = _test_image(views256, "stripes")
    fast = DensePredictor(path, use_pose=False)  # the CPU defaults: norms folded, channels-last
    assert fast.memory_format == torch.channels_last
    plain = DensePredictor(path, use_pose=False, fold_norms=False, channels_last=False)
    a, b = fast.predict(img, mask=mask).astype(int), plain.predict(img, mask=mask).astype(int)
    assert np.abs(a - b).max() <= 2


def test_detail_copy_keeps_the_photos_fine_detail_on_the_networks_broad_colours():
    from unwarp.dense import detail_copy

    r = 64
    x = torch.arange(r, dtype=torch.float32)
    stripes = 0.2 * ((x // 2) % 2 - 0.5)  # a 4-texel stripe period
    shade = 0.3 * torch.linspace(-1, 1, r)  # a broad wrinkle's shading left in the splat
    truth = (0.5 + stripes)[None, None, None, :].expand(1, 3, r, r)
    colour = (truth + shade[None, None, :, None]).clamp(0, 1)
    net = torch.full((1, 3, r, r), 0.5)  # the network: the right broad colour, no stripes
    weight = torch.ones(1, 1, r, r)
    plain = detail_copy(colour, weight, net, 0.0)
    assert torch.equal(plain, colour)  # sigma 0: the plain copy
    out = detail_copy(colour, weight, net, 1.5)
    inner = (slice(None), slice(None), slice(8, -8), slice(8, -8))
    err_plain = (plain - truth)[inner].abs().mean()
    err = (out - truth)[inner].abs().mean()
    assert err < 0.5 * err_plain, (float(err), float(err_plain))  # the broad shading is gone
    assert (out - net)[inner].std() > 0.5 * stripes.std()  # the stripes stay
    assert torch.allclose(detail_copy(colour, weight, colour, 1.5), colour, atol=1e-5)  # agreeing: copied as is
    unseen = torch.zeros(1, 1, r, r)
    assert torch.equal(detail_copy(colour, unseen, net, 1.5), net)  # nothing seen: the network


def test_dense_method_names_carry_their_options():
    from unwarp.predict import dense_options

    assert dense_options("dense") == dict(completion="net", use_pose=True, colour_ref=False)
    assert dense_options("dense-fill-nopose") == dict(completion="fill", use_pose=False, colour_ref=False)
    assert dense_options("dense-detail0")["detail_sigma"] == 0.0
    assert dense_options("r2-learned-detail2.5")["detail_sigma"] == 2.5
    assert dense_options("dense-mask0-nopose") == dict(completion="net", use_pose=False, colour_ref=False,
                                                       mask_share=0.0)
    assert dense_options("dense-conf0.5")["min_confidence"] == 0.5
    for bad in ("dense-detail", "dense-detailx", "dense-detail-1", "dense-blur", "dense-maskx", "dense-mask",
                "dense-confx", "dense-conf1.5"):
        with pytest.raises(UnwarpError, match="dense option|DETAILS|MASKS|CONFS"):
            dense_options(bad)


def test_completion_with_the_unet_prior_trains_exports_and_needs_that_very_unet(views256, tmp_path):
    """A completion network that takes the U-Net's atlas as an input records which U-Net (by its sha); inference
    uses that file (by default the shipped one), refuses another, and the reading shows the prior atlas."""
    import shutil

    from unwarp.dense import DensePredictor
    from unwarp.predict import shipped_weights
    from unwarp.train_dense import DenseTrainer, config_by_name, export_dense

    unet = shipped_weights("tshirt", "unet")
    tr = DenseTrainer(config_by_name("smoke"), "tshirt", views256, tmp_path / "r", progress=False, prior=unet)
    assert tr.kcfg.prior_ch == 3
    tr.run()
    ck = torch.load(tr.ckpt_path("completion"), weights_only=False)
    assert ck["prior"]["sha"] and ck["prior"]["file"] == unet.name
    f = export_dense(tmp_path / "r", tmp_path / "d.pt")
    assert torch.load(f, weights_only=False)["prior"] == ck["prior"]
    # a newer corr shipped with this file's completion keeps its prior's record (and so still loads)
    (tmp_path / "c").mkdir()
    shutil.copyfile(tr.ckpt_path("corr"), tmp_path / "c" / "corr.pt")
    mixed = export_dense(tmp_path / "c", tmp_path / "m.pt", completion_from=f)
    assert torch.load(mixed, weights_only=False)["prior"] == ck["prior"]
    DensePredictor(mixed)
    img, mask, *_ = _test_image(views256, "stripes")
    p = DensePredictor(f)
    rd = p.read(img, mask=mask)
    assert rd.prior is not None and rd.prior.shape[-1] == 3 and rd.atlas.shape[:2] == (p.atlas_res,) * 2
    # the prior matters: another prior atlas gives another completion
    with torch.no_grad():
        c = torch.rand(1, 3, p.atlas_res, p.atlas_res)
        w = (torch.rand(1, 1, p.atlas_res, p.atlas_res) > 0.7).float()
        a0 = p.comp(c, w, torch.zeros(1, 3, 32, 32))
        a1 = p.comp(c, w, torch.ones(1, 3, 32, 32))
    assert float((a0 - a1).abs().max()) > 1e-4
    with pytest.raises(UnwarpError, match="prior atlas"):
        p.comp(c, w)
    # another U-Net file (of other bytes) is refused, naming both
    other = tmp_path / "other_unet.pt"
    ck_u = torch.load(unet, weights_only=False)
    ck_u["note"] = "another file"
    torch.save(ck_u, other)
    with pytest.raises(UnwarpError, match="another file"):
        DensePredictor(f, prior=other)
    shutil.copyfile(unet, tmp_path / "same.pt")
    DensePredictor(f, prior=tmp_path / "same.pt")  # the same bytes elsewhere: fine
    # resuming a run's completion stage with another prior (or none) is refused
    (tmp_path / "r2").mkdir()
    for s in ("corr", "completion"):
        shutil.copyfile(tr.ckpt_path(s), tmp_path / "r2" / f"{s}.pt")
    ck2 = torch.load(tmp_path / "r2" / "completion.pt", weights_only=False)
    ck2["step"] -= 1
    torch.save(ck2, tmp_path / "r2" / "completion.pt")
    with pytest.raises(UnwarpError, match="prior"):
        DenseTrainer(config_by_name("smoke"), "tshirt", views256, tmp_path / "r2", progress=False).run()


def test_cli_unwarp_read_writes_what_was_read_with_the_prior_atlas(views256, tmp_path):
    dense = _shipped("dense")
    from PIL import Image

    img, mask, *_ = _test_image(views256, "stripes")
    Image.fromarray(img).save(tmp_path / "shirt.png")
    r = subprocess.run([sys.executable, "-m", "unwarp.cli", "unwarp", str(tmp_path / "shirt.png"), "--garment",
                        "tshirt", "--method", "dense", "--out", str(tmp_path / "a.png"), "--read",
                        str(tmp_path / "read")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    names = {p.name for p in (tmp_path / "read").iterdir()}
    want = {"uv.png", "coverage.png", "confidence.png", "splat.png", "splat_weight.png", "framed.png"}
    assert dense.prior_net is not None  # the shipped completion takes the U-Net's atlas
    assert want | {"prior.png"} <= names, names
    prior = np.asarray(Image.open(tmp_path / "read" / "prior.png"))
    assert prior.shape == (dense.atlas_res, dense.atlas_res, 3) and prior.std() > 1


def test_uv_error_tally_is_zero_on_the_truth_and_the_shift_off_it(views256):
    """The correspondence-error measure (``unwarp.dense_eval``) reads 0 cm and every panel right on the renderer's
    own correspondences, and the shift's length on a shifted copy; the shipped file on composited pairs of the same
    views is scored by the same measure."""
    import types

    from unwarp import dense_eval
    from unwarp.data import ViewBank

    views = ViewBank.from_datasets(views256, ("train", "val"))
    dense = _shipped("dense")
    lo, hi, lut = dense.layout.tensors("cpu")
    h = views.res
    uv = views.uv.float()
    cov = views.coverage.float() / 255
    panel = torch.where(cov >= 0.5, panel_of_uv(uv, lut) + 1, torch.zeros_like(cov, dtype=torch.long)).clamp(min=0)
    box = torch.tensor([[h / 2, h / 2, float(h)]]).expand(len(views), 3)
    meds = []
    for shift in (0.0, 0.5 / 64):  # half a texel of a 64^2 atlas: 0.78 cm of the T-shirt's 1 m atlas
        moved = uv.clone()
        moved[..., 0] = torch.where(panel > 0, moved[..., 0] + shift, moved[..., 0])
        lg = logits_of_truth(moved, panel, views.shading.float(), lo, hi)
        d = decode(lg, lo, hi)
        tally = dense_eval._Tally(dense, seam_px=2)
        for i in range(len(views)):
            c = Correspondence2D(*(d[k][i:i + 1] for k in ("coverage", "panel", "uv", "shading", "confidence")),
                                 box[i:i + 1], (h, h), lg[i:i + 1])
            tally.add(types.SimpleNamespace(correspondence=c), uv[i], cov[i])
        r = tally.result()
        meds.append(float(np.median(r["inside"])))
        if shift == 0:
            assert r["panel_acc"] > 0.99 and r["coverage_iou"] > 0.97, r["panel_acc"]
    side_cm = dense.layout.side * 100
    assert meds[0] < 0.05, meds
    assert abs(meds[1] - 0.5 / 64 * side_cm) < 0.1 * side_cm / 64, (meds, side_cm)
    read = dense_eval.summarize(dense_eval.pair_errors(dense, views, 2))
    assert read["views"] == 2 and read["panel_acc"] > 0.8 and 0 < read["all"]["median_cm"] < 3, read


def test_a_mask_the_reading_covers_too_little_of_is_trusted(views256):
    """``mask_share``: when the network reads less than that share of a given mask as garment, every pixel of the
    mask is splatted at its most likely panel (the mask says garment); with 0 only a reading of no garment falls
    back so."""
    from unwarp.dense import DensePredictor

    path = _shipped_path("dense")
    if not path.is_file():
        pytest.skip("no shipped tshirt_dense.pt")
    img, mask, *_ = _test_image(views256, "stripes")
    base = DensePredictor(path).read(img, mask)
    assert base.mask_from == "mask"  # this view is read whole: the default share does not fall back
    assert DensePredictor(path, mask_share=0).read(img, mask).mask_from == "mask"
    # no reading covers 150 % of its mask: the fallback is forced
    trusted = DensePredictor(path, mask_share=1.5).read(img, mask)
    assert "panels used inside the mask" in trusted.mask_from and "%" in trusted.mask_from, trusted.mask_from
    assert int((trusted.weight > 0).sum()) >= int((base.weight > 0).sum())
    assert not np.array_equal(trusted.atlas, base.atlas)
    # the reading it hands on says so: the mask's pixels garment, the rest as the network read them
    from unwarp.splat import coverage_mask

    dense = DensePredictor(path)
    lo, hi, _ = dense.layout.tensors("cpu")
    m = torch.from_numpy(np.asarray(mask, bool))
    got = coverage_mask(trusted.correspondence, lo, hi, m.shape)[0]
    was = coverage_mask(base.correspondence, lo, hi, m.shape)[0]
    assert float(got[m].float().mean()) > 0.97
    assert abs(float(got[~m].float().mean()) - float(was[~m].float().mean())) < 0.01


def test_garment_confidence_is_the_mean_garment_probability_of_the_pixels_read_as_garment():
    from unwarp.dense import garment_confidence

    p = 3
    logits = torch.zeros(2, 3 * p + 5, 4, 4)
    logits[:, 0] = 10.0  # background everywhere ...
    logits[0, 0, :2] = -10.0  # ... but two rows of the first reading: garment at probability ~1
    logits[0, 0, 2, 0] = float(np.log(0.4 / 0.6 * p))  # one pixel at garment probability 0.6 (3 panels alike)
    c = garment_confidence(logits, p)
    assert c.shape == (2,)
    assert abs(float(c[0]) - (8 * 1.0 + 0.6) / 9) < 1e-3, c
    assert float(c[1]) == 0.0  # no pixel read as garment


def test_without_a_mask_a_reading_below_the_confidence_gate_is_refused(views256):
    """``min_confidence`` decides a reading without a mask: the same dressed view is accepted at the file's gate
    and refused, in one line that names the confidence, at a gate no reading passes; a mask given skips it."""
    from unwarp.dense import MIN_CONFIDENCE, DensePredictor

    path = _shipped_path("dense")
    if not path.is_file():
        pytest.skip("no shipped tshirt_dense.pt")
    img, mask, *_ = _test_image(views256, "stripes")
    for garment, gate in MIN_CONFIDENCE.items():  # each shipped file carries the gate chosen for it
        if path.with_name(f"{garment}_dense.pt").is_file():
            assert DensePredictor(path.with_name(f"{garment}_dense.pt")).min_confidence == gate
    assert DensePredictor(path).read(img).mask_from == "coverage"
    strict = DensePredictor(path, min_confidence=0.9999)
    with pytest.raises(UnwarpError, match=r"no garment found .*mean confidence of 0\.\d{3} \(at least 1\.000"):
        strict.predict(img)
    assert strict.read(img, mask=mask).mask_from == "mask"
    with pytest.raises(UnwarpError, match="min_confidence"):
        DensePredictor(path, min_confidence=1.0)


def test_the_files_gate_refuses_a_body_alone_it_reads_scraps_of_garment_on(views256, tmp_path):
    """A body alone (the second view's, the palette's last skin tone) on which the shipped network reads scraps of
    garment: without a gate it passes for a T-shirt; the file's own gate (``min_confidence`` written into it)
    refuses it, naming the confidence; a file without one has no gate."""
    from unwarp.data import SKIN_TONES
    from unwarp.dense import DensePredictor
    from unwarp.train import load_checkpoint, save_checkpoint

    path = _shipped_path("dense")
    if not path.is_file():
        pytest.skip("no shipped tshirt_dense.pt")
    img = _body_alone(views256, view=1, tone=SKIN_TONES[5], seed=0)
    assert DensePredictor(path, min_confidence=0).read(img).mask_from == "coverage"
    with pytest.raises(UnwarpError, match="mean confidence of 0.[0-8]"):
        DensePredictor(path).predict(img)
    ck = load_checkpoint(path)
    del ck["min_confidence"]
    save_checkpoint(tmp_path / "nogate.pt", ck)
    assert DensePredictor(tmp_path / "nogate.pt").min_confidence == 0.0


def test_the_gate_table_counts_bodies_refused_and_garments_accepted_at_each_gate():
    """``benchmarks/bare_bodies.py --gates``, the table a shipped file's gate is chosen from: a body counts as refused
    below the gate or when no reading found a garment; a garment counts as accepted at or above it, never when it was
    refused for another reason than a gate."""
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from bare_bodies import gate_table, summary

    def row(conf, reason=None):
        return dict(refused=reason is not None, reason=reason, px=100, confidence=conf)

    bodies = [row(0.0, "none read"), row(0.7), row(0.85), row(0.9, "confidence")]
    dressed = [row(0.84), row(0.95), row(0.99), row(0.99, "other")]
    res = {"bodies skin": summary(bodies, 0.8), "dressed": summary(dressed, 0.8)}
    assert res["bodies skin"]["accepted_at_gate"] == 2 and res["dressed"]["accepted_at_gate"] == 3
    table = gate_table(res, [0.8, 0.88, 0.96])
    assert table == {"0.8": {"bodies skin": 2, "dressed": 3}, "0.88": {"bodies skin": 3, "dressed": 2},
                     "0.96": {"bodies skin": 4, "dressed": 1}}
