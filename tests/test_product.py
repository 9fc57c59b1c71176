"""The product end to end: the README's "simulate, then unwarp" snippet as written, the shipped weights the docs
describe, and ``deepiron demo``."""

import hashlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _readme_snippet() -> str:
    text = (ROOT / "README.md").read_text()
    sec = text[text.index("## Simulate, then unwarp"):]
    return re.search(r"```python\n(.*?)```", sec, re.S).group(1)


def test_readme_snippet_runs_as_written(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    ns = {}
    exec(compile(_readme_snippet(), "README.md", "exec"), ns)  # noqa: S102 (the README's own code)
    atlas, image, mask = ns["atlas"], ns["image"], ns["mask"]
    assert atlas.dtype == np.uint8 and atlas.ndim == 3 and atlas.shape[0] == atlas.shape[1] and atlas.shape[2] == 3
    assert image.shape == (256, 256, 3) and mask.dtype == bool and 0.05 < mask.mean() < 0.9
    assert (tmp_path / "shirt.glb").stat().st_size > 10_000
    assert (tmp_path / "shirt_pattern" / "tshirt_pattern.svg").is_file()
    import trimesh

    scene = trimesh.load(tmp_path / "shirt.glb")
    mesh = next(iter(scene.geometry.values())) if hasattr(scene, "geometry") else scene
    assert mesh.visual.uv is not None and len(mesh.visual.uv) == len(mesh.vertices)


def _manifest():
    from unwarp.predict import WEIGHTS_DIR

    return WEIGHTS_DIR, json.loads((WEIGHTS_DIR / "manifest.json").read_text())


def test_shipped_weights_are_the_documented_ones():
    import torch

    wdir, man = _manifest()
    files = sorted(p.name for p in wdir.glob("*.pt"))
    assert files == sorted(man["files"]), "every shipped file is in the manifest and nothing else ships"
    total = 0
    for name, info in man["files"].items():
        data = (wdir / name).read_bytes()
        assert hashlib.sha256(data).hexdigest() == info["sha256"], name
        assert len(data) <= 10e6
        total += len(data)
        ck = torch.load(wdir / name, weights_only=False)
        assert all(v.dtype == torch.float16 for v in ck["model"].values() if v.is_floating_point())
        assert "optimizer" not in ck and ck["garment"] == info["garment"]
        # the draft of the pattern it was trained on: the file's own record or, for files before it, the manifest's
        from unwarp.predict import load_weights

        assert len(info["pattern_hash"]) == 16 and ck.get("pattern_hash", info["pattern_hash"]) == info["pattern_hash"]
        assert load_weights(wdir / name).pattern_hash == info["pattern_hash"]
    assert total <= 40 * 2**20


@pytest.fixture(scope="module")
def product_scores():
    """The stored scores of the shipped weights on the fixed case (tests/product_scores.py)."""
    from tests.product_scores import REFERENCE

    return json.loads(REFERENCE.read_text())


@pytest.mark.parametrize("garment", ["tshirt", "pants"])
def test_shipped_weights_score_what_is_written_beside_them(garment, product_scores, tmp_path):
    # every shipped method re-scored on one small fixed case by `deepiron eval`'s own path, against the numbers in
    # tests/data/product_scores.json: new weights, or a changed scoring path, fail here until
    # `python tests/product_scores.py --update` is run (and the commit says why the numbers moved)
    from tests.product_scores import CASE, TOLERANCE, differences, score_garment

    assert product_scores["case"] == CASE and product_scores["tolerance"] == TOLERANCE
    _, man = _manifest()
    ref = product_scores["garments"][garment]
    assert sorted(ref["scores"]) == sorted(man["ranking"][garment]), "a stored score for every shipped method"
    now = score_garment(garment, tmp_path)
    diff = differences(garment, now, ref)
    assert not diff, "\n".join(diff + ["refresh: python tests/product_scores.py --update"])


def _rendered_case(garment):
    import garmentsim
    import patterns
    from unwarp.textures import SEED_RANGES, TextureSampler

    drape = garmentsim.simulate(garment, pose="walk", resolution=0.04)
    atlas = patterns.Atlas(patterns.load(garment))
    lo = SEED_RANGES["test"][0]
    tex = TextureSampler(atlas, 128).sample(list(range(lo, lo + 6)))
    cases = []
    for t in tex:
        true = (t.permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8)
        img, mask = garmentsim.render.photo(drape, texture=true)
        cases.append((img, mask, true))
    return cases


@pytest.mark.parametrize("garment", ["tshirt", "pants"])
def test_shipped_weights_predict_deterministic_atlases(garment):
    import patterns
    import unwarp

    _, man = _manifest()
    img, mask, _ = _rendered_case(garment)[0]
    for method in man["ranking"][garment]:
        p = unwarp.load(garment, method)
        a, b = p.predict(img, mask=mask, pose="walk"), p.predict(img, mask=mask, pose="walk")
        assert a.dtype == np.uint8 and a.shape[2] == 3 and np.array_equal(a, b), method
        assert a.std() > 1.0  # not a constant image
        off = ~patterns.Atlas(patterns.load(garment)).mask(a.shape[0])
        assert off.any() and (a[off] == 128).all(), method  # off the panels: the textures' grey, as the truth has


@pytest.mark.parametrize("garment", ["tshirt", "pants"])
def test_shipped_weights_beat_the_mean_texture(garment):
    # the best shipped method (the manifest's first) beats the mean-colour floor on rendered views of test textures
    import torch

    import patterns
    import unwarp
    from unwarp.baselines import MeanTexture
    from unwarp.demo import atlas_ssim

    cases = _rendered_case(garment)
    best = unwarp.load(garment)
    mean = MeanTexture(garment, 128)
    torch.manual_seed(0)
    s_best = np.mean([atlas_ssim(best.predict(i, mask=m, pose="walk"), t, garment) for i, m, t in cases])
    s_mean = np.mean([atlas_ssim(mean.predict(i, mask=m), t, garment) for i, m, t in cases])
    assert patterns.Atlas(patterns.load(garment)).mask(128).any()
    assert s_best > s_mean, (s_best, s_mean)


def test_missing_or_corrupt_weights_are_one_clear_line(tmp_path):
    from unwarp.errors import UnwarpError
    from unwarp.predict import LearnedPredictor, shipped_weights

    with pytest.raises(UnwarpError, match="no shipped weights for garment 'skirt', method 'hybrid'"):
        shipped_weights("skirt", "hybrid")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(UnwarpError, match="corrupt or unreadable"):
        LearnedPredictor(bad)
    r = subprocess.run([sys.executable, "-m", "unwarp.cli", "unwarp", str(bad), "--garment", "tshirt", "--out",
                        str(tmp_path / "a.png")], capture_output=True, text=True, cwd=tmp_path,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_demo_writes_the_product_and_refuses_to_overwrite(tmp_path):
    from unwarp.demo import run_demo

    out = tmp_path / "demo"
    res = run_demo(out, garments=("pants",))
    r = res[0]
    assert set(r["ssim"]) >= {"unet", "mean texture (floor)"}
    for key in ("input", "atlas_true", "atlas_unet", "pattern_png", "pattern_svg", "redrape_arm-raised",
                "redrape_crouch", "glb_arm-raised", "glb_crouch", "obj", "orbit", "glb_input_pose"):
        assert Path(r["files"][key]).is_file() and Path(r["files"][key]).stat().st_size > 1000, key
    from PIL import Image

    assert Image.open(r["files"]["orbit"]).n_frames == 16
    assert sorted(p.name for p in (out / "pants_pattern").iterdir()) == sorted(
        ["pants_pattern.json", "pants_pattern.png", "pants_pattern.svg", "pants_texture.png"]
        + [f"pants_panel_{n}.png" for n in __import__("patterns").load("pants").panel_order])
    page = (out / "index.html").read_text()
    assert "sheet.png" in page and "pants_crouch.glb" in page
    assert Image.open(out / "sheet.png").size[0] >= 4 * 256
    from patterns.errors import DeepironError

    with pytest.raises(DeepironError, match="exists"):
        run_demo(out, garments=("pants",))


def test_every_command_has_help_with_a_working_example():
    import shlex

    from unwarp.cli import EXAMPLES, build_parser, leaf_parsers

    parser = build_parser()
    paths = [p for p, _ in leaf_parsers(parser)]
    assert sorted(paths) == sorted(EXAMPLES)
    for path, p in leaf_parsers(parser):
        assert "example:" in p.format_help(), path
        args = parser.parse_args(shlex.split(EXAMPLES[path])[1:])  # the example's flags exist
        assert callable(args.func), path


def test_redrape_keeps_the_texture_on_the_pattern():
    """A texel's color lands on the same pattern point in every pose: vertex UVs are the pattern coordinates in
    every drape and in the exported file, and the rendered garment samples only fabric texels."""
    import garmentsim
    import patterns

    atlas = patterns.Atlas(patterns.load("tshirt"))
    drapes = [garmentsim.simulate("tshirt", pose=p, resolution=0.04) for p in ("walk", "crouch")]
    a, b = drapes
    assert np.array_equal(a.faces, b.faces) and np.array_equal(a.uv, b.uv)
    assert np.allclose(a.uv, atlas.uv_of(a.pattern_mesh))
    assert np.abs(a.vertices - b.vertices).max() > 0.05  # the poses differ
    from garmentsim.render import Scene, default_camera, render_correspondence

    mask = atlas.mask(512)
    for d in drapes:
        corr = render_correspondence(Scene.from_drapes([d]), default_camera("tshirt", d.body_vertices, res=128))
        on = corr.coverage > 0.99
        uv = corr.uv[on]
        rows = np.clip(((1 - uv[:, 1]) * 512).astype(int), 0, 511)
        cols = np.clip((uv[:, 0] * 512).astype(int), 0, 511)
        assert on.sum() > 500 and mask[rows, cols].mean() > 0.97


def test_interrupted_write_leaves_no_partial_file(tmp_path, monkeypatch):
    from PIL import Image

    import patterns
    from patterns.fill import write_filled_pattern

    atlas = patterns.Atlas(patterns.load("tshirt"))
    tex = np.full((64, 64, 3), 200, np.uint8)
    real_save, calls = Image.Image.save, []

    def flaky_save(self, fp, *a, **kw):
        calls.append(fp)
        if len(calls) == 3:  # half-way through the third file: write some bytes, then Ctrl-C
            with open(fp, "wb") as fh:
                fh.write(b"\x89PNG partial")
            raise KeyboardInterrupt
        return real_save(self, fp, *a, **kw)

    monkeypatch.setattr(Image.Image, "save", flaky_save)
    with pytest.raises(KeyboardInterrupt):
        write_filled_pattern(atlas, tex, tmp_path)
    monkeypatch.setattr(Image.Image, "save", real_save)
    left = sorted(tmp_path.iterdir())
    assert len(left) == 2, left  # the two finished files, nothing half-written, no temporary file
    for f in left:
        Image.open(f).load()  # complete images
    write_filled_pattern(atlas, tex, tmp_path, force=True)  # and the next run completes
