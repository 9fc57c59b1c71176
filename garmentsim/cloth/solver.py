"""The cloth solver: small-step XPBD with graph-colored Gauss-Seidel, body collision with friction, and cloth-cloth
repulsion. ``solver.step(state_in, state_out, body, dt)`` advances one frame in ``substeps`` substeps; on a CUDA
device the substep loop is captured in a CUDA graph and replayed."""

from __future__ import annotations

import numpy as np
import warp as wp

from . import kernels as K
from .model import ClothModel, ClothState


class BodyCollider:
    """The body as a moving collision object: one ``wp.Mesh`` per collision group (the body-part filter) over one
    shared, refittable points array.

    Attributes:
        points: (Vb,) vec3 body positions the meshes are built on [m].
        meshes: per group ``wp.Mesh`` (triangles of the parts that group may touch).
        mesh_ids: (G,) uint64 mesh ids for kernels.
        disp: (Vb,) vec3 body displacement per substep [m] (for friction).
        full: ``wp.Mesh`` of the whole (closed) body, for reports.
    """

    def __init__(self, body, group_names: list[tuple[str, ...]], device, vertices: np.ndarray | None = None):
        self.body = body
        self.device = wp.get_device(device)
        v = body.rest_vertices if vertices is None else vertices
        self.points = wp.array(np.asarray(v, np.float32), dtype=wp.vec3, device=self.device)
        self.disp = wp.zeros_like(self.points)
        self._next = wp.zeros_like(self.points)
        faces = body.faces
        self.meshes = []
        for excluded in group_names:
            keep = np.ones(len(faces), bool)
            if excluded:
                bad = body.part_mask(*excluded)
                keep = ~bad[faces].any(axis=1)
            idx = wp.array(faces[keep].astype(np.int32).ravel(), dtype=wp.int32, device=self.device)
            self.meshes.append(wp.Mesh(points=self.points, indices=idx))
        self.full = self.meshes[0] if not group_names[0] else wp.Mesh(
            points=self.points, indices=wp.array(faces.astype(np.int32).ravel(), dtype=wp.int32, device=self.device))
        self.mesh_ids = wp.array([m.id for m in self.meshes], dtype=wp.uint64, device=self.device)

    def move_to(self, vertices, substeps: int = 1) -> None:
        """Move the body to new positions ((Vb, 3) numpy or a vec3 Warp array) and refit; ``disp`` becomes the
        per-substep displacement."""
        if isinstance(vertices, wp.array):
            wp.copy(self._next, vertices)
        else:
            self._next.assign(np.asarray(vertices, np.float32))
        wp.launch(K.sub_points, dim=len(self.points), inputs=[self._next, self.points, 1.0 / max(substeps, 1)],
                  outputs=[self.disp], device=self.device)
        wp.copy(self.points, self._next)
        for m in self.meshes:
            m.refit()
        if self.full not in self.meshes:
            self.full.refit()

    def hold_still(self) -> None:
        self.disp.zero_()


