"""The cloth solver: small-step XPBD (Gauss-Seidel or Jacobi sweeps), body contacts with friction, and cloth-cloth
repulsion. ``solver.step(state_in, state_out, body, dt)`` advances one frame in ``substeps`` substeps; each frame is
captured in a graph (CUDA or Warp CPU) and replayed."""

from __future__ import annotations

import numpy as np
import warp as wp

from ..errors import SimulationError
from ..kernel_cache import ensure_loaded
from . import kernels as K
from .builder import seam_representatives
from .model import ClothModel, ClothState

#: CUDA streams a batch's mesh refits are spread over (:func:`capture_refits`)
REFIT_STREAMS = 16


def capture_refits(meshes: list, device):
    """A CUDA graph that refits every ``wp.Mesh`` of ``meshes`` (over points that stay where they are) on replay.

    A refit is a chain of small launches that leaves the GPU mostly idle (~50 us for a body mesh, one at a time); the
    graph forks them over :data:`REFIT_STREAMS` streams, so independent meshes refit side by side (128 samples' 384
    body meshes: 2.5 ms a frame against 24.7 one by one on an H100, ``benchmarks/bench_collider.py``). A refit
    recomputes each mesh's bounds from its points whatever the stream, so queries give the same results."""
    device = wp.get_device(device)
    streams = _STREAMS.setdefault(device.ordinal, [])
    while len(streams) < min(REFIT_STREAMS, len(meshes)):
        streams.append(wp.Stream(device))
    streams = streams[:min(REFIT_STREAMS, len(meshes))]
    with wp.ScopedCapture(device=device) as cap:
        main = wp.get_stream(device)
        start = main.record_event()
        for st in streams:
            st.wait_event(start)
        for k, m in enumerate(meshes):
            with wp.ScopedStream(streams[k % len(streams)], sync_enter=False, sync_exit=False):
                m.refit()
        for st in streams:
            main.wait_stream(st)
    return cap.graph


_STREAMS: dict[int, list] = {}  # CUDA ordinal -> the streams of capture_refits, made once


