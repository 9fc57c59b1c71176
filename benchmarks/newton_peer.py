"""Newton (``pip install newton==1.8.0``) as a peer cloth solver, for speed/quality comparisons with ours.

    python benchmarks/newton_peer.py [--device cpu|cuda:0] [--solver vbd|style3d|both]

runs the smoke test: a 0.6 m square grid cloth dropped onto a sphere of radius 0.25 m.

Run it from outside any ``newton/`` package folder: that package's ``math.py`` shadows the standard library.

:func:`run_newton` builds one Newton model per call: the cloth (particles, triangles, bending edges) plus the body as
a static triangle-mesh shape (``body=-1``), contacts from a :class:`newton.CollisionPipeline` refreshed every substep,
and either :class:`newton.solvers.SolverVBD` (vertex block descent, StVK membrane + dihedral bending) or
:class:`newton.solvers.SolverStyle3D` (projective dynamics + PCG, anisotropic membrane + quadratic bending).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import warp as wp

#: Cotton-like cloth, in the units each Newton solver expects (SI).
#:
#: * ``tri_ke`` / ``tri_ka`` [N/m]: membrane stiffness. VBD: StVK Lame mu / lambda of the sheet. Style3D uses
#:   ``tri_aniso_ke = (tri_ke, tri_ke, tri_ke * shear_ratio)`` (weft, warp, shear) and ``tri_ka`` for area.
#:   2e3 N/m matches our ``cotton_jersey`` preset; Style3D's projective-dynamics iterations converge slowly for a
#:   stiffer membrane (at 1e4 N/m and 10 iterations the cloth locks: its free edges barely fall over a sphere).
#: * ``tri_kd`` [N s/m]: VBD membrane damping (strain-rate viscosity), Style3D triangle damping.
#: * ``bend_stiffness`` [N m]: continuum bending stiffness B of the fabric (cotton: ~1e-6 .. 1e-5). Style3D takes it
#:   directly as ``edge_aniso_ke = (B, B, B)`` (Bergou quadratic bending is mesh independent); VBD's dihedral spring
#:   energy is ``0.5 * edge_ke * L * theta^2`` per edge, so ``edge_ke = 2 B / L_mean`` (L_mean: mean rest edge length).
#: * ``edge_kd``: bending damping (VBD).
#: * ``contact_ke`` [N/m], ``contact_kd``, ``friction``: cloth-body contact penalty, damping, Coulomb mu; set both as
#:   ``model.soft_contact_*`` and on the body's shape material (Newton averages the two).
COTTON = {
    "tri_ke": 2.0e3,
    "tri_ka": 2.0e3,
    "tri_kd": 1.0e-2,
    "shear_ratio": 0.1,
    "bend_stiffness": 1.0e-5,
    "edge_kd": 1.0e-6,
    "contact_ke": 1.0e4,
    "contact_kd": 1.0e-2,
    "friction": 0.4,
}

SOLVERS = ("vbd", "style3d")


@wp.kernel
def lerp_points(a: wp.array(dtype=wp.vec3), b: wp.array(dtype=wp.vec3), t: float, out: wp.array(dtype=wp.vec3)):
    """out = a + t (b - a), one thread per point (the body between two frames of its track)."""
    i = wp.tid()
    out[i] = a[i] + t * (b[i] - a[i])


def _unfold_triangles(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3, 2) per-triangle isometric 2D copies of the 3D triangles, counter-clockwise (positive area).

    Each triangle's 2D u axis is the world x axis projected into its plane (world y where x is nearly normal to it),
    so anisotropic (warp / weft / shear) stiffness has a consistent direction across the mesh.
    """
    p = vertices[faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    ref = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    eu = ref - np.einsum("ij,ij->i", ref, n)[:, None] * n
    eu /= np.linalg.norm(eu, axis=1, keepdims=True)
    ev = np.cross(n, eu)
    d = p - p[:, :1]
    return np.stack((np.einsum("ikj,ij->ik", d, eu), np.einsum("ikj,ij->ik", d, ev)), axis=-1)


def _pattern_triangles(rest_2d: np.ndarray, faces: np.ndarray, panel_faces: np.ndarray | None) -> np.ndarray:
    """(F, 3, 2) 2D rest corners of every cloth triangle from the sewing-pattern coordinates.

    Triangles that are clockwise in the pattern (mirrored panels) are mirrored to counter-clockwise: both Newton
    solvers drop triangles of negative rest area, and the membrane energies do not change under a reflection of the
    rest shape.
    """
    idx = faces if panel_faces is None else np.asarray(panel_faces, dtype=np.int64).reshape(-1, 3)
    if len(idx) != len(faces):
        raise ValueError(f"panel_faces has {len(idx)} triangles, faces has {len(faces)}")
    c = np.asarray(rest_2d, dtype=np.float64)[idx].copy()
    d1, d2 = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
    cw = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0] < 0.0
    c[cw, :, 1] *= -1.0
    return c


