"""Ours vs Newton, like for like: the same dressed T-shirt, the same body animation, the same substeps, each solver at
the smallest iteration count that passes the same gates.

    python benchmarks/like_for_like.py --device cpu --resolution 0.01 --ours 1,2,3,4 --vbd 1,2,5,10 \\
        --style3d 2,5,10 --out docs/sweeps/like_for_like_cpu.jsonl

Scenario:
- **Start**: our default drape of the garment on the rest-pose body (dress and settle, ``simulate(pose=None)``), its
  seams welded: one mesh of one vertex per seam group for Newton, our pattern mesh with the weld on for ours. Both
  start from the same positions at rest.
- **Animation**: the body goes from the rest pose to ``--pose`` in ``--pose-frames`` frames (the protocol's
  smoothstep slerp of the joint rotations, 90 frames = 1.5 s at 60 fps), then holds it for ``--settle-frames``.
  Every solver gets the same (frames, Vb, 3) track. Ours moves the body once a frame and sweeps its motion over
  the substeps; Newton's particle contacts have no swept test, so its body mesh moves linearly at every substep
  and is refit (the refits are in its time).
- **Same substeps** (``--substeps``, 20) and time step (1/60 s) for all. Each solver keeps its own material model
  (ours: ``cotton_jersey``; Newton: :data:`newton_peer.COTTON`, the same stiffness, density and friction) and its own
  damping; cloth self-contact is on for all three.
- **Iterations**: each solver runs its counts in increasing order and stops at the first one whose final state
  passes every gate of ``garmentsim.cloth.report.GATES`` (the same report for all; the dressing gates, seam gap at
  the weld and sinking while dressing, do not apply here: every run starts welded and dressed).
- **Timing**: the median wall time of a frame (body update included), after an untimed first frame (kernel
  compiles, graph capture), with the device synchronized around every frame.

Writes one JSON line per run (``--out``) and prints a table.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, os.path.dirname(__file__))
from peer_compare import weld_map  # noqa: E402


def body_track(body, pose, pose_frames: int, settle_frames: int) -> np.ndarray:
    """(pose_frames + settle_frames, Vb, 3) float32 body positions at the end of every frame [m]."""
    from garmentsim.cloth.drape import pose_transition

    rots, tf = pose_transition(body, pose, pose_frames)
    sk = body.skinner("cpu")
    frames = [sk.skin(tf[k], rotations=rots[k]).numpy().copy() for k in range(pose_frames)]
    frames += [frames[-1]] * settle_frames
    return np.stack(frames).astype(np.float32)


def report_of(q, model, body, track_end, device):
    from garmentsim.cloth.report import body_face_parts, measure_drape

    mesh = body.to_warp_mesh(str(device), vertices=track_end)
    return measure_drape(np.asarray(q, np.float64), model, mesh, body_face_part=body_face_parts(body))


def run_ours(pm, body, q0, rest_body, track, *, iterations, substeps, dt, device, settle_frames):
    from garmentsim.cloth import BodyCollider, ClothSolver, GarmentBuilder
    from garmentsim.cloth.drape import SimConfig

    model = GarmentBuilder(pm, body, positions=q0).finalize(device)
    solver = ClothSolver(model, substeps=substeps, iterations=iterations)
    solver.weld_seams(True)
    solver.set_friction(model.material.friction)
    solver.set_damping(model.material.damping)
    col = BodyCollider(body, model.group_names, device, vertices=rest_body)
    state = solver.state()
    solver.rebuild_cloth_bvh(state)
    times = []
    n_pose = len(track) - settle_frames
    for k, verts in enumerate(track):
        if k == n_pose:  # the protocol's settle: its damping, the cloth BVH rebuilt for the new shape
            solver.set_damping(SimConfig.settle_damping)
            solver.rebuild_cloth_bvh(state)
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        col.move_to(verts, substeps)
        solver.step(state, state, col, dt)
        wp.synchronize_device(device)
        if k:
            times.append(time.perf_counter() - t0)
    q = state.particle_q.numpy()
    return q, model, 1e3 * statistics.median(times), f"ours ({solver.method})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--garment", default="tshirt")
    ap.add_argument("--resolution", type=float, default=0.01, help="mesh edge [m] (0.01: the default ~10K vertices)")
    ap.add_argument("--pose", default="walk")
    ap.add_argument("--pose-frames", type=int, default=90)
    ap.add_argument("--settle-frames", type=int, default=30)
    ap.add_argument("--substeps", type=int, default=20)
    ap.add_argument("--ours", default="1,2,3,4,6,8", help="our sweep counts to try, increasing")
    ap.add_argument("--vbd", default="1,2,5,10,20", help="SolverVBD iteration counts to try")
    ap.add_argument("--style3d", default="2,5,10,20", help="SolverStyle3D iteration counts to try")
    ap.add_argument("--all", action="store_true", help="run every count (do not stop at the first pass)")
    ap.add_argument("--out", default="")
    a = ap.parse_args()
    wp.config.quiet = True
    from newton_peer import run_newton

    from garmentsim import Body, simulate

    dev = wp.get_device(a.device)
    card = dev.name if dev.is_cuda else f"CPU ({os.cpu_count()} cores)"
    dt = 1.0 / 60.0
    body = Body.default()
    t0 = time.perf_counter()
    dressed = simulate(a.garment, body, pose=None, resolution=a.resolution, device=a.device)
    print(f"dressed start: {len(dressed.vertices)} vertices, {time.perf_counter() - t0:.1f} s, "
          f"{dressed.report.summary()}", flush=True)
    pm = dressed.pattern_mesh
    vmap = weld_map(pm.n_vertices, pm.seam_pairs)
    nw = int(vmap.max()) + 1
    welded = np.zeros((nw, 3))
    np.add.at(welded, vmap, dressed.vertices)
    welded /= np.bincount(vmap, minlength=nw)[:, None]
    q0 = welded[vmap]
    faces = vmap[pm.faces]
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    rest_body = dressed.body_vertices.astype(np.float32)
    track = body_track(body, a.pose, a.pose_frames, a.settle_frames)
    # the gates' model (edges, rest lengths, panels) is ours for every solver's final state
    from garmentsim.cloth import GarmentBuilder

    gate_model = GarmentBuilder(pm, body, positions=q0).finalize(a.device)
    out = open(a.out, "a") if a.out else None
    common = dict(garment=a.garment, vertices=int(nw), device=card, pose=a.pose, frames=len(track),
                  substeps=a.substeps, resolution=a.resolution, date=time.strftime("%Y-%m-%d"),
                  commit=os.environ.get("DEEPIRON_COMMIT", ""))
    rows = []
    for solver, counts in (("ours", a.ours), ("vbd", a.vbd), ("style3d", a.style3d)):
        for it in [int(c) for c in counts.split(",") if c]:
            t1 = time.perf_counter()
            try:
                if solver == "ours":
                    q, _, ms, label = run_ours(pm, body, q0, rest_body, track, iterations=it, substeps=a.substeps,
                                               dt=dt, device=a.device, settle_frames=a.settle_frames)
                else:
                    r = run_newton(welded, faces[keep], rest_body, body.faces, rest_2d=pm.rest_2d,
                                   panel_faces=pm.faces[keep], solver=solver, dt=dt, substeps=a.substeps,
                                   device=a.device, iterations=it, self_contact=True, body_track=track)
                    q, ms, label = np.asarray(r["positions"])[vmap], r["ms_per_frame"], f"newton-{solver}"
                rep = report_of(q, gate_model, body, track[-1], a.device)
                row = dict(common, solver=label, iterations=it, ms_per_frame=round(ms, 2),
                           wall_s=round(time.perf_counter() - t1, 1), passed=rep.passed, failed=list(rep.failed),
                           summary=rep.summary(), report=rep.to_dict())
            except Exception as e:  # noqa: BLE001 - a peer that cannot run is reported, not hidden
                row = dict(common, solver=solver, iterations=it, ms_per_frame=float("nan"), passed=False,
                           failed=["error"], summary=f"{type(e).__name__}: {e}"[:300])
            rows.append(row)
            print(f"{row['solver']:16s} {it:3d} it: {row['ms_per_frame']:9.2f} ms/frame, "
                  f"{'PASS' if row['passed'] else 'fail ' + ','.join(row['failed'])}  {row['summary']}", flush=True)
            if out:
                out.write(json.dumps(row) + "\n")
                out.flush()
            if row["passed"] and not a.all:
                break
    best = {}
    for r in rows:
        name = r["solver"].split(" ")[0]
        if r["passed"] and name not in best:
            best[name] = r
    if "ours" in best:
        for name, r in best.items():
            print(f"smallest passing: {name} {r['iterations']} it, {r['ms_per_frame']:.2f} ms/frame "
                  f"({r['ms_per_frame'] / best['ours']['ms_per_frame']:.1f}x ours)")
    if out:
        out.close()
        print(f"wrote {Path(a.out)}")


if __name__ == "__main__":
    main()
