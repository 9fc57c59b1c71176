"""Per-frame skinning on a Warp device: the body's arrays uploaded once, one kernel launch per pose."""

from __future__ import annotations

import numpy as np
import warp as wp

from .kernels import skin_vertices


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
