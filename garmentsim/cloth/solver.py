"""The cloth solver: small-step XPBD (Gauss-Seidel or Jacobi sweeps), body contacts with friction, and cloth-cloth
repulsion. ``solver.step(state_in, state_out, body, dt)`` advances one frame in ``substeps`` substeps; each frame is
captured in a graph (CUDA or Warp CPU) and replayed."""

from __future__ import annotations

import numpy as np
import warp as wp

from ..errors import SimulationError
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


METHODS = ("gauss-seidel", "jacobi")


#: [m] the tightest body curvature a garment edge spans: an upper arm near the armpit
LIMB_RADIUS = 0.035


def body_offset(model: ClothModel) -> float:
    """How far [m] particles stay off the body: the material's thickness, or, if larger, 1.25 x the sagitta
    ``L^2 / (8 r)`` of the mesh's long edges (99th percentile ``L``) over a limb of radius :data:`LIMB_RADIUS`,
    up to 1.5 x the thickness. Collisions act on vertices, so an edge whose two ends rest at the offset from a limb
    bows through it when its sagitta is larger (a 3.4 cm edge: 4.1 mm); the report counts such edges as body
    crossings. Beyond 1.5 x (edges over ~4 cm) a larger offset would make the garment a size too small."""
    t = float(model.material.thickness)
    long_edge = float(np.percentile(model.edge_rest, 99)) if len(model.edge_rest) else 0.0
    return min(max(t, 1.25 * long_edge**2 / (8.0 * LIMB_RADIUS)), 1.5 * t)


