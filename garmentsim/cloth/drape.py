"""``simulate``: dress a garment on the body at rest, move the body into a target pose, settle; -> ``Drape``."""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import warp as wp

from ..body import Body, Pose
from ..body.pose import as_pose
from ..errors import SimulationError
from .builder import GarmentBuilder
from .materials import Material, get_material
from .model import concatenate_models
from .refine import lift_mesh
from .report import GATES, DrapeReport, body_face_parts, measure_drape, seam_gaps
from .solver import BodyCollider, ClothSolver, default_iterations, resolve_method

DEFAULT_RESOLUTION = 0.02  # m: ~2.5K vertices for the T-shirt; 0.01 gives the ~10K-vertex "default" benchmark mesh


@dataclass
class SimConfig:
    """Protocol settings (keyword-only in :func:`simulate`).

    Attributes:
        fps: Frames per second; one frame = one solver step [1/s].
        substeps: Solver substeps per frame (the dress phase's; the pose and settle phases': ``pose_substeps``).
        iterations: Constraint sweeps per substep (None: the solver's default for its method and the mesh resolution,
            :func:`garmentsim.cloth.solver.default_iterations`).
        pose_substeps, pose_iterations: The same for the pose and settle phases (None: :func:`phase_counts`; one of
            them given, the other is the dress's). The dress wants sweeps (seams close against the body); the motion
            wants small steps.
        method: Constraint solver, ``"auto"`` (Gauss-Seidel on the CPU, Jacobi on CUDA), ``"gauss-seidel"`` or
            ``"jacobi"`` (see :class:`ClothSolver`).
        seam_close_s: Time over which seam rest lengths shrink from their initial gap to 0 [s]; gravity is off
            until they have closed and welded, so panels cannot fall through the limbs they wrap.
        hold_s: Attachment edges are held at their height this long [s].
        dress_max_s, settle_max_s: Frame caps of the dress and settle phases [s].
        pose_s: Duration of the rest -> target pose transition [s].
        static_tol: A phase is static when the 99th percentile of per-frame vertex displacement stays below this [m]
            for ``static_frames`` frames.
        static_frames: See above.
        weld_after_s: The seams weld (their partners move as one) this long after they have closed [s].
        dress_friction: Body friction while the garment is put on: while the seams close and the attachment edges
            are held (the panels slide into place; the material's friction applies once both are over, so an edge
            stretched while the garment was held is not gripped by the body before it can relax).
        settle_damping: Velocity damping rate while dressing and settling [1/s] (these phases look for the
            static state, not the motion; the pose phase uses the material's damping).
        self_collision: Cloth-cloth repulsion.
        refine_from: Coarse-to-fine [m]: dress, pose and settle the garment on a mesh of this edge length, carry
            that drape onto the requested mesh (each vertex interpolated at its place on the pattern,
            :mod:`~garmentsim.cloth.refine`), weld its seams there, and settle the requested mesh in the target
            pose. ``None`` (default), or not coarser than the requested resolution: the requested mesh runs every
            phase itself. From 2 cm, the 1 cm T-shirt in ``walk`` takes 8.8 s on a 2-core CPU against 33.2 s
            (``benchmarks/bench_refine.py``); another valid drape, a few mm from the fine protocol's.
        refine_fallback: With ``refine_from``: a drape settled from the coarse one that fails a gate is made again
            by the requested mesh's own protocol (``drape.meta["refined_from"]["fell_back"]`` names the gates the
            coarse-to-fine drape failed); False: the coarse-to-fine drape is returned as it is.
    """

    fps: float = 60.0
    substeps: int = 20
    iterations: int | None = None
    pose_substeps: int | None = None
    pose_iterations: int | None = None
    method: str = "auto"
    seam_close_s: float = 0.6
    hold_s: float = 1.0
    dress_min_s: float = 1.0
    dress_max_s: float = 3.0
    pose_s: float = 1.5
    settle_max_s: float = 1.5
    static_tol: float = 5e-4
    static_frames: int = 5
    self_collision: bool = True
    weld_after_s: float = 0.2
    dress_friction: float = 0.0
    settle_damping: float = 8.0
    refine_from: float | None = None
    refine_fallback: bool = True


