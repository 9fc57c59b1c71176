"""Dataset generation spread over a local Ray cluster: the same dataset, sample for sample, as one process."""

import numpy as np
import pytest

from .conftest import coarse_gates

ray = pytest.importorskip("ray")  # the test extra installs it; skipped only where the cluster extra is absent

KW = dict(poses=4, views=1, res=32, resolution=0.05, supersample=1, ao_rays=2, seed=3, gates=coarse_gates())  # AO too


def _samples(path):
    from garmentsim.render.dataset import CorrespondenceDataset

    ds = CorrespondenceDataset(path)
    out = {}
    for i in range(len(ds)):
        corr, row = ds[i]
        row = {k: v for k, v in row.items() if k not in ("shard", "row")}
        row["report"] = {k: v for k, v in row["report"].items() if "time" not in k}  # wall-clock timings differ
        out[row["id"]] = (row, corr)
    return out


def test_ray_generation_equals_one_process(tmp_path):
    from garmentsim.render.dataset import generate
    from garmentsim.render.distributed import generate_ray

    one = tmp_path / "one"
    generate("tshirt", one, **KW)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        s = generate_ray("tshirt", tmp_path / "ray", jobs=2, progress=False, **KW)
        again = generate_ray("tshirt", tmp_path / "ray", jobs=2, progress=False, **KW)  # resumes: nothing to do
    finally:
        ray.shutdown()
    a, b = _samples(one), _samples(tmp_path / "ray")
    assert sorted(a) == sorted(b) and s.samples == len(b) > 0
    assert again.samples == 0 and again.poses_skipped == s.poses_done + s.failed
    shards = sorted(p.name for p in (tmp_path / "ray" / "shards").iterdir())
    assert any("of002" in n for n in shards)  # written by the two shard tasks
    for k in a:
        (ra, ca), (rb, cb) = a[k], b[k]
        assert ra == rb, k
        for f in ("uv", "coverage", "shading", "body_shading"):
            assert np.array_equal(getattr(ca, f), getattr(cb, f), equal_nan=True), (k, f)