class ClothSolver:
    """Small-step XPBD (Macklin et al. 2019) for a :class:`ClothModel`.

    Two constraint solvers share everything else:

    - ``"gauss-seidel"``: one launch per graph color (~18), each solving a color in place. It converges about twice
      as fast per sweep and is the cheaper sweep on the CPU, where a launch costs little.
    - ``"jacobi"``: two launches per sweep whatever the coloring (all constraints, then a per-particle gather), with
      Chebyshev acceleration. On a GPU, where each launch costs microseconds even inside a CUDA graph, it is the fast
      one; it runs twice the sweeps for the same quality.

    ``method="auto"`` picks Gauss-Seidel on the CPU and Jacobi on CUDA. Per frame (:meth:`step`): the nearest cloth
    triangles of each particle are found once, the closest body point every ``body_contact_every`` substeps; each
    substep runs integrate, the sweeps, one contact resolve and one finishing launch (weld, hold, velocities). The
    whole frame is one captured graph (CUDA, or Warp's CPU graphs); the run-time switches (gravity, seam scale,
    weld, hold, friction, damping) live in a device array, so one graph serves every phase.

    Args:
        model: The garment.
        method: ``"auto"``, ``"gauss-seidel"`` or ``"jacobi"``.
        substeps: Substeps per :meth:`step`.
        iterations: Constraint sweeps per substep (default: 4 Gauss-Seidel, 8 Jacobi).
        relaxation: Jacobi relaxation; a particle's gathered correction is scaled by ``relaxation / max(G_i, 1)``,
            where ``G_i`` is the share of its constraints' corrections it takes (see :meth:`_update_relaxation`).
        chebyshev_rho: Estimated spectral radius for the Chebyshev acceleration of the Jacobi sweeps (0: off).
        gravity: (3,) [m/s^2].
        self_collision: Enable cloth-cloth repulsion.
        contact_margin: Cloth motion within one frame that the once-per-frame contact search covers [m].
        max_candidates: Nearest cloth triangles kept per particle (at most ``kernels.MAX_CANDIDATES``).
        body_contact_every: Substeps between body-contact searches. Once per frame is not enough: in concave
            places (the armpit) the closest body point jumps between frames and the cloth settles into a 2-frame
            cycle; twice per frame it comes to rest.
        max_speed: Velocity clamp [m/s] (safety against blow-ups).
        use_graph: Capture each frame in a graph (CUDA or Warp CPU) and replay it.
        body_thickness: Distance [m] particles are kept from the body surface (default :func:`body_offset`: the
            material's thickness, or more on a mesh too coarse to follow the arms' curvature).
    """

    def __init__(self, model: ClothModel, *, method: str = "auto", substeps: int = 20, iterations: int | None = None,
                 relaxation: float = 1.5,
                 chebyshev_rho: float = 0.9, gravity=(0.0, 0.0, -9.81), self_collision: bool = True,
                 contact_margin: float = 0.006, max_candidates: int = 4, body_contact_every: int = 10,
                 max_speed: float = 5.0, use_graph: bool = True, body_thickness: float | None = None):
        self.model = model
        self.body_thickness = float(body_offset(model) if body_thickness is None else body_thickness)
        dev = model.device
        if method == "auto":
            method = "jacobi" if dev.is_cuda else "gauss-seidel"
        if method not in METHODS:
            raise SimulationError(f"unknown solver method '{method}' (choose from auto, {', '.join(METHODS)})")
        self.method = method
        self.substeps = int(substeps)
        self.iterations = int(iterations if iterations is not None else 8 if method == "jacobi" else 4)
        if self.substeps < 1 or self.iterations < 1:
            raise SimulationError(f"substeps and iterations must be at least 1 (got {self.substeps}, "
                                  f"{self.iterations})")
        if not 1 <= int(max_candidates) <= K.MAX_CANDIDATES:
            raise SimulationError(f"max_candidates must be 1..{K.MAX_CANDIDATES}, got {max_candidates}")
        self.gravity = wp.vec3(*gravity)
        self.self_collision = bool(self_collision)
        self.max_speed = float(max_speed)
        self.body_query_dist = 0.03  # m: each body-contact search (every body_contact_every substeps) looks this far
        self.contact_margin = float(contact_margin)
        self.body_contact_every = max(int(body_contact_every), 1)
        self.device = dev
        n = model.particle_count
        self.x = wp.zeros(n, dtype=wp.vec3, device=dev)
        #: (V,) int32 the seam group each particle welds with (-1: none); :meth:`weld_seams` can leave groups out
        self.weld_group = wp.clone(model.weld_group)
        self.y = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.z = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.w = wp.zeros(n, dtype=wp.vec3, device=dev)
        # Chebyshev weights per sweep (Wang 2015): 1, 2 / (2 - rho^2), 4 / (4 - rho^2 omega), ...; all 1 without it
        rho2 = float(chebyshev_rho) ** 2
        self._omega = [1.0]
        for it in range(1, self.iterations):
            prev = self._omega[-1]
            self._omega.append(1.0 if rho2 <= 0 else 2.0 / (2.0 - rho2) if it == 1 else 4.0 / (4.0 - rho2 * prev))
        self.q_prev = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.q_ref = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.qd = wp.zeros(n, dtype=wp.vec3, device=dev)
        n_con = model.con_i.shape[0]
        self.lam = wp.zeros(n_con, dtype=wp.float32, device=dev)
        self.corr = wp.zeros(n_con, dtype=wp.vec3, device=dev)
        self.relaxation = float(relaxation)
        self.relax = wp.zeros(n, dtype=wp.float32, device=dev)
        self._relax_h = None
        self.contact_point = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.contact_normal = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.contact_disp = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.candidates = wp.full((n, int(max_candidates)), -1, dtype=wp.int32, device=dev)
        self.counts = wp.zeros(2, dtype=wp.int32, device=dev)
        self._ctrl_np = np.zeros(K.CTRL_SIZE, np.float32)
        self._ctrl_np[[K.CTRL_GRAVITY, K.CTRL_SEAM, K.CTRL_FRICTION, K.CTRL_DAMPING]] = (
            1.0, 1.0, model.material.friction, model.material.damping)
        self.ctrl = wp.array(self._ctrl_np, dtype=wp.float32, device=dev)
        self._ctrl_dirty = False
        self._cloth_indices = wp.array(model.faces.astype(np.int32).ravel(), dtype=wp.int32, device=dev)
        self._graphs: dict = {}
        wp.copy(self.x, model.particle_q0)  # a BVH built on zeros would stay degenerate through every refit
        self.cloth_mesh = wp.Mesh(points=self.x, indices=self._cloth_indices)
        self.cloth_mesh_id = wp.array([self.cloth_mesh.id], dtype=wp.uint64, device=dev)
        self.use_graph = use_graph

    # ------------------------------------------------------------------ controls
    def rebuild_cloth_bvh(self, state: ClothState | None = None) -> None:
        """Build the cloth BVH anew (on ``state``'s positions, else the solver's): after the garment has changed
        shape a lot (dressed, posed), a refit of the old tree would query slowly. Kernels read the mesh id from a
        device array, so captured graphs stay valid."""
        if state is not None:
            wp.copy(self.x, state.particle_q)
        self.cloth_mesh = wp.Mesh(points=self.x, indices=self._cloth_indices,
                                  bvh_constructor="lbvh" if self.device.is_cuda else None)
        self.cloth_mesh_id.assign(np.array([self.cloth_mesh.id], dtype=np.uint64))

    def _set(self, index: int, value: float) -> None:
        value = np.float32(value)
        if self._ctrl_np[index] != value:
            self._ctrl_np[index] = value
            self._ctrl_dirty = True

    def set_seam_scale(self, scale: float) -> None:
        """Scale the seam constraints' rest lengths (their initial gaps): 1 -> 0 closes the seams gradually."""
        self._set(K.CTRL_SEAM, max(float(scale), 0.0))

    def set_gravity(self, scale: float) -> None:
        """Scale gravity (0 while the seams close, so panels do not fall through the limbs they wrap)."""
        self._set(K.CTRL_GRAVITY, scale)

    def set_friction(self, mu: float) -> None:
        """Body friction coefficient (the material's by default)."""
        self._set(K.CTRL_FRICTION, mu)

    def set_damping(self, rate: float) -> None:
        """Velocity damping rate [1/s] (the material's by default)."""
        self._set(K.CTRL_DAMPING, rate)

    def weld_seams(self, on: bool = True, *, refuse: np.ndarray | None = None) -> None:
        """Once the seams have closed, weld them: seam groups move as one (their gap stays exactly 0).

        Args:
            on: Weld (True) or release (False).
            refuse: Optional (V,) bool: particles that must not weld (a seam still open when the weld engages
                stays open, and the report says so). Kept until the next call that passes ``refuse``.
        """
        if refuse is not None:
            g = self.model.weld_group.numpy().copy()
            g[np.asarray(refuse, bool)] = -1
            self.weld_group.assign(g)  # in place: a captured graph sees it
        self._set(K.CTRL_WELD, 1.0 if on and self.model.weld_members.shape[0] > 0 else 0.0)

    def hold_attachments(self, on: bool = True) -> None:
        """Hold the attachment particles (neckline, waistband) at their initial height (z), or release them."""
        self._set(K.CTRL_HOLD, 1.0 if on else 0.0)

    # ------------------------------------------------------------------ stepping
    def step(self, state_in: ClothState, state_out: ClothState, body: BodyCollider, dt: float) -> None:
        """Advance one frame of ``dt`` seconds from ``state_in`` into ``state_out`` (they may be the same).

        ``body`` is where the body is at the end of the frame (:meth:`BodyCollider.move_to`)."""
        wp.copy(self.x, state_in.particle_q)
        wp.copy(self.qd, state_in.particle_qd)
        if self.method == "jacobi":
            self._update_relaxation(dt / self.substeps)
        if self._ctrl_dirty:
            self.ctrl.assign(self._ctrl_np)
            self._ctrl_dirty = False
        if self.self_collision:  # the cloth BVH on the frame's start positions, outside the graph
            self.cloth_mesh.refit()
        if self.use_graph:
            # keyed on the collider object itself (the cache holds it): a graph records its arrays' addresses, and
            # an id() could be reused by a new collider after the old one is freed
            key = (float(dt), body)
            graph = self._graphs.get(key)
            if graph is None:
                with wp.ScopedCapture(device=self.device) as cap:
                    self._frame(body, dt)
                graph = self._graphs[key] = cap.graph
            wp.capture_launch(graph)
        else:
            self._frame(body, dt)
        wp.copy(state_out.particle_q, self.x)
        wp.copy(state_out.particle_qd, self.qd)

    def motion(self, state: ClothState, tol: float) -> tuple[int, int]:
        """Particles that moved more than ``tol`` [m] since the previous call, and non-finite particles (a short
        device-side count; the positions are not copied to the host)."""
        self.counts.zero_()
        wp.launch(K.count_moving, dim=self.model.particle_count, inputs=[state.particle_q, self.q_ref, float(tol)],
                  outputs=[self.counts], device=self.device)
        c = self.counts.numpy()
        return int(c[0]), int(c[1])

    def _update_relaxation(self, h: float) -> None:
        """Per-particle Jacobi relaxation ``relaxation / max(G_i, 1)`` with
        ``G_i = sum_c w_i / (w_i + w_j + alpha_c)``, the share of its constraints' corrections a particle takes.
        Where neighbors move against each other (the checkerboard mode), plain Jacobi moves a particle by about
        ``G_i`` times its error: up to ~5x for a stiff fabric, which diverges. Scaling by ``1 / G_i`` bounds that gain
        by ``relaxation`` (stable below 2), whatever the stiffness, mass ratio or number of constraints at the
        particle (a particle with ``G_i < 1`` keeps ``relaxation``)."""
        if self._relax_h == h:
            return
        m = self.model
        w = m.particle_inv_mass.numpy().astype(np.float64)
        ci, cj = m.con_i.numpy(), m.con_j.numpy()
        alpha = m.con_compliance.numpy().astype(np.float64) / (h * h)
        denom = w[ci] + w[cj] + alpha
        share = np.zeros(len(w))
        np.add.at(share, ci, np.where(denom > 0, w[ci] / np.maximum(denom, 1e-30), 0.0))
        np.add.at(share, cj, np.where(denom > 0, w[cj] / np.maximum(denom, 1e-30), 0.0))
        self.relax.assign((self.relaxation / np.maximum(share, 1.0)).astype(np.float32))
        self._relax_h = h

    def _frame(self, body: BodyCollider, dt: float) -> None:
        m = self.model
        mat = m.material
        h = dt / self.substeps
        n = m.particle_count
        dev = self.device
        if self.self_collision:
            wp.launch(K.find_cloth_contacts, dim=n,
                      inputs=[self.x, m.particle_inv_mass, self.cloth_mesh_id, m.tri_indices, m.excl_offsets,
                              m.excl_faces, mat.thickness + self.contact_margin], outputs=[self.candidates],
                      device=dev)
        else:
            self.candidates.fill_(-1)
        n_con = m.con_i.shape[0]
        for s in range(self.substeps):
            if s % self.body_contact_every == 0:
                wp.launch(K.find_body_contacts, dim=n,
                          inputs=[self.x, m.particle_inv_mass, m.vertex_group, body.mesh_ids, body.disp,
                                  self.body_query_dist],
                          outputs=[self.contact_point, self.contact_normal, self.contact_disp], device=dev)
            wp.launch(K.integrate_particles, dim=n,
                      inputs=[self.x, self.qd, m.particle_inv_mass, self.gravity, self.ctrl, h],
                      outputs=[self.q_prev, self.x], device=dev)
            if self.method == "gauss-seidel":
                offs = m.color_offsets
                for it in range(self.iterations):
                    for c in range(len(offs) - 1):
                        wp.launch(K.solve_distance_constraints_colored, dim=offs[c + 1] - offs[c],
                                  inputs=[self.x, m.particle_inv_mass, m.con_i, m.con_j, m.con_rest,
                                          m.con_compliance, m.con_is_seam, self.ctrl, offs[c], 1 if it == 0 else 0,
                                          h], outputs=[self.lam], device=dev)
                cur = self.x
            else:
                older, cur, nxt = self.w, self.x, self.y
                for it in range(self.iterations):
                    wp.launch(K.solve_distance_constraints, dim=n_con,
                              inputs=[cur, m.particle_inv_mass, m.con_i, m.con_j, m.con_rest, m.con_compliance,
                                      m.con_is_seam, self.ctrl, 1 if it == 0 else 0, h],
                              outputs=[self.lam, self.corr], device=dev)
                    wp.launch(K.apply_constraint_corrections, dim=n,
                              inputs=[cur, older, m.particle_inv_mass, self.relax, m.particle_con_offsets,
                                      m.particle_cons, self.corr, self._omega[it]], outputs=[nxt], device=dev)
                    older, cur, nxt = cur, nxt, older
            wp.launch(K.resolve_contacts, dim=n,
                      inputs=[cur, self.q_prev, m.particle_inv_mass, m.tri_indices, self.candidates, mat.thickness,
                              self.contact_point, self.contact_normal, self.contact_disp, self.body_thickness,
                              self.ctrl],
                      outputs=[self.z], device=dev)
            wp.launch(K.finish_substep, dim=n,
                      inputs=[self.z, self.q_prev, self.weld_group, m.weld_offsets, m.weld_members, m.particle_hold_z,
                              self.ctrl, h, self.max_speed], outputs=[self.x, self.qd], device=dev)
