"""Per-kernel timing of the cloth solver on one device (for finding hot spots; not a benchmark table).

    python benchmarks/profile_solver.py --device cuda:0 --resolution 0.01

Times one frame (graph or not), each kernel of a frame, and the BVH operations (refit and rebuild of the cloth and
body meshes), on the T-shirt dressed for a few frames.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import warp as wp


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--resolution", type=float, default=0.01)
    ap.add_argument("--reps", type=int, default=20)
    args = ap.parse_args()
    wp.config.log_level = wp.LOG_ERROR
    import patterns
    from garmentsim import Body
    from garmentsim.cloth import BodyCollider, ClothSolver, GarmentBuilder
    from garmentsim.cloth import kernels as K

    dev = args.device
    pm = patterns.mesh_pattern(patterns.load("tshirt"), args.resolution)
    body = Body.default()
    m = GarmentBuilder(pm, body).finalize(dev)
    n = m.particle_count
    col = BodyCollider(body, m.group_names, dev)
    reps = args.reps

    def timed(label, fn, reps=reps):
        fn()
        wp.synchronize_device(dev)
        t = time.perf_counter()
        for _ in range(reps):
            fn()
        wp.synchronize_device(dev)
        ms = (time.perf_counter() - t) / reps * 1e3
        print(f"{label:52s} {ms:9.3f} ms", flush=True)
        return ms

    st = m.state()
    s = ClothSolver(m)
    s.set_gravity(0.0)
    for _ in range(3):
        s.step(st, st, col, 1 / 60)
    timed(f"frame, default options ({s.method}, {s.iterations} sweeps, graph)", lambda: s.step(st, st, col, 1 / 60))
    if s.use_graph:
        s2 = ClothSolver(m, use_graph=False)
        timed("frame without graph", lambda: s2.step(st, st, col, 1 / 60), reps=3)
    s3 = ClothSolver(m, self_collision=False)
    timed("frame without cloth-cloth contacts", lambda: s3.step(st, st, col, 1 / 60))
    timed("motion check (count_moving + 8-byte readback)", lambda: s.motion(st, 5e-4))
    h = 1 / 60 / s.substeps
    n_con = m.con_i.shape[0]
    smp = m.particle_sample
    timed("kernel integrate_particles", lambda: wp.launch(
        K.integrate_particles, dim=n, inputs=[s.x, s.qd, m.particle_inv_mass, smp, s.gravity, s.ctrl, h],
        outputs=[s.q_prev, s.y], device=dev))
    weld = [s._group, m.weld_offsets, m.weld_members]
    gather = [s._group, s._group_adj_offsets, s._group_adj]
    timed(f"kernel sweep_constraints_jacobi ({n_con} constraints)", lambda: wp.launch(
        K.sweep_constraints_jacobi, dim=n,
        inputs=[s.x, s.w, s._w, s._relax, *gather, m.particle_con_offsets, m.particle_cons, m.con_i, m.con_j,
                m.con_rest, m.con_compliance, m.con_kind, smp, s.ctrl, 0, h, 1.5, s.lam],
        outputs=[s._lam_next, s.y], device=dev))
    timed(f"kernel solve_distance_constraints ({n_con} constraints)", lambda: wp.launch(
        K.solve_distance_constraints, dim=n_con,
        inputs=[s.x, s._w, m.con_i, m.con_j, m.con_rest, m.con_compliance, m.con_kind, smp, s.ctrl, 0, h],
        outputs=[s.lam, s.corr], device=dev))
    timed("kernel apply_constraint_corrections", lambda: wp.launch(
        K.apply_constraint_corrections, dim=n,
        inputs=[s.x, s.w, s._w, s._relax, *gather, m.particle_con_offsets, m.particle_cons, s.corr, 1.5],
        outputs=[s.y], device=dev))
    if dev != "cpu":  # the two Jacobi variants' frames, each in its own graph
        for method in ("jacobi", "jacobi-fused"):
            sj = ClothSolver(m, method=method)
            sj.set_gravity(0.0)
            for _ in range(3):
                sj.step(st, st, col, 1 / 60)
            timed(f"frame, {method} ({sj.iterations} sweeps, graph)", lambda sj=sj: sj.step(st, st, col, 1 / 60))
    offs = m.color_offsets
    timed(f"kernel solve_distance_constraints_colored (all {len(offs) - 1} colors)", lambda: [wp.launch(
        K.solve_distance_constraints_colored, dim=offs[c + 1] - offs[c],
        inputs=[s.y, s._w, *weld, m.con_i, m.con_j, m.con_rest, m.con_compliance, m.con_kind, smp, s.ctrl,
                offs[c], 0, h], outputs=[s.lam], device=dev) for c in range(len(offs) - 1)])
    timed("kernel find_body_contacts", lambda: wp.launch(
        K.find_body_contacts, dim=n, inputs=[s.x, m.particle_inv_mass, smp, m.vertex_group, col.mesh_ids, col.disp,
                                             s.body_query_dist],
        outputs=[s.contact_point, s.contact_normal, s.contact_disp], device=dev))
    timed("kernel find_cloth_contacts", lambda: wp.launch(
        K.find_cloth_contacts, dim=n, inputs=[s.x, m.particle_inv_mass, smp, s.cloth_mesh_ids, m.sample_face_offset,
                                              m.tri_indices, m.excl_offsets, m.excl_faces, s.ctrl],
        outputs=[s.candidates], device=dev))
    timed("kernel resolve_contacts", lambda: wp.launch(
        K.resolve_contacts, dim=n, inputs=[s.x, s.q_prev, m.particle_inv_mass, smp, m.tri_indices, s.candidates,
                                           s.contact_point, s.contact_normal, s.contact_disp, s.ctrl],
        outputs=[s.z], device=dev))
    timed("kernel finish_substep", lambda: wp.launch(
        K.finish_substep, dim=n, inputs=[s.z, s.q_prev, smp, m.weld_group, m.weld_offsets, m.weld_members,
                                         m.particle_hold_z, s.ctrl, h, s.max_speed], outputs=[s.y, s.qd], device=dev))
    timed("cloth mesh refit", lambda: s.cloth_meshes[0].refit())
    timed("cloth BVH rebuild (new wp.Mesh" + (", LBVH)" if dev != "cpu" else ")"), lambda: s.rebuild_cloth_bvh())
    timed(f"body move_to (copy + refit of {len(col.meshes[0])} group meshes)",
          lambda: col.move_to(col.points, s.substeps))
    timed("one body mesh refit", lambda: col.meshes[0][0].refit())
    skinner = body.skinner(dev)
    rots = body.joint_rotations("walk")
    timed("body FK (host) + skinning kernel", lambda: skinner.skin(body.bone_transforms(rots)))
    cand = s.candidates.numpy()
    print(f"vertices {n}, triangles {m.tri_count}, constraints {n_con}, substeps {s.substeps}, iterations "
          f"{s.iterations}; cloth contact candidates per particle: mean {(cand >= 0).sum(1).mean():.2f}")
    sweep = {"jacobi": 2, "jacobi-fused": 1}.get(s.method, len(m.color_offsets) - 1)
    print(f"launches per frame ({s.method}):",
          1 + s.substeps * (3 + sweep * s.iterations) + s.substeps // s.body_contact_every)
    np.set_printoptions(precision=3)


if __name__ == "__main__":
    main()
