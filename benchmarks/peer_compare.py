"""Ours vs Newton on one scenario: the same welded T-shirt mesh, rest shapes, body mesh, time step and steps.

Scenario: a dressed T-shirt (seams welded into one mesh) lifted 3 cm above its rest on the static posed body, then
``frames`` frames of gravity with ``substeps`` substeps each. Both final states get our DrapeReport.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import warp as wp


def weld_map(n_vertices: int, seam_pairs: np.ndarray) -> np.ndarray:
    """(V,) index of each vertex in the welded mesh (seam groups become one vertex)."""
    g = sp.csr_matrix((np.ones(len(seam_pairs)), (seam_pairs[:, 0], seam_pairs[:, 1])), shape=(n_vertices,) * 2)
    _, label = csgraph.connected_components(g, directed=False)
    _, vmap = np.unique(label, return_inverse=True)
    return vmap


def run_ours(drape, q0, *, device, frames, substeps, dt):
    from garmentsim import Body
    from garmentsim.cloth import BodyCollider, ClothSolver, GarmentBuilder
    from garmentsim.cloth.report import measure_drape

    body = Body.default()
    pm = drape.pattern_mesh
    model = GarmentBuilder(pm, body, positions=q0).finalize(device)
    solver = ClothSolver(model, substeps=substeps)
    solver.weld_seams(True)
    col = BodyCollider(body, model.group_names, device, vertices=drape.body_vertices)
    state = model.state()
    solver.rebuild_cloth_bvh()
    solver.step(state, state, col, dt)  # warm-up: kernel compiles and graph capture
    wp.synchronize_device(device)
    times = []
    for _ in range(frames - 1):
        t = time.perf_counter()
        solver.step(state, state, col, dt)
        wp.synchronize_device(device)
        times.append(time.perf_counter() - t)
    q = state.particle_q.numpy().astype(np.float64)
    label = f"ours (XPBD {solver.method}, {solver.iterations} sweeps)"
    return q, float(np.median(times)) * 1e3, measure_drape(q, model, col.full), model, col, label


def compare_with_newton(drape, *, device="cpu", frames=30, substeps=20, dt=1 / 60, lift=0.03) -> list[dict]:
    from newton_peer import run_newton

    from garmentsim.cloth.report import measure_drape

    pm = drape.pattern_mesh
    vmap = weld_map(pm.n_vertices, pm.seam_pairs)
    nw = vmap.max() + 1
    q0 = drape.vertices + np.array([0.0, 0.0, lift])
    welded = np.zeros((nw, 3))
    np.add.at(welded, vmap, q0)
    welded /= np.bincount(vmap, minlength=nw)[:, None]
    faces = vmap[pm.faces]
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    dev = wp.get_device(device)
    name = dev.name if dev.is_cuda else "CPU"
    q, ms, rep, model, col, label = run_ours(drape, welded[vmap], device=device, frames=frames, substeps=substeps,
                                             dt=dt)
    rows = [{"solver": label, "vertices": int(nw), "device": name, "ms_per_frame": ms,
             "ms_per_substep": ms / substeps, "summary": rep.summary(), "report": rep.to_dict()}]
    for solver in ("vbd", "style3d"):
        try:
            r = run_newton(welded, faces[keep], drape.body_vertices, drape.body_faces, rest_2d=pm.rest_2d,
                           panel_faces=pm.faces[keep], solver=solver, dt=dt, substeps=substeps, frames=frames,
                           device=device)
        except Exception as e:  # noqa: BLE001 - report a peer that cannot run, do not hide it
            rows.append({"solver": f"newton-{solver}", "vertices": int(nw), "device": name,
                         "ms_per_frame": float("nan"), "ms_per_substep": float("nan"),
                         "summary": f"failed: {type(e).__name__}: {e}"[:300]})
            continue
        qn = np.asarray(r["positions"], np.float64)[vmap]
        rep_n = measure_drape(qn, model, col.full)
        rows.append({"solver": f"newton-{solver}", "vertices": int(nw), "device": name,
                     "ms_per_frame": r["ms_per_frame"], "ms_per_substep": r["ms_per_substep"],
                     "summary": rep_n.summary(), "report": rep_n.to_dict(), "compile_s": r.get("compile_s")})
    ours = rows[0]["ms_per_frame"]
    for row in rows[1:]:
        row["ratio_vs_ours"] = row["ms_per_frame"] / ours
    return rows
