"""Per-kernel timing of the cloth solver on one device (for finding hot spots; not a benchmark table).

    python benchmarks/profile_solver.py --device cuda:0 --resolution 0.01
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

    def frame_time(label, **kw):
        s = ClothSolver(m, **kw)
        s.weld_seams(True)
        st = m.state()
        s.step(st, st, col, 1 / 60)
        s.step(st, st, col, 1 / 60)
        wp.synchronize_device(dev)
        t = time.perf_counter()
        for _ in range(10):
            s.step(st, st, col, 1 / 60)
        wp.synchronize_device(dev)
        print(f"frame {label:40s} {(time.perf_counter() - t) / 10 * 1e3:8.2f} ms", flush=True)
        return s

    s = frame_time("default (graph)")
    frame_time("no graph", use_graph=False)
    frame_time("no self-collision", self_collision=False)
    frame_time("iterations=1", iterations=1)
    frame_time("iterations=1, no self-collision", iterations=1, self_collision=False)

    def k(label, fn, reps=50):
        fn()
        wp.synchronize_device(dev)
        t = time.perf_counter()
        for _ in range(reps):
            fn()
        wp.synchronize_device(dev)
        print(f"kernel {label:39s} {(time.perf_counter() - t) / reps * 1e3:8.3f} ms", flush=True)

    offs = m.color_offsets

    def colors():
        for c in range(len(offs) - 1):
            wp.launch(K.solve_distance_constraints, dim=offs[c + 1] - offs[c],
                      inputs=[s.x, m.particle_inv_mass, m.con_i, m.con_j, m.con_rest, m.con_compliance, s.lam,
                              offs[c], 1e-3], device=dev)

    k(f"constraints, one sweep ({len(offs) - 1} colors)", colors)
    k("integrate", lambda: wp.launch(K.integrate_particles, dim=n, inputs=[s.x, s.qd, m.particle_inv_mass,
                                                                          s.gravity, 1.0, 1e-3],
                                     outputs=[s.q_prev, s.x], device=dev))
    k("refit cloth mesh", lambda: s.cloth_mesh.refit())
    k("rebuild cloth BVH", lambda: s.rebuild_cloth_bvh())
    k("collide_cloth", lambda: wp.launch(K.collide_cloth, dim=n, inputs=[s.x, m.particle_inv_mass, s.cloth_mesh_id,
                                                                        m.tri_indices, m.excl_offsets, m.excl_faces,
                                                                        0.004, 0.01], outputs=[s.y], device=dev))
    k("collide_body", lambda: wp.launch(K.collide_body, dim=n, inputs=[s.y, s.q_prev, m.particle_inv_mass,
                                                                      m.vertex_group, col.mesh_ids, col.disp, 0.004,
                                                                      0.4, 0.02], outputs=[s.x], device=dev))
    k("weld", lambda: wp.launch(K.weld_seams, dim=n, inputs=[s.x, m.weld_group, m.weld_offsets, m.weld_members],
                                outputs=[s.y], device=dev))
    k("velocities", lambda: wp.launch(K.update_velocities, dim=n, inputs=[s.x, s.q_prev, 1e-3, 5.0],
                                      outputs=[s.qd], device=dev))
    k("copy", lambda: wp.copy(s.y, s.x))
    k("lam zero", lambda: s.lam.zero_())
    print("vertices", n, "constraints", m.con_i.shape[0], "colors", len(offs) - 1,
          "color sizes min/max", int(np.diff(offs).min()), int(np.diff(offs).max()))


if __name__ == "__main__":
    main()
