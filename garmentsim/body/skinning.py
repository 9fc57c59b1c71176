"""Per-frame skinning on a Warp device: the body's arrays uploaded once, one kernel launch per pose."""

from __future__ import annotations

import numpy as np
import warp as wp

from ..kernel_cache import ensure_loaded
from . import kernels as _kernels
from .kernels import skin_vertices, skin_vertices_batched


class Skinner:
    """Skins a :class:`Body` on ``device``.

    Attributes:
        rest: (V,) vec3 skinning rest positions [m].
        bone_index: (V, K) int32.
        bone_weight: (V, K) float32.
        transforms: (J,) mat44 current bone transforms.
        vertices: (V,) vec3 output positions [m], overwritten by each :meth:`skin`.
    """

    def __init__(self, body, device: str = "cpu"):
        self.body = body
        self.device = wp.get_device(device)
        ensure_loaded(_kernels, self.device)  # says so first when the body kernels compile
        self._rest_np = body.skin_rest.astype(np.float32)
        self.rest = wp.array(self._rest_np, dtype=wp.vec3, device=self.device)
        self.bone_index = wp.array(body.bone_index.astype(np.int32), dtype=wp.int32, device=self.device)
        self.bone_weight = wp.array(body.bone_weight.astype(np.float32), dtype=wp.float32, device=self.device)
        self.transforms = wp.zeros(max(len(body.joint_names), 1), dtype=wp.mat44, device=self.device)
        self.vertices = wp.zeros(body.n_vertices, dtype=wp.vec3, device=self.device)

    def skin(self, transforms: np.ndarray, *, rotations: np.ndarray | None = None, out: wp.array | None = None):
        """Pose the body with (J, 4, 4) bone transforms; returns the (V,) vec3 Warp array of positions.

        Args:
            transforms: Skinning transforms from :meth:`Body.bone_transforms`.
            rotations: The (J, 3, 3) rotations they came from; needed only for bodies with pose correctives (SMPL).
            out: Optional output array (default: :attr:`vertices`).
        """
        out = self.vertices if out is None else out
        self.transforms.assign(np.ascontiguousarray(transforms, dtype=np.float32))
        if self.body.correctives is not None and rotations is not None:
            self.rest.assign(self._rest_np + self.body.corrective_offsets(rotations).astype(np.float32))
        wp.launch(skin_vertices, dim=self.body.n_vertices,
                  inputs=[self.rest, self.bone_index, self.bone_weight, self.transforms], outputs=[out],
                  device=self.device)
        return out


class BatchSkinner:
    """Skins one body in several poses at once, each sample stepping through its own sequence of bone transforms,
    uploaded to the device once: one launch per frame for all samples, no per-frame host-to-device copy of
    transforms (a batched drape's pose transition). Bodies with pose correctives (SMPL) are not supported (their
    rest shape changes per frame): skin those one at a time with :class:`Skinner`.

    Args:
        skinner: The body's :class:`Skinner` on the device (its rest, bone indices and weights).
        transforms: Per sample, (F_s, J, 4, 4) transforms of its frames (F_s may be 0: a sample that never moves).
        offsets: (S,) where each sample's vertices start in the output array.
    """

    def __init__(self, skinner: Skinner, transforms: list[np.ndarray], offsets):
        if skinner.body.correctives is not None:
            raise ValueError("BatchSkinner does not handle pose correctives; use Skinner per sample")
        self.skinner = skinner
        self.device = skinner.device
        n_joints = max(len(skinner.body.joint_names), 1)
        frames = max([len(t) for t in transforms] + [1])
        all_t = np.zeros((len(transforms), frames, n_joints, 4, 4), np.float32)
        for s, t in enumerate(transforms):
            if len(t):
                all_t[s, :len(t)] = np.asarray(t, np.float32)
        self.transforms = wp.array(all_t, dtype=wp.mat44, device=self.device)
        self.offsets = wp.array(np.asarray(offsets, np.int32), dtype=wp.int32, device=self.device)
        self.lengths = np.array([len(t) for t in transforms], np.int64)
        self.frame = wp.full(len(transforms), -1, dtype=wp.int32, device=self.device)

    def skin(self, frames: np.ndarray, out: wp.array) -> None:
        """Skin every sample ``s`` with ``frames[s] >= 0`` at that frame into ``out`` (the others untouched).

        Args:
            frames: (S,) int frame of each sample's sequence (-1: leave it).
            out: (sum V,) vec3 positions of every sample's body [m], sample s from its offset on.
        """
        frames = np.asarray(frames, np.int32)
        if (frames >= self.lengths).any():
            s = int(np.flatnonzero(frames >= self.lengths)[0])
            raise ValueError(f"sample {s}: frame {frames[s]} of a sequence of {self.lengths[s]}")
        self.frame.assign(frames)
        sk = self.skinner
        wp.launch(skin_vertices_batched, dim=(len(self.lengths), sk.body.n_vertices),
                  inputs=[sk.rest, sk.bone_index, sk.bone_weight, self.transforms, self.frame, self.offsets],
                  outputs=[out], device=self.device)
