"""The posable body: anny (default), SMPL-format model files and static meshes.

Skinning convention (shared by every source): each bone ``j`` has a reference head position ``q_j`` (in the rest
pose) and a *bind* transform ``B_j`` taking the skinning rest space to the rest pose (identity for SMPL; for anny, its
reference pose relative to its rest mesh). A pose gives every bone a rotation ``D_j`` in world-aligned axes about its
head; forward kinematics is ``T'_j = T'_parent @ Rot(q_j, D_j)``, the skinning transform ``T_j = T'_j @ B_j``, and
``v = sum_k w_k T_{b_k} @ skin_rest``. With every ``D_j = I`` this gives :attr:`Body.rest_vertices`. For anny this is
exactly anny's own ``local-ref`` pose parameterization; for SMPL it is SMPL's kinematic chain.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from patterns.progress import announce

from ..errors import BodyError
from .pose import FLEX_SIGN, JOINTS, LIMITS, Pose, as_pose, axis_angle_matrix, sample_angles, side_sign, slerp_rotations

PART_NAMES = ("head", "torso", "upperarm.L", "upperarm.R", "forearm.L", "forearm.R", "hand.L", "hand.R",
              "thigh.L", "thigh.R", "shin.L", "shin.R", "foot.L", "foot.R")
LIMB_PARTS = tuple(p for p in PART_NAMES if p not in ("head", "torso"))
FORWARD = np.array([0.0, -1.0, 0.0])  # the body faces -y
DEFAULT_PHENOTYPE = {"gender": 1.0}
#: GarmentCode / SMPL (y-up, facing +z) -> deepiron (z-up, facing -y)
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def _anny_part(label: str) -> str:
    side = label[-2:] if label[-2:] in (".L", ".R") else ""
    base = label[:-2] if side else label
    if base.startswith(("neck", "head", "eye", "jaw", "tongue", "special", "levator", "oris", "temporalis")):
        return "head"
    if base.startswith("upperarm"):
        return "upperarm" + side
    if base.startswith("lowerarm"):
        return "forearm" + side
    if base.startswith(("wrist", "finger", "metacarpal", "thumb")):
        return "hand" + side
    if base.startswith("upperleg"):
        return "thigh" + side
    if base.startswith("lowerleg"):
        return "shin" + side
    if base.startswith(("foot", "toe")):
        return "foot" + side
    return "torso"


ANNY_JOINTS = {
    "spine": (("spine04", "spine03", "spine02"), "spine04", "neck01"),
    "neck": (("neck01", "neck02"), "neck01", "head"),
    "shoulder.L": (("upperarm01.L",), "upperarm01.L", "lowerarm01.L"),
    "shoulder.R": (("upperarm01.R",), "upperarm01.R", "lowerarm01.R"),
    "elbow.L": (("lowerarm01.L",), "lowerarm01.L", "wrist.L"),
    "elbow.R": (("lowerarm01.R",), "lowerarm01.R", "wrist.R"),
    "hip.L": (("upperleg01.L",), "upperleg01.L", "lowerleg01.L"),
    "hip.R": (("upperleg01.R",), "upperleg01.R", "lowerleg01.R"),
    "knee.L": (("lowerleg01.L",), "lowerleg01.L", "foot.L"),
    "knee.R": (("lowerleg01.R",), "lowerleg01.R", "foot.R"),
    "ankle.L": (("foot.L",), "lowerleg01.L", "foot.L"),
    "ankle.R": (("foot.R",), "lowerleg01.R", "foot.R"),
}
SMPL_JOINT_NAMES = ("pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
                    "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
                    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
                    "left_hand", "right_hand")
SMPL_PARTS = ("torso", "thigh.L", "thigh.R", "torso", "shin.L", "shin.R", "torso", "foot.L", "foot.R", "torso",
              "foot.L", "foot.R", "head", "torso", "torso", "head", "upperarm.L", "upperarm.R", "forearm.L",
              "forearm.R", "hand.L", "hand.R", "hand.L", "hand.R")
SMPL_JOINTS = {
    "spine": (("spine1", "spine2", "spine3"), "spine1", "neck"),
    "neck": (("neck",), "neck", "head"),
    "shoulder.L": (("left_shoulder",), "left_shoulder", "left_elbow"),
    "shoulder.R": (("right_shoulder",), "right_shoulder", "right_elbow"),
    "elbow.L": (("left_elbow",), "left_elbow", "left_wrist"),
    "elbow.R": (("right_elbow",), "right_elbow", "right_wrist"),
    "hip.L": (("left_hip",), "left_hip", "left_knee"),
    "hip.R": (("right_hip",), "right_hip", "right_knee"),
    "knee.L": (("left_knee",), "left_knee", "left_ankle"),
    "knee.R": (("right_knee",), "right_knee", "right_ankle"),
    "ankle.L": (("left_ankle",), "left_knee", "left_ankle"),
    "ankle.R": (("right_ankle",), "right_knee", "right_ankle"),
}


@dataclass(frozen=True)
class JointSpec:
    """How a posable joint drives the rig: the bones it rotates (the angles are split evenly over them) and its
    anatomical axes ``(flex, abduct, twist)`` as (3,) unit vectors in the rest pose."""

    bones: tuple[int, ...]
    flex_axis: np.ndarray
    abduct_axis: np.ndarray
    twist_axis: np.ndarray


def _joint_specs(names: list[str], heads: np.ndarray, table: dict) -> dict[str, JointSpec]:
    specs = {}
    for joint, (bones, a, b) in table.items():
        t = heads[names.index(b)] - heads[names.index(a)]
        t /= np.linalg.norm(t)
        f = np.cross(t, FORWARD)
        if np.linalg.norm(f) < 1e-3:
            raise BodyError(f"joint '{joint}': limb axis is parallel to the facing direction")
        f /= np.linalg.norm(f)
        s = side_sign(joint)
        specs[joint] = JointSpec(tuple(names.index(x) for x in bones), f, s * np.cross(f, t), s * t)
    return specs


@dataclass(eq=False)
class Body:
    """A body mesh that can be posed by linear blend skinning, or a static mesh (``posable`` false).

    Attributes:
        name: Where it came from (``anny``, ``smpl:<file>``, ``mesh:<file>``).
        skin_rest: (V, 3) float64 skinning rest positions [m].
        faces: (F, 3) int64 triangles, outward oriented.
        joint_names: (J,) bone names.
        parents: (J,) int64 parent bone index, -1 for the root.
        joint_positions: (J, 3) float64 bone head positions in the rest pose [m].
        bind: (J, 4, 4) float64 bind transforms, skinning rest space -> rest pose.
        bone_index: (V, K) int32 influencing bones per vertex.
        bone_weight: (V, K) float32 skinning weights (rows sum to 1).
        parts: (V,) int8 body-part index into :data:`PART_NAMES` per vertex.
        joints: posable joint name -> :class:`JointSpec`.
        correctives: optional (V*3, P) pose-corrective blend shapes (SMPL ``posedirs``) [m].
        metadata: Free-form description (phenotype, source file, units).
        rest_vertices: (V, 3) float64 rest-pose (A-pose) positions [m], z-up, facing -y.
    """

    name: str
    skin_rest: np.ndarray
    faces: np.ndarray
    joint_names: list[str] = field(default_factory=list)
    parents: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    joint_positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    bind: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    bone_index: np.ndarray = field(default_factory=lambda: np.zeros((0, 1), np.int32))
    bone_weight: np.ndarray = field(default_factory=lambda: np.zeros((0, 1), np.float32))
    parts: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))
    joints: dict[str, JointSpec] = field(default_factory=dict)
    correctives: np.ndarray | None = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        self.skin_rest = np.asarray(self.skin_rest, np.float64)
        self.faces = np.asarray(self.faces, np.int64)
        if len(self.parts) == 0:
            self.parts = np.full(len(self.skin_rest), PART_NAMES.index("torso"), np.int8)
        self._skinners: dict[str, object] = {}
        self._levels = _depth_levels(np.asarray(self.parents, np.int64)) if len(self.joint_names) else []
        self.rest_vertices = self.skin_rest.copy() if not self.posable else self._skin_np(self.bind)

    # ------------------------------------------------------------------ construction
    @classmethod
    def default(cls) -> Body:
        """The default body: anny, female (gender 1.0), every other phenotype value at anny's default."""
        return cls.from_anny()

    @classmethod
    def from_anny(cls, phenotype: dict[str, float] | None = None, *, cache: bool = True) -> Body:
        """An anny body. ``phenotype`` keys are anny's (gender, age, muscle, weight, height, proportions) in [0, 1];
        unnamed keys keep anny's defaults, and ``gender`` defaults to 1.0 (female).

        The extracted arrays are cached on disk (``$DEEPIRON_CACHE`` or ``~/.cache/deepiron``), so only the first call
        pays for building the anny model.
        """
        pheno = dict(DEFAULT_PHENOTYPE)
        pheno.update(phenotype or {})
        for k, v in pheno.items():
            if k not in ("gender", "age", "muscle", "weight", "height", "proportions"):
                raise BodyError(f"unknown anny phenotype key '{k}' (gender, age, muscle, weight, height, proportions)")
            if not 0.0 <= float(v) <= 1.0:
                raise BodyError(f"anny phenotype '{k}' must be in [0, 1], got {v}")
        return _anny_body(tuple(sorted((k, float(v)) for k, v in pheno.items())), cache)

    @classmethod
    def from_smpl(cls, path: str | os.PathLike, betas=None) -> Body:
        """A body from a user's SMPL-format model file (``.npz``, or ``.pkl`` possibly holding chumpy arrays).

        Keys read: ``v_template (V,3)``, ``f (F,3)``, ``shapedirs (V,3,S)``, ``posedirs (V,3,P)``,
        ``J_regressor (J,V)`` (dense or scipy sparse), ``weights (V,J)``, ``kintree_table (2,J)``. SMPL's y-up meters
        are turned into z-up. Poses take deepiron :class:`Pose` objects, or SMPL axis-angles (J, 3) via
        :meth:`pose_axis_angle`.
        """
        return _smpl_body(Path(path), betas)

    @classmethod
    def from_mesh(cls, path: str | os.PathLike, *, up: str = "z", units: str = "m",
                  require_watertight: bool = False, check_height: bool = True) -> Body:
        """A static body from any OBJ/PLY/STL/GLB mesh (a scan, say). It cannot be posed; garments drape on it.

        Args:
            path: Mesh file.
            up: The file's up axis, ``"y"`` or ``"z"``; a y-up mesh is assumed to face +z.
            units: ``"m"``, ``"cm"`` or ``"mm"``.
            require_watertight: Raise instead of warning when the mesh is not watertight (collisions need an inside).
            check_height: Refuse a mesh that is not 0.5-2.5 m tall after conversion (:data:`BODY_HEIGHT`; the
                message names the units it would fit in): the usual sign of wrong ``units`` or ``up``. Off for
                collision objects that are not people (a sphere to drape a test cloth on).
        """
        return _mesh_body(Path(path), up, units, require_watertight, check_height)

    # ------------------------------------------------------------------ queries
    @property
    def posable(self) -> bool:
        return len(self.joint_names) > 0

    @property
    def n_vertices(self) -> int:
        return len(self.skin_rest)

    def part_mask(self, *names: str) -> np.ndarray:
        """(V,) bool: vertices of the named parts (``"arm.L"`` = upper arm + forearm + hand, ``"leg.L"`` likewise)."""
        ids = []
        for n in names:
            expand = {"arm": ("upperarm", "forearm", "hand"), "leg": ("thigh", "shin", "foot")}
            base, _, side = n.partition(".")
            if base in expand:
                ids += [PART_NAMES.index(f"{b}.{side}") for b in expand[base]]
            elif n in PART_NAMES:
                ids.append(PART_NAMES.index(n))
            else:
                raise BodyError(f"unknown body part '{n}' (parts: {', '.join(PART_NAMES)}, arm.L/R, leg.L/R)")
        return np.isin(self.parts, ids)

    # ------------------------------------------------------------------ posing
    def joint_rotations(self, pose: Pose | str | dict | None) -> np.ndarray:
        """(J, 3, 3) per-bone rotations in world-aligned axes for a pose (angles clamped to the limits, with a
        warning)."""
        pose = as_pose(pose).clamped()
        rots = np.tile(np.eye(3), (len(self.joint_names), 1, 1))
        if not self.posable:
            if pose.joints and any(np.any(pose.angles(j) != 0) for j in pose.joints):
                raise BodyError(f"body '{self.name}' is a static mesh and cannot be posed")
            return rots
        for j, spec in self.joints.items():
            flex, abd, tw = pose.angles(j)
            if flex == abd == tw == 0:
                continue
            n = len(spec.bones)
            r = (axis_angle_matrix(spec.twist_axis, tw / n) @ axis_angle_matrix(spec.abduct_axis, abd / n)
                 @ axis_angle_matrix(spec.flex_axis, FLEX_SIGN.get(j, 1.0) * flex / n))
            for b in spec.bones:
                rots[b] = r @ rots[b]
        return rots

    def bone_transforms(self, rotations: np.ndarray) -> np.ndarray:
        """(..., J, 4, 4) skinning transforms from (..., J, 3, 3) world-aligned bone rotations (forward kinematics;
        leading dimensions, e.g. the frames of a transition, are batched)."""
        rotations = np.asarray(rotations, np.float64)
        lead = rotations.shape[:-3]
        J = len(self.joint_names)
        local = np.broadcast_to(np.eye(4), lead + (J, 4, 4)).copy()
        local[..., :3, :3] = rotations
        local[..., :3, 3] = self.joint_positions - np.einsum("...jab,jb->...ja", rotations, self.joint_positions)
        world = np.empty_like(local)
        for level in self._levels:  # one batched product per depth of the skeleton
            p = self.parents[level]
            if p[0] < 0:
                world[..., level, :, :] = local[..., level, :, :]
            else:
                world[..., level, :, :] = world[..., p, :, :] @ local[..., level, :, :]
        return world @ self.bind

    def transforms(self, pose: Pose | str | dict | None) -> np.ndarray:
        """(J, 4, 4) skinning transforms of a pose."""
        return self.bone_transforms(self.joint_rotations(pose))

    def transforms_between(self, pose_a, pose_b, t: float) -> np.ndarray:
        """(J, 4, 4) skinning transforms at fraction ``t`` of the way from ``pose_a`` to ``pose_b`` (per-bone slerp)."""
        return self.bone_transforms(slerp_rotations(self.joint_rotations(pose_a), self.joint_rotations(pose_b), t))

    def pose(self, p: Pose | str | dict | None = None, *, device: str = "cpu") -> np.ndarray:
        """(V, 3) float64 posed vertices [m] (Warp skinning kernel on ``device``)."""
        if not self.posable:
            self.joint_rotations(p)  # raises for a non-rest pose
            return self.rest_vertices.copy()
        return self.skinner(device).skin(self.transforms(p), rotations=self.joint_rotations(p)).numpy().astype(
            np.float64)

    def pose_between(self, pose_a, pose_b, t: float, *, device: str = "cpu") -> np.ndarray:
        """(V, 3) vertices at fraction ``t`` between two poses."""
        if not self.posable:
            return self.rest_vertices.copy()
        rots = slerp_rotations(self.joint_rotations(pose_a), self.joint_rotations(pose_b), t)
        return self.skinner(device).skin(self.bone_transforms(rots), rotations=rots).numpy().astype(np.float64)

    def pose_axis_angle(self, axis_angle: np.ndarray, *, frame: str = "native", device: str = "cpu") -> np.ndarray:
        """(V, 3) vertices for raw per-bone axis-angle rotations (J, 3) [rad], as SMPL's ``pose`` vector.

        Args:
            axis_angle: (J, 3) rotation vectors, in the model file's own axes (``frame="native"``, y-up for SMPL) or
                in deepiron's z-up axes (``frame="z-up"``).
        """
        from scipy.spatial.transform import Rotation

        aa = np.asarray(axis_angle, float)
        if aa.shape != (len(self.joint_names), 3):
            raise BodyError(f"axis-angle pose must have shape ({len(self.joint_names)}, 3), got {aa.shape}")
        rots = Rotation.from_rotvec(aa).as_matrix()
        if frame == "native" and self.metadata.get("up") == "y":
            rots = Y_UP_TO_Z_UP @ rots @ Y_UP_TO_Z_UP.T
        return self.skinner(device).skin(self.bone_transforms(rots), rotations=rots).numpy().astype(np.float64)

    def anny_pose_parameters(self, pose) -> dict:
        """The pose as anny's own ``pose_parameters`` (``local-ref`` deltas, torch (1, 4, 4) per posed bone), to
        check our skinning against ``anny.Anny()`` or to hand a pose to anny."""
        import torch

        rots = self.joint_rotations(pose)
        deltas = {}
        for j, name in enumerate(self.joint_names):
            if not np.allclose(rots[j], np.eye(3)):
                h = torch.eye(4, dtype=torch.float64)[None].clone()
                h[0, :3, :3] = torch.from_numpy(rots[j])
                deltas[name] = h
        return deltas

    def __getstate__(self) -> dict:
        """Pickled without its per-device skinners (Warp arrays), e.g. into a Ray task."""
        state = dict(self.__dict__)
        state["_skinners"] = {}
        return state

    def skinner(self, device: str = "cpu"):
        """A per-device :class:`Skinner` holding this body's arrays in Warp (cached)."""
        from .skinning import Skinner

        key = str(device)
        if key not in self._skinners:
            self._skinners[key] = Skinner(self, device)
        return self._skinners[key]

    def _skin_np(self, transforms: np.ndarray) -> np.ndarray:
        tv = np.einsum("vk,vkij->vij", self.bone_weight.astype(np.float64), transforms[self.bone_index])
        return np.einsum("vij,vj->vi", tv[:, :3, :3], self.skin_rest) + tv[:, :3, 3]

    def corrective_offsets(self, rotations: np.ndarray) -> np.ndarray | None:
        """(V, 3) pose-corrective offsets (SMPL ``posedirs``) for (J, 3, 3) rotations, or None."""
        if self.correctives is None:
            return None
        r = rotations
        if self.metadata.get("up") == "y":  # posedirs were learned on the file's own (y-up) rotations
            r = Y_UP_TO_Z_UP.T @ rotations @ Y_UP_TO_Z_UP
        feat = (r[1:] - np.eye(3)).reshape(-1)
        off = (self.correctives @ feat).reshape(-1, 3)
        return off @ Y_UP_TO_Z_UP.T if self.metadata.get("up") == "y" else off

    def to_warp_mesh(self, device: str = "cpu", vertices: np.ndarray | None = None):
        """A ``wp.Mesh`` of the rest pose (or ``vertices``). Refit it per frame with
        ``mesh.points.assign(new_vertices); mesh.refit()``."""
        import warp as wp

        v = self.rest_vertices if vertices is None else vertices
        points = wp.array(np.asarray(v, np.float32), dtype=wp.vec3, device=device)
        return wp.Mesh(points=points, indices=wp.array(self.faces.astype(np.int32).ravel(), dtype=wp.int32,
                                                        device=device))

    # ------------------------------------------------------------------ checks
    def interpenetration(self, vertices: np.ndarray, *, depth: float = 0.01) -> dict[str, int]:
        """Count limb vertices deeper than ``depth`` [m] inside another body part of a posed mesh.

        Checked pairs: each arm (hand, forearm, and the upper arm away from the shoulder) against the torso and head,
        and each leg against the other leg. Each vertex is first moved ``depth`` inwards along its normal, then its
        generalized winding number with respect to the other part's (open) surface is taken; above 0.5 it is inside.
        Only the moved vertices inside the other part's bounding box are evaluated: outside it a separating plane
        exists, so the surface subtends at most a half sphere and the winding number cannot exceed 0.5 (the counts
        are exactly those of evaluating every vertex).

        Returns:
            ``{"arm.L-torso": n, "arm.R-torso": n, "leg.L-leg.R": n, "leg.R-leg.L": n}`` vertex counts.
        """
        import igl
        import trimesh

        v = np.ascontiguousarray(vertices, np.float64)
        checks = self._interpenetration_checks
        normals = trimesh.Trimesh(v, self.faces, process=False).vertex_normals
        out = {}
        for key, qmask, faces, fverts in checks:
            if faces is None:
                out[key] = 0
                continue
            q = v[qmask] - depth * normals[qmask]
            fv = v[fverts]
            near = np.all((q >= fv.min(0)) & (q <= fv.max(0)), axis=1)
            if not near.any():
                out[key] = 0
                continue
            w = igl.fast_winding_number(v, faces, np.ascontiguousarray(q[near]))
            out[key] = int((w > 0.5).sum())
        return out

    @functools.cached_property
    def _interpenetration_checks(self) -> list[tuple]:
        """The pose-independent part of :meth:`interpenetration`, computed once per body: ``(key, (V,) query
        vertex mask, (F', 3) faces of the other part or None when there is nothing to check, (V',) their vertex
        indices)`` per check."""
        face_part = self.parts[self.faces]
        checks = []
        for side, other in (("L", "R"), ("R", "L")):
            for key, qmask, target in (
                    (f"arm.{side}-torso", self.part_mask(f"arm.{side}") & ~self._near_shoulder(side),
                     ("torso", "head")),
                    (f"leg.{side}-leg.{other}", self.part_mask(f"leg.{side}") & ~self.part_mask(f"thigh.{side}")
                     | self._lower_thigh(side), (f"thigh.{other}", f"shin.{other}", f"foot.{other}"))):
                fmask = np.isin(face_part, [PART_NAMES.index(t) for t in target]).all(1)
                ok = qmask.any() and fmask.any()
                faces = np.ascontiguousarray(self.faces[fmask]) if ok else None
                checks.append((key, qmask, faces, None if faces is None else np.unique(faces)))
        return checks

    def _near_shoulder(self, side: str, radius: float = 0.07) -> np.ndarray:
        spec = self.joints.get(f"shoulder.{side}")
        if spec is None:
            return np.zeros(self.n_vertices, bool)
        head = self.joint_positions[spec.bones[0]]
        return np.linalg.norm(self.rest_vertices - head, axis=1) < radius

    def _lower_thigh(self, side: str) -> np.ndarray:
        """Thigh vertices in the lower half of the thigh (the crotch is contact, not penetration)."""
        thigh = self.part_mask(f"thigh.{side}")
        if not thigh.any():
            return thigh
        z = self.rest_vertices[:, 2]
        mid = 0.5 * (z[thigh].min() + z[thigh].max())
        return thigh & (z < mid)

    def pose_is_clear(self, vertices: np.ndarray, *, tolerance: int = 5) -> bool:
        """True when no checked limb has more than ``tolerance`` vertices deep inside another part."""
        return all(c <= tolerance for c in self.interpenetration(vertices).values())


