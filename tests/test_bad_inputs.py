"""Every bad input gets one line and exit status 2, before any expensive work (issue #33, part 5).

Each case runs the CLI in this process (``unwarp.cli.main``) with the expensive stages (body build, meshing,
network load) replaced by ones that fail the test if they are reached.
"""

from __future__ import annotations

import json
import re
import struct
import time
import zlib
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

import patterns
from patterns.errors import DeepironError, PatternError
from unwarp.cli import main
from unwarp.errors import UnwarpError

ROOT = Path(__file__).resolve().parents[1]


def _never(what: str):
    def fail(*args, **kwargs):
        raise AssertionError(f"{what} ran for a bad input")

    return fail


@pytest.fixture
def no_body_no_mesh(monkeypatch):
    """Building a body or meshing a pattern fails the test."""
    from garmentsim.body import body as body_module
    from garmentsim.body import cli as body_cli

    monkeypatch.setattr(body_cli, "body_from_args", _never("the body build"))
    for name in ("default", "from_anny", "from_smpl", "from_mesh"):
        monkeypatch.setattr(body_module.Body, name, _never("the body build"))
    monkeypatch.setattr(patterns, "mesh_pattern", _never("meshing"))
    monkeypatch.setattr("patterns.cli.mesh_pattern", _never("meshing"))


@pytest.fixture
def no_network(monkeypatch):
    """Loading any predictor's network fails the test."""
    import unwarp.predict as predict

    monkeypatch.setattr(predict, "LearnedPredictor", _never("a network load"))
    monkeypatch.setattr(predict, "DensePredictor", _never("a network load"))


def _one_error(capsys, argv, *needles, max_s: float = 20.0) -> str:
    """Run the CLI: status 2, one line on stderr naming every needle, in well under ``max_s`` seconds."""
    t0 = time.perf_counter()
    rc = main([str(a) for a in argv])
    dt = time.perf_counter() - t0
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, err
    assert len(err) == 1, err
    assert err[0].startswith("deepiron: error: "), err
    for n in needles:
        assert n in err[0], (n, err[0])
    assert dt < max_s, dt
    return err[0]


