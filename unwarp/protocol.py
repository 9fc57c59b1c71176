"""The test protocol: reference drapes with a reality gap, and what a method is (and is not) given.

In a real photo the folds come from the real cloth and the pose from an estimate. So a test image is never rendered
from the drape a method is given:

* **reference drapes**: each test-split pose simulated at a finer mesh (1.5 cm: 1.8x the vertices of the 2 cm mesh a
  method drapes; chosen when 1 cm drapes tore at the patterns' seam junctions, docs/drape.md) with a perturbed
  material (stretch and bend stiffness x [0.5, 2], density +-30 %, friction +-50 %) and another seed; the test view
  is rendered from it;
* **what a method gets** (:class:`TestInput`): the image, its garment mask, the garment, the **known pose** = true
  pose + N(0, 3 deg) on every joint angle, and the **known camera** = true camera + 1 cm / 1 deg noise. A method that
  uses geometry simulates its own drape from the known pose with the pipeline's defaults.

Layout of a test-set folder (``build_testset``)::

    meta.json          garment, poses, seeds, protocol settings, code version
    cases.jsonl        one line per test pose: pose id, true and known pose, true and known camera, lights, material
    ref/<pose_id>.npz  reference drape (never given to a method) and its test-view correspondence

Building is resumable: finished poses are skipped, and each case is written atomically.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

import patterns
from patterns.io_utils import append_jsonl, atomic_write, claim_folder, read_jsonl
from patterns.mesh import check_resolution

from .errors import UnwarpError
from .folders import check_pattern_hash

PROTOCOL = {
    # m; chosen when 1 cm drapes tore at the patterns' seam junctions (both garments pass at 1 cm since, docs/drape.md;
    # the test sets built at 1.5 cm are the results' fixed inputs, so the protocol keeps it)
    "reference_resolution": 0.015,
    "stiffness_factor": (0.5, 2.0),  # stretch and bend stiffness, log-uniform
    "density_factor": (0.7, 1.3),
    "friction_factor": (0.5, 1.5),
    "pose_noise_deg": 3.0,
    "camera_noise_m": 0.01,
    "camera_noise_deg": 1.0,
    "image_res": 256,
}


@dataclass
class TestInput:
    """Everything a method may see of one test image.

    Attributes:
        image: (H, W, 3) uint8 RGB.
        mask: (H, W) bool garment mask.
        garment: Garment name.
        pose: The known pose (true pose + noise), a :class:`garmentsim.Pose`.
        camera: The known camera (true camera + noise).
    """

    image: np.ndarray
    mask: np.ndarray
    garment: str
    pose: object
    camera: object


def _rng(*key) -> np.random.Generator:
    return np.random.default_rng(int(hashlib.sha256(repr(key).encode()).hexdigest()[:12], 16))


def perturb_material(material, rng: np.random.Generator):
    """A copy of ``material`` with the protocol's perturbation (see the module docstring)."""
    from garmentsim.cloth.materials import jitter_material

    return jitter_material(material, rng, stiffness_factor=PROTOCOL["stiffness_factor"],
                           density_factor=PROTOCOL["density_factor"], friction_factor=PROTOCOL["friction_factor"],
                           suffix="perturbed")


def noisy_pose(pose, rng: np.random.Generator, sigma_deg: float | None = None):
    """The known pose: every joint angle of ``pose`` plus N(0, sigma) degrees, clamped to the joint limits."""
    from garmentsim import Pose
    from garmentsim.body.pose import LIMITS

    s = PROTOCOL["pose_noise_deg"] if sigma_deg is None else sigma_deg
    joints = {}
    for j, a in pose.joints.items():
        a = np.asarray(a, float) + rng.normal(scale=s, size=3)
        joints[j] = tuple(float(np.clip(a[k], *LIMITS[j][k])) for k in range(3))
    return Pose(joints, f"{pose.name}~known")


def noisy_camera(camera, rng: np.random.Generator):
    """The known camera: eye moved by N(0, 1 cm) per axis, view direction turned by about N(0, 1 deg)."""
    from garmentsim.camera import Camera

    eye = np.asarray(camera.eye, float) + rng.normal(scale=PROTOCOL["camera_noise_m"], size=3)
    tgt = np.asarray(camera.target, float)
    dist = np.linalg.norm(tgt - eye)
    tgt = tgt + rng.normal(scale=dist * np.tan(np.deg2rad(PROTOCOL["camera_noise_deg"])), size=3)
    return Camera(tuple(eye), tuple(tgt), camera.up, camera.fov_y, camera.width, camera.height)