def _depth_levels(parents: np.ndarray) -> list[np.ndarray]:
    """Bone indices grouped by depth in the skeleton (the root alone first)."""
    depth = np.zeros(len(parents), np.int64)
    for j, p in enumerate(parents):
        if p >= j:
            raise BodyError(f"bone {j} comes before its parent {p}; parents must precede children")
        depth[j] = 0 if p < 0 else depth[p] + 1
    return [np.flatnonzero(depth == d) for d in range(depth.max() + 1)]


def sample_pose(rng: np.random.Generator, *, spread: float = 0.5, body: Body | None = None,
                max_tries: int = 50, tolerance: int = 5) -> Pose:
    """A seeded random pose within the joint limits whose skinned body has no limb deep in another part.

    Args:
        rng: ``np.random.default_rng(seed)``; the same seed gives the same pose.
        spread: 0 (rest) to 1 (the full natural range of :data:`pose.SAMPLE_RANGE`).
        body: The body checked for interpenetration (default: :meth:`Body.default`).
        max_tries: Resampling budget; a :class:`BodyError` is raised when no clear pose is found.
        tolerance: Vertices per limb allowed inside another part (contact, not penetration).
    """
    body = Body.default() if body is None else body
    for _ in range(max_tries):
        p = sample_angles(rng, spread=spread)
        if not body.posable or body.pose_is_clear(body.pose(p), tolerance=tolerance):
            return p
    raise BodyError(f"no interpenetration-free pose found in {max_tries} tries at spread {spread}")