class ClothSolver:
    """Small-step XPBD (Macklin et al. 2019) for a :class:`ClothModel`.

    Args:
        model: The garment.
        substeps: Substeps per :meth:`step`.
        iterations: Constraint sweeps per substep.
        gravity: (3,) [m/s^2].
        self_collision: Enable cloth-cloth repulsion.
        self_collision_every: Run it every k-th substep.
        max_speed: Velocity clamp [m/s] (safety against blow-ups).
        use_graph: Capture the substep loop in a CUDA graph on CUDA devices.
    """

    def __init__(self, model: ClothModel, *, substeps: int = 20, iterations: int = 1, gravity=(0.0, 0.0, -9.81),
                 self_collision: bool = True, self_collision_every: int = 4, max_speed: float = 5.0,
                 use_graph: bool = True):
        self.model = model
        self.substeps = int(substeps)
        self.iterations = int(iterations)
        self.gravity_full = wp.vec3(*gravity)
        self.gravity = self.gravity_full
        self.self_collision = bool(self_collision)
        self.self_collision_every = max(int(self_collision_every), 1)
        self.max_speed = float(max_speed)
        self.body_query_dist = 0.02  # m: contacts are searched this far from each particle
        self.friction = model.material.friction
        self.bvh_margin = 0.01  # m: cloth motion within one frame that the once-per-frame BVH refit tolerates
        dev = model.device
        self.device = dev
        n = model.particle_count
        self.x = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.y = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.q_prev = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.qd = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.lam = wp.zeros(model.con_i.shape[0], dtype=wp.float32, device=dev)
        self._cloth_indices = wp.array(model.faces.astype(np.int32).ravel(), dtype=wp.int32, device=dev)
        self._graphs: dict = {}
        self.cloth_mesh = None
        self.cloth_mesh_id = None
        self.rebuild_cloth_bvh()
        self.hold = False
        self.weld = False
        self.hold_heights = wp.zeros(max(model.attachment.shape[0], 1), dtype=wp.float32, device=dev)
        self.use_graph = use_graph and dev.is_cuda

    # ------------------------------------------------------------------ controls
    def rebuild_cloth_bvh(self) -> None:
        """Build the cloth BVH anew on the current positions. On CUDA this replaces the refit (Warp's CUDA refit
        costs ~20 ms for a 10K-vertex garment, an LBVH build far less); kernels read the mesh id from a device array,
        so captured graphs stay valid."""
        self.cloth_mesh = wp.Mesh(points=self.x, indices=self._cloth_indices,
                                  bvh_constructor="lbvh" if self.device.is_cuda else None)
        if self.cloth_mesh_id is None:
            self.cloth_mesh_id = wp.array([self.cloth_mesh.id], dtype=wp.uint64, device=self.device)
        else:
            self.cloth_mesh_id.assign(np.array([self.cloth_mesh.id], dtype=np.uint64))

    def set_seam_rest(self, rest: np.ndarray) -> None:
        """Set the seam constraints' rest lengths (S,) [m] (shrinking them closes the seams gradually)."""
        m = self.model
        full = m.con_rest.numpy()
        full[m.seam_con] = rest
        m.con_rest.assign(full)

    def set_gravity(self, scale: float) -> None:
        """Scale gravity (0 while the seams close, so panels do not fall through the limbs they wrap)."""
        self.gravity = self.gravity_full * float(scale)

    def weld_seams(self, on: bool = True) -> None:
        """Once the seams have closed, weld them: seam groups move as one (their gap stays exactly 0)."""
        self.weld = bool(on) and self.model.weld_members.shape[0] > 0

    def hold_attachments(self, heights: np.ndarray | None) -> None:
        """Hold the attachment vertices at ``heights`` (A,) [m] (z), or release them with None."""
        if heights is None or self.model.attachment.shape[0] == 0:
            self.hold = False
            return
        self.hold_heights.assign(np.asarray(heights, np.float32))
        self.hold = True

    # ------------------------------------------------------------------ stepping
    def step(self, state_in: ClothState, state_out: ClothState, body: BodyCollider, dt: float) -> None:
        """Advance one frame of ``dt`` seconds from ``state_in`` into ``state_out`` (they may be the same)."""
        wp.copy(self.x, state_in.particle_q)
        wp.copy(self.qd, state_in.particle_qd)
        if self.self_collision:  # once per frame, outside the graph; queries pad their box by bvh_margin
            if self.device.is_cuda:
                self.rebuild_cloth_bvh()
            else:
                self.cloth_mesh.refit()
        key = (self.hold, self.weld, self.friction, tuple(self.gravity), float(dt), id(body))
        if self.use_graph:
            graph = self._graphs.get(key)
            if graph is None:
                with wp.ScopedCapture(device=self.device) as cap:
                    self._substeps(body, dt)
                graph = self._graphs[key] = cap.graph
            wp.capture_launch(graph)
        else:
            self._substeps(body, dt)
        wp.copy(state_out.particle_q, self.x)
        wp.copy(state_out.particle_qd, self.qd)

    def _substeps(self, body: BodyCollider, dt: float) -> None:
        m = self.model
        mat = m.material
        h = dt / self.substeps
        n = m.particle_count
        dev = self.device
        offs = m.color_offsets
        for s in range(self.substeps):
            wp.launch(K.integrate_particles, dim=n,
                      inputs=[self.x, self.qd, m.particle_inv_mass, self.gravity, mat.damping, h],
                      outputs=[self.q_prev, self.x], device=dev)
            self.lam.zero_()
            for _ in range(self.iterations):
                for c in range(len(offs) - 1):
                    wp.launch(K.solve_distance_constraints, dim=offs[c + 1] - offs[c],
                              inputs=[self.x, m.particle_inv_mass, m.con_i, m.con_j, m.con_rest, m.con_compliance,
                                      self.lam, offs[c], h], device=dev)
            if self.weld:
                wp.launch(K.weld_seams, dim=n, inputs=[self.x, m.weld_group, m.weld_offsets, m.weld_members],
                          outputs=[self.y], device=dev)
                wp.copy(self.x, self.y)
            if self.hold:
                wp.launch(K.hold_height, dim=m.attachment.shape[0], inputs=[self.x, m.attachment, self.hold_heights],
                          device=dev)
            if self.self_collision and s % self.self_collision_every == 0:
                wp.launch(K.collide_cloth, dim=n,
                          inputs=[self.x, m.particle_inv_mass, self.cloth_mesh_id, m.tri_indices, m.excl_offsets,
                                  m.excl_faces, mat.thickness, self.bvh_margin], outputs=[self.y], device=dev)
            else:
                wp.copy(self.y, self.x)
            wp.launch(K.collide_body, dim=n,
                      inputs=[self.y, self.q_prev, m.particle_inv_mass, m.vertex_group, body.mesh_ids, body.disp,
                              mat.thickness, self.friction, self.body_query_dist], outputs=[self.x], device=dev)
            if self.weld:
                wp.launch(K.weld_seams, dim=n, inputs=[self.x, m.weld_group, m.weld_offsets, m.weld_members],
                          outputs=[self.y], device=dev)
                wp.copy(self.x, self.y)
            wp.launch(K.update_velocities, dim=n, inputs=[self.x, self.q_prev, h, self.max_speed],
                      outputs=[self.qd], device=dev)