def _png_header(path: Path, width: int, height: int) -> Path:
    """A PNG file that claims ``width`` x ``height`` pixels and holds next to none (its header reads; decoding it
    would fail, and would take gigabytes)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)) +
                     chunk(b"IDAT", zlib.compress(b"\0")) + chunk(b"IEND", b""))
    return path


def _garment_image(path: Path, side: int = 96) -> Path:
    a = np.zeros((side, side, 4), np.uint8)
    a[..., :3] = 120
    a[side // 6:-side // 6, side // 4:-side // 4] = (200, 30, 30, 255)
    Image.fromarray(a).save(path)
    return path


# ----------------------------------------------------------------------------------------- 1. image size
def test_an_absurdly_large_image_is_refused_before_its_pixels_are_decoded(tmp_path, capsys, no_network):
    big = _png_header(tmp_path / "huge.png", 20000, 20000)
    line = _one_error(capsys, ["unwarp", big, "--method", "mean", "--out", tmp_path / "a.png"], "huge.png",
                      "20000x20000", "16384 px a side", "100 Mpx", max_s=10)
    assert "Warning" not in line and not (tmp_path / "a.png").exists()
    wide = _png_header(tmp_path / "wide.png", 12000, 9000)  # 108 Mpx, each side below the cap
    _one_error(capsys, ["unwarp", wide, "--method", "mean", "--out", tmp_path / "a.png"], "wide.png", "108 Mpx")


def test_the_api_refuses_a_huge_array_before_any_copy_of_it():
    from unwarp.baselines import check_image
    from unwarp.dense import check_rgb

    huge = np.broadcast_to(np.zeros((1, 1, 3), np.uint8), (17000, 300, 3))  # no memory behind it
    for check in (check_image, check_rgb):
        with pytest.raises(UnwarpError, match=r"image is 300x17000 pixels .*16384 px a side"):
            check(huge, np.ones((17000, 300), bool))


def test_a_large_image_is_worked_on_at_the_working_size(tmp_path, capsys, monkeypatch):
    import unwarp.baselines as baselines
    from unwarp.baselines import MeanTexture
    from unwarp.dense import check_rgb

    monkeypatch.setattr(baselines, "MAX_SIDE", 128)  # the working size, small: the same path as 4096 for 8000 px
    seen = []
    predict = MeanTexture.predict
    monkeypatch.setattr(MeanTexture, "predict", lambda self, image, **kw: seen.append(image.shape) or
                        predict(self, image, **kw))
    img = _garment_image(tmp_path / "photo.png", 512)
    assert main(["unwarp", str(img), "--method", "mean", "--out", str(tmp_path / "a.png")]) == 0
    out = capsys.readouterr()
    assert seen == [(128, 128, 4)], seen  # downscaled as it was decoded, before any per-pixel work
    assert out.err.strip().splitlines() == ["note: " + str(img) + " is 512x512 pixels: unwarped at 128x128"]
    assert "(mean)" in out.out
    # the API: the dense method's splat and the baselines read at most the working size, the mask with it
    f, m = check_rgb(np.broadcast_to(np.full((1, 1, 3), 200, np.uint8), (600, 300, 3)), np.ones((600, 300), bool))
    assert f.shape == (128, 64, 3) and m.shape == (128, 64) and m.all() and np.allclose(f, 200 / 255)


def test_framing_a_large_photo_costs_time_linear_in_its_pixels():
    from unwarp.data import crop_to_garment

    side = 3000  # its old 2D blur of a 31-pixel box at every pixel took 7 s here (4096 px: 20 s, 8000 px: hangs)
    img = torch.rand(1, 3, side, side)
    mask = torch.zeros(1, side, side)
    mask[:, 200:-200, 400:-400] = 1
    t0 = time.perf_counter()
    framed, m = crop_to_garment(img, mask, 96)
    assert time.perf_counter() - t0 < 3.0
    assert framed.shape == (1, 3, 96, 96) and 0.5 < float(m.mean()) < 0.9
    # below a factor of 16 (the training views) the blur is the same as the 2D box it replaces
    small = torch.rand(1, 3, 500, 500)
    smask = torch.zeros(1, 500, 500)
    smask[:, 50:-50, 100:-100] = 1
    a, _ = crop_to_garment(small, smask, 64)
    import torch.nn.functional as F

    from unwarp.data import crop_grid, garment_box

    box = garment_box(smask)
    k = int(float(box[0, 2]) / 64)
    x = F.avg_pool2d(torch.cat([small, smask[:, None]], 1), k, stride=1, padding=k // 2,
                     count_include_pad=False)[..., :500, :500]
    ref = F.grid_sample(x, crop_grid(box, (500, 500), 64), mode="bilinear", padding_mode="border",
                        align_corners=False)[:, :-1]
    assert float((a - ref).abs().max()) < 1e-5


# ----------------------------------------------------------------------------------------- 2. poses first
def test_a_bad_pose_is_refused_before_the_body_is_built(tmp_path, capsys, no_body_no_mesh):
    _one_error(capsys, ["simulate", "tshirt", "--pose", "moonwalk", "--phenotype", "weight=0.7", "--out",
                        tmp_path / "d.npz"], "unknown pose 'moonwalk'", "walk", max_s=10)
    bad = tmp_path / "pose.json"
    bad.write_text('{"joints": {"elbow.L": [1, 2]}}')
    _one_error(capsys, ["simulate", "tshirt", "--pose", bad, "--out", tmp_path / "d.npz"], "elbow.L", "3 finite")
    _one_error(capsys, ["body", "show", "--pose", "moonwalk", "--out", tmp_path / "b.png"], "moonwalk")
    _one_error(capsys, ["simulate", "tshirt", "--material", "silk", "--out", tmp_path / "d.npz"], "silk")
    _one_error(capsys, ["simulate", "tshirt", "--refine-from", "-0.02", "--out", tmp_path / "d.npz"],
               "--refine-from", "-0.02")
    _one_error(capsys, ["simulate", "tshirt", "--grade-from", tmp_path / "none.yaml", "--out", tmp_path / "d.npz"],
               "none.yaml")
    assert not list(tmp_path.glob("*.npz")) and not (tmp_path / "b.png").exists()


def test_the_python_api_checks_the_pose_before_the_body(no_body_no_mesh):
    import garmentsim
    from garmentsim import BodyError

    with pytest.raises(BodyError, match="unknown pose 'moonwalk'"):
        garmentsim.simulate("tshirt", pose="moonwalk")


# ----------------------------------------------------------------------------------------- 3. + 4. resolution
def test_a_resolution_too_fine_to_simulate_is_refused_before_meshing(tmp_path, capsys, no_body_no_mesh):
    line = _one_error(capsys, ["simulate", "tshirt", "--resolution", "0.0006", "--out", tmp_path / "d.npz"],
                      "resolution 0.0006 m", "1,000,000", "(default 0.02 m)", max_s=10)
    est = int(re.search(r"about ([\d,]+) vertices", line).group(1).replace(",", ""))
    assert 2_000_000 < est < 3_500_000, line  # 0.0006 m is 2.6 million vertices, 0.02 m 2,500
    finest = float(re.search(r"at least ([\d.e-]+) m", line).group(1))
    assert patterns.mesh.estimate_vertex_count(patterns.load("tshirt"), finest) <= patterns.mesh.MAX_VERTICES


def test_the_python_api_refuses_the_resolution_before_the_body(no_body_no_mesh):
    import garmentsim

    with pytest.raises(PatternError, match=r"resolution 0.0006 m: .* \(default 0.02 m\)"):
        garmentsim.simulate("tshirt", resolution=0.0006)
    with pytest.raises(PatternError, match=r"resolution must be positive, got -0.01 \(default 0.02 m\)"):
        garmentsim.simulate_many([dict(garment="pants")], resolution=-0.01)


@pytest.mark.parametrize("argv, default", [
    (["simulate", "tshirt", "--out", "{tmp}/d.npz"], "(default 0.02 m)"),
    (["dataset", "generate", "--poses", "2", "--out", "{tmp}/ds"], "(default 0.02 m)"),
    (["patterns", "mesh", "tshirt", "--out", "{tmp}/m.obj"], "(default 0.015 m)"),
])
def test_every_resolution_message_names_its_own_commands_default(argv, default, tmp_path, capsys, no_body_no_mesh):
    argv = [a.format(tmp=tmp_path) for a in argv] + ["--resolution", "0.0001"]
    line = _one_error(capsys, argv, "resolution 0.0001 m", default)
    assert line.count("default") == 1
    assert not list(tmp_path.iterdir())


# ----------------------------------------------------------------------------------------- 5. methods
def _tiny_hybrid(path: Path, garment: str = "tshirt") -> Path:
    from unwarp.models import FusionConfig, HybridUnwarper, unwarper_config

    cfg = unwarper_config(64, 64, widths=(8, 16, 32), latent_ch=8, mapper_width=32, mapper_depth=1)
    fusion = FusionConfig(res=64, widths=(8, 16))
    torch.manual_seed(0)
    model = HybridUnwarper(cfg, fusion)
    torch.save(dict(kind="HybridUnwarper", stage="hybrid", config={}, model=model.state_dict(),
                    model_config=cfg.to_dict(), fusion_config=asdict(fusion), garment=garment), path)
    return path


def test_a_method_that_does_not_ship_says_so_and_lists_the_ones_that_do(tmp_path, capsys, monkeypatch, no_network):
    import unwarp.predict as predict

    weights = tmp_path / "weights"  # what ships, whatever the checkout holds: one U-Net file
    weights.mkdir()
    (weights / "tshirt_unet.pt").write_bytes(b"")
    monkeypatch.setattr(predict, "WEIGHTS_DIR", weights)
    img = _garment_image(tmp_path / "photo.png")
    for method in ("hybrid", "unwarper"):
        line = _one_error(capsys, ["unwarp", img, "--method", method, "--out", tmp_path / "a.png"],
                          f"method '{method}'", "the tshirt ships unet, projection, mean", "--weights")
        assert "weights/" not in line  # no file the user never named
    _one_error(capsys, ["unwarp", img, "--method", "projection", "--out", tmp_path / "a.png"], "--pose")
    _one_error(capsys, ["unwarp", img, "--method", "mean", "--weights", tmp_path / "x.pt", "--out",
                        tmp_path / "a.png"], "takes no weights")
    assert not (tmp_path / "a.png").exists()


def test_a_hybrid_without_pose_says_so_in_one_line_and_names_the_method_that_ran(tmp_path, capsys):
    hybrid = _tiny_hybrid(tmp_path / "h.pt")
    img = _garment_image(tmp_path / "photo.png", 64)
    assert main(["unwarp", str(img), "--weights", str(hybrid), "--out", str(tmp_path / "a.png")]) == 0
    out = capsys.readouterr()
    assert out.err.strip().splitlines() == ["deepiron: warning: hybrid without a pose: falling back to the Texture "
                                            "Unwarper"], out.err
    assert out.out.strip().endswith("(unwarper)"), out.out
    # a checkpoint of another method than the one asked for: refused, naming both
    _one_error(capsys, ["unwarp", img, "--method", "unet", "--weights", hybrid, "--out", tmp_path / "b.png"],
               "h.pt", "method 'hybrid', not 'unet'", "--method hybrid")
    _one_error(capsys, ["unwarp", img, "--garment", "pants", "--weights", hybrid, "--out", tmp_path / "b.png"],
               "garment 'tshirt', not 'pants'")


def test_a_warning_of_our_own_reaches_the_cli_user_as_one_line(capsys, monkeypatch):
    import warnings

    from unwarp.cli import _one_line_warnings

    handed = []
    monkeypatch.setattr(warnings, "showwarning", lambda message, category, filename, lineno, file=None, line=None:
                        handed.append(f"{filename}:{lineno}: {category.__name__}: {message}"))
    show = _one_line_warnings()
    show(UserWarning("pose 'x' clamped\n to joint limits"), UserWarning, str(ROOT / "garmentsim" / "body" / "pose.py"),
         108)
    assert capsys.readouterr().err == "deepiron: warning: pose 'x' clamped to joint limits\n"
    show(UserWarning("a library's own"), UserWarning, "/elsewhere/lib.py", 7)  # anyone else's: Python's format
    assert handed == ["/elsewhere/lib.py:7: UserWarning: a library's own"] and capsys.readouterr().err == ""


# ----------------------------------------------------------------------------------------- 6. dataset settings
@pytest.mark.parametrize("extra, needle", [
    (["--poses", "0", "--res", "1"], "--poses must be at least 1, got 0"),
    (["--poses", "2", "--res", "1"], "--res must be between 32 and 4096 pixels, got 1"),
    (["--poses", "2", "--views", "0"], "--views"),
    (["--poses", "2", "--batch", "0"], "--batch"),
    (["--poses", "2", "--start", "5"], "--start 5 is not below --poses 2"),
    (["--poses", "2", "--splits", "train,tset"], "unknown split 'tset'"),
    (["--poses", "2", "--shard", "3/2"], "--shard"),
])
def test_dataset_settings_are_checked_before_anything_is_created(extra, needle, tmp_path, capsys, no_body_no_mesh):
    _one_error(capsys, ["dataset", "generate", "--out", tmp_path / "ds", *extra], needle, max_s=10)
    assert not (tmp_path / "ds").exists()


def test_testset_settings_are_checked_before_anything_is_created(tmp_path, capsys, no_body_no_mesh):
    _one_error(capsys, ["testset", "build", "--poses", "0", "--out", tmp_path / "ts"], "--poses")
    _one_error(capsys, ["testset", "build", "--res", "8", "--out", tmp_path / "ts"], "--res")
    assert not (tmp_path / "ts").exists()


# ----------------------------------------------------------------------------------------- 7. suggested commands
def test_eval_on_a_folder_that_is_no_test_set_suggests_a_command_that_exists(tmp_path, capsys):
    (tmp_path / "notes").mkdir()
    _one_error(capsys, ["eval", "--testset", tmp_path / "notes", "--out", tmp_path / "r"], "notes",
               "`deepiron testset build`")


def test_every_command_a_message_suggests_is_registered():
    from unwarp.cli import build_parser, leaf_parsers

    leaves = dict(leaf_parsers(build_parser()))
    groups = {path.split()[0] for path in leaves if " " in path}
    bad = []
    for f in [p for pkg in ("patterns", "garmentsim", "unwarp") for p in (ROOT / pkg).rglob("*.py")]:
        text = f.read_text()
        for m in re.finditer(r"`deepiron ([a-z][a-z-]*)(?: ([a-z][a-z-]*))?", text):
            first, second = m.group(1), m.group(2)
            if first in groups:  # a group, or one of its commands
                ok = second is None or f"{first} {second}" in leaves
            else:  # a command, then a word only where the command takes a positional argument
                takes = first in leaves and any(not a.option_strings and a.dest != "help"
                                                for a in leaves[first]._actions)
                ok = first in leaves and (second is None or takes)
            if not ok:
                bad.append(f"{f.relative_to(ROOT)}: {m.group(0)}")
    assert not bad, bad


# ----------------------------------------------------------------------------------------- 8. garments
@pytest.mark.parametrize("argv", [
    ["unwarp", "{img}", "--garment", "skirt", "--out", "{tmp}/out/a.png"],
    ["eval", "--garment", "skirt", "--out", "{tmp}/out"],
    ["testset", "build", "--garment", "skirt", "--out", "{tmp}/out"],
    ["dataset", "generate", "--garment", "skirt", "--poses", "2", "--out", "{tmp}/out"],
    ["train", "--garment", "skirt", "--data", "{tmp}/data", "--out", "{tmp}/out"],
    ["textures", "show", "--garment", "skirt", "--out", "{tmp}/out/t.png"],
    ["simulate", "skirt", "--out", "{tmp}/out/d.npz"],
    ["grade", "skirt", "--from", "{tmp}/body.yaml", "--out", "{tmp}/out/g.json"],
    ["patterns", "mesh", "skirt", "--out", "{tmp}/out/m.obj"],
])
def test_an_unknown_garment_is_named_as_one_with_the_known_ones(argv, tmp_path, capsys, no_body_no_mesh, no_network):
    img = _garment_image(tmp_path / "photo.png")
    argv = [a.format(tmp=tmp_path, img=img) for a in argv]
    line = _one_error(capsys, argv, "unknown garment 'skirt'", "pants, tshirt")
    assert "no shipped weights" not in line and "test set" not in line
    assert not (tmp_path / "out").exists()


# ----------------------------------------------------------------------------------------- 9. JSON-lines indexes
def test_a_bad_line_inside_an_index_is_an_error_naming_file_and_line(tmp_path):
    from patterns.io_utils import read_jsonl

    f = tmp_path / "index.jsonl"
    f.write_text('{"pose_id": 0}\n{"pose_id": 1, "spl\n{"pose_id": 2}\n')
    with pytest.raises(DeepironError, match=r"index.jsonl, line 2: not a JSON row"):
        read_jsonl(f)
    f.write_text('{"pose_id": 0}\n[1, 2]\n')
    with pytest.raises(DeepironError, match="line 2"):
        read_jsonl(f)


def test_only_a_torn_last_line_is_dropped_and_that_is_said(tmp_path, capsys):
    from patterns import progress
    from patterns.io_utils import append_jsonl, read_jsonl

    f = tmp_path / "index.jsonl"
    f.write_text('{"pose_id": 0}\n{"pose_id": 1}\n{"pose_id": 2, "spl')  # an append killed mid-line
    with progress.quieted(False):
        assert read_jsonl(f) == [{"pose_id": 0}, {"pose_id": 1}]
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "index.jsonl" in err[0] and "line 3" in err[0], err
    append_jsonl(f, [{"pose_id": 2}, {"pose_id": 3}])  # the next append cuts the torn line, then adds its rows
    assert read_jsonl(f) == [{"pose_id": k} for k in range(4)]
    f.write_text('{"pose_id": 0}')  # a whole last row without its newline is kept, and gets one
    append_jsonl(f, [{"pose_id": 1}])
    assert read_jsonl(f) == [{"pose_id": 0}, {"pose_id": 1}]
    assert capsys.readouterr().err == ""


def test_the_cli_names_a_damaged_index(tmp_path, capsys):
    ts = tmp_path / "ts"
    ts.mkdir()
    (ts / "meta.json").write_text(json.dumps({"garment": "tshirt"}))
    (ts / "cases.jsonl").write_text('{"pose_id": 3}\n{"pose_id": \n{"pose_id": 5}\n')
    _one_error(capsys, ["eval", "--testset", ts, "--out", tmp_path / "r"], "cases.jsonl, line 2")


def test_the_training_entry_points_say_one_line_and_exit_2(tmp_path, capsys):
    from unwarp import train, train_dense

    for entry, argv, needle in [
        (train_dense.main, ["--export", str(tmp_path / "run")], "--to"),
        (train_dense.main, ["--finish-early", "corr"], "--out"),
        (train_dense.main, ["--garment", "tshirt", "--out", str(tmp_path / "r")], "--data"),
        (train_dense.main, ["--data", str(tmp_path), "--out", str(tmp_path / "r"), "--stage", "paint"], "paint"),
        (train.main, ["--garment", "tshirt", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "r")], "none"),
    ]:
        assert entry(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("deepiron: error:") and needle in err[0], (argv, err)