# ---------------------------------------------------------------------------------------------- sources
def _cache_dir() -> Path:
    return Path(os.environ.get("DEEPIRON_CACHE", Path.home() / ".cache" / "deepiron"))


#: Folder of the shipped default body's arrays (``anny_<key>.npz``; ``tests/test_body.py`` rebuilds them from anny)
SHIPPED_DIR = Path(__file__).resolve().parent / "data"
#: How long a fresh anny build takes on a 2-core CPU
ANNY_BUILD_SECONDS = "a few seconds, or about 4 min the first time anny runs on a machine and fills its own cache"
#: The arrays of a body file
BODY_ARRAYS = ("skin_rest", "faces", "names", "parents", "heads", "bind", "bone_index", "bone_weight", "parts",
               "anny_version")


def anny_key(pheno: tuple) -> str:
    """The cache key of an anny body: its sorted phenotype items and the extraction's format version."""
    return hashlib.sha1(repr((pheno, 2)).encode()).hexdigest()[:12]


def _read_body_file(f: Path, version: str | None = None) -> dict | None:
    """The arrays of a body file, or None when it cannot be used: unreadable (truncated, corrupted: said on one
    line of stderr) or built by another anny release than ``version``."""
    try:
        with np.load(f, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        missing = set(BODY_ARRAYS) - set(data)
        if missing:
            raise ValueError(f"no {', '.join(sorted(missing))}")
    except Exception as e:  # noqa: BLE001 (OSError, ValueError, zipfile.BadZipFile, zlib.error, EOFError: damaged)
        announce(f"body file {f} cannot be read ({type(e).__name__}: {e}); building it again")
        return None
    return data if _version_ok(data, version) else None


def _version_ok(data: dict, version: str | None) -> bool:
    return version is None or str(data.get("anny_version", "")) == version


@functools.lru_cache(maxsize=4)
def _anny_body(pheno: tuple, cache: bool) -> Body:
    import importlib.metadata

    try:
        version = importlib.metadata.version("anny")
    except importlib.metadata.PackageNotFoundError:  # e.g. a GPU box fed with a cached body
        version = None
    key = anny_key(pheno)
    shipped = SHIPPED_DIR / f"anny_{key}.npz"
    data = None
    if cache and shipped.is_file():  # the default body ships with the package: no anny build
        data = _read_body_file(shipped, version)  # None for another anny release than the file's
    if data is None and cache:
        from patterns.io_utils import build_once

        data = build_once(_cache_dir() / f"anny_{key}.npz", lambda: _build_anny(pheno, version),
                          load=lambda f: _read_body_file(f, version),
                          save=lambda tmp, d: np.savez_compressed(tmp, **d))
    if data is None:
        data = _build_anny(pheno, version)
    version = str(data["anny_version"])
    names = [str(x) for x in data["names"]]
    return Body(name="anny", skin_rest=data["skin_rest"], faces=data["faces"], joint_names=names,
                parents=data["parents"], joint_positions=data["heads"], bind=data["bind"],
                bone_index=data["bone_index"], bone_weight=data["bone_weight"], parts=data["parts"],
                joints=_joint_specs(names, data["heads"], ANNY_JOINTS),
                metadata={"source": "anny", "anny_version": version, "phenotype": dict(pheno), "up": "z"})


def _build_anny(pheno: tuple, version: str | None) -> dict:
    if version is None:
        raise BodyError("the anny package is not installed and no cached anny body was found in "
                        f"{_cache_dir()} (pip install anny)")
    announce(f"building the anny body {dict(pheno)} (once per body and machine: {ANNY_BUILD_SECONDS})")
    data = _extract_anny(dict(pheno))
    data["anny_version"] = np.array(version)
    return data


def _extract_anny(pheno: dict) -> dict:
    import anny
    import torch

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = anny.Anny()
    with torch.no_grad():
        out = m(phenotype_kwargs=pheno)
    P = out["rest_bone_poses"][0].double().numpy()
    Q = out["bone_poses"][0].double().numpy()
    names = list(m.bone_labels)
    idx = m.vertex_bone_indices.numpy().astype(np.int32)
    w = m.vertex_bone_weights.double().numpy()
    part_of_bone = np.array([PART_NAMES.index(_anny_part(n)) for n in names])
    pw = np.zeros((len(w), len(PART_NAMES)))
    np.add.at(pw, (np.repeat(np.arange(len(w)), idx.shape[1]), part_of_bone[idx].ravel()), w.ravel())
    return dict(
        skin_rest=out["rest_vertices"][0].double().numpy(),
        faces=m.get_triangular_faces().numpy().astype(np.int64),
        names=np.array(names),
        parents=np.array([int(p) for p in m.bone_parents], np.int64),
        heads=Q[:, :3, 3].copy(),
        bind=Q @ np.linalg.inv(P),
        bone_index=idx,
        bone_weight=(w / w.sum(1, keepdims=True)).astype(np.float32),
        parts=pw.argmax(1).astype(np.int8),
    )


class _ChumpyStandIn:
    """Stands in for chumpy classes when unpickling SMPL ``.pkl`` files: keeps the array found in its state."""

    def __init__(self, *args, **kwargs):
        self._state = None

    def __setstate__(self, state):
        self._state = state

    def array(self):
        st = self._state
        if isinstance(st, dict):
            for k in ("x", "a", "r"):
                if k in st and isinstance(st[k], np.ndarray):
                    return st[k]
            for v in st.values():
                if isinstance(v, np.ndarray):
                    return v
        if isinstance(st, np.ndarray):
            return st
        raise BodyError("chumpy object without an array")


class _Unpickler(pickle.Unpickler):
    def find_class(self, module, name):
        if module.startswith("chumpy"):
            return _ChumpyStandIn
        return super().find_class(module, name)


def _to_array(x, key, path):
    if isinstance(x, _ChumpyStandIn):
        x = x.array()
    if hasattr(x, "toarray"):  # scipy sparse
        x = x.toarray()
    try:
        return np.asarray(x)
    except Exception:  # noqa: BLE001
        raise BodyError(f"file {path}: key '{key}' is not an array") from None


def _load_smpl_dict(path: Path) -> dict:
    if not path.is_file():
        raise BodyError(f"file {path}: no such SMPL model file")
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=True) as z:
                raw = {k: z[k] for k in z.files}
            raw = {k: (v.item() if v.dtype == object and v.shape == () else v) for k, v in raw.items()}
        elif path.suffix == ".pkl":
            with open(path, "rb") as fh:
                raw = _Unpickler(fh, encoding="latin1").load()
        else:
            raise BodyError(f"file {path}: SMPL model must be .npz or .pkl")
    except BodyError:
        raise
    except Exception as e:  # noqa: BLE001
        raise BodyError(f"file {path}: cannot read SMPL model: {e}") from None
    if not isinstance(raw, dict):
        raise BodyError(f"file {path}: SMPL model must hold a dict of arrays")
    return raw


