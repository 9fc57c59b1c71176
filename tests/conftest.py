import os

import pytest

os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    from garmentsim.render.dataset import generate

    out = tmp_path_factory.mktemp("ds") / "tshirt"
    # pose ids 0..5: the split hash puts ids 0-4 in train/val; coarse mesh, small views
    generate("tshirt", out, poses=4, views=1, res=64, resolution=0.05, supersample=1, ao_rays=0)
    return out