def test_pose_ids(n: int, *, seed: int = 0, limit: int = 100_000) -> list[int]:
    """The first ``n`` pose ids of the test split of datasets made with ``seed`` (the split of
    :func:`garmentsim.render.dataset.split_of`), so test poses are never training poses."""
    from garmentsim.render.dataset import split_of

    ids = [p for p in range(limit) if split_of(p, seed) == "test"]
    if len(ids) < n:
        raise UnwarpError(f"only {len(ids)} test poses below pose id {limit}")
    return ids[:n]


def build_testset(garment: str, out: str | os.PathLike, *, n_poses: int = 25, seed: int = 0, res: int | None = None,
                  reference_resolution: float | None = None, progress: bool = True, body=None,
                  sim_config=None, gates: dict | None = None) -> Path:
    """Simulate (or resume) the reference drapes and test views of ``n_poses`` test poses. See the module docstring.

    Args:
        garment: ``"tshirt"`` or ``"pants"`` (or a specification file).
        out: Test-set folder.
        n_poses: Test poses. seed: Dataset seed (poses and their split). res: Test image size (default 256).
        reference_resolution: Reference mesh edge [m] (default 1.5 cm; tests use coarser ones).
        gates: The drape gates a reference drape must pass (default ``garmentsim.cloth.GATES``).
    """
    from garmentsim import Body, sample_pose, simulate
    from garmentsim.cloth.materials import get_material
    from garmentsim.render import Lights, Scene, render_correspondence
    from garmentsim.render.dataset import MAX_RES, MIN_RES, pack_sample, pose_seed, sample_camera

    res = PROTOCOL["image_res"] if res is None else res
    ref_res = PROTOCOL["reference_resolution"] if reference_resolution is None else reference_resolution
    # every setting is checked before the folder is made or a body built
    if not isinstance(n_poses, int) or n_poses < 1:
        raise UnwarpError(f"--poses must be at least 1, got {n_poses}")
    if not (isinstance(res, int) and MIN_RES <= res <= MAX_RES):
        raise UnwarpError(f"--res must be between {MIN_RES} and {MAX_RES} pixels, got {res}")
    pattern = patterns.load(garment)
    check_resolution(pattern, ref_res, default=PROTOCOL["reference_resolution"])
    out = Path(out)
    (out / "ref").mkdir(parents=True, exist_ok=True)
    meta = dict(garment=pattern.name, pattern_hash=pattern.content_hash(), n_poses=n_poses, seed=seed, res=res,
                reference_resolution=ref_res, protocol={k: v for k, v in PROTOCOL.items() if k != "image_res"})
    from garmentsim import __version__

    claim_folder(out / "meta.json", meta, version=__version__, what="test set", error=UnwarpError)
    body = Body.default() if body is None else body
    cases_file = out / "cases.jsonl"
    left_file = out / "left_out.jsonl"  # poses whose reference drape failed every try, with what each try failed
    done = {c["pose_id"] for c in read_cases(out, check=False)} | {r["pose_id"] for r in read_jsonl(left_file)}
    ids = test_pose_ids(n_poses, seed=seed)
    base_material = get_material(None, pattern)
    for pose_id in tqdm(ids, desc=f"{pattern.name} reference drapes", disable=None if progress else True):
        if pose_id in done:
            continue
        rng = np.random.default_rng(pose_seed(seed, pose_id))
        pose = sample_pose(rng, spread=0.5, body=body)  # the same pose the dataset generator samples for this id
        prng = _rng("protocol", seed, pose_id)
        tries = []
        for attempt in range(4):
            material = perturb_material(base_material, prng)
            drape = simulate(pattern, body, pose, resolution=ref_res, material=material,
                             seed=10_000_019 + pose_id * 7 + attempt, config=sim_config, gates=gates)
            if drape.report.passed:
                break
            r = drape.report
            tries.append(dict(attempt=attempt, failed=r.failed, stretch_max=r.stretch_max, stretch_p999=r.stretch_p999,
                              seam_gap_at_weld_mm=r.seam_gap_at_weld_mm))
        else:  # a pose whose reference drape fails every try is left out, and says why
            append_jsonl(left_file, [dict(pose_id=pose_id, tries=tries)])
            if progress:
                tqdm.write(f"{pattern.name}: test pose {pose_id} left out, its reference drape failed "
                           f"{', '.join(sorted({g for t in tries for g in t['failed']}))} in all {len(tries)} tries")
            continue
        cam = sample_camera(body, drape.body_vertices, pattern.name, prng, res, int(prng.integers(0, 4)), 4)
        lights = Lights.random(prng, cam)
        corr = render_correspondence(Scene.from_drapes([drape]), cam, lights=lights, supersample=2, ao_rays=4,
                                     seed=pose_id)
        arrays = dict(pack_sample(corr), ref_vertices=drape.vertices.astype(np.float32),
                      ref_faces=drape.faces.astype(np.int32), ref_uv=drape.uv.astype(np.float32),
                      ref_vertex_panel=drape.vertex_panel.astype(np.int16),
                      body_vertices=drape.body_vertices.astype(np.float32))
        atomic_write(out / "ref" / f"{pose_id:07d}.npz", lambda tmp, a=arrays: np.savez_compressed(tmp, **a))
        known_pose = noisy_pose(pose, prng)
        known_cam = noisy_camera(cam, prng)
        row = dict(pose_id=pose_id, pose=pose.to_dict(), known_pose=known_pose.to_dict(), camera=cam.to_dict(),
                   known_camera=known_cam.to_dict(), lights=lights.to_dict(), material=material.to_dict(),
                   report=drape.report.to_dict(), attempt=attempt)
        append_jsonl(cases_file, [row])
    return out