def _smpl_body(path: Path, betas) -> Body:
    raw = _load_smpl_dict(path)
    need = ("v_template", "f", "shapedirs", "J_regressor", "weights", "kintree_table")
    for k in need:
        if k not in raw:
            raise BodyError(f"file {path}: missing SMPL key '{k}'")
    a = {k: _to_array(raw[k], k, path) for k in (*need, "posedirs") if k in raw}
    v = a["v_template"].astype(np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise BodyError(f"file {path}: key 'v_template' must be (V, 3), got {v.shape}")
    nv = len(v)
    f = a["f"].astype(np.int64)
    if f.ndim != 2 or f.shape[1] != 3 or f.min() < 0 or f.max() >= nv:
        raise BodyError(f"file {path}: key 'f' must be (F, 3) vertex indices < {nv}, got {f.shape}")
    sd = a["shapedirs"].astype(np.float64)
    if sd.ndim != 3 or sd.shape[:2] != (nv, 3):
        raise BodyError(f"file {path}: key 'shapedirs' must be ({nv}, 3, S), got {sd.shape}")
    kt = a["kintree_table"].astype(np.int64)
    if kt.ndim != 2 or kt.shape[0] != 2:
        raise BodyError(f"file {path}: key 'kintree_table' must be (2, J), got {kt.shape}")
    nj = kt.shape[1]
    jr = a["J_regressor"].astype(np.float64)
    if jr.shape != (nj, nv):
        raise BodyError(f"file {path}: key 'J_regressor' must be ({nj}, {nv}), got {jr.shape}")
    w = a["weights"].astype(np.float64)
    if w.shape != (nv, nj):
        raise BodyError(f"file {path}: key 'weights' must be ({nv}, {nj}), got {w.shape}")
    pd = a.get("posedirs")
    if pd is not None:
        pd = pd.astype(np.float64)
        if pd.shape != (nv, 3, 9 * (nj - 1)):
            raise BodyError(f"file {path}: key 'posedirs' must be ({nv}, 3, {9 * (nj - 1)}), got {pd.shape}")
    b = np.zeros(sd.shape[2]) if betas is None else np.asarray(betas, float).ravel()
    if len(b) > sd.shape[2]:
        raise BodyError(f"file {path}: {len(b)} betas given but the model has {sd.shape[2]} shape components")
    b = np.pad(b, (0, sd.shape[2] - len(b)))
    v_shaped = v + sd @ b
    joints = jr @ v_shaped
    parents = kt[0].copy()
    parents[0] = -1
    if np.any(parents[1:] >= np.arange(1, nj)) or np.any(parents[1:] < 0):
        raise BodyError(f"file {path}: key 'kintree_table' must list parents before children")
    c = Y_UP_TO_Z_UP
    k = min(4, nj)
    order = np.argsort(-w, axis=1)[:, :k]
    ww = np.take_along_axis(w, order, 1)
    ww /= ww.sum(1, keepdims=True)
    names = list(SMPL_JOINT_NAMES) if nj == 24 else [f"joint{i}" for i in range(nj)]
    parts_j = np.array([PART_NAMES.index(p) for p in SMPL_PARTS]) if nj == 24 else np.ones(nj, int)
    corr = None
    if pd is not None:
        corr = pd.reshape(nv * 3, -1)
    heads = joints @ c.T
    body = Body(name=f"smpl:{path.name}", skin_rest=v_shaped @ c.T, faces=f, joint_names=names, parents=parents,
                joint_positions=heads, bind=np.tile(np.eye(4), (nj, 1, 1)), bone_index=order.astype(np.int32),
                bone_weight=ww.astype(np.float32), parts=parts_j[np.argmax(w, 1)].astype(np.int8),
                joints=_joint_specs(names, heads, SMPL_JOINTS) if nj == 24 else {}, correctives=corr,
                metadata={"source": str(path), "up": "y", "betas": b.tolist()})
    return body


BODY_HEIGHT = (0.5, 2.5)  # m: the heights a body mesh may have after unit and axis conversion


def _mesh_body(path: Path, up: str, units: str, require_watertight: bool, check_height: bool = True) -> Body:
    import trimesh

    scale = {"m": 1.0, "cm": 0.01, "mm": 0.001}
    if units not in scale:
        raise BodyError(f"units must be m, cm or mm, got '{units}'")
    if up not in ("y", "z"):
        raise BodyError(f"up must be 'y' or 'z', got '{up}'")
    if not path.is_file():
        raise BodyError(f"file {path}: no such mesh file")
    try:
        tm = trimesh.load(path, force="mesh", process=True)
    except Exception as e:  # noqa: BLE001
        raise BodyError(f"file {path}: unreadable mesh: {e}") from None
    if not isinstance(tm, trimesh.Trimesh) or len(tm.faces) == 0 or len(tm.vertices) == 0:
        raise BodyError(f"file {path}: mesh is empty")
    v = np.asarray(tm.vertices, float) * scale[units]
    if up == "y":
        v = v @ Y_UP_TO_Z_UP.T
    height = float(np.ptp(v[:, 2]))
    if check_height and not BODY_HEIGHT[0] <= height <= BODY_HEIGHT[1]:
        raw = height / scale[units]
        fits = [u for u in scale if BODY_HEIGHT[0] <= raw * scale[u] <= BODY_HEIGHT[1]]
        other = "z" if up == "y" else "y"
        ext = np.ptp(np.asarray(tm.vertices, float), axis=0) * scale[units]
        hint = (f"; the file is likely in {fits[0]} (units='{fits[0]}')" if fits else
                f"; its tallest extent is along another axis (up='{other}'?)"
                if BODY_HEIGHT[0] <= ext.max() <= BODY_HEIGHT[1] else "")
        raise BodyError(f"file {path}: the body is {height:.3g} m tall with units='{units}', up='{up}'; a body must be "
                        f"{BODY_HEIGHT[0]}-{BODY_HEIGHT[1]} m tall{hint}")
    if not tm.is_watertight:
        msg = f"file {path}: mesh is not watertight; body collision needs a closed surface"
        if require_watertight:
            raise BodyError(msg)
        warnings.warn(msg, stacklevel=3)
    return Body(name=f"mesh:{path.name}", skin_rest=v, faces=np.asarray(tm.faces, np.int64),
                metadata={"source": str(path), "up": up, "units": units, "watertight": bool(tm.is_watertight)})


__all__ = ["Body", "JOINTS", "LIMITS", "PART_NAMES", "Pose", "sample_pose"]