class BodyCollider:
    """The bodies of one or more samples as moving collision objects: per sample, one ``wp.Mesh`` per collision
    group (the body-part filter) over one shared, refittable points array that holds every sample's body.

    Args:
        bodies: A :class:`Body`, or one per sample.
        group_names: Each collision group's excluded body parts (:attr:`ClothModel.group_names`).
        device: Warp device.
        vertices: Optional (Vb, 3) positions [m] (one array, or one per sample; default: each body at rest).

    Attributes:
        points: (sum Vb,) vec3 body positions of all samples [m]; sample s owns ``offsets[s]:offsets[s + 1]``.
        meshes: ``meshes[s][g]``, the ``wp.Mesh`` of sample s's body triangles that group g may touch (indices
            into :attr:`points`).
        mesh_ids: (N, G) uint64 mesh ids for kernels.
        disp: (sum Vb,) vec3 body displacement per substep [m] (for friction).
    """

    def __init__(self, bodies, group_names: list[tuple[str, ...]], device, vertices=None):
        self.bodies = list(bodies) if isinstance(bodies, (list, tuple)) else [bodies]
        self.body = self.bodies[0]
        self.device = wp.get_device(device)
        n = len(self.bodies)
        if vertices is None:
            vertices = [b.rest_vertices for b in self.bodies]
        elif not isinstance(vertices, (list, tuple)):
            vertices = [vertices] * n
        if len(vertices) != n:
            raise SimulationError(f"{len(vertices)} body vertex arrays for {n} bodies")
        self.offsets = [0] + [int(x) for x in np.cumsum([len(v) for v in vertices])]
        self.points = wp.array(np.concatenate([np.asarray(v, np.float32) for v in vertices]), dtype=wp.vec3,
                               device=self.device)
        self.disp = wp.zeros_like(self.points)
        self._next = wp.clone(self.points)  # where each body goes next (== points for the bodies that stay)
        self._moved: set[int] = set()
        self._refit_graph = None  # CUDA: every collision mesh's refit, captured once (:meth:`refit_all`)
        self.group_names = list(group_names)
        self.meshes = []
        for s, body in enumerate(self.bodies):
            faces = body.faces.astype(np.int64) + self.offsets[s]
            row = []
            for excluded in self.group_names:
                keep = np.ones(len(faces), bool)
                if excluded:
                    keep = ~body.part_mask(*excluded)[body.faces].any(axis=1)
                row.append(self._mesh(faces[keep]))
            self.meshes.append(row)
        self._full = {}
        self.mesh_ids = wp.array(np.array([[m.id for m in row] for row in self.meshes], np.uint64).reshape(n, -1),
                                 dtype=wp.uint64, device=self.device)

    def _mesh(self, faces: np.ndarray):
        # on CUDA the tree is built on the device (LBVH): the default builds it on the host, ~10 ms per body mesh,
        # three meshes per sample of a batch; the closest-point queries do not depend on the tree's shape
        idx = wp.array(faces.astype(np.int32).ravel(), dtype=wp.int32, device=self.device)
        return wp.Mesh(points=self.points, indices=idx, bvh_constructor="lbvh" if self.device.is_cuda else None)

    @property
    def sample_count(self) -> int:
        return len(self.bodies)

    def full_mesh(self, sample: int = 0):
        """A ``wp.Mesh`` of sample ``sample``'s whole (closed) body, for reports (refit along with the others)."""
        if not self.group_names[0]:
            return self.meshes[sample][0]
        if sample not in self._full:
            self._full[sample] = self._mesh(self.bodies[sample].faces.astype(np.int64) + self.offsets[sample])
        return self._full[sample]

    @property
    def full(self):
        """The whole body of sample 0 (see :meth:`full_mesh`)."""
        return self.full_mesh(0)

    def sample_points(self, sample: int = 0) -> np.ndarray:
        """(Vb, 3) float32 current body positions of one sample [m]."""
        return self.points[self.offsets[sample]:self.offsets[sample + 1]].numpy()

    def move_to(self, vertices, substeps: int = 1, *, sample: int | None = None) -> None:
        """Move a body to new positions ((Vb, 3) numpy or a vec3 Warp array) and refit its meshes; its ``disp``
        becomes the per-substep displacement. ``sample``: which sample's body (None: sample 0 of a single-sample
        collider, or every sample when ``vertices`` holds all of them)."""
        if sample is None and self.sample_count > 1:
            if len(vertices) != len(self.points):
                raise SimulationError(f"move_to without sample= needs all {len(self.points)} body vertices, got "
                                      f"{len(vertices)}")
            for s in range(self.sample_count):
                self.move_to(vertices[self.offsets[s]:self.offsets[s + 1]], substeps, sample=s)
            return
        sample = 0 if sample is None else int(sample)
        a, b = self.offsets[sample], self.offsets[sample + 1]
        nxt, pts, disp = self._next[a:b], self.points[a:b], self.disp[a:b]
        if isinstance(vertices, wp.array):
            wp.copy(nxt, vertices)
        else:
            nxt.assign(np.asarray(vertices, np.float32))
        wp.launch(K.sub_points, dim=b - a, inputs=[nxt, pts, 1.0 / max(substeps, 1)], outputs=[disp],
                  device=self.device)
        wp.copy(pts, nxt)
        for m in self.meshes[sample]:
            m.refit()
        full = self._full.get(sample)
        if full is not None:
            full.refit()

    def target(self, sample: int) -> wp.array:
        """The (Vb,) vec3 array to write a sample's body positions [m] for the end of the next frame into (e.g. the
        ``out`` of :meth:`Skinner.skin`); :meth:`update` then moves every body at once."""
        self._moved.add(int(sample))
        return self._next[self.offsets[sample]:self.offsets[sample + 1]]

    @property
    def next_points(self) -> wp.array:
        """(sum Vb,) vec3 where every body goes next [m] (write a sample's slice, then mark it with :meth:`target`)."""
        return self._next

    def update(self, substeps: int = 1) -> None:
        """Move every body to its :meth:`target` in one pass: the per-substep displacement of all of them (0 for
        the bodies that did not move), then a refit of the meshes of those that did (on CUDA, when a quarter of the
        samples or more moved: every sample's, as one captured graph, :meth:`refit_all`)."""
        if not self._moved:
            return
        wp.launch(K.sub_points, dim=len(self.points), inputs=[self._next, self.points, 1.0 / max(substeps, 1)],
                  outputs=[self.disp], device=self.device)
        wp.copy(self.points, self._next)
        if self._refit_all_pays():
            self.refit_all()
        else:
            for s in sorted(self._moved):
                for m in self.meshes[s]:
                    m.refit()
        for s in sorted(self._moved):
            full = self._full.get(s)
            if full is not None:
                full.refit()
        self._moved.clear()

    def _refit_all_pays(self) -> bool:
        # each refit costs the host ~40 us of native calls and three launches; a CUDA graph of every sample's refits
        # costs one launch, and refitting a body that did not move recomputes the same bounds (the same queries)
        return self.device.is_cuda and self.sample_count > 1 and 4 * len(self._moved) >= self.sample_count

    def refit_all(self) -> None:
        """Refit the collision meshes of every sample (not the report meshes of :meth:`full_mesh`); on CUDA one
        captured graph of all of them (captured on the first call), replayed."""
        if not self.device.is_cuda:
            for row in self.meshes:
                for m in row:
                    m.refit()
            return
        if self._refit_graph is None:
            self._refit_graph = capture_refits([m for row in self.meshes for m in row], self.device)
        wp.capture_launch(self._refit_graph)

    def reset(self, vertices=None) -> None:
        """Put every body back where a new collider would have it (``vertices`` as in the constructor; default: each
        body at rest), not moving, and refit every mesh: the same collider then serves the next batch of the same
        bodies (building its meshes costs ~3 ms each, three or four per sample) as if it were new."""
        n = self.sample_count
        if vertices is None:
            vertices = [b.rest_vertices for b in self.bodies]
        elif not isinstance(vertices, (list, tuple)):
            vertices = [vertices] * n
        if len(vertices) != n or any(len(v) != self.offsets[s + 1] - self.offsets[s] for s, v in enumerate(vertices)):
            raise SimulationError(f"reset needs {n} body vertex arrays of the collider's sizes")
        self.points.assign(np.concatenate([np.asarray(v, np.float32) for v in vertices]))
        wp.copy(self._next, self.points)
        self.disp.zero_()
        self._moved.clear()
        self.refit_all()
        for m in self._full.values():
            m.refit()

    def hold_still(self, sample: int | None = None) -> None:
        """The body (of ``sample``, or every body) stops moving: its per-substep displacement becomes 0."""
        if sample is None:
            self.disp.zero_()
        else:
            self.disp[self.offsets[sample]:self.offsets[sample + 1]].zero_()