def read_cases(path: str | os.PathLike, *, check: bool = True) -> list[dict]:
    """The case rows of a test set (a torn last line, left by a kill, is ignored)."""
    path = Path(path)
    f = path / "cases.jsonl"
    if check and not (path / "meta.json").is_file():
        raise UnwarpError(f"folder {path}: no meta.json (not a deepiron test set; make one with "
                          "`deepiron testset build`)")
    rows = read_jsonl(f)
    return [r for r in rows if (path / "ref" / f"{r['pose_id']:07d}.npz").is_file()]


@dataclass
class Reference:
    """What only the evaluator sees of a test case: the reference drape and its correspondence.

    Attributes:
        pose_id: The test pose.
        corr: The test view's :class:`garmentsim.render.Correspondence` (rendered from the reference drape).
        vertices, faces, uv: The reference drape's mesh [m].
        camera: The true camera. row: The case's metadata.
    """

    pose_id: int
    corr: object
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    camera: object
    row: dict


class TestSet:
    """A built test set: ``len(ts)``, ``ts.reference(i)`` (evaluator only), ``ts.known(i)`` (pose and camera a method
    is given)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.cases = read_cases(self.path)
        if not self.cases:
            raise UnwarpError(f"folder {self.path}: test set has no finished cases")
        self.meta = json.loads((self.path / "meta.json").read_text())
        self.garment = self.meta["garment"]
        check_pattern_hash(self.path, self.meta, "test set", "deepiron testset build")
        self._refs: dict[int, Reference] = {}

    def __len__(self) -> int:
        return len(self.cases)

    def reference(self, i: int) -> Reference:
        from garmentsim.camera import Camera
        from garmentsim.render import Lights
        from garmentsim.render.dataset import unpack_sample

        if i not in self._refs:
            row = self.cases[i]
            with np.load(self.path / "ref" / f"{row['pose_id']:07d}.npz") as z:
                a = {k: z[k] for k in z.files}
            cam = Camera.from_dict(row["camera"])
            corr = unpack_sample(a, cam, Lights.from_dict(row["lights"]))
            self._refs[i] = Reference(row["pose_id"], corr, a["ref_vertices"].astype(np.float64),
                                      a["ref_faces"].astype(np.int64), a["ref_uv"].astype(np.float64), cam, row)
        return self._refs[i]

    def known(self, i: int):
        """``(known pose, known camera)`` of case ``i``: what a method may use."""
        from garmentsim import Pose
        from garmentsim.camera import Camera

        row = self.cases[i]
        return Pose.from_dict(row["known_pose"]), Camera.from_dict(row["known_camera"])