@dataclass(eq=False)
class Drape:
    """A simulated garment on its posed body.

    Attributes:
        vertices: (V, 3) float64 cloth positions [m], z-up.
        faces: (F, 3) int64 triangles.
        uv: (V, 2) float64 atlas UVs.
        pattern_mesh: The :class:`patterns.PatternMesh` (None after :meth:`load`; :attr:`vertex_panel` remains).
        vertex_panel: (V,) int32 panel index per vertex.
        body_vertices: (Vb, 3) float64 posed body [m]. body_faces: (Fb, 3) int64.
        pose: The target :class:`Pose`.
        report: The :class:`DrapeReport`.
        meta: garment name, pattern hash, device, seed, resolution, material, code version.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    vertex_panel: np.ndarray
    body_vertices: np.ndarray
    body_faces: np.ndarray
    pose: Pose
    report: DrapeReport
    pattern_mesh: object = None
    meta: dict = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return self.report.passed

    def save(self, path: str | os.PathLike, *, force: bool = False) -> Path:
        """Write an ``.npz`` (atomically; refuses to overwrite unless ``force``)."""
        from patterns.io_utils import atomic_write, check_output

        path = check_output(path, force)
        arrays = dict(vertices=self.vertices.astype(np.float32), faces=self.faces.astype(np.int32),
                      uv=self.uv.astype(np.float32), vertex_panel=self.vertex_panel.astype(np.int16),
                      body_vertices=self.body_vertices.astype(np.float32), body_faces=self.body_faces.astype(np.int32),
                      pose=np.array(self.pose.to_json()), report=np.array(self.report.to_json()),
                      meta=np.array(json.dumps(self.meta)))
        atomic_write(path, lambda tmp: np.savez_compressed(tmp, **arrays))
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> Drape:
        p = Path(path)
        if not p.is_file():
            raise SimulationError(f"file {p}: no such drape file")
        with open(p, "rb") as f:
            head = f.read(4)
        if head != b"PK\x03\x04":  # a drape is an .npz (zip) archive
            kind = "an empty file" if not head else (
                "a text file" if all(32 <= c < 127 or c in (9, 10, 13) for c in head) else "a binary file")
            raise SimulationError(f"file {p}: not a deepiron drape: it is {kind}, not the .npz archive "
                                  f"Drape.save writes")
        need = ("vertices", "faces", "uv", "vertex_panel", "body_vertices", "body_faces", "pose", "report", "meta")
        try:
            with np.load(p, allow_pickle=False) as z:
                missing = [k for k in need if k not in z.files]
                if missing:
                    raise SimulationError(f"file {p}: not a deepiron drape: the archive lacks {', '.join(missing)}")
                d = {k: z[k] for k in z.files}
            return cls(vertices=d["vertices"].astype(np.float64), faces=d["faces"].astype(np.int64),
                       uv=d["uv"].astype(np.float64), vertex_panel=d["vertex_panel"].astype(np.int32),
                       body_vertices=d["body_vertices"].astype(np.float64), body_faces=d["body_faces"].astype(np.int64),
                       pose=Pose.from_json(str(d["pose"])), report=DrapeReport.from_dict(json.loads(str(d["report"]))),
                       meta=json.loads(str(d["meta"])))
        except (KeyError, ValueError, OSError) as e:
            raise SimulationError(f"file {p}: not a deepiron drape ({e})") from None


def _smoothstep(t: float) -> float:
    t = min(max(t, 0.0), 1.0)
    return t * t * (3.0 - 2.0 * t)


def pose_frames(body: Body, pose, cfg: SimConfig) -> int:
    """Frames of the protocol's pose phase for ``body`` and the clamped ``pose``: ``round(pose_s * fps)``, or 0 when
    nothing moves (a static body, or the rest pose)."""
    return int(round(cfg.pose_s * cfg.fps)) if body.posable and pose.joints else 0


def pose_transition(body: Body, pose, frames: int) -> tuple[np.ndarray, np.ndarray]:
    """The protocol's rest -> ``pose`` transition in ``frames`` frames: the joint rotations slerped along a
    smoothstep, ending on the pose at the last frame. Returns the (frames, J, 3, 3) rotations and the (frames, J,
    4, 4) bone transforms (for :meth:`Skinner.skin`) at the end of every frame."""
    from ..body.pose import slerp_rotations

    fractions = np.asarray([_smoothstep((k + 1) / frames) for k in range(frames)])
    rots = slerp_rotations(body.joint_rotations(None), body.joint_rotations(pose), fractions)
    return rots, body.bone_transforms(rots)


def _progress(total: int, desc: str, enabled: bool):
    from tqdm.auto import tqdm

    # disable=None: on a terminal only, so logs of batch jobs stay readable
    return tqdm(total=total, desc=desc, disable=None if enabled else True, leave=False, unit="frame")


def panel_drops(placed: np.ndarray, dressed: np.ndarray, pattern_mesh) -> dict[str, float]:
    """Per panel, how far [m] it sank while dressing: the median of ``placed z - dressed z`` over its vertices
    (positions (V, 3) [m] before and after the dress phase, in the rest pose). A garment that is worn sinks by its
    slack; one that slides off the shoulders or falls off the waist sinks by tens of centimeters."""
    out = {}
    for pid, name in enumerate(pattern_mesh.panel_names):
        sel = pattern_mesh.vertex_panel == pid
        out[name] = float(np.median(placed[sel, 2] - dressed[sel, 2])) if sel.any() else 0.0
    return out


def open_seam_particles(model, seam_pairs: np.ndarray, gaps: np.ndarray, limit: float) -> np.ndarray:
    """(V,) bool: the particles of every seam group with a pair more than ``limit`` [m] apart (``gaps`` (S,) [m]):
    such a seam did not close, and welding it would hide that (the weld would snap it shut)."""
    refuse = np.zeros(model.particle_count, bool)
    bad = seam_pairs[gaps > limit].ravel()
    if len(bad):
        group = model.weld_group.numpy()
        open_groups = np.unique(group[bad])
        refuse = np.isin(group, open_groups[open_groups >= 0])
    return refuse


def simulate(garment="tshirt", body: Body | None = None, pose: Pose | str | None = "walk", *,
             resolution: float = DEFAULT_RESOLUTION, material: Material | str | None = None, device: str = "cpu",
             seed: int = 0, config: SimConfig | None = None, gates: dict | None = None,
             progress: bool = False, reuse_dress: bool = False) -> Drape:
    """Dress ``garment`` on ``body`` (default: :meth:`Body.default`), pose the body, settle; return a :class:`Drape`.

    Args:
        garment: ``"tshirt"``, ``"pants"``, a specification file path or a :class:`patterns.Pattern`.
        body: The body (default: anny female).
        pose: Target pose (named, :class:`Pose`, dict or JSON file); ``None`` or ``"a-pose"`` stays at rest.
        resolution: Mesh edge length [m].
        material: :class:`Material` or preset name (default by garment).
        device: Warp device, ``"cpu"`` or ``"cuda:0"``.
        seed: Seeds the sub-millimeter jitter of the initial placement (results are deterministic per device+seed).
        config: Protocol settings (:class:`SimConfig`).
        gates: Gate limits (default :data:`report.GATES`).
        progress: Show a tqdm bar per phase.
        reuse_dress: Keep this garment's dress (the rest-pose phase, the same for every pose) for later calls and
            start from a kept one (:func:`simulate_many`): re-draping one garment in pose after pose skips the dress
            of each but the first, and gives the same drape bit for bit (its report's dress frames and time are
            those of the call that made the dress).

    Returns:
        The drape; ``drape.report.failed`` names the failed gates (never silently bad). It is the same, bit for bit,
        as this sample's drape in any batch of :func:`simulate_many` on the same device.
    """
    return simulate_many([dict(garment=garment, pose=pose, seed=seed, material=material)], body,
                         resolution=resolution, device=device, config=config, gates=gates, progress=progress,
                         reuse_dress=reuse_dress)[0]


def phase_counts(cfg: SimConfig, device, resolution: float) -> tuple[tuple[int, int], tuple[int, int]]:
    """Solver substeps and constraint sweeps a frame, ``(dress, pose)``: the dress phase's, and the pose and settle
    phases'.

    The dress phase runs ``cfg.substeps`` x ``cfg.iterations`` (default :func:`~garmentsim.cloth.solver.
    default_iterations`). So do the others, except with the CPU's Gauss-Seidel sweeps on a mesh finer than 2 cm
    when neither count is given: they take ``ceil(substeps * 2 cm / h)`` substeps of one sweep more than the 2 cm
    mesh's 4 (at 1 cm 40 of 5: 1.25x the dress's work a frame), in smaller steps. Under a motion, strain that the
    sweeps of a substep cannot carry away stays where it is (the body's friction holds it); 1 cm pants in ``walk``
    with 20 substeps of 8 sweeps ended with a crotch edge 44.7 % stretched, with 40 of 4 at 37 %, 40 of 5 at 35.9 %
    (seeds 13 and 23 of the 1 cm sweep: 44.4 -> 26.3 % and 45.3 -> 21.4 % with 40 of 5), and 30 of 6 tore the crotch
    again (41.8 %). The fifth sweep settles the 1 cm T-shirt in ``walk`` in 15 frames, where with 4 a sleeve hem
    fluttered to the 90-frame cap. At 1.5 cm (27 of 5) the first 6 sweep poses of each garment pass. The
    dress stays as it was: with 40 of 4 there, 5 of the sweep's first 10 dresses left an inseam open.
    ``cfg.pose_substeps`` and ``cfg.pose_iterations`` override the pose counts (one of them given, the other is the
    dress's); ``cfg.iterations`` given, every phase runs the counts given.
    """
    from .solver import REFERENCE_RESOLUTION

    method = resolve_method(cfg.method, device)
    its = default_iterations(method, resolution) if cfg.iterations is None else cfg.iterations
    dress = (int(cfg.substeps), int(its))
    sub, it = dress
    if (method == "gauss-seidel" and cfg.iterations is None and resolution < REFERENCE_RESOLUTION - 1e-12
            and cfg.pose_substeps is None and cfg.pose_iterations is None and cfg.substeps >= 1):
        sub = int(np.ceil(cfg.substeps * REFERENCE_RESOLUTION / resolution - 1e-9))
        it = default_iterations(method, REFERENCE_RESOLUTION) + 1  # one more: the settle of the 1 cm walk T-shirt
    pose = (int(sub if cfg.pose_substeps is None else cfg.pose_substeps),
            int(it if cfg.pose_iterations is None else cfg.pose_iterations))
    if min(*dress, *pose) < 1:
        raise SimulationError(f"substeps and iterations must be at least 1 (got dress {dress}, pose {pose})")
    return dress, pose


def _keep_latest(cache: dict, n: int) -> None:
    """Drop a cache's oldest entries (dicts keep insertion order) until ``n`` are left."""
    while len(cache) > n:
        cache.pop(next(iter(cache)))


_PLACED: dict = {}  # (pattern hash, resolution, id(body)) -> (body, pattern mesh, placement); the body checks identity


def _placed_mesh(pattern, resolution: float, body: Body, pattern_hash: str | None = None):
    """The pattern meshed and fitted on the body, computed once per garment, resolution and body: every pose of a
    dataset (and every batch of it) reuses it, and with the same mesh object the builder's topology cache too. The
    mesh and placement are read only."""
    import patterns

    from .fit import fit_placement

    key = (pattern_hash or pattern.content_hash(), float(resolution), id(body))
    hit = _PLACED.get(key)
    if hit is None or hit[0] is not body:
        pm = patterns.mesh_pattern(pattern, resolution)
        hit = _PLACED[key] = (body, pm, fit_placement(pm, body))
        _keep_latest(_PLACED, 8)
    return hit[1], hit[2]


@dataclass(eq=False)
class Dressed:
    """A garment dressed on the body at rest: the solver state at the end of the protocol's dress phase, so that
    many poses of one garment can start from one dress (:func:`simulate_many` with ``reuse_dress=True``). A sample
    started from it goes on exactly as the full protocol goes on after that dress (bit for bit, same device).

    Attributes:
        key: What the dress depends on (pattern hash, resolution, body, material, seed, device, protocol, gap limit).
        q: (V, 3) float32 positions [m]. qd: (V, 3) float32 velocities [m/s].
        refused: (V,) bool the seam particles the weld refused (their seam was still open when it engaged).
        ctrl: (CTRL_SIZE,) float32 the solver's switches for the sample at the end of the dress.
        weld_gaps: (S,) float64 seam-pair gaps when the weld engaged [m] (None: no seams).
        drops: Per-panel sinking while dressing [m].
        frames: Frames the dress took. wall_time_s: Its wall time [s] (of the run that made it). static: Ended static.
    """

    key: tuple
    q: np.ndarray
    qd: np.ndarray
    refused: np.ndarray
    ctrl: np.ndarray
    weld_gaps: np.ndarray | None
    drops: dict
    frames: int
    wall_time_s: float
    static: bool

    def failed(self, gates: dict | None = None) -> list[str]:
        """The dressing gates this dress fails already (``seam_gap``: a seam still open when the weld engaged;
        ``slid``: a panel that sank while dressing), whatever the pose: every pose started from it would fail them."""
        gates = GATES if gates is None else gates
        out = []
        if not np.isfinite(self.q).all():  # a blow-up: every pose from it would fail
            return ["nan"]
        if "seam_gap" in gates and self.weld_gaps is not None and len(self.weld_gaps) and \
                1000.0 * float(self.weld_gaps.max()) > gates["seam_gap"][1]:
            out.append("seam_gap")
        if "slid" in gates and self.drops and 1000.0 * max(self.drops.values()) > gates["slid"][1]:
            out.append("slid")
        return out


_DRESSED: dict = {}  # Dressed.key -> (body, Dressed); least recently used first, at most DRESS_CACHE entries
DRESS_CACHE = 16


def _dress_key(pattern, resolution: float, body: Body, job: dict, dev, cfg: SimConfig, gap_limit: float) -> tuple:
    """What a dress depends on: the pattern, mesh resolution, body (its identity, checked against the cached body),
    material, seed, device, protocol settings and the seam-gap limit (the weld refuses seams above it)."""
    from .materials import get_material

    mat = get_material(job.get("material"), pattern)
    return (job.get("pattern_hash") or pattern.content_hash(), float(resolution), id(body),
            repr(sorted(mat.to_dict().items())),
            int(job.get("seed", 0)), str(dev), repr(cfg), float(gap_limit))


class _Sample:
    """One garment of a batch and its own protocol: dress, pose, settle, each phase ending on its own frame (static,
    or its length); the batch steps every sample at once and asks each what to set before the next frame."""

    PHASES = ("dress", "pose", "settle")

    def __init__(self, index: int, job: dict, body: Body, resolution: float, dev, cfg: SimConfig, *,
                 dressed: Dressed | None = None, dress_key: tuple | None = None, coarse: Drape | None = None):
        import patterns

        self.index, self.body, self.cfg = index, body, cfg
        self.dressed, self.dress_key = dressed, dress_key  # start from this dress / record the dress under this key
        self.coarse = coarse  # start from this coarser drape of the same job, settling in its pose (refine_from)
        self.pose = as_pose(job.get("pose", "walk")).clamped()
        self.seed = int(job.get("seed", 0))
        self.pattern = patterns.load(job.get("garment", "tshirt"))
        self.pattern_hash = job.get("pattern_hash") or self.pattern.content_hash()
        self.pm, placed = _placed_mesh(self.pattern, resolution, body, self.pattern_hash)
        self.positions, self.model = _sample_model(self.pm, placed, body, self.seed, job.get("material"))
        self.seam = self.model.seam_pairs_np
        self.report = DrapeReport()
        self.weld_gaps = None
        self.drops = None
        self.phase = -1
        self.done = False
        n_pose = pose_frames(body, self.pose, cfg)
        self.n_pose = n_pose
        if n_pose:  # every frame's rotations and bone transforms in one batched call (or computed ahead)
            pre = job.get("transition")
            J = len(body.joint_names)
            if pre is not None and pre[0].shape == (n_pose, J, 3, 3) and pre[1].shape == (n_pose, J, 4, 4):
                self.pose_rots, self.pose_transforms = pre
            else:
                self.pose_rots, self.pose_transforms = pose_transition(body, self.pose, n_pose)
            self.skinner = body.skinner(dev)
        self.dress_min = max(cfg.dress_min_s, (cfg.seam_close_s + cfg.weld_after_s + 0.1) if len(self.seam) else 0.0)
        self.dress_max = max(cfg.dress_max_s, self.dress_min)

    def bind(self, batch) -> None:
        self.batch = batch
        self.a, self.b = batch.model.sample_particles[self.index], batch.model.sample_particles[self.index + 1]

    def q(self) -> np.ndarray:
        """(V, 3) float32 current positions [m] (a copy of this sample's slice only)."""
        return self.batch.state.particle_q[self.a:self.b].numpy()

    # ------------------------------------------------------------ phases
    def start(self, phase: int) -> None:
        """Settings at the start of a phase (after the previous phase's last frame)."""
        cfg, solver, s = self.cfg, self.batch.solver, self.index
        mat = self.model.material
        self.phase, self.k, self.calm, self.t0 = phase, 0, 0, time.perf_counter()
        name = self.PHASES[phase]
        if name == "dress" and self.coarse is not None:
            self._start_from_coarse(self.coarse)
            return
        if name == "dress" and self.dressed is not None:
            self._restore(self.dressed)
            return
        if name == "dress":
            self.limits = (int(round(self.dress_max * cfg.fps)), int(round(self.dress_min * cfg.fps)))
            solver.set_damping(cfg.settle_damping, sample=s)
        elif name == "pose":
            self.limits = (self.n_pose, self.n_pose)
            solver.set_damping(mat.damping, sample=s)
        else:
            self.limits = (int(round(cfg.settle_max_s * cfg.fps)), 1)
            solver.set_damping(cfg.settle_damping, sample=s)
            self.batch.collider.hold_still(s)
        self.bar = _progress(self.limits[0], f"{self.pattern.name} #{s}: {name}", self.batch.progress)

    def _restore(self, d: Dressed) -> None:
        """Start from a dress made before: its state and switches, its dress-phase records; then the next phase."""
        solver, s = self.batch.solver, self.index
        if d.q.shape != (self.b - self.a, 3):
            raise SimulationError(f"the dress has {len(d.q)} vertices, the garment {self.b - self.a}")
        self.batch.state.particle_q[self.a:self.b].assign(d.q)
        self.batch.state.particle_qd[self.a:self.b].assign(d.qd)
        solver.weld_seams(True, refuse=d.refused, sample=s)  # the dress's refusals (its switches come next)
        solver._ctrl_np[s] = d.ctrl
        solver._ctrl_dirty = True
        self.weld_gaps, self.drops = d.weld_gaps, d.drops
        self.report.frames["dress"], self.report.wall_time_s["dress"] = d.frames, d.wall_time_s
        self.report.static["dress"] = d.static
        solver.rebuild_cloth_bvh(sample=s)
        self.start(1 if self.n_pose else 2)

    def _start_from_coarse(self, c: Drape) -> None:
        """Start from a coarser drape of this job (:attr:`SimConfig.refine_from`): this mesh carried to where the
        coarse one hangs, at rest, on the body in the coarse drape's pose; the seams' gaps measured there and the
        closed ones welded (an open one is refused the weld, as in the dress); then the settle phase. The dress and
        pose records are the coarse drape's."""
        solver, s, t0 = self.batch.solver, self.index, time.perf_counter()
        if c.pattern_mesh is None:
            raise SimulationError("the coarse drape has no pattern mesh to carry onto the fine one")
        q = lift_mesh(c.pattern_mesh, c.vertices, self.pm).astype(np.float32)
        self.batch.state.particle_q[self.a:self.b].assign(q)
        self.batch.state.particle_qd[self.a:self.b].assign(np.zeros_like(q))
        collider = self.batch.collider
        collider.move_to(np.asarray(c.body_vertices, np.float32), sample=s)
        collider.hold_still(s)
        solver.set_gravity(1.0, sample=s)
        solver.hold_attachments(False, sample=s)
        solver.set_friction(self.model.material.friction, sample=s)
        if len(self.seam):
            solver.set_seam_scale(0.0, sample=s)
            self.weld_gaps = seam_gaps(q, self.seam)
            solver.weld_seams(True, refuse=open_seam_particles(self.model, self.seam, self.weld_gaps,
                                                               self.batch.gap_limit), sample=s)
        mm = c.report.dress_drop_mm  # the slid gate: how far the coarse dress sank
        self.drops = {k: v / 1000.0 for k, v in mm.items()} if mm else None
        r = c.report
        for name in ("dress", "pose", "settle"):
            if name in r.frames:
                key = name if name != "settle" else "coarse settle"
                self.report.frames[key] = r.frames[name]
                self.report.wall_time_s[key] = r.wall_time_s.get(name, 0.0)
                self.report.static[key] = r.static.get(name, False)
        self.report.wall_time_s["lift"] = time.perf_counter() - t0
        solver.rebuild_cloth_bvh(sample=s)
        self.start(2)

    def before_frame(self) -> None:
        cfg, solver, s, k = self.cfg, self.batch.solver, self.index, self.k
        name = self.PHASES[self.phase]
        if name == "dress":
            dt = 1.0 / cfg.fps
            t = (k + 1) * dt
            closing = len(self.seam) and t < cfg.seam_close_s + cfg.weld_after_s
            solver.set_gravity(0.0 if closing else 1.0, sample=s)
            if len(self.seam):
                solver.set_seam_scale(1.0 - t / cfg.seam_close_s, sample=s)
                refuse = None
                if not closing and self.weld_gaps is None:  # the weld engages: what did physics achieve?
                    self.weld_gaps = seam_gaps(self.q(), self.seam)
                    refuse = open_seam_particles(self.model, self.seam, self.weld_gaps, self.batch.gap_limit)
                solver.weld_seams(not closing, refuse=refuse, sample=s)
            held = t < cfg.hold_s
            solver.hold_attachments(held, sample=s)
            solver.set_friction(cfg.dress_friction if closing or held else self.model.material.friction, sample=s)
            self.batch.collider.hold_still(s)
        elif name == "pose":
            target = self.batch.collider.target(s)
            if self.batch.skin is not None:  # the batch skins every posing sample in one launch
                self.batch.skin_frames[s] = k
            else:
                self.skinner.skin(self.pose_transforms[k], rotations=self.pose_rots[k], out=target)

    def after_frame(self, moving: int, bad: int) -> None:
        """Count the frame; end the phase when it is static (past its minimum) or at its length, or on a blow-up."""
        self.k += 1
        self.bar.update(1)
        max_frames, min_frames = self.limits
        allowed = int(0.01 * self.model.particle_count)  # "static": 99th percentile of displacement below tol
        static = False
        if not bad:
            self.calm = self.calm + 1 if moving <= allowed else 0
            static = self.k >= min_frames and self.calm >= self.cfg.static_frames
        if bad or static or self.k >= max_frames:
            self.finish_phase(static)

    def finish_phase(self, static: bool) -> None:
        name = self.PHASES[self.phase]
        self.bar.close()
        self.report.frames[name] = self.k
        self.report.wall_time_s[name] = time.perf_counter() - self.t0
        self.report.static[name] = static
        solver, s = self.batch.solver, self.index
        if name == "dress":
            self.drops = panel_drops(self.positions, self.q(), self.pm)  # did it stay where it was put on?
            solver.hold_attachments(False, sample=s)
            solver.set_friction(self.model.material.friction, sample=s)
            solver.rebuild_cloth_bvh(sample=s)  # the dressed shape is far from the flat placement
            if self.dress_key is not None:  # kept for the poses that start from this dress
                a, b = self.a, self.b
                self.made_dress = Dressed(
                    key=self.dress_key, q=self.q().copy(), qd=self.batch.state.particle_qd[a:b].numpy().copy(),
                    refused=(solver.weld_group[a:b].numpy() < 0) & (self.batch.model.weld_group[a:b].numpy() >= 0),
                    ctrl=solver._ctrl_np[s].copy(),
                    weld_gaps=None if self.weld_gaps is None else self.weld_gaps.copy(), drops=dict(self.drops),
                    frames=self.k, wall_time_s=self.report.wall_time_s["dress"], static=static)
                self.done = True  # a dress-only sample: it is frozen here
                solver.set_active(False, sample=s)
                return
            self.start(1 if self.n_pose else 2)
        elif name == "pose":
            solver.rebuild_cloth_bvh(sample=s)
            self.start(2)
        else:
            self.done = True
            solver.set_active(False, sample=s)  # frozen: the others go on without moving it
            self.final_q = self.q().astype(np.float64)
            self.final_body = self.batch.collider.sample_points(s).astype(np.float64)

    def drape(self, gates: dict, dev) -> Drape:
        t0 = time.perf_counter()
        rep = measure_drape(self.final_q, self.model, self.batch.collider.full_mesh(self.index),
                            body_face_part=body_face_parts(self.body), weld_gaps=self.weld_gaps,
                            dress_drops=self.drops, gates=gates)
        rep.frames, rep.wall_time_s, rep.static = self.report.frames, self.report.wall_time_s, self.report.static
        rep.wall_time_s["report"] = time.perf_counter() - t0
        from .. import __version__

        solver = self.batch.solver
        desc = f"{solver.method}, {solver.substeps} substeps x {solver.iterations} sweeps"
        if self.batch.dress_counts != (solver.substeps, solver.iterations):
            desc += " (dress: {} x {})".format(*self.batch.dress_counts)
        meta = dict(garment=self.pattern.name, pattern_hash=self.pattern_hash, device=str(dev),
                    seed=self.seed, solver=desc,
                    resolution=float(self.batch.resolution), material=self.model.material.to_dict(),
                    body=self.body.name, code_version=__version__, batch=self.batch.model.sample_count)
        pm = self.pm
        return Drape(vertices=self.final_q, faces=pm.faces.copy(), uv=pm.uv.copy(),
                     vertex_panel=pm.vertex_panel.copy(), body_vertices=self.final_body,
                     body_faces=self.body.faces.copy(), pose=self.pose, report=rep, pattern_mesh=pm, meta=meta)


class _Batch:
    """The shared solver, collider and state of :func:`simulate_many`."""

    def __init__(self, samples: list[_Sample], resolution: float, dev, cfg: SimConfig, gates: dict, progress: bool,
                 counts: tuple[int, int], dress_counts: tuple[int, int] | None = None):
        self.samples, self.resolution, self.progress = samples, resolution, progress
        self.dress_counts = dress_counts or counts  # (substeps, sweeps) the dress ran with, for the drapes' records
        self.model = _batch_model([x.model for x in samples], dev)
        self.solver = ClothSolver(self.model, method=cfg.method, substeps=counts[0], iterations=counts[1],
                                  self_collision=cfg.self_collision)
        self.collider = _take_collider([x.body for x in samples], self.model.group_names, dev)
        self.state = self.solver.state()  # the solver's own arrays: stepped in place
        self.gap_limit = gates.get("seam_gap", ("", math.inf))[1] / 1000.0
        # the pose transitions of every sample on the device once, skinned in one launch a frame (one body, no pose
        # correctives); else each sample skins its own body every frame
        body = samples[0].body
        self.skin, self.skin_frames = None, np.full(len(samples), -1, np.int32)
        if any(x.n_pose for x in samples) and body.correctives is None and all(x.body is body for x in samples):
            from ..body.skinning import BatchSkinner

            self.skin = BatchSkinner(body.skinner(dev), [x.pose_transforms if x.n_pose else np.zeros((0, 4, 4))
                                                         for x in samples], self.collider.offsets[:-1])
        for x in samples:
            x.bind(self)

    def release(self) -> None:
        """Give the collider back for the next batch of the same bodies (call once every drape is measured)."""
        _give_collider(self.collider)
        self.collider = None

    def run(self, cfg: SimConfig) -> None:
        dt = 1.0 / cfg.fps
        for x in self.samples:
            x.start(0)
        self.solver.sample_motion(self.state, cfg.static_tol)  # reference positions for the first frame
        while True:
            live = [x for x in self.samples if not x.done]
            if not live:
                break
            for x in live:
                x.before_frame()
            if self.skin is not None and (self.skin_frames >= 0).any():
                self.skin.skin(self.skin_frames, self.collider.next_points)
                self.skin_frames[:] = -1
            self.collider.update(self.solver.substeps)  # the bodies that move this frame, all at once
            self.solver.step(self.state, self.state, self.collider, dt)
            counts = self.solver.sample_motion(self.state, cfg.static_tol)
            for x in live:
                x.after_frame(int(counts[x.index, 0]), int(counts[x.index, 1]))


_COLLIDERS: dict = {}  # (device, group names, body ids) -> (bodies, BodyCollider) not in use; the latest COLLIDER_CACHE
COLLIDER_CACHE = 2  # a dataset's full batches and its last, smaller one; ~5.4 MiB a sample of the default body


_MODELS: dict = {}  # (id(pattern mesh), id(body), seed, material) -> (pattern mesh, body, positions, model); latest 8
_BATCH_MODELS: dict = {}  # (device, sample model ids) -> (sample models, batched ClothModel); latest COLLIDER_CACHE


def _sample_model(pm, placed: np.ndarray, body: Body, seed: int, material):
    """A sample's initial positions (V, 3) [m] (the placement jittered by its seed) and single-sample model, built
    on the host (the batch concatenates every sample's arrays there and uploads them once); the same garment, body,
    seed and material give the same, kept (a shared-dress dataset's poses all have one). Both are read only."""
    mat = get_material(material, pm.pattern)
    key = (id(pm), id(body), int(seed), mat)  # a Material is frozen: equal fabrics, one key
    hit = _MODELS.get(key)
    if hit is not None and hit[0] is pm and hit[1] is body:
        return hit[2], hit[3]
    positions = placed + np.random.default_rng(seed).normal(scale=1e-4, size=placed.shape)
    model = GarmentBuilder(pm, body, material=mat, positions=positions).finalize("cpu")
    _MODELS[key] = (pm, body, positions, model)
    _keep_latest(_MODELS, 8)
    return positions, model


def _batch_model(models: list, dev):
    """The samples' models concatenated on ``dev`` (:func:`concatenate_models`); the same sample models in the same
    order give the one made before (a dataset's batches of one shared dress), read only like its parts."""
    key = (str(dev), tuple(id(m) for m in models))
    hit = _BATCH_MODELS.get(key)
    if hit is not None and all(a is b for a, b in zip(hit[0], models, strict=True)):
        return hit[1]
    model = concatenate_models(models, dev)
    _BATCH_MODELS[key] = (list(models), model)
    _keep_latest(_BATCH_MODELS, COLLIDER_CACHE)
    return model


def clear_caches() -> None:
    """Forget what :func:`simulate_many` keeps between calls: the meshed and fitted patterns and their model
    topologies, the dresses of ``reuse_dress``, the samples' and batches' models and the last batches' body colliders
    (these hold device memory: ~5.4 MiB a sample of the default body, ~0.7 GiB for a batch of 128), e.g. before other
    GPU work once a dataset is made."""
    from .builder import _TOPOLOGY

    _TOPOLOGY.clear()
    _PLACED.clear()
    _DRESSED.clear()
    _COLLIDERS.clear()
    _MODELS.clear()
    _BATCH_MODELS.clear()


def _collider_key(bodies: list[Body], group_names, dev) -> tuple:
    return str(dev), tuple(tuple(g) for g in group_names), tuple(id(b) for b in bodies)


def _take_collider(bodies: list[Body], group_names, dev) -> BodyCollider:
    """A collider of these bodies at rest: the one a previous batch of the same bodies and groups gave back, reset
    (a dataset's batches all wear one body: building a batch's collision meshes costs ~1.2 s at 128 samples on an
    H200), else a new one. It is out of the cache while a batch uses it, so concurrent calls never share one."""
    hit = _COLLIDERS.pop(_collider_key(bodies, group_names, dev), None)
    if hit is not None and len(hit[0]) == len(bodies) and all(a is b for a, b in zip(hit[0], bodies, strict=True)):
        hit[1].reset()
        return hit[1]
    return BodyCollider(bodies, group_names, dev)


def _give_collider(collider: BodyCollider) -> None:
    key = _collider_key(collider.bodies, collider.group_names, collider.device)
    _COLLIDERS.pop(key, None)
    _COLLIDERS[key] = (collider.bodies, collider)
    _keep_latest(_COLLIDERS, COLLIDER_CACHE)


def _with_patterns(jobs: list[dict]) -> list[dict]:
    """The jobs with each garment loaded as a :class:`patterns.Pattern`, every distinct name or file once, and its
    ``pattern_hash`` (a dataset batch of one garment loads, validates and hashes its specification once, not once
    per pose: 10 ms a pose)."""
    import patterns

    loaded: dict = {}
    out = []
    for job in jobs:
        g = job.get("garment", "tshirt")
        key = id(g) if isinstance(g, patterns.Pattern) else str(g)
        if key not in loaded:
            p = patterns.load(g)
            loaded[key] = (p, p.content_hash())
        out.append(dict(job, garment=loaded[key][0], pattern_hash=loaded[key][1]))
    return out


def check_refine_from(value, name: str = "refine_from") -> float | None:
    """``value`` (:attr:`SimConfig.refine_from`) as a float, None kept; raises SimulationError naming ``name``
    (e.g. the CLI's ``--refine-from``) unless it is a positive, finite edge length [m]."""
    if value is None:
        return None
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise SimulationError(f"{name} must be a positive edge length in meters, got {value}")
    return v


def check_jobs(jobs: list[dict], resolution: float) -> list[dict]:
    """The jobs of :func:`simulate_many` with their patterns loaded (:func:`_with_patterns`) once each garment, and
    every pose, material and the mesh resolution checked: cheap, so a bad one is refused before the body is built
    or anything is meshed.

    Raises:
        PatternError: an unknown garment, a bad specification, or a resolution whose mesh would be too large
            (:func:`patterns.mesh.check_resolution`, naming :data:`DEFAULT_RESOLUTION`).
        BodyError: a bad pose. SimulationError: an unknown material.
    """
    from patterns.mesh import check_resolution

    jobs = _with_patterns(jobs)
    for pattern in {id(j["garment"]): j["garment"] for j in jobs}.values():
        check_resolution(pattern, resolution, default=DEFAULT_RESOLUTION)
    for job in jobs:
        as_pose(job.get("pose", "walk"))
        get_material(job.get("material"), job["garment"])
    return jobs


def _dress_many(jobs: list[dict], body: Body, resolution: float, dev, cfg: SimConfig, gates: dict, size: int,
                progress: bool, cache: bool = True) -> list[Dressed]:
    """The dress of every job, from the cache or simulated: one dress-only sample per distinct dress, batched
    (``cache=False``: simulated, and not kept)."""
    import patterns

    gap_limit = gates.get("seam_gap", ("", math.inf))[1] / 1000.0
    keys = [_dress_key(patterns.load(j.get("garment", "tshirt")), resolution, body, j, dev, cfg, gap_limit)
            for j in jobs]
    found: dict = {}
    todo = {}
    for k, job in zip(keys, jobs, strict=True):
        hit = _DRESSED.get(k) if cache else None
        if hit is not None and hit[0] is body:
            found[k] = hit[1]
            _DRESSED[k] = _DRESSED.pop(k)  # most recently used last
        elif k not in todo:
            todo[k] = dict(job, pose=None)  # the dress does not depend on the pose: no pose transition to set up
    items = list(todo.items())
    for first in range(0, len(items), size):
        chunk = items[first:first + size]
        samples = [_Sample(i, job, body, resolution, dev, cfg, dress_key=k) for i, (k, job) in enumerate(chunk)]
        batch = _Batch(samples, resolution, dev, cfg, gates, progress, phase_counts(cfg, dev, resolution)[0])
        batch.run(cfg)
        batch.release()
        for x in samples:
            found[x.dress_key] = x.made_dress
            if cache:
                _DRESSED.pop(x.dress_key, None)
                _DRESSED[x.dress_key] = (body, x.made_dress)
    _keep_latest(_DRESSED, DRESS_CACHE)  # only now: this call's dresses are all in hand
    return [found[k] for k in keys]


def dress_garment(garment="tshirt", body: Body | None = None, *, resolution: float = DEFAULT_RESOLUTION,
                  device: str = "cpu", seed: int = 0, material: Material | str | None = None,
                  config: SimConfig | None = None, gates: dict | None = None, progress: bool = False) -> Dressed:
    """The garment dressed on the body at rest (the protocol's dress phase; see :class:`Dressed`), kept in memory:
    :func:`simulate_many` with ``reuse_dress=True`` starts every pose of the same garment, seed and material from
    it. Arguments as in :func:`simulate`."""
    cfg = config or SimConfig()
    job = check_jobs([dict(garment=garment, seed=seed, material=material)], resolution)[0]
    body = Body.default() if body is None else body
    gates = GATES if gates is None else gates
    return _dress_many([job], body, resolution, wp.get_device(device), cfg, gates, 1, progress)[0]


def simulate_many(jobs: list[dict], body: Body | None = None, *, resolution: float = DEFAULT_RESOLUTION,
                  device: str = "cpu", config: SimConfig | None = None, gates: dict | None = None,
                  batch_size: int | None = None, progress: bool = False, reuse_dress: bool = False) -> list[Drape]:
    """Simulate several garments at once: every sample runs the protocol of :func:`simulate` (dress, pose, settle,
    each phase ending when that sample is static), all of them stepped together in the same kernel launches. On a GPU,
    where a frame's cost hardly grows with the number of particles, a batch of N costs about one sample's time.
    Each drape is bit for bit the one :func:`simulate` gives for its job on the same device.

    Args:
        jobs: One dict per sample: ``garment`` (as in :func:`simulate`, default ``"tshirt"``), ``pose`` (default
            ``"walk"``), ``seed`` (default 0), ``material`` (default by garment). Garments may differ. Optionally
            ``transition``: the pose's :func:`pose_transition` over the protocol's :func:`pose_frames`,
            computed ahead (the dataset generator's pose workers do, off the simulation loop); it must be that
            function's result for this body and pose (only its shape is checked).
        body: The body every sample wears its garment on (default: anny female).
        resolution: Mesh edge length [m].
        device: Warp device.
        config: Protocol settings (:class:`SimConfig`).
        gates: Gate limits (default :data:`report.GATES`).
        batch_size: Samples stepped together (default: all); larger lists run in consecutive batches. The
            batch's body collider is kept for the next call with the same bodies (:func:`clear_caches` frees it).
        progress: tqdm bars per sample and phase.
        reuse_dress: Dress each distinct garment (garment, seed, material) once and start all its poses from that
            dress (the dress phase is the same for every pose: it happens on the body at rest). The dress is kept in
            memory for later calls too (up to 16). Each drape is bit for bit the one :func:`simulate` gives for its
            job; only the dress's frames are not simulated again (its report's dress time is the first run's, and
            ``meta["dress_reused"]`` says so).

    Returns:
        The drapes, in the order of ``jobs``.
    """
    cfg = config or SimConfig()
    jobs = check_jobs(jobs, resolution)  # a bad garment, pose, material or resolution costs no body build
    coarse_res = check_refine_from(cfg.refine_from)
    dev = wp.get_device(device)
    body = Body.default() if body is None else body
    gates = GATES if gates is None else gates
    size = max(int(batch_size or len(jobs)), 1)
    out: list[Drape] = []
    if coarse_res is not None and coarse_res > resolution * (1 + 1e-6):
        coarse = simulate_many(jobs, body, resolution=coarse_res, device=device,
                               config=replace(cfg, refine_from=None), gates=gates, batch_size=batch_size,
                               progress=progress, reuse_dress=reuse_dress)
        counts = phase_counts(cfg, dev, resolution)[1]  # the fine mesh settles with its protocol's pose counts
        for first in range(0, len(jobs), size):
            samples = [_Sample(k, job, body, resolution, dev, cfg, coarse=coarse[first + k])
                       for k, job in enumerate(jobs[first:first + size])]
            batch = _Batch(samples, resolution, dev, cfg, gates, progress, counts)
            batch.run(cfg)
            wp.synchronize_device(dev)
            for x, c in zip(samples, coarse[first:first + size], strict=True):
                d = x.drape(gates, dev)
                d.meta["refined_from"] = dict(resolution=coarse_res, solver=c.meta["solver"],
                                              passed=bool(c.report.passed), failed=list(c.report.failed))
                d.meta["dress_reused"] = bool(c.meta.get("dress_reused", False))
                out.append(d)
            batch.release()
        again = [k for k, d in enumerate(out) if d.report.failed] if cfg.refine_fallback else []
        if again:  # where the drape settled from the coarse one fails a gate: the fine protocol itself
            fine = simulate_many([jobs[k] for k in again], body, resolution=resolution, device=device,
                                 config=replace(cfg, refine_from=None), gates=gates, batch_size=batch_size,
                                 progress=progress, reuse_dress=reuse_dress)
            for k, d in zip(again, fine, strict=True):
                d.meta["refined_from"] = dict(out[k].meta["refined_from"], fell_back=list(out[k].report.failed),
                                              refined_s=float(sum(out[k].report.wall_time_s.values())))
                out[k] = d
        return out
    dressed = [None] * len(jobs)
    dress_counts, pose_counts = phase_counts(cfg, dev, resolution)
    if reuse_dress or dress_counts != pose_counts:  # a dress of its own, then the poses start from it
        dressed = _dress_many(jobs, body, resolution, dev, cfg, gates, size, progress, cache=reuse_dress)
    for first in range(0, len(jobs), size):
        samples = [_Sample(k, job, body, resolution, dev, cfg, dressed=dressed[first + k])
                   for k, job in enumerate(jobs[first:first + size])]
        batch = _Batch(samples, resolution, dev, cfg, gates, progress, pose_counts, dress_counts)
        batch.run(cfg)
        wp.synchronize_device(dev)
        for x in samples:
            d = x.drape(gates, dev)
            d.meta["dress_reused"] = reuse_dress and x.dressed is not None
            out.append(d)
        batch.release()
    return out
