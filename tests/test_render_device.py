"""The per-pixel resolve runs on the render device (a Warp kernel): the same correspondences as the NumPy resolve it
replaced (tests/render_reference.py), bit for bit on the CPU at the default 2 x 2 supersampling."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from garmentsim import Body, simulate
from garmentsim.camera import frame_torso
from garmentsim.render import Scene, render_correspondence
from garmentsim.render.raycast import DEVICE_FIELDS, Lights, render_correspondence_device

from .conftest import coarse_gates
from .render_reference import render_correspondence_numpy
from .warp_devices import add_device_tests

FIELDS = list(DEVICE_FIELDS)


@pytest.fixture(scope="module")
def drapes():
    body = Body.default()
    shirt = simulate("tshirt", body, "walk", resolution=0.05, gates=coarse_gates())
    pants = simulate("pants", body, "walk", resolution=0.05, gates=coarse_gates())
    return body, shirt, pants


def _device_resolve_matches_numpy(device, drapes):
    body, shirt, pants = drapes
    scene = Scene.from_drapes([shirt, pants], device)  # two garments: the panel ids of both, the seam between them
    cam = frame_torso(body, shirt.body_vertices, width=64, height=56)
    exact = wp.get_device(device).is_cpu
    for ss, ao in ((2, 4), (3, 0)):
        lights = Lights.random(np.random.default_rng(ss), cam)
        ref = render_correspondence_numpy(scene, cam, lights=lights, supersample=ss, ao_rays=ao, seed=5)
        got = render_correspondence(scene, cam, lights=lights, supersample=ss, ao_rays=ao, seed=5)
        assert set(np.unique(ref.garment_id)) == {-1, 0, 1}
        for k in FIELDS:
            a, b = getattr(ref, k), getattr(got, k)
            assert a.dtype == b.dtype and a.shape == b.shape, k
            if a.dtype.kind != "f":
                assert np.array_equal(a, b), (k, ss)
            elif exact and ss == 2:
                assert np.array_equal(a, b, equal_nan=True), (k, ss)
            else:  # numpy sums 9 sub-samples pairwise; a GPU may fuse multiply-adds
                assert np.array_equal(np.isnan(a), np.isnan(b)), (k, ss)
                np.testing.assert_allclose(np.nan_to_num(b), np.nan_to_num(a), atol=2e-6, err_msg=f"{k} ss={ss}")
    # the device arrays are the same values, left on the device
    arrays = render_correspondence_device(scene, cam, lights=lights, supersample=2, ao_rays=0)
    assert all(a.device == wp.get_device(device) and a.shape == (56 * 64,) for a in arrays.values())
    host = render_correspondence(scene, cam, lights=lights, supersample=2, ao_rays=0)
    np.testing.assert_array_equal(arrays["face"].numpy().reshape(56, 64), host.face)


add_device_tests(globals(), _device_resolve_matches_numpy, "test_device_resolve_matches_numpy")
