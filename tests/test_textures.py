"""Procedural and photo textures in atlas space (unwarp.textures) and ``deepiron textures show``."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import torch
from PIL import Image

import patterns
from patterns.io_utils import OutputExistsError
from unwarp.textures import (
    FAMILIES,
    HELD_OUT_FAMILY,
    PHOTO_FAMILIES,
    SEED_RANGES,
    TRAIN_FAMILIES,
    PhotoBank,
    TextureError,
    TextureSampler,
    seed_split,
    texture_seed,
)

RES = 64


@pytest.fixture(scope="module")
def atlases():
    return {g: patterns.Atlas(patterns.load(g)) for g in ("tshirt", "pants")}


@pytest.fixture(scope="module")
def samplers(atlases):
    return {g: TextureSampler(a, RES, families=FAMILIES) for g, a in atlases.items()}


def _write_images(root, names, seed=0, size=(40, 30)):
    rng = np.random.default_rng(seed)
    for n in names:
        p = root / n
        p.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)).save(
            p, format="JPEG" if p.suffix.lower() in (".jpg", ".jpeg") else "PNG")


@pytest.fixture
def photo_dir(tmp_path):
    names = [f"{sub}/img{i}.{ext}" for i, (sub, ext) in enumerate(
        [(s, e) for s in ("a", "b/c", "b/d/e") for e in ("png", "jpg", "JPG", "jpeg", "PNG")] * 2)]
    _write_images(tmp_path / "photos", names)
    (tmp_path / "photos" / "notes.txt").write_text("not an image")
    return tmp_path / "photos"


def test_family_constants():
    assert len(FAMILIES) == 11 and HELD_OUT_FAMILY == "plaid"
    assert HELD_OUT_FAMILY not in TRAIN_FAMILIES and set(TRAIN_FAMILIES) | {HELD_OUT_FAMILY} == set(FAMILIES)


@pytest.mark.parametrize("garment", ["tshirt", "pants"])
@pytest.mark.parametrize("family", FAMILIES)
def test_every_family_renders(samplers, garment, family):
    s = samplers[garment]
    x = s.render(family, [texture_seed("train", 3), texture_seed("val", 4)])
    assert x.shape == (2, 3, RES, RES) and x.dtype == torch.float32
    assert torch.isfinite(x).all() and x.min() >= 0 and x.max() <= 1
    out = ~s.mask
    assert out.any() and s.mask.any()
    assert (x[:, :, out] == 0.5).all()
    inside = x[:, :, s.mask]
    assert inside.std() > 0 or family == "solid"
    assert not torch.equal(x[0], x[1]), "different seeds should give different textures"


def test_mask_matches_atlas(atlases, samplers):
    for g, a in atlases.items():
        assert torch.equal(samplers[g].mask, torch.as_tensor(a.mask(RES)))
        assert samplers[g].mask.dtype == torch.bool


def test_deterministic_and_batch_independent(atlases, samplers):
    s = samplers["tshirt"]
    seeds = [texture_seed("train", i) for i in (11, 12, 13, 14, 15)]
    a = s.sample(seeds)
    b = s.sample(torch.tensor(seeds[::-1]))
    c = TextureSampler(atlases["tshirt"], RES, families=FAMILIES).sample([seeds[2]])  # fresh sampler, same cache
    for i in range(5):
        assert torch.equal(a[i], b[4 - i])
    assert torch.equal(a[2], c[0])
    for f in FAMILIES:
        x, y = s.render(f, [7, 8, 9]), s.render(f, [9, 7])
        assert torch.equal(x[0], y[1]) and torch.equal(x[2], y[0]), f


def test_sample_is_render_of_its_family(samplers):
    s = samplers["pants"]
    for seed in range(6):
        assert torch.equal(s.sample([seed])[0], s.render(s.family_of(seed), seed)[0])


def test_different_seeds_differ(samplers):
    x = samplers["tshirt"].sample(list(range(8)))
    flat = x.reshape(8, -1)
    assert all(not torch.equal(flat[i], flat[j]) for i in range(8) for j in range(i))


def test_family_choice(atlases):
    s = TextureSampler(atlases["tshirt"], 32)  # default: training families
    fams = {s.family_of(seed) for seed in range(300)}
    assert fams == set(TRAIN_FAMILIES)
    assert HELD_OUT_FAMILY not in s._bases  # nor as the fabric under a print or of contrasting sleeves
    only = TextureSampler(atlases["tshirt"], 32, families=("stripes",))
    assert {only.family_of(seed) for seed in range(50)} == {"stripes"}


def test_panel_variation_sleeves_and_band(atlases):
    a = atlases["tshirt"]
    s = TextureSampler(a, 128, families=("solid",), p_panel_variation=1.0)
    ids = torch.as_tensor(a.panel_id_image(128))
    names = a.pattern.panel_order
    sleeves = torch.zeros_like(ids, dtype=torch.bool)
    for i, n in enumerate(names):
        if "sleeve" in n:
            sleeves |= ids == i
    front = ids == names.index("front")
    kinds = {seed: s.variation_of(seed) for seed in range(40)}
    assert set(kinds.values()) == {"sleeves", "band"}
    seed = next(k for k, v in kinds.items() if v == "sleeves")
    x = s.sample([seed])[0]
    assert (x[:, sleeves].mean(1) - x[:, front].mean(1)).abs().max() > 0.1
    seed = next(k for k, v in kinds.items() if v == "band")
    x = s.sample([seed])[0]
    rows = torch.nonzero(front.any(1)).flatten()
    hem, middle = x[:, rows.max(), front[rows.max()]].mean(1), x[:, rows[len(rows) // 2], front[rows[len(rows) // 2]]]
    assert (hem - middle.mean(1)).abs().max() > 0.1
    none = TextureSampler(a, 32, families=("solid",), p_panel_variation=0.0)
    assert all(none.variation_of(seed) is None for seed in range(40))
    pants = TextureSampler(atlases["pants"], 32, p_panel_variation=1.0)
    assert {pants.variation_of(seed) for seed in range(40)} == {"band"}  # no sleeves on pants


def test_texture_seed_splits():
    ranges = sorted(SEED_RANGES.values())
    assert all(hi <= lo2 for (_, hi), (lo2, _) in zip(ranges, ranges[1:], strict=False))
    assert texture_seed("train", 0) == 0 and texture_seed("val", 0) == 1_000_000_000
    assert texture_seed("test", 499_999_999) == 1_999_999_999
    for split in SEED_RANGES:
        assert seed_split(texture_seed(split, 123)) == split
    with pytest.raises(TextureError, match="val"):
        texture_seed("val", 500_000_000)
    with pytest.raises(TextureError):
        texture_seed("train", -1)
    with pytest.raises(TextureError, match="bogus"):
        texture_seed("bogus", 0)


def test_bad_arguments(atlases):
    with pytest.raises(TextureError, match="tartan"):
        TextureSampler(atlases["tshirt"], 32, families=("tartan",))
    s = TextureSampler(atlases["tshirt"], 32)
    with pytest.raises(TextureError, match="tartan"):
        s.render("tartan", [0])
    with pytest.raises(TextureError, match="photo_tile"):
        s.render("photo_tile", [0])
    with pytest.raises(TextureError, match="PhotoBank"):
        TextureSampler(atlases["tshirt"], 32, p_photo=0.5)


def test_photobank_splits_by_source(photo_dir):
    bank = PhotoBank(photo_dir)
    splits = {s: bank.files(s) for s in SEED_RANGES}
    every = [p for ps in splits.values() for p in ps]
    assert len(every) == len(set(every)) == 30  # .txt ignored; upper-case suffixes found; nested folders searched
    assert splits["train"] and splits["test"]
    assert not set(splits["train"]) & set(splits["test"])
    assert PhotoBank(photo_dir).files("test") == splits["test"]  # stable
    for p in splits["test"]:
        assert bank.split_of(p) == "test"
        assert bank.split_of(p.relative_to(photo_dir)) == "test"
    img = bank.load(splits["train"][0])
    assert img.dtype == np.uint8 and img.shape == (30, 40, 3)
    assert bank.load(splits["train"][0]) is img  # cached
    small = PhotoBank(photo_dir, max_side=16).load(splits["train"][0])
    assert max(small.shape[:2]) == 16


def test_photobank_two_files_train_and_test(tmp_path):
    _write_images(tmp_path, ["x/one.png", "two.jpg"])
    bank = PhotoBank(tmp_path)
    assert len(bank.files("train")) == 1 and len(bank.files("test")) == 1


def test_photobank_dtd_layout(tmp_path):
    for root in (tmp_path / "a" / "dtd" / "images", tmp_path / "b" / "images"):
        _write_images(root, [f"{c}/{c}_{i:04d}.jpg" for c in ("banded", "dotted", "woven") for i in range(4)])
        bank = PhotoBank.from_dtd(root.parent.parent if root.parent.name == "dtd" else root.parent)
        assert sum(len(bank.files(s)) for s in SEED_RANGES) == 12
        assert bank.files("train") and bank.files("test")
    (tmp_path / "c").mkdir()
    with pytest.raises(TextureError, match="Describable"):
        PhotoBank.from_dtd(tmp_path / "c")


def test_photobank_errors(tmp_path):
    with pytest.raises(TextureError, match="does not exist"):
        PhotoBank(tmp_path / "missing")
    (tmp_path / "empty" / "sub").mkdir(parents=True)
    (tmp_path / "empty" / "sub" / "readme.txt").write_text("x")
    with pytest.raises(TextureError, match="no .jpg"):
        PhotoBank(tmp_path / "empty")
    bad = tmp_path / "bad"
    _write_images(bad, ["good.png"])
    (bad / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 this is not really a jpeg")
    bank = PhotoBank(bad)
    with pytest.raises(TextureError, match="broken.jpg"):
        bank.load(bad / "broken.jpg")
    with pytest.raises(TextureError, match="elsewhere.png"):
        bank.load(tmp_path / "elsewhere.png")


def test_photo_textures(atlases, photo_dir):
    bank = PhotoBank(photo_dir)
    used = []
    load = bank.load
    bank.load = lambda p: used.append(p) or load(p)
    s = TextureSampler(atlases["tshirt"], RES, photos=bank, photo_split="test", p_photo=1.0)
    assert {s.family_of(seed) for seed in range(30)} == set(PHOTO_FAMILIES)
    for f in PHOTO_FAMILIES:
        x = s.render(f, [1, 2])
        assert torch.isfinite(x).all() and x.min() >= 0 and x.max() <= 1
        assert (x[:, :, ~s.mask] == 0.5).all()
        assert torch.equal(x[1], s.render(f, [2])[0])
    x = s.render("placed_print", list(range(10)))  # may use photos as prints too
    assert used and set(used) <= set(bank.files("test"))
    assert not set(used) & set(bank.files("train"))


def test_builtin_photobank(tmp_path):
    bank = PhotoBank.builtin(tmp_path / "cache")
    assert (tmp_path / "cache" / "grace_hopper.png").is_file()
    assert bank.files("train") and bank.files("test")
    again = PhotoBank.builtin(tmp_path / "cache")  # reuses the written files
    assert again.files("test") == bank.files("test")
    assert bank.load(bank.files("test")[0]).ndim == 3


def test_cli_show(tmp_path, photo_dir):
    from unwarp.cli_textures import add_subcommands

    parser = argparse.ArgumentParser(prog="deepiron")
    add_subcommands(parser.add_subparsers(dest="cmd", required=True))
    out = tmp_path / "grid.png"
    argv = ["textures", "show", "--n", "13", "--res", "32", "--textures", str(photo_dir), "--out", str(out)]
    args = parser.parse_args(argv)
    args.func(args)
    im = Image.open(out)
    assert im.size == (13 * 32, 32 + 16)  # one column per family (11 + 2 photo families)
    with pytest.raises(OutputExistsError):
        parser.parse_args(argv).func(parser.parse_args(argv))
    args = parser.parse_args(["textures", "show", "--garment", "pants", "--n", "3", "--res", "32", "--split", "val",
                              "--out", str(out), "--force"])
    args.func(args)
    assert Image.open(out).size == (2 * 32, 2 * (32 + 16))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu(atlases):
    cpu = TextureSampler(atlases["tshirt"], RES, families=FAMILIES)
    gpu = TextureSampler(atlases["tshirt"], RES, families=FAMILIES, device="cuda")
    for f in FAMILIES:
        a, b = cpu.render(f, [5]), gpu.render(f, [5])
        assert b.device.type == "cuda"
        assert (a - b.cpu()).abs().float().mean() < 2e-3, f
