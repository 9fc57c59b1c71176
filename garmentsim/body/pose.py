"""Body poses: anatomical joint angles, limits, named poses, a seeded sampler and rotation interpolation.

A :class:`Pose` maps a posable joint name to three angles in degrees, ``(flex, abduct, twist)``, measured from the
rest A-pose about axes derived from the body's own skeleton (so the same pose works on anny and SMPL bodies):

* ``flex``: forward swing of the limb (forward bend for the spine and neck); for the knee, backward bend.
* ``abduct``: sideways swing away from the body's midline (the arms rise, the legs spread); for the spine and neck,
  a lateral bend to the body's right.
* ``twist``: rotation about the limb's own axis. Left and right joints are mirrored, so equal angles give a
  symmetric pose.
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import BodyError

#: Posable joints and their (flex, abduct, twist) limits in degrees.
LIMITS: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "spine": ((-20.0, 40.0), (-25.0, 25.0), (-35.0, 35.0)),
    "neck": ((-30.0, 40.0), (-30.0, 30.0), (-50.0, 50.0)),
    "shoulder.L": ((-50.0, 150.0), (-40.0, 130.0), (-70.0, 70.0)),
    "shoulder.R": ((-50.0, 150.0), (-40.0, 130.0), (-70.0, 70.0)),
    "elbow.L": ((0.0, 145.0), (0.0, 0.0), (-60.0, 60.0)),
    "elbow.R": ((0.0, 145.0), (0.0, 0.0), (-60.0, 60.0)),
    "hip.L": ((-30.0, 110.0), (-25.0, 45.0), (-40.0, 40.0)),
    "hip.R": ((-30.0, 110.0), (-25.0, 45.0), (-40.0, 40.0)),
    "knee.L": ((0.0, 140.0), (0.0, 0.0), (-20.0, 20.0)),
    "knee.R": ((0.0, 140.0), (0.0, 0.0), (-20.0, 20.0)),
    "ankle.L": ((-30.0, 40.0), (-15.0, 15.0), (0.0, 0.0)),
    "ankle.R": ((-30.0, 40.0), (-15.0, 15.0), (0.0, 0.0)),
}
JOINTS = tuple(LIMITS)
#: Sign applied to ``flex`` so that a positive knee angle bends the knee backwards.
FLEX_SIGN = {"knee.L": -1.0, "knee.R": -1.0}
#: Limits of the random sampler (a natural range, narrower than the anatomical limits above).
SAMPLE_RANGE: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "spine": ((-10.0, 25.0), (-15.0, 15.0), (-25.0, 25.0)),
    "neck": ((-15.0, 25.0), (-15.0, 15.0), (-30.0, 30.0)),
    "shoulder.L": ((-35.0, 90.0), (-30.0, 80.0), (-40.0, 40.0)),
    "shoulder.R": ((-35.0, 90.0), (-30.0, 80.0), (-40.0, 40.0)),
    "elbow.L": ((0.0, 100.0), (0.0, 0.0), (-30.0, 30.0)),
    "elbow.R": ((0.0, 100.0), (0.0, 0.0), (-30.0, 30.0)),
    "hip.L": ((-20.0, 50.0), (-8.0, 25.0), (-20.0, 20.0)),
    "hip.R": ((-20.0, 50.0), (-8.0, 25.0), (-20.0, 20.0)),
    "knee.L": ((0.0, 70.0), (0.0, 0.0), (-10.0, 10.0)),
    "knee.R": ((0.0, 70.0), (0.0, 0.0), (-10.0, 10.0)),
    "ankle.L": ((-15.0, 20.0), (-8.0, 8.0), (0.0, 0.0)),
    "ankle.R": ((-15.0, 20.0), (-8.0, 8.0), (0.0, 0.0)),
}


def side_sign(joint: str) -> float:
    return -1.0 if joint.endswith(".R") else 1.0


@dataclass
class Pose:
    """A body pose: joint name -> ``(flex, abduct, twist)`` in degrees; joints not named stay at rest.

    Attributes:
        joints: Joint angles in degrees, see the module docstring.
        name: A label (the named pose's name, or ``"custom"``).
    """

    joints: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    name: str = "custom"

    def __post_init__(self):
        clean = {}
        for j, a in self.joints.items():
            if j not in LIMITS:
                raise BodyError(f"unknown joint '{j}' in pose '{self.name}' (joints: {', '.join(JOINTS)})")
            arr = np.asarray(a, dtype=float)
            if arr.shape != (3,) or not np.all(np.isfinite(arr)):
                raise BodyError(f"joint '{j}' of pose '{self.name}' needs 3 finite angles [flex, abduct, twist], "
                                f"got {a!r}")
            clean[j] = tuple(float(x) for x in arr)
        self.joints = clean

    def angles(self, joint: str) -> np.ndarray:
        return np.asarray(self.joints.get(joint, (0.0, 0.0, 0.0)), float)

    def violations(self) -> list[str]:
        """Human-readable list of angles outside :data:`LIMITS`."""
        out = []
        for j, a in self.joints.items():
            for k, (lo, hi) in enumerate(LIMITS[j]):
                if not lo - 1e-9 <= a[k] <= hi + 1e-9:
                    out.append(f"{j} {('flex', 'abduct', 'twist')[k]} {a[k]:.1f} not in [{lo:g}, {hi:g}]")
        return out

    def clamped(self, *, strict: bool = False) -> Pose:
        """This pose with every angle clamped to :data:`LIMITS`; warns (or raises :class:`BodyError` if ``strict``)."""
        bad = self.violations()
        if not bad:
            return self
        if strict:
            raise BodyError(f"pose '{self.name}' is out of limits: {'; '.join(bad)}")
        warnings.warn(f"pose '{self.name}' clamped to joint limits: {'; '.join(bad)}", stacklevel=2)
        joints = {j: tuple(float(np.clip(a[k], *LIMITS[j][k])) for k in range(3)) for j, a in self.joints.items()}
        return Pose(joints, self.name)

    # ---------------------------------------------------------------- serialization
    def to_dict(self) -> dict:
        return {"name": self.name, "units": "deg", "joints": {j: list(a) for j, a in self.joints.items()}}

    @classmethod
    def from_dict(cls, d: dict) -> Pose:
        if not isinstance(d, dict) or "joints" not in d:
            raise BodyError(f"a pose must be an object with 'joints', got {d!r:.80}")
        if d.get("units", "deg") != "deg":
            raise BodyError(f"pose units must be 'deg', got {d.get('units')!r}")
        return cls(dict(d["joints"]), d.get("name", "custom"))

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @classmethod
    def from_json(cls, text: str) -> Pose:
        try:
            return cls.from_dict(json.loads(text))
        except json.JSONDecodeError as e:
            raise BodyError(f"pose is not valid JSON: {e.msg}") from None

    def save(self, path: str | os.PathLike) -> Path:
        from patterns.io_utils import atomic_write_text

        return atomic_write_text(path, json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike) -> Pose:
        p = Path(path)
        if not p.is_file():
            raise BodyError(f"file {p}: no such pose file")
        try:
            return cls.from_json(p.read_text())
        except BodyError as e:
            raise BodyError(f"file {p}: {e}") from None


NAMED_POSES: dict[str, dict[str, tuple[float, float, float]]] = {
    "a-pose": {},
    "t-pose": {"shoulder.L": (0, 46, 0), "shoulder.R": (0, 46, 0)},
    "arms-down": {"shoulder.L": (0, -30, 0), "shoulder.R": (0, -30, 0), "elbow.L": (8, 0, 0),
                  "elbow.R": (8, 0, 0)},
    "walk": {"hip.L": (28, 0, 0), "hip.R": (-16, 0, 0), "knee.L": (8, 0, 0), "knee.R": (30, 0, 0),
             "ankle.R": (-10, 0, 0), "shoulder.L": (-18, -22, 0), "shoulder.R": (22, -22, 0),
             "elbow.L": (10, 0, 0), "elbow.R": (25, 0, 0), "spine": (3, 0, -6)},
    "arm-raised": {"shoulder.R": (10, 110, 0), "elbow.R": (15, 0, 0), "spine": (0, 5, 0)},
    "hands-on-hips": {"shoulder.L": (-20, 8, 70), "shoulder.R": (-20, 8, 70), "elbow.L": (70, 0, 0),
                      "elbow.R": (70, 0, 0)},
    "arms-forward": {"shoulder.L": (60, -12, 0), "shoulder.R": (60, -12, 0), "elbow.L": (10, 0, 0),
                     "elbow.R": (10, 0, 0)},
    "wide-stance": {"hip.L": (0, 16, 0), "hip.R": (0, 16, 0), "ankle.L": (0, -8, 0), "ankle.R": (0, -8, 0)},
    "crouch": {"hip.L": (35, 3, 0), "hip.R": (35, 3, 0), "knee.L": (55, 0, 0), "knee.R": (55, 0, 0),
               "ankle.L": (20, 0, 0), "ankle.R": (20, 0, 0), "spine": (12, 0, 0), "shoulder.L": (20, -15, 0),
               "shoulder.R": (20, -15, 0)},
    "twist": {"spine": (0, 0, 30), "neck": (0, 0, 15), "shoulder.L": (0, -10, 0), "shoulder.R": (0, -10, 0)},
}
ALIASES = {"rest": "a-pose", "apose": "a-pose", "tpose": "t-pose", "walking": "walk", "one-arm-raised": "arm-raised",
           "torso-twist": "twist", "slight-crouch": "crouch"}


def named_pose(name: str) -> Pose:
    """One of :data:`NAMED_POSES` (aliases such as ``rest`` or ``walking`` accepted)."""
    key = ALIASES.get(name, name)
    if key not in NAMED_POSES:
        raise BodyError(f"unknown pose '{name}' (named poses: {', '.join(NAMED_POSES)})")
    return Pose(dict(NAMED_POSES[key]), key)


def as_pose(p: Pose | str | dict | None) -> Pose:
    """Accept a Pose, a named pose, a pose dict, a pose JSON file path, or None (rest)."""
    if p is None:
        return Pose({}, "a-pose")
    if isinstance(p, Pose):
        return p
    if isinstance(p, dict):
        return Pose.from_dict(p)
    if isinstance(p, (str, os.PathLike)):
        s = str(p)
        if s.endswith(".json"):
            return Pose.load(s)
        return named_pose(s)
    raise BodyError(f"cannot interpret {type(p).__name__} as a pose")


# ------------------------------------------------------------------------------------------------ rotation math
def axis_angle_matrix(axis: np.ndarray, deg: float) -> np.ndarray:
    """(3, 3) rotation by ``deg`` degrees about the unit ``axis``."""
    return Rotation.from_rotvec(np.asarray(axis, float) * np.deg2rad(deg)).as_matrix()


def slerp_rotations(r0: np.ndarray, r1: np.ndarray, t) -> np.ndarray:
    """Per-joint quaternion slerp between two stacks of rotations (J, 3, 3); exact at t = 0 and t = 1.

    ``t`` is a number (returns (J, 3, 3)) or an array of T fractions (returns (T, J, 3, 3), one stack per fraction).
    """
    ts = np.atleast_1d(np.asarray(t, np.float64))
    r0, r1 = np.asarray(r0, np.float64), np.asarray(r1, np.float64)
    same = np.all(np.abs(r0 - r1) < 1e-12, axis=(1, 2))
    out = np.broadcast_to(r0, (len(ts),) + r0.shape).copy()  # a joint that does not move keeps its rotation
    moving = np.flatnonzero(~same)  # (most of a body's bones: fingers, face) and only the others are slerped
    if len(moving):
        out[:, moving] = _slerp(r0[moving], r1[moving], ts)
    out[ts <= 0.0] = r0
    out[ts >= 1.0] = r1
    return out if np.ndim(t) else out[0]


def _slerp(r0: np.ndarray, r1: np.ndarray, ts: np.ndarray) -> np.ndarray:
    """(T, J, 3, 3) quaternion slerp of (J, 3, 3) rotations at T fractions (each joint on its own)."""
    q0 = Rotation.from_matrix(r0).as_quat()
    q1 = Rotation.from_matrix(r1).as_quat()
    dot = np.sum(q0 * q1, axis=1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)  # shortest arc
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    theta = np.arccos(dot)
    small = theta < 1e-8
    s = np.where(small, 1.0, np.sin(theta))
    tt = np.clip(ts, 0.0, 1.0)[:, None]
    w0 = np.where(small, 1.0 - tt, np.sin((1.0 - tt) * theta) / s)
    w1 = np.where(small, tt, np.sin(tt * theta) / s)
    q = w0[..., None] * q0 + w1[..., None] * q1
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(len(ts), len(q0), 3, 3)


def sample_angles(rng: np.random.Generator, *, spread: float = 0.5) -> Pose:
    """A random pose: every angle uniform in ``spread`` times :data:`SAMPLE_RANGE` about zero (no collision check)."""
    if not 0.0 <= spread <= 1.0:
        raise BodyError(f"spread must be in [0, 1], got {spread}")
    joints = {}
    for j in JOINTS:
        a = []
        for lo, hi in SAMPLE_RANGE[j]:
            a.append(float(rng.uniform(lo * spread, hi * spread)) if hi > lo else 0.0)
        joints[j] = tuple(a)
    return Pose(joints, "sampled")
