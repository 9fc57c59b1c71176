import os

import pytest

os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
os.environ.setdefault("MPLBACKEND", "Agg")


def coarse_gates() -> dict:
    """The drape gates for the 5 cm test meshes: all but ``body_crossing``. A 5 cm edge spans more of an arm's or a
    shoulder's curve than the body offset covers, so such meshes always bow through the body between vertices (about
    15 edges of 1,200); ``tests/test_report.py`` tests that gate itself on a 3 cm drape."""
    from garmentsim.cloth import GATES

    return {k: v for k, v in GATES.items() if k != "body_crossing"}


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    from garmentsim.render.dataset import generate

    out = tmp_path_factory.mktemp("ds") / "tshirt"
    # pose ids 0..5: the split hash puts ids 0-4 in train/val; coarse mesh, small views
    generate("tshirt", out, poses=4, views=1, res=64, resolution=0.05, supersample=1, ao_rays=0, gates=coarse_gates())
    return out