def _rest_geometry(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse rest matrices (F, 2, 2) and rest areas (F,) in the convention of ``ModelBuilder.add_triangles``."""
    d = np.stack((corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=-1)
    area = np.linalg.det(d) / 2.0
    d[area <= 0.0] = np.eye(2)
    return np.linalg.inv(d), np.maximum(area, 0.0)


def _apply_pattern_rest_vbd(builder, faces, corners, start_vertex: int, tri_start: int, density: float):
    """Make VBD's membrane, masses and bending use the flat 2D rest shape instead of the initial 3D positions."""
    inv_d, area = _rest_geometry(corners)
    face_of = {tuple(int(v) for v in f): i for i, f in enumerate(faces + start_vertex)}
    mass = np.zeros(len(builder.particle_q) - start_vertex)
    for t in range(tri_start, len(builder.tri_indices)):
        f = face_of.get(tuple(int(v) for v in builder.tri_indices[t]))
        if f is None:
            continue
        builder.tri_poses[t] = inv_d[f].tolist()
        builder.tri_areas[t] = float(area[f])
        mass[faces[f]] += density * area[f] / 3.0
    for i, m in enumerate(mass):
        builder.particle_mass[start_vertex + i] = float(m)
    # pattern edge lengths; a flat pattern has zero rest dihedral angles
    edge_len = {}
    for f, tri in enumerate(faces):
        for a, b in ((0, 1), (1, 2), (2, 0)):
            key = (min(tri[a], tri[b]) + start_vertex, max(tri[a], tri[b]) + start_vertex)
            edge_len.setdefault(key, float(np.linalg.norm(corners[f, a] - corners[f, b])))
    for e, (_, _, k, l) in enumerate(builder.edge_indices):
        key = (min(k, l), max(k, l))
        if key in edge_len:
            builder.edge_rest_length[e] = edge_len[key]
            builder.edge_rest_angle[e] = 0.0


def _build(vertices, faces, body_vertices, body_faces, rest_2d, panel_faces, solver, density, particle_radius,
           mat, device):
    import newton
    from newton.solvers import style3d

    builder = newton.ModelBuilder(up_axis=newton.Axis.Z, gravity=(0.0, 0.0, -9.81))
    if solver == "style3d":
        newton.solvers.SolverStyle3D.register_custom_attributes(builder)

    if rest_2d is not None:
        corners = _pattern_triangles(rest_2d, faces, panel_faces)
    else:
        corners = _unfold_triangles(vertices, faces)
    rest_edges = np.linalg.norm(corners - np.roll(corners, -1, axis=1), axis=2)
    mean_edge = float(rest_edges[rest_edges > 0].mean())
    zero = wp.vec3(0.0, 0.0, 0.0)

    start_vertex, tri_start = len(builder.particle_q), len(builder.tri_indices)
    if solver == "vbd":
        builder.add_cloth_mesh(
            pos=zero, rot=wp.quat_identity(), scale=1.0, vel=zero,
            vertices=[wp.vec3(*v) for v in vertices.tolist()], indices=faces.reshape(-1).tolist(),
            density=density, tri_ke=mat["tri_ke"], tri_ka=mat["tri_ka"], tri_kd=mat["tri_kd"],
            edge_ke=2.0 * mat["bend_stiffness"] / mean_edge, edge_kd=mat["edge_kd"],
            particle_radius=particle_radius,
        )
        if rest_2d is not None:
            _apply_pattern_rest_vbd(builder, faces, corners, start_vertex, tri_start, density)
        builder.color(include_bending=True)
    else:
        # one panel triangle per cloth triangle: exact per-triangle rest shape (pattern or unfolded 3D)
        b = mat["bend_stiffness"]
        style3d.add_cloth_mesh(
            builder, pos=zero, rot=wp.quat_identity(), vel=zero,
            vertices=vertices.tolist(), indices=faces.reshape(-1).tolist(),
            panel_verts=corners.reshape(-1, 2).tolist(), panel_indices=list(range(3 * len(faces))),
            density=density,
            tri_aniso_ke=wp.vec3(mat["tri_ke"], mat["tri_ke"], mat["tri_ke"] * mat["shear_ratio"]),
            tri_ka=mat["tri_ka"], tri_kd=mat["tri_kd"], edge_aniso_ke=wp.vec3(b, b, b),
            particle_radius=particle_radius,
        )

    cfg = newton.ModelBuilder.ShapeConfig(ke=mat["contact_ke"], kd=mat["contact_kd"], mu=mat["friction"])
    body_mesh = newton.Mesh(np.asarray(body_vertices, dtype=np.float32),
                            np.asarray(body_faces, dtype=np.int32).reshape(-1), compute_inertia=False)
    builder.add_shape_mesh(body=-1, mesh=body_mesh, cfg=cfg)

    model = builder.finalize(device=device)
    model.soft_contact_ke = mat["contact_ke"]
    model.soft_contact_kd = mat["contact_kd"]
    model.soft_contact_mu = mat["friction"]
    return model


def run_newton(vertices, faces, body_vertices, body_faces, *, rest_2d=None, panel_faces=None, solver="vbd",
               dt=1 / 60, substeps=20, frames=30, density=0.18, device="cpu", iterations=10,
               particle_radius=0.004, self_contact=False, material=None, body_track=None) -> dict:
    """Simulate a cloth draping onto a static body with Newton, as a peer of our solver.

    Args:
        vertices: (V, 3) initial cloth positions [m], z-up.
        faces: (F, 3) cloth triangles.
        body_vertices, body_faces: (Vb, 3) / (Fb, 3) static watertight collision mesh [m], z-up.
        rest_2d: optional (V, 2) flat sewing-pattern coordinates per vertex [m] (or (P, 2) with ``panel_faces``),
            used as the rest shape (membrane, masses; VBD: also bending rest lengths and a flat rest angle). Without
            it the rest shape is ``vertices`` itself.
        panel_faces: optional (F, 3) indices into ``rest_2d`` per triangle (UV-style indices, for seams).
        solver: "vbd" (:class:`newton.solvers.SolverVBD`) or "style3d" (:class:`newton.solvers.SolverStyle3D`).
        dt: frame time [s]; each frame is ``substeps`` solver steps of ``dt / substeps``, each with a collide.
        frames: frames simulated in all; the first is the warm-up (kernel compile) frame and is not timed.
        density: areal density [kg/m^2] (0.18: 180 g/m^2 cotton jersey).
        device: Warp device ("cpu", "cuda:0").
        iterations: solver iterations per substep (VBD iterations; Style3D non-linear iterations).
        particle_radius: cloth-body contact distance and cloth thickness [m] (Newton's default is 0.1 m).
        self_contact: enable cloth self-collision (VBD particle self contact; Style3D's vertex-face/edge-edge terms).
        body_track: optional (frames, Vb, 3) body positions at the end of every frame [m] (a moving body: the
            mesh shape is moved linearly between frames at every substep and refit, since Newton's particle
            contacts have no swept test); ``frames`` is then its length. ``body_vertices`` is the body before it.
        material: overrides of :data:`COTTON` keys. The defaults: tri_ke = tri_ka = 2e3 N/m, tri_kd = 1e-2,
            Style3D shear = 0.1 * tri_ke, bend_stiffness B = 1e-5 N m (Style3D edge_aniso_ke = (B, B, B); VBD
            edge_ke = 2 B / mean rest edge length, edge_kd = 1e-6), contact ke = 1e4 N/m, kd = 1e-2, mu = 0.4.

    On CUDA the substeps of one frame are captured in a CUDA graph (``wp.ScopedCapture`` / ``wp.capture_launch``),
    falling back to plain launches if the capture raises. Every timed frame is bracketed by
    ``wp.synchronize_device``.

    Returns:
        {"positions": (V, 3) final positions, "ms_per_substep": median frame time / substeps [ms], "ms_per_frame":
        median frame time [ms], "solver", "device", "compile_s": time of the warm-up frame [s] (kernel compile/load plus
        one frame), "setup_s": model build + solver construction [s] (VBD coloring, Style3D PD-matrix precompute),
        "graph": whether a CUDA graph was used, "frames_timed": number of timed frames}.
    """
    import newton

    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    unknown = set(material or {}) - set(COTTON)
    if unknown:
        raise ValueError(f"unknown material keys {sorted(unknown)}; known: {sorted(COTTON)}")
    mat = dict(COTTON, **(material or {}))
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    device = str(wp.get_device(device))
    sub_dt = dt / substeps

    t_setup = time.perf_counter()
    with wp.ScopedDevice(device):
        model = _build(vertices, faces, body_vertices, body_faces, rest_2d, panel_faces, solver, density,
                       particle_radius, mat, device)
        pipeline = newton.CollisionPipeline(model)
        contacts = pipeline.contacts()
        if solver == "vbd":
            kw = {}
            if self_contact:
                kw = {"particle_enable_self_contact": True, "particle_self_contact_margin": particle_radius,
                      "particle_self_contact_gap": 0.5 * particle_radius}
            sim = newton.solvers.SolverVBD(model, iterations=iterations, **kw)
        else:
            sim = newton.solvers.SolverStyle3D(model, config=newton.solvers.SolverStyle3D.Config(iterations=iterations))
            sim.collision.radius = particle_radius
            if not self_contact:  # keep only the cloth-body contact term
                sim.collision.stiff_vf = sim.collision.stiff_ee = sim.collision.stiff_ef = 0.0
        states = [model.state(), model.state()]
        control = model.control()
        if body_track is not None:
            body_track = np.asarray(body_track, dtype=np.float32)
            frames = len(body_track)
            body_wp = model.shape_source[0].mesh  # the finalized wp.Mesh the collision pipeline reads
            prev = wp.array(np.asarray(body_vertices, np.float32), dtype=wp.vec3)
            nxt = wp.array(body_track[0], dtype=wp.vec3)

        def move_body(frame: int):
            if body_track is not None:
                wp.copy(prev, nxt)
                nxt.assign(body_track[frame])

        def simulate_frame():
            s0, s1 = states
            for j in range(substeps):
                if body_track is not None:
                    wp.launch(lerp_points, dim=len(prev), inputs=[prev, nxt, (j + 1) / substeps],
                              outputs=[body_wp.points])
                    body_wp.refit()
                s0.clear_forces()
                pipeline.collide(s0, contacts)
                sim.step(s0, s1, control, contacts, sub_dt)
                s0, s1 = s1, s0
            if s0 is not states[0]:  # odd substep count: bring the result back into states[0] (graph replay safe)
                wp.copy(states[0].particle_q, s0.particle_q)
                wp.copy(states[0].particle_qd, s0.particle_qd)

        wp.synchronize_device(device)
        t0 = time.perf_counter()
        setup_s = t0 - t_setup
        simulate_frame()  # frame 0 (the track's first frame: nxt starts there)
        wp.synchronize_device(device)
        compile_s = time.perf_counter() - t0

        graph = None
        if wp.get_device(device).is_cuda and frames > 1:
            try:
                with wp.ScopedCapture(device=device) as capture:
                    simulate_frame()
                graph = capture.graph
            except Exception as exc:  # any capture failure (host sync, allocation) falls back to plain launches
                print(f"[newton_peer] CUDA graph capture failed ({type(exc).__name__}: {exc}); plain launches")
                graph = None

        times = []
        for k in range(1, frames):
            wp.synchronize_device(device)
            t0 = time.perf_counter()
            move_body(k)
            if graph is not None:
                wp.capture_launch(graph)
            else:
                simulate_frame()
            wp.synchronize_device(device)
            times.append(time.perf_counter() - t0)

        positions = states[0].particle_q.numpy().astype(np.float64)

    frame_s = statistics.median(times) if times else compile_s
    return {
        "positions": positions,
        "ms_per_substep": 1e3 * frame_s / substeps,
        "ms_per_frame": 1e3 * frame_s,
        "solver": solver,
        "device": device,
        "compile_s": compile_s,
        "setup_s": setup_s,
        "graph": graph is not None,
        "frames_timed": len(times),
    }


def grid_cloth(n: int = 30, size: float = 0.6, z: float = 0.35) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n+1)^2-vertex square grid in the plane z = ``z``, centred on the z axis: vertices, faces, flat 2D coords."""
    u = np.linspace(-size / 2, size / 2, n + 1)
    xx, yy = np.meshgrid(u, u, indexing="ij")
    uv = np.stack((xx.ravel(), yy.ravel()), axis=1)
    vid = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = vid[:-1, :-1].ravel(), vid[1:, :-1].ravel(), vid[1:, 1:].ravel(), vid[:-1, 1:].ravel()
    faces = np.concatenate((np.stack((a, b, c), 1), np.stack((a, c, d), 1)))
    return np.column_stack((uv, np.full(len(uv), z))), faces, uv


def edge_strain(positions: np.ndarray, faces: np.ndarray, rest_2d: np.ndarray) -> np.ndarray:
    """Relative length change of every unique mesh edge against the flat rest coordinates."""
    e = np.sort(np.concatenate((faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]])), axis=1)
    e = np.unique(e, axis=0)
    rest = np.linalg.norm(rest_2d[e[:, 0]] - rest_2d[e[:, 1]], axis=1)
    return np.linalg.norm(positions[e[:, 0]] - positions[e[:, 1]], axis=1) / rest - 1.0


def sphere_smoke_test(device: str = "cpu", solvers=SOLVERS, n: int = 30, frames: int = 20, substeps: int = 10,
                      radius: float = 0.25) -> dict:
    """Drop an n x n grid cloth (0.6 m, z = 0.35) on a sphere mesh of ``radius``; check it stays finite and outside."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    verts, faces, uv = grid_cloth(n)
    results = {}
    for name in solvers:
        r = run_newton(verts, faces, sphere.vertices, sphere.faces, rest_2d=uv, solver=name, frames=frames,
                       substeps=substeps, device=device)
        p = r["positions"]
        finite = bool(np.isfinite(p).all())
        r_min = float(np.linalg.norm(p, axis=1).min()) if finite else float("nan")
        ok = finite and r_min > radius - 0.01
        strain = edge_strain(p, faces, uv)
        print(f"{name:8s} {r['device']}: setup {r['setup_s']:.2f} s, compile {r['compile_s']:.2f} s, "
              f"{r['ms_per_frame']:.1f} ms/frame, "
              f"{r['ms_per_substep']:.2f} ms/substep (graph={r['graph']}), finite={finite}, min |x| = {r_min:.4f} m, "
              f"z [{p[:, 2].min():.3f}, {p[:, 2].max():.3f}], edge strain p95 {np.percentile(strain, 95):+.4f} "
              f"max {strain.max():+.4f} -> {'OK' if ok else 'FAIL'}")
        results[name] = dict(r, ok=ok, min_radius=r_min, strain_max=float(strain.max()))
    return results


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--solver", default="both", choices=[*SOLVERS, "both"])
    ap.add_argument("--n", type=int, default=30, help="grid cells per side")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--substeps", type=int, default=10)
    args = ap.parse_args()
    wp.config.quiet = True
    res = sphere_smoke_test(args.device, SOLVERS if args.solver == "both" else (args.solver,), args.n, args.frames,
                            args.substeps)
    raise SystemExit(0 if all(r["ok"] for r in res.values()) else 1)