METHODS = ("gauss-seidel", "jacobi", "jacobi-fused")

#: [m] the mesh resolution the default sweep counts are for
REFERENCE_RESOLUTION = 0.02


def resolve_method(method: str, device) -> str:
    """The constraint solver ``method`` runs on ``device``: ``"auto"`` is Gauss-Seidel on the CPU, Jacobi on CUDA."""
    if method == "auto":
        return "jacobi" if wp.get_device(device).is_cuda else "gauss-seidel"
    return method


def default_iterations(method: str, resolution: float | None = None) -> int:
    """Constraint sweeps per substep by default: 8 Jacobi sweeps; 4 Gauss-Seidel sweeps at 2 cm and coarser, and
    ``4 * 2 cm / h`` (rounded up) on finer meshes, whose Gauss-Seidel sweeps carry a correction one edge each, over
    more edges (at 1 cm with 4 sweeps the sleeve hem of the `walk` T-shirt kept fluttering, 1-4 mm a frame, to the
    settle cap, and half the pants' dresses left a hem inseam open; with 8 it settles in 9 frames, and 6 of 8 close).
    The Jacobi sweeps, with Chebyshev acceleration, settle at 1 cm with 8 (17-30 frames)."""
    if method != "gauss-seidel":
        return 8
    if resolution is None or resolution >= REFERENCE_RESOLUTION:
        return 4
    return int(np.ceil(4 * REFERENCE_RESOLUTION / resolution - 1e-9))


