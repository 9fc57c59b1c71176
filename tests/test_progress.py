"""Truthful progress: announcements, quiet mode, and a demo bar that counts what it says."""

from __future__ import annotations

import pytest

from patterns import progress


def test_announce_and_bar_obey_quiet(capsys, monkeypatch):
    monkeypatch.delenv("DEEPIRON_QUIET", raising=False)
    progress.announce("building a thing")
    assert capsys.readouterr().err.strip() == "deepiron: building a thing"
    with progress.quieted(True):
        progress.announce("hidden")
        b = progress.bar(3, "hidden bar")
        b.update(3)
        b.close()
    assert "hidden" not in capsys.readouterr().err
    progress.announce("back")  # restored after the block
    assert "back" in capsys.readouterr().err
    monkeypatch.setenv("DEEPIRON_QUIET", "1")
    progress.announce("quiet by the environment")
    assert capsys.readouterr().err == ""


def test_demo_quiet_flag_is_wired():
    from unwarp.cli import build_parser

    a = build_parser().parse_args(["demo", "--quiet", "--garment", "pants"])
    assert a.quiet is True and a.garment == "pants"


# The demo's bar counting its real steps is checked by every real run: run_demo raises when the steps run_garment
# announced differ from demo_steps (tests/test_product.py::test_demo_writes_the_product_and_refuses_to_overwrite).
def test_demo_refuses_a_bar_that_miscounts(monkeypatch, tmp_path):
    import unwarp.demo as demo

    def one_step_too_many(garment, out, *, progress=None, **kw):
        for i in range(demo.demo_steps((garment,)) + 1):
            progress(f"step {i}")
        return {"garment": garment, "ssim": {}, "pose": "p", "texture": "t", "seconds": 0.0, "rows": []}

    monkeypatch.setattr(demo, "run_garment", one_step_too_many)
    with pytest.raises(AssertionError, match="bar counted"):
        demo.run_demo(tmp_path / "d", garments=("pants",), quiet=True)
