"""``simulate``: dress a garment on the body at rest, move the body into a target pose, settle; -> ``Drape``."""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import warp as wp

from ..body import Body, Pose
from ..body.pose import as_pose
from ..errors import SimulationError
from .builder import GarmentBuilder
from .materials import Material
from .report import GATES, DrapeReport, body_face_parts, measure_drape, seam_gaps
from .solver import BodyCollider, ClothSolver

DEFAULT_RESOLUTION = 0.02  # m: ~2.5K vertices for the T-shirt; 0.01 gives the ~10K-vertex "default" benchmark mesh


@dataclass
class SimConfig:
    """Protocol settings (keyword-only in :func:`simulate`).

    Attributes:
        fps: Frames per second; one frame = one solver step [1/s].
        substeps: Solver substeps per frame.
        iterations: Constraint sweeps per substep (None: the solver's default for its method).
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
        dress_friction: Body friction while the seams close (the panels slide into place; the material's friction
            applies once they have welded).
        settle_damping: Velocity damping rate while dressing and settling [1/s] (these phases look for the
            static state, not the motion; the pose phase uses the material's damping).
        self_collision: Cloth-cloth repulsion.
    """

    fps: float = 60.0
    substeps: int = 20
    iterations: int | None = None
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
        try:
            with np.load(p, allow_pickle=False) as z:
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
             progress: bool = False) -> Drape:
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

    Returns:
        The drape; ``drape.report.failed`` names the failed gates (never silently bad).
    """
    import patterns

    cfg = config or SimConfig()
    body = Body.default() if body is None else body
    pose = as_pose(pose).clamped()
    pattern = patterns.load(garment)
    pm = patterns.mesh_pattern(pattern, resolution)
    from .fit import fit_placement

    positions = fit_placement(pm, body)
    rng = np.random.default_rng(seed)
    positions = positions + rng.normal(scale=1e-4, size=positions.shape)
    dev = wp.get_device(device)
    builder = GarmentBuilder(pm, body, material=material, positions=positions)
    model = builder.finalize(dev)
    solver = ClothSolver(model, method=cfg.method, substeps=cfg.substeps, iterations=cfg.iterations,
                         self_collision=cfg.self_collision)
    collider = BodyCollider(body, model.group_names, dev, vertices=body.rest_vertices)
    state = model.state()
    dt = 1.0 / cfg.fps
    report = DrapeReport()
    seam = model.seam_pairs_np

    def run_phase(name: str, max_frames: int, min_frames: int, before_frame) -> None:
        t0 = time.perf_counter()
        solver.motion(state, cfg.static_tol)  # reference positions for the first frame
        allowed = int(0.01 * model.particle_count)  # "static": the 99th percentile of displacement below static_tol
        calm = 0
        done_static = False
        bar = _progress(max_frames, f"{pattern.name}: {name}", progress)
        k = 0
        for k in range(max_frames):
            before_frame(k)
            solver.step(state, state, collider, dt)
            moving, bad = solver.motion(state, cfg.static_tol)
            bar.update(1)
            if bad:
                break
            calm = calm + 1 if moving <= allowed else 0
            if k + 1 >= min_frames and calm >= cfg.static_frames:
                done_static = True
                break
        bar.close()
        wp.synchronize_device(dev)
        report.frames[name] = k + 1
        report.wall_time_s[name] = time.perf_counter() - t0
        report.static[name] = done_static

    gates = GATES if gates is None else gates
    gap_limit = gates.get("seam_gap", ("", math.inf))[1] / 1000.0
    weld = {"gaps": None}

    # 1. dress in the rest pose: seams close over seam_close_s, attachments held for hold_s
    def dress_frame(k):
        t = (k + 1) * dt
        closing = len(seam) and t < cfg.seam_close_s + cfg.weld_after_s
        solver.set_gravity(0.0 if closing else 1.0)
        if len(seam):
            solver.set_seam_scale(1.0 - t / cfg.seam_close_s)
            refuse = None
            if not closing and weld["gaps"] is None:  # the weld engages: what did physics achieve?
                weld["gaps"] = seam_gaps(state.particle_q.numpy(), seam)
                refuse = open_seam_particles(model, seam, weld["gaps"], gap_limit)
            solver.weld_seams(not closing, refuse=refuse)
        solver.hold_attachments(t < cfg.hold_s)
        solver.set_friction(cfg.dress_friction if closing else model.material.friction)
        collider.hold_still()

    solver.set_damping(cfg.settle_damping)
    # never stop dressing before the seams have closed and welded
    dress_min = max(cfg.dress_min_s, (cfg.seam_close_s + cfg.weld_after_s + 0.1) if len(seam) else 0.0)
    dress_max = max(cfg.dress_max_s, dress_min)
    run_phase("dress", int(round(dress_max * cfg.fps)), int(round(dress_min * cfg.fps)), dress_frame)
    drops = panel_drops(positions, state.particle_q.numpy(), pm)  # did it stay where it was put on?
    solver.hold_attachments(False)
    solver.set_friction(model.material.friction)
    solver.rebuild_cloth_bvh(state)  # the dressed shape is far from the flat placement the BVH was built on
    # 2. pose: per-joint slerp from rest to the target over pose_s
    target_rot = body.joint_rotations(pose)
    rest_rot = body.joint_rotations(None)
    n_pose = int(round(cfg.pose_s * cfg.fps)) if body.posable and pose.joints else 0
    skinner = body.skinner(dev) if n_pose else None

    if n_pose:  # every frame's rotations and bone transforms in one batched call
        from ..body.pose import slerp_rotations

        fractions = [_smoothstep((k + 1) / n_pose) for k in range(n_pose)]
        pose_rots = slerp_rotations(rest_rot, target_rot, np.asarray(fractions))
        pose_transforms = body.bone_transforms(pose_rots)

    def pose_frame(k):
        verts = skinner.skin(pose_transforms[k], rotations=pose_rots[k])
        collider.move_to(verts, cfg.substeps)

    if n_pose:
        solver.set_damping(model.material.damping)
        run_phase("pose", n_pose, n_pose, pose_frame)
    # 3. settle
    solver.set_damping(cfg.settle_damping)
    collider.hold_still()
    if n_pose:
        solver.rebuild_cloth_bvh(state)
    run_phase("settle", int(round(cfg.settle_max_s * cfg.fps)), 1, lambda k: None)
    q = state.particle_q.numpy().astype(np.float64)
    body_v = collider.points.numpy().astype(np.float64)
    t0 = time.perf_counter()
    rep = measure_drape(q, model, collider.full, body_face_part=body_face_parts(body), weld_gaps=weld["gaps"],
                        dress_drops=drops, gates=gates)
    rep.frames, rep.wall_time_s, rep.static = report.frames, report.wall_time_s, report.static
    rep.wall_time_s["report"] = time.perf_counter() - t0
    from .. import __version__

    meta = dict(garment=pattern.name, pattern_hash=pattern.content_hash(), device=str(dev), seed=int(seed),
                solver=f"{solver.method}, {solver.substeps} substeps x {solver.iterations} sweeps",
                resolution=float(resolution), material=model.material.to_dict(), body=body.name,
                code_version=__version__)
    return Drape(vertices=q, faces=pm.faces.copy(), uv=pm.uv.copy(), vertex_panel=pm.vertex_panel.copy(),
                 body_vertices=body_v, body_faces=body.faces.copy(), pose=pose, report=rep, pattern_mesh=pm,
                 meta=meta)