def group_adjacency(adj_offsets: np.ndarray, adj: np.ndarray, offsets: np.ndarray,
                    members: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each seam group's constraint adjacency: its members' rows of the particle adjacency CSR (``adj_offsets``
    (V+1,), ``adj``), member after member in group order, as one CSR ``(offsets (G+1,), entries)`` int32 (the
    Jacobi gather of a welded group reads one contiguous list)."""
    adj_offsets, adj = np.asarray(adj_offsets, np.int64), np.asarray(adj)
    members = np.asarray(members, np.int64)
    start, count = adj_offsets[members], adj_offsets[members + 1] - adj_offsets[members]
    idx = np.repeat(start - np.concatenate([[0], np.cumsum(count)[:-1]]), count) + np.arange(count.sum())
    per_group = np.add.reduceat(count, np.asarray(offsets[:-1], np.int64)) if len(members) else np.zeros(0, np.int64)
    per_group = np.where(np.diff(offsets) > 0, per_group, 0)
    g_off = np.concatenate([[0], np.cumsum(per_group)]).astype(np.int32)
    return g_off, adj[idx].astype(np.int32)


def weld_inverse_masses(inv_mass: np.ndarray, group: np.ndarray, offsets: np.ndarray,
                        members: np.ndarray) -> np.ndarray:
    """(V,) float32 [1/kg]: for each seam particle, one over its group's summed mass (a welded group moves as one
    particle of that mass); the particle's own inverse mass elsewhere.

    Args:
        inv_mass: (V,) [1/kg]. group: (V,) seam group or -1. offsets: (G+1,) CSR offsets of ``members`` (M,).
    """
    w = np.asarray(inv_mass, np.float64)
    out = w.copy()
    if len(members):
        g = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
        mass = np.zeros(len(offsets) - 1)
        np.add.at(mass, g, 1.0 / w[members])
        on = np.asarray(group) >= 0
        out[on] = 1.0 / mass[np.asarray(group)[on]]
    return out.astype(np.float32)


#: [m] the tightest body curvature a garment edge spans: an upper arm near the armpit
LIMB_RADIUS = 0.035


def body_offset(model: ClothModel, sample: int = 0) -> float:
    """How far [m] particles stay off the body: the material's thickness, or, if larger, 1.25 x the sagitta
    ``L^2 / (8 r)`` of the mesh's long edges (99th percentile ``L``) over a limb of radius :data:`LIMB_RADIUS`,
    up to 1.5 x the thickness. Collisions act on vertices, so an edge whose two ends rest at the offset from a limb
    bows through it when its sagitta is larger (a 3.4 cm edge: 4.1 mm); the report counts such edges as body
    crossings. Beyond 1.5 x (edges over ~4 cm) a larger offset would make the garment a size too small. In a
    batched model, of sample ``sample`` (its own material and edges)."""
    return body_offsets(model)[sample]


def body_offsets(model: ClothModel) -> list[float]:
    """:func:`body_offset` of every sample of ``model``, in one pass over its edges (a batch of N samples would
    otherwise scan all of them N times)."""
    mats = model.sample_materials or [model.material]
    n = model.sample_count
    edge_sample = np.searchsorted(np.asarray(model.sample_particles), model.edges[:, 0], side="right") - 1
    order = np.argsort(edge_sample, kind="stable")
    bounds = np.searchsorted(edge_sample[order], np.arange(n + 1))
    out = []
    for s in range(n):
        t = float(mats[s].thickness)
        rest = model.edge_rest[order[bounds[s]:bounds[s + 1]]]
        long_edge = float(np.percentile(rest, 99)) if len(rest) else 0.0
        out.append(min(max(t, 1.25 * long_edge**2 / (8.0 * LIMB_RADIUS)), 1.5 * t))
    return out


class ClothSolver:
    """Small-step XPBD (Macklin et al. 2019) for a :class:`ClothModel` of one or more samples (garments stepped in
    the same launches, see :func:`concatenate_models`; each has its own switches, body meshes and cloth BVH, and
    the ``set_*`` controls take ``sample=`` (default: every sample)).

    Two constraint solvers share everything else:

    - ``"gauss-seidel"``: one launch per graph color (~25), each solving a color in place. It converges about twice
      as fast per sweep and is the cheaper sweep on the CPU, where a launch costs little.
    - ``"jacobi"``: two launches per sweep whatever the coloring (all constraints, then a per-particle gather), with
      Chebyshev acceleration. On a GPU, where each launch costs microseconds even inside a CUDA graph, it is the fast
      one; it runs twice the sweeps for the same quality.
    - ``"jacobi-fused"``: the same sweeps in one launch each (every particle computes and gathers its own
      constraints' corrections, so each constraint is computed twice; the multipliers are double-buffered): the same
      results as ``"jacobi"`` (bit for bit on the CPU), 20 x 8 fewer graph nodes a frame, a longer thread each.
      Which is faster on a GPU is for ``benchmarks/profile_solver.py`` to say.

    ``method="auto"`` picks Gauss-Seidel on the CPU and Jacobi on CUDA. Per frame (:meth:`step`): the nearest cloth
    triangles of each particle are found once, the closest body point every ``body_contact_every`` substeps; each
    substep runs integrate, the sweeps, one contact resolve and one finishing launch (weld, hold, velocities). The
    whole frame is one captured graph (CUDA, or Warp's CPU graphs); the run-time switches (gravity, seam scale,
    weld, hold, friction, damping) live in a device array, so one graph serves every phase.

    Args:
        model: The garment.
        method: ``"auto"``, ``"gauss-seidel"``, ``"jacobi"`` or ``"jacobi-fused"``.
        substeps: Substeps per :meth:`step`.
        iterations: Constraint sweeps per substep (default :func:`default_iterations` for the method and the model's
            mesh resolution: 4 Gauss-Seidel at 2 cm, 8 at 1 cm; 8 Jacobi).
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
        body_thickness: Distance [m] particles are kept from the body surface (default per sample
            :func:`body_offset`: the material's thickness, or more on a mesh too coarse to follow the arms'
            curvature).
    """

    def __init__(self, model: ClothModel, *, method: str = "auto", substeps: int = 20, iterations: int | None = None,
                 relaxation: float = 1.5,
                 chebyshev_rho: float = 0.9, gravity=(0.0, 0.0, -9.81), self_collision: bool = True,
                 contact_margin: float = 0.006, max_candidates: int = 4, body_contact_every: int = 10,
                 max_speed: float = 5.0, use_graph: bool = True, body_thickness: float | None = None):
        self.model = model
        n_samples = model.sample_count
        #: per sample, the distance [m] particles keep from the body
        self.body_offsets = (body_offsets(model) if body_thickness is None
                             else [float(body_thickness)] * n_samples)
        self.body_thickness = self.body_offsets[0]
        dev = model.device
        ensure_loaded(K, dev)  # says so first when the cloth kernels compile
        method = resolve_method(method, dev)
        if method not in METHODS:
            raise SimulationError(f"unknown solver method '{method}' (choose from auto, {', '.join(METHODS)})")
        self.method = method
        self.substeps = int(substeps)
        if iterations is None:
            iterations = default_iterations(method, getattr(model.pattern_mesh, "resolution", None))
        self.iterations = int(iterations)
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
        self._weld_group_np = model.weld_group.numpy().copy()
        #: (V,) float32 [1/kg] one over the summed mass of each seam particle's group (its own inverse mass off seams):
        #: a welded group is one particle in the sweeps
        self.weld_inv_mass = wp.array(weld_inverse_masses(model.particle_inv_mass.numpy(), self._weld_group_np,
                                                          model.weld_offsets.numpy(), model.weld_members.numpy()),
                                      dtype=wp.float32, device=dev)
        first = np.asarray(model.seam_pairs_np, np.int64).reshape(-1, 2)[:, 0]
        #: (N,) bool, per sample: has it seams to weld (known on the host, so the weld switch reads no device array)
        self._has_seams = [bool(((first >= a) & (first < b)).any())
                           for a, b in zip(model.sample_particles[:-1], model.sample_particles[1:], strict=True)]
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
        self._lam_next = wp.zeros(n_con, dtype=wp.float32, device=dev)  # the fused Jacobi sweeps alternate the two
        self.corr = wp.zeros(n_con, dtype=wp.vec3, device=dev)
        self.relaxation = float(relaxation)
        self.relax = wp.zeros(n, dtype=wp.float32, device=dev)
        self.weld_relax = wp.zeros(n, dtype=wp.float32, device=dev)  # the same while the seams are welded
        # each frame's sweeps: inverse masses, relaxation and welded group per particle (K.select_weld_state)
        self._w = wp.zeros(n, dtype=wp.float32, device=dev)
        self._relax = wp.zeros(n, dtype=wp.float32, device=dev)
        self._group = wp.zeros(n, dtype=wp.int32, device=dev)
        g_off, g_adj = group_adjacency(model.particle_con_offsets.numpy(), model.particle_cons.numpy(),
                                       model.weld_offsets.numpy(), model.weld_members.numpy())
        self._group_adj_offsets = wp.array(g_off, dtype=wp.int32, device=dev)
        self._group_adj = wp.array(g_adj, dtype=wp.int32, device=dev)
        self._relax_h = None
        self.contact_point = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.contact_normal = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.contact_disp = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.candidates = wp.full((n, int(max_candidates)), -1, dtype=wp.int32, device=dev)
        self.counts = wp.zeros((n_samples, 2), dtype=wp.int32, device=dev)
        self._ctrl_np = np.zeros((n_samples, K.CTRL_SIZE), np.float32)
        for s, mat in enumerate(model.sample_materials or [model.material]):
            self._ctrl_np[s, [K.CTRL_GRAVITY, K.CTRL_SEAM, K.CTRL_FRICTION, K.CTRL_DAMPING, K.CTRL_ACTIVE]] = (
                1.0, 1.0, mat.friction, mat.damping, 1.0)
            self._ctrl_np[s, K.CTRL_THICKNESS] = mat.thickness
            self._ctrl_np[s, K.CTRL_BODY_OFFSET] = self.body_offsets[s]
            self._ctrl_np[s, K.CTRL_CLOTH_RADIUS] = mat.thickness + self.contact_margin
        self.ctrl = wp.array(self._ctrl_np, dtype=wp.float32, device=dev)
        self._ctrl_dirty = False
        self._cloth_indices = [wp.array(model.faces[model.sample_faces[s]:model.sample_faces[s + 1]].astype(np.int32)
                                        .ravel(), dtype=wp.int32, device=dev) for s in range(n_samples)]
        self._graphs: dict = {}
        wp.copy(self.x, model.particle_q0)  # a BVH built on zeros would stay degenerate through every refit
        #: per sample, the BVH of its cloth triangles (indices into the shared positions)
        self.cloth_meshes = [wp.Mesh(points=self.x, indices=idx, bvh_constructor="lbvh" if dev.is_cuda else None)
                             for idx in self._cloth_indices]
        self.cloth_mesh_ids = wp.array([m.id for m in self.cloth_meshes], dtype=wp.uint64, device=dev)
        self.use_graph = use_graph
        self._cloth_refit = None  # CUDA, several samples: every cloth BVH's refit in one graph (capture_refits)
        self._packed = None
        if self.method == "gauss-seidel":
            self._packed_constraints()  # packed now, not inside a frame's graph capture

    # ------------------------------------------------------------------ controls
    def _rows(self, sample: int | None):
        return slice(None) if sample is None else slice(int(sample), int(sample) + 1)

    def rebuild_cloth_bvh(self, state: ClothState | None = None, *, sample: int | None = None) -> None:
        """Build the cloth BVH of ``sample`` (default: every sample) anew, on ``state``'s positions, else the
        solver's: after the garment has changed shape a lot (dressed, posed), a refit of the old tree would query
        slowly. Contact results do not depend on a tree's shape. Kernels read the mesh ids from a device array, so
        captured graphs stay valid."""
        if state is not None and state.particle_q.ptr != self.x.ptr:
            wp.copy(self.x, state.particle_q)
        todo = range(self.model.sample_count) if sample is None else [int(sample)]
        for s in todo:
            self.cloth_meshes[s] = wp.Mesh(points=self.x, indices=self._cloth_indices[s],
                                           bvh_constructor="lbvh" if self.device.is_cuda else None)
        self.cloth_mesh_ids.assign(np.array([m.id for m in self.cloth_meshes], dtype=np.uint64))
        self._cloth_refit = None

    def _set(self, index: int, value: float, sample: int | None = None) -> None:
        value = np.float32(value)
        rows = self._ctrl_np[self._rows(sample), index]
        if (rows != value).any():
            self._ctrl_np[self._rows(sample), index] = value
            self._ctrl_dirty = True

    def set_seam_scale(self, scale: float, *, sample: int | None = None) -> None:
        """Scale the seam constraints' rest lengths (their initial gaps): 1 -> 0 closes the seams gradually."""
        self._set(K.CTRL_SEAM, max(float(scale), 0.0), sample)

    def set_gravity(self, scale: float, *, sample: int | None = None) -> None:
        """Scale gravity (0 while the seams close, so panels do not fall through the limbs they wrap)."""
        self._set(K.CTRL_GRAVITY, scale, sample)

    def set_friction(self, mu: float, *, sample: int | None = None) -> None:
        """Body friction coefficient (the material's by default)."""
        self._set(K.CTRL_FRICTION, mu, sample)

    def set_damping(self, rate: float, *, sample: int | None = None) -> None:
        """Velocity damping rate [1/s] (the material's by default)."""
        self._set(K.CTRL_DAMPING, rate, sample)

    def set_active(self, on: bool, *, sample: int | None = None) -> None:
        """Freeze a sample (``on=False``: its particles keep their positions, at rest, while the others go on) or
        let it move again."""
        self._set(K.CTRL_ACTIVE, 1.0 if on else 0.0, sample)

    def weld_seams(self, on: bool = True, *, refuse: np.ndarray | None = None, sample: int | None = None) -> None:
        """Once the seams have closed, weld them: seam groups move as one (their gap stays exactly 0).

        Args:
            on: Weld (True) or release (False).
            refuse: Optional bool mask of particles that must not weld, (V,) of the whole model, or of the one
                sample named (a seam still open when the weld engages stays open, and the report says so). Kept
                until the next call that passes ``refuse``.
            sample: Which sample (default: every sample).
        """
        m = self.model
        a, b = (0, m.particle_count) if sample is None else (m.sample_particles[sample], m.sample_particles[sample + 1])
        if refuse is not None:
            g = m.weld_group[a:b].numpy().copy()
            g[np.asarray(refuse, bool)] = -1
            if (g != self._weld_group_np[a:b]).any():
                self.weld_group[a:b].assign(g)  # in place: a captured graph sees it
                self._weld_group_np[a:b] = g
                self._relax_h = None  # the welded relaxation depends on which groups weld
        for row in range(m.sample_count) if sample is None else [int(sample)]:
            self._set(K.CTRL_WELD, 1.0 if on and self._has_seams[row] else 0.0, row)

    def hold_attachments(self, on: bool = True, *, sample: int | None = None) -> None:
        """Hold the attachment particles (neckline, waistband) at their initial height (z), or release them."""
        self._set(K.CTRL_HOLD, 1.0 if on else 0.0, sample)

    #: Gauss-Seidel sweeps read each constraint as one packed record (:class:`kernels.PackedConstraint`); False:
    #: the model's five arrays (the same positions, bit for bit)
    packed = True

    def _packed_constraints(self):
        if not self.packed or self.model.con_i is None or self.model.con_i.shape[0] == 0:
            return None
        if self._packed is None:
            m = self.model
            self._packed = wp.empty(m.con_i.shape[0], dtype=K.PackedConstraint, device=self.device)
            wp.launch(K.pack_constraints, dim=m.con_i.shape[0],
                      inputs=[m.con_i, m.con_j, m.con_rest, m.con_compliance, m.con_kind], outputs=[self._packed],
                      device=self.device)
        return self._packed

    # ------------------------------------------------------------------ stepping
    def state(self) -> ClothState:
        """A state whose arrays are the solver's own working positions and velocities (at the model's placement, at
        rest, when the solver is new): :meth:`step` advances it in place, without copying it in and out each frame
        (a state from :meth:`ClothModel.state` works too, at the cost of those two copies)."""
        return ClothState(particle_q=self.x, particle_qd=self.qd)

    def step(self, state_in: ClothState, state_out: ClothState, body: BodyCollider, dt: float) -> None:
        """Advance one frame of ``dt`` seconds from ``state_in`` into ``state_out`` (they may be the same).

        ``body`` is where the bodies are at the end of the frame (:meth:`BodyCollider.move_to`)."""
        if body.sample_count != self.model.sample_count:
            raise SimulationError(f"the collider has {body.sample_count} bodies for {self.model.sample_count} "
                                  "samples")
        if state_in.particle_q.ptr != self.x.ptr:
            wp.copy(self.x, state_in.particle_q)
        if state_in.particle_qd.ptr != self.qd.ptr:
            wp.copy(self.qd, state_in.particle_qd)
        if self.method != "gauss-seidel":
            self._update_relaxation(dt / self.substeps)
        if self._ctrl_dirty:
            self.ctrl.assign(self._ctrl_np)
            self._ctrl_dirty = False
        if self.self_collision:  # the cloth BVHs on the frame's start positions, outside the frame's graph
            if self.device.is_cuda and len(self.cloth_meshes) > 1:
                if self._cloth_refit is None:  # captured again after a rebuild (new meshes)
                    self._cloth_refit = capture_refits(self.cloth_meshes, self.device)
                wp.capture_launch(self._cloth_refit)
            else:
                for mesh in self.cloth_meshes:
                    mesh.refit()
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
        if state_out.particle_q.ptr != self.x.ptr:
            wp.copy(state_out.particle_q, self.x)
        if state_out.particle_qd.ptr != self.qd.ptr:
            wp.copy(state_out.particle_qd, self.qd)

    def sample_motion(self, state: ClothState, tol: float) -> np.ndarray:
        """(N, 2) int: per sample, the particles that moved more than ``tol`` [m] since the previous call, and the
        non-finite ones (a short device-side count; the positions are not copied to the host)."""
        self.counts.zero_()
        wp.launch(K.count_moving, dim=self.model.particle_count,
                  inputs=[state.particle_q, self.q_ref, self.model.particle_sample, float(tol)],
                  outputs=[self.counts], device=self.device)
        return self.counts.numpy()

    def motion(self, state: ClothState, tol: float) -> tuple[int, int]:
        """Particles that moved more than ``tol`` [m] since the previous call, and non-finite particles, over all
        samples (see :meth:`sample_motion`)."""
        c = self.sample_motion(state, tol).sum(axis=0)
        return int(c[0]), int(c[1])

    def _update_relaxation(self, h: float) -> None:
        """Per-particle Jacobi relaxation ``relaxation / max(G_i, 1)`` with
        ``G_i = sum_c w_i / (w_i + w_j + alpha_c)``, the share of its constraints' corrections a particle takes.
        Where neighbors move against each other (the checkerboard mode), plain Jacobi moves a particle by about
        ``G_i`` times its error: up to ~5x for a stiff fabric, which diverges. Scaling by ``1 / G_i`` bounds that gain
        by ``relaxation`` (stable below 2), whatever the stiffness, mass ratio or number of constraints at the
        particle (a particle with ``G_i < 1`` keeps ``relaxation``). :attr:`weld_relax` is the same for the welded
        garment, where each welded group is one particle (its members' constraints, its summed mass)."""
        if self._relax_h == h:
            return
        m = self.model
        w = m.particle_inv_mass.numpy().astype(np.float64)
        ci, cj = m.con_i.numpy(), m.con_j.numpy()
        alpha = m.con_compliance.numpy().astype(np.float64) / (h * h)
        self.relax.assign(self._relaxation(w, ci, cj, alpha, np.arange(len(w))))
        group = self._weld_group_np  # the groups that weld (refused ones left out)
        rep = seam_representatives(group, m.weld_offsets.numpy(), m.weld_members.numpy())
        w_weld = np.where(group >= 0, self.weld_inv_mass.numpy().astype(np.float64), w)
        self.weld_relax.assign(self._relaxation(w_weld, ci, cj, alpha, rep))
        self._relax_h = h

    def _relaxation(self, w: np.ndarray, ci: np.ndarray, cj: np.ndarray, alpha: np.ndarray, rep: np.ndarray):
        """(V,) float32 ``relaxation / max(G, 1)`` of each particle's representative ``rep`` (inverse masses ``w``
        per particle, constraints inside one representative left out)."""
        a, b = rep[ci], rep[cj]
        keep = a != b
        a, b, wa, wb, al = a[keep], b[keep], w[ci[keep]], w[cj[keep]], alpha[keep]
        denom = wa + wb + al
        share = np.zeros(len(w))
        np.add.at(share, a, np.where(denom > 0, wa / np.maximum(denom, 1e-30), 0.0))
        np.add.at(share, b, np.where(denom > 0, wb / np.maximum(denom, 1e-30), 0.0))
        return (self.relaxation / np.maximum(share[rep], 1.0)).astype(np.float32)

    def _frame(self, body: BodyCollider, dt: float) -> None:
        m = self.model
        h = dt / self.substeps
        n = m.particle_count
        n_con = m.con_i.shape[0]
        dev = self.device
        smp = m.particle_sample
        wp.launch(K.select_weld_state, dim=n,
                  inputs=[m.particle_inv_mass, self.relax, self.weld_inv_mass, self.weld_relax, self.weld_group, smp,
                          self.ctrl], outputs=[self._w, self._relax, self._group], device=dev)
        weld = [self._group, m.weld_offsets, m.weld_members]  # Gauss-Seidel moves a welded group's members
        gather = [self._group, self._group_adj_offsets, self._group_adj]  # Jacobi gathers a group's constraints
        if self.self_collision:
            wp.launch(K.find_cloth_contacts, dim=n,
                      inputs=[self.x, m.particle_inv_mass, smp, self.cloth_mesh_ids, m.sample_face_offset,
                              m.tri_indices, m.excl_offsets, m.excl_faces, self.ctrl], outputs=[self.candidates],
                      device=dev)
        else:
            self.candidates.fill_(-1)
        for s in range(self.substeps):
            if s % self.body_contact_every == 0:
                wp.launch(K.find_body_contacts, dim=n,
                          inputs=[self.x, m.particle_inv_mass, smp, m.vertex_group, body.mesh_ids, body.disp,
                                  self.body_query_dist],
                          outputs=[self.contact_point, self.contact_normal, self.contact_disp], device=dev)
            wp.launch(K.integrate_particles, dim=n,
                      inputs=[self.x, self.qd, m.particle_inv_mass, smp, self.gravity, self.ctrl, h],
                      outputs=[self.q_prev, self.x], device=dev)
            if self.method == "gauss-seidel":
                offs = m.color_offsets
                packed = self._packed_constraints()
                for it in range(self.iterations):
                    for c in range(len(offs) - 1):
                        if packed is not None:
                            wp.launch(K.solve_distance_constraints_packed, dim=offs[c + 1] - offs[c],
                                      inputs=[self.x, self._w, *weld, packed, smp, self.ctrl, offs[c],
                                              1 if it == 0 else 0, h], outputs=[self.lam], device=dev)
                            continue
                        wp.launch(K.solve_distance_constraints_colored, dim=offs[c + 1] - offs[c],
                                  inputs=[self.x, self._w, *weld, m.con_i, m.con_j, m.con_rest, m.con_compliance,
                                          m.con_kind, smp, self.ctrl, offs[c], 1 if it == 0 else 0, h],
                                  outputs=[self.lam], device=dev)
                cur = self.x
            else:
                older, cur, nxt = self.w, self.x, self.y
                lam_in, lam_out = self.lam, self._lam_next
                for it in range(self.iterations):
                    if self.method == "jacobi-fused":
                        wp.launch(K.sweep_constraints_jacobi, dim=n,
                                  inputs=[cur, older, self._w, self._relax, *gather, m.particle_con_offsets,
                                          m.particle_cons, m.con_i, m.con_j, m.con_rest, m.con_compliance,
                                          m.con_kind, smp, self.ctrl, 1 if it == 0 else 0, h, self._omega[it],
                                          lam_in], outputs=[lam_out, nxt], device=dev)
                        lam_in, lam_out = lam_out, lam_in
                    else:
                        wp.launch(K.solve_distance_constraints, dim=n_con,
                                  inputs=[cur, self._w, m.con_i, m.con_j, m.con_rest, m.con_compliance,
                                          m.con_kind, smp, self.ctrl, 1 if it == 0 else 0, h],
                                  outputs=[self.lam, self.corr], device=dev)
                        wp.launch(K.apply_constraint_corrections, dim=n,
                                  inputs=[cur, older, self._w, self._relax, *gather, m.particle_con_offsets,
                                          m.particle_cons, self.corr, self._omega[it]], outputs=[nxt], device=dev)
                    older, cur, nxt = cur, nxt, older
            wp.launch(K.resolve_contacts, dim=n,
                      inputs=[cur, self.q_prev, m.particle_inv_mass, smp, m.tri_indices, self.candidates,
                              self.contact_point, self.contact_normal, self.contact_disp, self.ctrl],
                      outputs=[self.z], device=dev)
            wp.launch(K.finish_substep, dim=n,
                      inputs=[self.z, self.q_prev, smp, self.weld_group, m.weld_offsets, m.weld_members,
                              m.particle_hold_z, self.ctrl, h, self.max_speed], outputs=[self.x, self.qd], device=dev)
