"""Warp cloth simulator: kernels per device, sphere drop, seam closing, coarse garments through the gates."""

import json
from dataclasses import replace

import numpy as np
import pytest
import trimesh
import warp as wp

import patterns
from garmentsim import Body, SimulationError, simulate
from garmentsim.cloth import BodyCollider, ClothSolver, Drape, GarmentBuilder, SimConfig
from garmentsim.cloth import kernels as K
from garmentsim.cloth.solver import group_adjacency
from patterns.spec import Pattern

from .warp_devices import add_device_tests

COARSE = 0.03
FAST = SimConfig(dress_min_s=0.8, dress_max_s=1.2, pose_s=1.0, settle_max_s=0.5)


def _square_pattern(side=0.6, n_panels=1, gap=0.1, z=0.0):
    s = side * 100
    panels, stitches = {}, []
    for k in range(n_panels):
        panels[f"p{k}"] = {"translation": [k * (s + gap * 100) - s / 2, 100 * z, s / 2], "rotation": [-90, 0, 0],
                           "vertices": [[0, 0], [s, 0], [s, s], [0, s]],
                           "edges": [{"endpoints": [i, (i + 1) % 4]} for i in range(4)]}
    if n_panels == 2:
        stitches = [[{"panel": "p0", "edge": 1}, {"panel": "p1", "edge": 3}]]
    return Pattern.from_spec({"pattern": {"panels": panels, "stitches": stitches},
                              "properties": {"units_in_meter": 100, "deepiron": {"test": True}}})


def _sphere_body(tmp_path, radius=0.25, center=(0.0, 0.0, 0.0)):
    s = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    s.vertices += np.asarray(center)
    f = tmp_path / "sphere.ply"
    s.export(f)
    return Body.from_mesh(f, check_height=False)  # a collision object, not a person


# ------------------------------------------------------------------ kernels, per device
@wp.kernel
def _closest_kernel(p: wp.array(dtype=wp.vec3), tri: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    out[i] = K.closest_on_triangle(p[i], tri[0], tri[1], tri[2])


def _kernel_closest_point(device):
    rng = np.random.default_rng(0)
    tri = np.array([[0, 0, 0], [1, 0, 0], [0.2, 0.9, 0.1]], np.float32)
    p = rng.uniform(-1, 2, size=(200, 3)).astype(np.float32)
    out = wp.zeros(200, dtype=wp.vec3, device=device)
    wp.launch(_closest_kernel, dim=200, inputs=[wp.array(p, dtype=wp.vec3, device=device),
                                                wp.array(tri, dtype=wp.vec3, device=device)], outputs=[out],
              device=device)
    # brute force on a fine barycentric grid
    u, v = np.meshgrid(np.linspace(0, 1, 301), np.linspace(0, 1, 301))
    keep = u + v <= 1
    grid = tri[0] + u[keep, None] * (tri[1] - tri[0]) + v[keep, None] * (tri[2] - tri[0])
    best = np.sqrt(((p[:, None] - grid[None]) ** 2).sum(-1)).min(1)
    np.testing.assert_allclose(np.linalg.norm(out.numpy() - p, axis=1), best, atol=5e-3)


def _kernel_distance_constraint(device):
    # two particles, one constraint: a full Jacobi sweep (solve + gather, relaxation 1) projects it exactly
    q = wp.array(np.array([[0, 0, 0], [0.3, 0, 0]], np.float32), dtype=wp.vec3, device=device)
    w = wp.array(np.array([1.0, 1.0], np.float32), dtype=wp.float32, device=device)
    ci = wp.array(np.array([0], np.int32), dtype=wp.int32, device=device)
    cj = wp.array(np.array([1], np.int32), dtype=wp.int32, device=device)
    rest = wp.array(np.array([0.2], np.float32), dtype=wp.float32, device=device)
    comp = wp.zeros(1, dtype=wp.float32, device=device)
    seam = wp.zeros(1, dtype=wp.int32, device=device)
    ctrl = wp.ones((1, K.CTRL_SIZE), dtype=wp.float32, device=device)
    smp = wp.zeros(2, dtype=wp.int32, device=device)
    lam, lam_out = wp.zeros(1, dtype=wp.float32, device=device), wp.zeros(1, dtype=wp.float32, device=device)
    off = wp.array(np.array([0, 1, 2], np.int32), dtype=wp.int32, device=device)
    adj = wp.array(np.array([0, 1], np.int32), dtype=wp.int32, device=device)
    relax = wp.ones(2, dtype=wp.float32, device=device)
    no_group = wp.full(2, -1, dtype=wp.int32, device=device)  # no seams: nothing welds
    w_off, w_mem = wp.zeros(1, dtype=wp.int32, device=device), wp.zeros(0, dtype=wp.int32, device=device)
    weld = [no_group, w_off, w_mem]
    out = wp.zeros_like(q)

    def sweep():
        wp.launch(K.sweep_constraints_jacobi, dim=2,
                  inputs=[q, q, w, relax, *weld, off, adj, ci, cj, rest, comp, seam, smp, ctrl, 1, 1e-3, 1.0, lam],
                  outputs=[lam_out, out], device=device)
        return out.numpy()

    x = sweep()
    # the two-launch sweep (every constraint, then every particle's gather) gives the same positions
    corr = wp.zeros(1, dtype=wp.vec3, device=device)
    lam2, out2 = wp.zeros(1, dtype=wp.float32, device=device), wp.zeros_like(q)
    wp.launch(K.solve_distance_constraints, dim=1, inputs=[q, w, ci, cj, rest, comp, seam, smp, ctrl, 1, 1e-3],
              outputs=[lam2, corr], device=device)
    wp.launch(K.apply_constraint_corrections, dim=2, inputs=[q, q, w, relax, *weld, off, adj, corr, 1.0],
              outputs=[out2], device=device)
    np.testing.assert_array_equal(out2.numpy(), x)
    assert lam2.numpy()[0] == lam_out.numpy()[0]
    assert np.linalg.norm(x[1] - x[0]) == pytest.approx(0.2, abs=1e-6)
    np.testing.assert_allclose(x.mean(0), [0.15, 0, 0], atol=1e-6)  # equal masses move equally
    # the first particle wrote the multiplier: the step of a stiff constraint of stretch 0.1 m, dl = -0.1 / (w_i + w_j)
    assert lam_out.numpy()[0] == pytest.approx(-0.05, abs=1e-6)
    # a seam constraint's rest length (its initial gap) is scaled by the control value
    seam.fill_(1)
    c = np.zeros((1, K.CTRL_SIZE), np.float32)
    c[0, K.CTRL_GRAVITY], c[0, K.CTRL_SEAM] = 1, 0.5
    ctrl.assign(c)
    x = sweep()
    assert np.linalg.norm(x[1] - x[0]) == pytest.approx(0.1, abs=1e-6)



def _kernel_welded_group_moves_as_one(device):
    """A welded seam group is one particle in every sweep: particles 0 and 1 (mass 1 each) are one group, particle
    2 (mass 1) is tied to 0 by a stiff constraint 0.1 m too long. Welded, the group (mass 2) moves a third of the
    error and both its members move; unwelded, particle 0 alone moves half of it. Gauss-Seidel, the two-launch
    Jacobi and the fused Jacobi sweep agree; ``select_weld_state`` gives the sweeps their masses and groups."""
    f32, i32 = wp.float32, wp.int32

    def arr(x, dtype):
        return wp.array(np.array(x, np.float32 if dtype is f32 else np.int32), dtype=dtype, device=device)

    q = wp.array(np.array([[0, 0, 0], [0, 0.001, 0], [0.3, 0, 0]], np.float32), dtype=wp.vec3, device=device)
    ones = wp.ones(3, dtype=f32, device=device)
    w_weld, weld_group = arr([0.5, 0.5, 1.0], f32), arr([0, 0, -1], i32)
    w_off, w_mem = arr([0, 2], i32), arr([0, 1], i32)
    # constraint 0: 0-2, the stretched one; constraint 1: the seam 0-1 (inside the group: it moves the group by
    # +w n and -w n)
    ci, cj = arr([0, 0], i32), arr([2, 1], i32)
    rest, comp, seam = arr([0.2, 0.0], f32), wp.zeros(2, dtype=f32, device=device), arr([0, 1], i32)
    smp = wp.zeros(3, dtype=i32, device=device)
    off, adj = arr([0, 2, 3, 4], i32), arr([0, 2, 3, 1], i32)
    x0 = q.numpy()
    for welded in (True, False):
        c = np.zeros((1, K.CTRL_SIZE), np.float32)
        c[0, K.CTRL_WELD] = 1.0 if welded else 0.0
        ctrl = wp.array(c, dtype=f32, device=device)
        w, relax, group = wp.zeros(3, dtype=f32, device=device), wp.zeros_like(ones), wp.zeros(3, dtype=i32,
                                                                                               device=device)
        wp.launch(K.select_weld_state, dim=3, inputs=[ones, ones, w_weld, ones, weld_group, smp, ctrl],
                  outputs=[w, relax, group], device=device)
        assert group.numpy().tolist() == ([0, 0, -1] if welded else [-1, -1, -1])
        assert w.numpy().tolist() == ([0.5, 0.5, 1.0] if welded else [1.0, 1.0, 1.0])
        weld = [group, w_off, w_mem]
        results = []
        gs = wp.clone(q)  # Gauss-Seidel: the stretched constraint alone (the seam is its own color)
        wp.launch(K.solve_distance_constraints_colored, dim=1,
                  inputs=[gs, w, *weld, ci, cj, rest, comp, seam, smp, ctrl, 0, 1, 1e-3],
                  outputs=[wp.zeros(2, dtype=f32, device=device)], device=device)
        results.append(gs.numpy())
        corr, lam = wp.zeros(1, dtype=wp.vec3, device=device), wp.zeros(1, dtype=f32, device=device)
        wp.launch(K.solve_distance_constraints, dim=1,  # the first constraint only
                  inputs=[q, w, arr([0], i32), arr([2], i32), rest, comp, seam, smp, ctrl, 1, 1e-3],
                  outputs=[lam, corr], device=device)
        out = wp.zeros_like(q)
        off1, adj1 = np.array([0, 1, 1, 2]), np.array([0, 1])  # the first constraint's adjacency
        gather = [group, *(arr(x, i32) for x in group_adjacency(off1, adj1, [0, 2], [0, 1]))]
        wp.launch(K.apply_constraint_corrections, dim=3,
                  inputs=[q, q, w, relax, *gather, arr(off1, i32), arr(adj1, i32), corr, 1.0],
                  outputs=[out], device=device)
        results.append(out.numpy())
        if welded:  # the fused sweep with both constraints: the seam inside the welded group cancels itself
            fused = wp.zeros_like(q)
            g_off, g_adj = group_adjacency(off.numpy(), adj.numpy(), [0, 2], [0, 1])
            assert g_off.tolist() == [0, 3] and g_adj.tolist() == [0, 2, 3]  # particle 0's entries, then particle 1's
            wp.launch(K.sweep_constraints_jacobi, dim=3,
                      inputs=[q, q, w, relax, group, arr(g_off, i32), arr(g_adj, i32), off, adj, ci, cj, rest, comp,
                              seam, smp, ctrl, 1, 1e-3, 1.0,
                              wp.zeros(2, dtype=f32, device=device)],
                      outputs=[wp.zeros(2, dtype=f32, device=device), fused], device=device)
            results.append(fused.numpy())
        for x in results:
            np.testing.assert_allclose(np.linalg.norm(x[2] - x[0]), 0.2, atol=1e-6)
            if welded:
                np.testing.assert_allclose(x[0, 0], 0.1 / 3, atol=1e-6)  # the group (mass 2) takes a third
                np.testing.assert_allclose(x[1] - x[0], x0[1] - x0[0], atol=1e-7)  # its members move together
            else:
                np.testing.assert_allclose(x[0, 0], 0.05, atol=1e-6)
                np.testing.assert_array_equal(x[1], x0[1])  # not welded: the seam partner stays
        for x in results[1:]:
            np.testing.assert_allclose(x, results[0], atol=1e-7)


add_device_tests(globals(), _kernel_welded_group_moves_as_one, "test_kernel_welded_group_moves_as_one")


def _kernel_body_push_out(device, tmp_path):
    body = _sphere_body(tmp_path)
    col = BodyCollider(body, [()], device)
    pts = np.array([[0.0, 0.0, 0.24], [0.0, 0.0, 0.5], [0.1, 0.0, 0.2]], np.float32)
    q = wp.array(pts, dtype=wp.vec3, device=device)
    w = wp.ones(3, dtype=wp.float32, device=device)
    g = wp.zeros(3, dtype=wp.int32, device=device)
    cp, cn, cd = (wp.zeros(3, dtype=wp.vec3, device=device) for _ in range(3))
    wp.launch(K.find_body_contacts, dim=3, inputs=[q, w, g, g, col.mesh_ids, col.disp, 0.05], outputs=[cp, cn, cd],
              device=device)
    n = cn.numpy()
    assert np.linalg.norm(n[1]) == 0.0  # nothing within the search radius
    np.testing.assert_allclose(n[0], [0, 0, 1], atol=0.05)  # outward normal of the point inside
    cand = wp.full((3, 2), -1, dtype=wp.int32, device=device)
    c = np.zeros((1, K.CTRL_SIZE), np.float32)
    c[0, K.CTRL_THICKNESS] = c[0, K.CTRL_BODY_OFFSET] = 0.004
    ctrl = wp.array(c, dtype=wp.float32, device=device)
    out = wp.zeros_like(q)
    tri = wp.zeros((1, 3), dtype=wp.int32, device=device)
    wp.launch(K.resolve_contacts, dim=3, inputs=[q, q, w, g, tri, cand, cp, cn, cd, ctrl],
              outputs=[out], device=device)
    r = np.linalg.norm(out.numpy(), axis=1)
    assert r[0] >= 0.25 - 0.002 + 0.004 - 1e-3 and r[2] >= 0.25 - 0.002 + 0.004 - 1e-3  # pushed out (+thickness)
    assert r[1] == pytest.approx(0.5, abs=1e-6)  # far points untouched


def _kernel_cloth_contacts(device):
    # a particle 3 mm above a far-away triangle is found and pushed to the layer thickness (half the overlap: the
    # triangle's own particles take the other half in their threads)
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.2, 0.2, 0.003], [5, 5, 5]], np.float32)
    q = wp.array(pts, dtype=wp.vec3, device=device)
    tri = wp.array(np.array([[0, 1, 2]], np.int32), dtype=wp.int32, device=device)
    mesh = wp.Mesh(points=q, indices=wp.array(np.array([0, 1, 2], np.int32), dtype=wp.int32, device=device))
    mid = wp.array([mesh.id], dtype=wp.uint64, device=device)
    w = wp.ones(5, dtype=wp.float32, device=device)
    off = wp.zeros(6, dtype=wp.int32, device=device)  # no exclusions
    ex = wp.zeros(1, dtype=wp.int32, device=device)
    cand = wp.zeros((5, 3), dtype=wp.int32, device=device)
    smp = wp.zeros(5, dtype=wp.int32, device=device)
    c = np.zeros((1, K.CTRL_SIZE), np.float32)
    c[0, K.CTRL_CLOTH_RADIUS] = 0.01
    c[0, K.CTRL_THICKNESS] = c[0, K.CTRL_BODY_OFFSET] = 0.004
    ctrl = wp.array(c, dtype=wp.float32, device=device)
    f0 = wp.zeros(1, dtype=wp.int32, device=device)
    wp.launch(K.find_cloth_contacts, dim=5, inputs=[q, w, smp, mid, f0, tri, off, ex, ctrl], outputs=[cand],
              device=device)
    c = cand.numpy()
    assert c[3].tolist() == [0, -1, -1] and (c[4] == -1).all() and (c[0] == -1).all()  # own triangle skipped
    zero = wp.zeros(5, dtype=wp.vec3, device=device)
    out = wp.zeros_like(q)
    wp.launch(K.resolve_contacts, dim=5, inputs=[q, q, w, smp, tri, cand, zero, zero, zero, ctrl],
              outputs=[out], device=device)
    assert out.numpy()[3, 2] == pytest.approx(0.0035, abs=1e-6)


def _kernel_finish_substep(device):
    q = wp.array(np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0], [5, 5, 5]], np.float32), dtype=wp.vec3, device=device)
    grp = wp.array(np.array([0, 0, 0, -1], np.int32), dtype=wp.int32, device=device)
    off = wp.array(np.array([0, 3], np.int32), dtype=wp.int32, device=device)
    mem = wp.array(np.array([0, 1, 2], np.int32), dtype=wp.int32, device=device)
    hold = wp.array(np.array([np.nan, np.nan, np.nan, 4.0], np.float32), dtype=wp.float32, device=device)
    c = np.zeros((2, K.CTRL_SIZE), np.float32)
    c[:, [K.CTRL_WELD, K.CTRL_HOLD, K.CTRL_ACTIVE]] = 1  # weld, hold, active
    ctrl = wp.array(c, dtype=wp.float32, device=device)
    smp = wp.zeros(4, dtype=wp.int32, device=device)
    prev = wp.zeros_like(q)
    out, vel = wp.zeros_like(q), wp.zeros_like(q)
    wp.launch(K.finish_substep, dim=4, inputs=[q, prev, smp, grp, off, mem, hold, ctrl, 0.5, 100.0],
              outputs=[out, vel], device=device)
    x = out.numpy()
    np.testing.assert_allclose(x[:3], np.tile([1 / 3, 2 / 3, 0], (3, 1)), atol=1e-6)
    np.testing.assert_allclose(x[3], [5, 5, 4])
    np.testing.assert_allclose(vel.numpy(), x / 0.5, atol=1e-5)
    # a frozen sample (particles 2 and 3 in sample 1) goes back to its substep start, at rest; sample 0 moves on
    smp.assign(np.array([0, 0, 1, 1], np.int32))
    c[1, K.CTRL_ACTIVE] = 0
    ctrl.assign(c)
    prev.assign(np.array([[0, 0, 1], [1, 0, 1], [0, 2, 1], [5, 5, 1]], np.float32))
    wp.launch(K.finish_substep, dim=4, inputs=[q, prev, smp, grp, off, mem, hold, ctrl, 0.5, 100.0],
              outputs=[out, vel], device=device)
    np.testing.assert_array_equal(out.numpy()[2:], prev.numpy()[2:])
    np.testing.assert_array_equal(vel.numpy()[2:], 0)
    assert np.abs(out.numpy()[:2] - prev.numpy()[:2]).max() > 0.5


def _kernel_count_moving(device):
    q = wp.array(np.array([[0, 0, 0], [1, 0, 0], [np.nan, 0, 0]], np.float32), dtype=wp.vec3, device=device)
    ref = wp.array(np.array([[0, 0, 0.002], [1, 0, 0], [0, 0, 0]], np.float32), dtype=wp.vec3, device=device)
    counts = wp.zeros((2, 2), dtype=wp.int32, device=device)
    smp = wp.array(np.array([0, 1, 1], np.int32), dtype=wp.int32, device=device)
    wp.launch(K.count_moving, dim=3, inputs=[q, ref, smp, 1e-3], outputs=[counts], device=device)
    assert counts.numpy().tolist() == [[1, 0], [1, 1]]  # per sample: the moved one; the NaN one (moved, non-finite)
    assert np.array_equal(ref.numpy()[:2], q.numpy()[:2])


def _sphere_drop(device, tmp_path):
    body = _sphere_body(tmp_path)
    pm = patterns.mesh_pattern(_square_pattern(z=0.32), 0.04)
    model = GarmentBuilder(pm, body).finalize(device)
    solver = ClothSolver(model, substeps=20, iterations=2)
    col = BodyCollider(body, model.group_names, device)
    state = model.state()
    for _ in range(90):
        solver.step(state, state, col, 1 / 60)
    q = state.particle_q.numpy()
    assert np.all(np.isfinite(q))
    r = np.linalg.norm(q, axis=1)
    assert r.min() > 0.25 - 0.002  # rests outside the sphere (flat facets are 1-2 mm inside the true sphere)
    center = np.argmin(np.linalg.norm(pm.rest_2d - pm.rest_2d.mean(0), axis=1))
    assert q[center, 2] > 0.24  # held up by the sphere
    assert q[:, 2].min() < q[center, 2] - 0.1  # the rest drapes down around it


def _simulate_default_protocol(device):
    # the whole protocol (dress, pose, settle, report) on the device, with the default SimConfig: the dress phase
    # stops between its 1 s minimum and 3 s cap (60-180 frames), and before the cap only once it is static; on a
    # GPU machine the _cuda_0 variant runs the whole drape with graph capture
    # 4 cm: at 5 cm the Jacobi sweeps (CUDA) leave draft 2's right sleeve top seam 12 mm open (draft 1's closed;
    # 4 and 3 cm close it, 1.0 mm); a mesh this coarse is too coarse for the strain gates in "walk" either way
    d = simulate("tshirt", Body.default(), "walk", resolution=0.04, device=device)
    r = d.report
    assert r.finite and r.penetration_max_mm < 10.0 and r.seam_gap_max_mm < 3.0, r.summary()
    assert 60 <= r.frames["dress"] <= 180
    assert r.static["dress"] or r.frames["dress"] == 180
    cfg = SimConfig()
    assert r.frames["pose"] == round(cfg.pose_s * cfg.fps) and d.meta["device"] == str(wp.get_device(device))


def _kernel_gathered_edge(device):
    # a gathered edge (the longer side of a gathered seam) pulls when longer than its rest length, as any edge, and
    # gives no correction when shorter: that side folds instead of stretching its partner
    def corr_of(length: float, kind: int) -> float:
        q = wp.array(np.array([[0, 0, 0], [length, 0, 0]], np.float32), dtype=wp.vec3, device=device)
        args = [wp.array(np.ones(2, np.float32), dtype=wp.float32, device=device),
                wp.array(np.array([0], np.int32), dtype=wp.int32, device=device),
                wp.array(np.array([1], np.int32), dtype=wp.int32, device=device),
                wp.array(np.array([0.2], np.float32), dtype=wp.float32, device=device),
                wp.zeros(1, dtype=wp.float32, device=device),
                wp.array(np.array([kind], np.int32), dtype=wp.int32, device=device),
                wp.zeros(2, dtype=wp.int32, device=device), wp.ones((1, K.CTRL_SIZE), dtype=wp.float32, device=device)]
        lam, corr = wp.zeros(1, dtype=wp.float32, device=device), wp.zeros(1, dtype=wp.vec3, device=device)
        wp.launch(K.solve_distance_constraints, dim=1, inputs=[q, *args, 1, 1e-3], outputs=[lam, corr], device=device)
        return float(corr.numpy()[0, 0])

    assert corr_of(0.1, 2) == 0.0  # compressed gather edge: slack
    assert corr_of(0.1, 0) == pytest.approx(-0.05, rel=1e-5)  # a plain edge pushes the two apart
    assert corr_of(0.3, 2) == corr_of(0.3, 0) == pytest.approx(0.05, rel=1e-5)  # stretched: the same pull


for _f in (_kernel_closest_point, _kernel_distance_constraint, _kernel_gathered_edge, _kernel_body_push_out,
           _kernel_cloth_contacts, _kernel_finish_substep, _kernel_count_moving, _sphere_drop,
           _simulate_default_protocol):
    add_device_tests(globals(), _f, "test" + _f.__name__)


def test_only_the_longer_side_of_a_gathered_stitch_is_slack(tmp_path):
    from garmentsim.cloth.builder import GATHER_RATIO, gathered_edges

    for name in ("tshirt", "pants"):  # ease (the sleeve caps: 7 %) is not a gather: our garments are unchanged
        pm = patterns.mesh_pattern(patterns.load(name), 0.05)
        assert len(gathered_edges(pm, pm.edges)) == 0
    sq = [[0, 0], [40, 0], [40, 40], [0, 40]]

    def panel(tx, verts):
        return {"translation": [tx, 100, 20], "rotation": [0, 0, 0], "vertices": verts,
                "edges": [{"endpoints": [i, (i + 1) % 4]} for i in range(4)]}

    spec = {"pattern": {"panels": {"a": panel(-45, sq), "b": panel(5, [[0, 0], [40, 0], [40, 25], [0, 25]])},
                        "stitches": [[{"panel": "a", "edge": 1}, {"panel": "b", "edge": 3}]],
                        "panel_order": ["a", "b"]},
            "parameters": {}, "parameter_order": [], "properties": {"units_in_meter": 100}}
    f = tmp_path / "gather_specification.json"
    f.write_text(json.dumps(spec))
    pm = patterns.mesh_pattern(patterns.load(f), 0.03)  # 40 cm of 'a' gathered onto 25 cm of 'b': 1.6x
    assert 40 / 25 > GATHER_RATIO
    got = gathered_edges(pm, pm.edges)
    va = pm.edge_vertices[("a", 1)]
    want = {tuple(sorted(e)) for e in zip(va[:-1].tolist(), va[1:].tolist(), strict=True)}
    assert {tuple(pm.edges[k]) for k in got} == want
    m = GarmentBuilder(pm).finalize("cpu")
    kinds = m.con_kind.numpy()
    assert (kinds == 2).sum() == len(want) and (kinds == 1).sum() == len(pm.seam_pairs)
    # the 15 cm mismatch is under half an edge of a 32 cm mesh: nothing to fold, no gather
    coarse = patterns.mesh_pattern(patterns.load(f), 0.32)
    assert len(gathered_edges(coarse, coarse.edges)) == 0


# ------------------------------------------------------------------ protocol
def test_two_panels_close_their_seam(tmp_path):
    body = _sphere_body(tmp_path, radius=0.05, center=(0, 0, -3.0))  # far away: free cloth
    pat = _square_pattern(side=0.3, n_panels=2, gap=0.1)
    pm = patterns.mesh_pattern(pat, 0.03)
    model = GarmentBuilder(pm, body).finalize("cpu")
    solver = ClothSolver(model, substeps=20, iterations=4)
    solver.set_gravity(0.0)
    col = BodyCollider(body, model.group_names, "cpu")
    state = model.state()
    sp = model.seam_pairs_np
    q0 = state.particle_q.numpy()
    gap0 = np.linalg.norm(q0[sp[:, 0]] - q0[sp[:, 1]], axis=1)
    assert gap0.min() > 0.09
    for k in range(60):
        solver.set_seam_scale(1 - (k + 1) / 30)
        solver.step(state, state, col, 1 / 60)
    q = state.particle_q.numpy()
    gap = np.linalg.norm(q[sp[:, 0]] - q[sp[:, 1]], axis=1)
    assert gap.max() <= 0.003
    e = model.edges
    strain = np.abs(np.linalg.norm(q[e[:, 0]] - q[e[:, 1]], axis=1) / model.edge_rest - 1)
    assert np.percentile(strain, 95) < 0.05  # closed without tearing the panels


@pytest.fixture(scope="module")
def body():
    return Body.default()


@pytest.mark.parametrize("garment,res", [("tshirt", COARSE), ("pants", 0.025)])
def test_coarse_garment_dressed_passes_gates(body, garment, res):
    # pants need <= 2.5 cm edges: at 3 cm the mesh is coarser than the gap between the thighs
    d = simulate(garment, body, None, resolution=res, config=FAST)
    r = d.report
    assert r.finite and r.passed, r.summary()
    assert r.penetration_p99_mm <= 2.0 and r.seam_gap_max_mm <= 3.0 and r.stretch_p95 <= 0.05
    # worn, not fallen: the garment sits at its body region
    z = d.vertices[:, 2]
    if garment == "tshirt":
        assert z.max() > 0.40 and z.min() > -0.15  # on the shoulders, hem above the crotch
    else:
        assert z.max() > 0.0 and z.min() < -0.6  # waist at the hips, legs down to the ankles


def test_coarse_tshirt_pose_transition_keeps_gates(body):
    # 3 cm edges are too coarse for the arm swing: the stretch tail (p99.9) goes above 20 % there
    d = simulate("tshirt", body, "walk", resolution=0.025, config=FAST)
    assert d.report.passed, d.report.summary()
    assert d.report.frames["pose"] == 60
    np.testing.assert_allclose(d.body_vertices, body.pose("walk"), atol=1e-4)  # ended on the posed body


def _same_seed_same_result(device):
    # bit for bit on each device (on CUDA too: the kernels' only atomics add integers)
    body = Body.default()
    cfg = SimConfig(dress_min_s=0.3, dress_max_s=0.3, seam_close_s=0.2, weld_after_s=0.05, hold_s=0.2, pose_s=0.2,
                    settle_max_s=0.1)
    a = simulate("tshirt", body, "t-pose", resolution=0.05, config=cfg, seed=3, device=device)
    b = simulate("tshirt", body, "t-pose", resolution=0.05, config=cfg, seed=3, device=device)
    c = simulate("tshirt", body, "t-pose", resolution=0.05, config=cfg, seed=4, device=device)
    assert np.array_equal(a.vertices, b.vertices)
    assert not np.array_equal(a.vertices, c.vertices)


add_device_tests(globals(), _same_seed_same_result, "test_same_seed_same_result")


def test_foreign_garmentcode_placement_is_fitted(body, tmp_path):
    # our T-shirt as GarmentCode would place it: floor at z = 0 for a 1.7 m body, 10 cm further apart
    p = patterns.load("tshirt")
    for panel in p.panels.values():
        panel.translation = panel.translation + np.array([0.0, 0.0, 0.839 + 0.12])
        panel.translation[1] *= 1.4
    p.properties.pop("deepiron")
    f = p.save(tmp_path / "gc_tshirt_specification.json")
    from garmentsim.cloth.fit import fit_placement

    pm = patterns.mesh_pattern(patterns.load(f), COARSE)
    pos = fit_placement(pm, body)
    top = pos[:, 2].max()
    assert abs(top - (body.joint_positions[body.joint_names.index("neck01"), 2] + 0.01)) < 1e-6
    # the front and back, placed 1.4x further out, are brought in to the clearance (2.5 cm, to within a 1 cm step)
    from garmentsim.cloth import kernels as K
    from garmentsim.cloth.fit import body_landmarks, core_panels

    mesh = body.to_warp_mesh("cpu")
    core = core_panels(pm, pos, body_landmarks(body)["axis_x"])
    assert core.sum() == 2
    for pid in np.flatnonzero(core):
        q = wp.array(pos[pm.vertex_panel == pid].astype(np.float32), dtype=wp.vec3)
        sd = wp.zeros(q.shape[0], dtype=wp.float32)
        wp.launch(K.body_signed_distance, dim=q.shape[0], inputs=[q, mesh.id, 1.0], outputs=[sd])
        assert 0.025 <= sd.numpy().min() < 0.036, pm.panel_names[pid]
    d = simulate(f, body, None, resolution=COARSE, config=FAST)
    assert d.report.passed, d.report.summary()
    assert d.vertices[:, 2].max() > 0.40  # on the shoulders


def test_drape_save_load_and_cli(body, tmp_path, capsys):
    from unwarp.cli import main

    d = simulate("tshirt", body, None, resolution=0.05,
                 config=SimConfig(dress_min_s=0.3, dress_max_s=0.3, settle_max_s=0.1))
    f = d.save(tmp_path / "d.npz")
    e = Drape.load(f)
    np.testing.assert_allclose(e.vertices, d.vertices, atol=1e-6)
    assert e.report.to_dict() == d.report.to_dict() and e.pose.joints == d.pose.joints
    with pytest.raises(FileExistsError):
        d.save(f)
    png = tmp_path / "p.png"
    assert main(["preview", str(f), "--out", str(png), "--views", "front"]) == 0
    assert png.stat().st_size > 1000
    assert main(["simulate", "tshirt", "--out", str(tmp_path / "x.npz"), "--material", "silk"]) == 2
    assert "silk" in capsys.readouterr().err
    with pytest.raises(SimulationError, match="no such drape file"):
        Drape.load(tmp_path / "missing.npz")
    (tmp_path / "notes.txt").write_text("hello, not a drape\n")
    with pytest.raises(SimulationError, match="not a deepiron drape: it is a text file") as err:
        Drape.load(tmp_path / "notes.txt")
    assert "pickle" not in str(err.value)
    np.savez(tmp_path / "other.npz", vertices=d.vertices)  # an .npz of something else
    with pytest.raises(SimulationError, match="the archive lacks faces, uv"):
        Drape.load(tmp_path / "other.npz")
    # the CLI: one line, exit 2
    assert main(["preview", str(tmp_path / "notes.txt"), "--out", str(tmp_path / "n.png")]) == 2
    assert "not a deepiron drape" in capsys.readouterr().err


def test_jacobi_solver_dresses_coarse_tshirt(body):
    # the GPU default, run here on the CPU: same gates
    cfg = SimConfig(dress_min_s=0.8, dress_max_s=1.2, pose_s=1.0, settle_max_s=0.5, method="jacobi")
    d = simulate("tshirt", body, None, resolution=COARSE, config=cfg)
    assert d.report.passed, d.report.summary()
    assert d.vertices[:, 2].max() > 0.40
    # the fused sweep (one launch per sweep) is the same solver: the same drape, bit for bit, on the CPU
    fused = simulate("tshirt", body, None, resolution=COARSE, config=replace(cfg, method="jacobi-fused"))
    assert np.array_equal(fused.vertices, d.vertices)


@pytest.mark.parametrize("method", ["gauss-seidel", "jacobi", "jacobi-fused"])
def test_graph_replay_matches_plain_launches(body, method):
    pm = patterns.mesh_pattern(patterns.load("tshirt"), 0.05)
    model = GarmentBuilder(pm, body).finalize("cpu")
    col = BodyCollider(body, model.group_names, "cpu")
    out = []
    for graph in (True, False):
        s = ClothSolver(model, method=method, use_graph=graph)
        s.set_gravity(0.5)
        st = model.state()
        for k in range(4):
            s.set_seam_scale(1 - 0.2 * k)  # switches change between frames: the graph reads them from the device
            s.step(st, st, col, 1 / 60)
        out.append(st.particle_q.numpy().copy())
    assert np.array_equal(out[0], out[1])
    with pytest.raises(SimulationError):
        ClothSolver(model, method="newton")
    with pytest.raises(SimulationError):
        ClothSolver(model, iterations=0)


def test_solver_state_steps_in_place(body):
    # a state on the solver's own arrays is stepped without copies, to the same positions as a model.state()
    pm = patterns.mesh_pattern(patterns.load("tshirt"), 0.05)
    model = GarmentBuilder(pm, body).finalize("cpu")
    col = BodyCollider(body, model.group_names, "cpu")
    a, b = ClothSolver(model), ClothSolver(model)
    sa, sb = a.state(), model.state()
    assert sa.particle_q.ptr == a.x.ptr and np.array_equal(sa.particle_q.numpy(), sb.particle_q.numpy())
    for _ in range(3):
        a.step(sa, sa, col, 1 / 60)
        b.step(sb, sb, col, 1 / 60)
    assert np.array_equal(sa.particle_q.numpy(), sb.particle_q.numpy())
    assert not np.array_equal(sa.particle_q.numpy(), model.particle_q0.numpy())


def test_a_renamed_copy_of_a_builtin_keeps_its_material(tmp_path):
    """A copy of the pants saved under another name is still drafted pants: denim by default, not jersey."""
    from garmentsim.cloth.materials import get_material

    f = patterns.load("pants").save(tmp_path / "my_jeans.json")
    copy = patterns.load(f)
    assert copy.name == "my_jeans"
    assert get_material(None, copy).name == "denim" == get_material(None, patterns.load("pants")).name
    assert get_material(None, patterns.load("tshirt")).name == "cotton_jersey"
    assert GarmentBuilder(patterns.mesh_pattern(copy, 0.06)).material.name == "denim"


def test_bending_springs_are_scaled_for_meshes_finer_than_2cm():
    """A bending spring of fixed stiffness resists a curvature with an energy per area falling as h**4: finer meshes
    get stiffer springs, the 2 cm mesh is unchanged, coarser meshes keep the 2 cm springs."""
    from garmentsim.cloth.builder import bend_scale

    assert bend_scale(0.02) == 1.0 and bend_scale(0.03) == 1.0 and bend_scale(0.05) == 1.0
    assert bend_scale(0.01) == pytest.approx(1 / 16) and bend_scale(0.015) == pytest.approx(0.75**4)


def test_fine_pants_dress_closes_its_inseams(body):
    """At 1 cm, with bending springs as soft as the 2 cm mesh's per spring, the hem corners of the inseams fold
    over while the seams close (45-80 mm open in seeds 0, 3, 4 and 5, 4 sweeps); with the springs scaled
    (``bend_scale``) those four close, but with the default 8 Gauss-Seidel sweeps seeds 3 and 4 of 0-7 still left a
    hem inseam open (77 mm in seed 4): the flat leg panels hung with their inseam hem corners 2.8 cm inside the calf.
    With the leg panels centered over the legs (``fit.center_legs``) seed 4 closes (1.0 mm), as do the other seeds
    that failed in the 1 cm sweep (docs/drape.md)."""
    from garmentsim.cloth.drape import dress_garment

    pat = patterns.load("pants")
    pm = patterns.mesh_pattern(pat, 0.01)
    d = dress_garment("pants", body, resolution=0.01, seed=4)
    legs = [k for k, s in enumerate(pat.stitches) if pat.panels[s.a.panel].edge_length(s.a.edge) > 0.5]
    assert len(legs) == 4  # both legs' inseams (60 cm onto 59) and the outseams below the hips (68 cm)
    gaps = d.weld_gaps[np.isin(pm.seam_stitch, legs)]
    assert gaps.max() < 0.003, f"a leg seam {1000 * gaps.max():.1f} mm open when the weld engaged"


def test_body_grips_only_after_the_garment_is_let_go(body, monkeypatch):
    # While the seams close and the attachment edges are held, the panels slide on the body (dress friction);
    # the material's friction starts only once both are over. Gripping while still held kept the 1 cm T-shirt's back
    # neckline, stretched by the hold, at 49 % after its release (the body held it there).
    import garmentsim.cloth.drape as D

    cfg = SimConfig(dress_min_s=0.5, dress_max_s=0.5, seam_close_s=0.2, weld_after_s=0.05, hold_s=0.35,
                    settle_max_s=0.05)
    seen = []
    before = D._Sample.before_frame

    def record(self):
        before(self)
        if self.PHASES[self.phase] == "dress":
            c = self.batch.solver._ctrl_np[self.index]
            seen.append(((self.k + 1) / cfg.fps, c[K.CTRL_FRICTION], c[K.CTRL_HOLD], c[K.CTRL_GRAVITY]))

    monkeypatch.setattr(D._Sample, "before_frame", record)
    d = simulate("tshirt", body, None, resolution=0.05, config=cfg)
    mu = d.meta["material"]["friction"]
    assert mu > cfg.dress_friction
    t, friction, hold, gravity = np.array(seen).T
    held = t < cfg.hold_s
    assert hold[held].all() and not hold[~held].any()
    assert (gravity[t < cfg.seam_close_s + cfg.weld_after_s] == 0).all()
    assert (friction[held] == cfg.dress_friction).all(), "the body grips the garment while it is still held"
    np.testing.assert_allclose(friction[~held], mu)
    assert (~held).sum() >= 5


def test_leg_panels_are_centered_over_the_legs(body):
    # the pants' flat leg panels hang straight down while the body's legs stand apart; each leg's two panels are
    # slid sideways below the crotch (a shear), together, until the middle of their hem is over the middle of the leg
    from garmentsim.body.body import PART_NAMES
    from garmentsim.cloth.fit import fit_placement

    pm = patterns.mesh_pattern(patterns.load("pants"), COARSE)
    pos, flat = fit_placement(pm, body), pm.positions_3d
    e = pm.edges
    length = lambda x: np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1)  # noqa: E731
    above = flat[e[:, 0], 2] > -0.05  # the hips and waist as drafted; the legs' edges within half the shear slope
    np.testing.assert_allclose(length(pos)[above], length(flat)[above], atol=1e-12)
    assert np.abs(length(pos) / length(flat) - 1).max() < 0.05
    for side in ("L", "R"):
        legs = [i for i, n in enumerate(pm.panel_names) if pm.pattern.panels[n].label == f"leg.{side}"]
        sel = np.isin(pm.vertex_panel, legs)
        hem = sel & (flat[:, 2] < flat[sel, 2].min() + 0.01)
        leg = body.rest_vertices[np.isin(body.parts, [PART_NAMES.index(f"{p}.{side}") for p in ("thigh", "shin",
                                                                                             "foot")])]
        ring = leg[np.abs(leg[:, 2] - flat[sel, 2].min()) < 0.01, 0]
        moved = 0.5 * (pos[hem, 0].min() + pos[hem, 0].max()) - 0.5 * (ring.min() + ring.max())
        before = 0.5 * (flat[hem, 0].min() + flat[hem, 0].max()) - 0.5 * (ring.min() + ring.max())
        assert abs(moved) < 0.005 < abs(before), (side, moved, before)
    # seam partners face to face in the flat placement (the inseams) stay so: one angle and pivot for both panels
    sp = pm.seam_pairs
    d = flat[sp[:, 0]] - flat[sp[:, 1]]
    facing = sp[(np.abs(d[:, 0]) < 1e-3) & (np.abs(d[:, 2]) < 1e-3) & (flat[sp[:, 0], 2] < -0.3)]
    assert len(facing) >= 4
    np.testing.assert_allclose(pos[facing[:, 0]][:, [0, 2]], pos[facing[:, 1]][:, [0, 2]], atol=1e-3)


def test_a_panel_turned_over_by_design_is_placed_turned_over(body):
    # a lapel (sewn wrong side to the bodice's right side) is placed folded over about its stitched edge, its
    # outside towards the body, just outside the panel it is sewn to; the other panels stay where they were. Here a
    # T-shirt sleeve sewn so to the front stands in for a lapel (the T-shirt has none)
    import dataclasses

    from garmentsim.cloth.fit import turn_over_panels

    pat = patterns.load("tshirt")
    pat.stitches = [dataclasses.replace(st, right_wrong=True) if {st.a.panel, st.b.panel} == {"front",
                    "sleeve_r_front"} else st for st in pat.stitches]
    pm = patterns.mesh_pattern(pat, COARSE)
    before = pm.positions_3d
    after = turn_over_panels(pm, before, body, offset=0.03)
    lapel = pm.vertex_panel == pm.panel_names.index("sleeve_r_front")
    np.testing.assert_array_equal(after[~lapel], before[~lapel])

    def mean_normal(x):
        f = pm.faces[lapel[pm.faces[:, 0]]]
        n = np.cross(x[f[:, 1]] - x[f[:, 0]], x[f[:, 2]] - x[f[:, 0]]).sum(0)
        return n / np.linalg.norm(n)

    assert mean_normal(after) @ mean_normal(before) < -0.99  # turned over: the other side out
    # folded about the line of its stitched vertices: along that line nothing moves, across it every vertex goes to
    # the other side at the same distance, and the panel lies 3 cm outside the front along its normal
    sp = pm.seam_pairs
    front = pm.vertex_panel == pm.panel_names.index("front")
    own = np.r_[sp[:, 0][lapel[sp[:, 0]] & front[sp[:, 1]]], sp[:, 1][lapel[sp[:, 1]] & front[sp[:, 0]]]]
    partner = np.r_[sp[:, 1][lapel[sp[:, 0]] & front[sp[:, 1]]], sp[:, 0][lapel[sp[:, 1]] & front[sp[:, 0]]]]
    n = mean_normal(before)
    n = n if np.dot(before[front].mean(0) - body.rest_vertices.mean(0), n) > 0 else -n  # outward, as the front faces
    p0 = before[np.unique(own)].mean(0)
    u = np.linalg.svd(before[np.unique(own)] - p0)[2][0]
    u -= (u @ n) * n
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    rel_b, rel_a = before[lapel] - p0, after[lapel] - p0
    np.testing.assert_allclose(rel_a @ u, rel_b @ u, atol=1e-9)
    np.testing.assert_allclose(rel_a @ v, -(rel_b @ v), atol=1e-9)
    assert np.abs(rel_b @ v).max() > 0.05  # a real fold: the panel reaches well off the seam line
    gap = np.dot(after[own].mean(0) - before[partner].mean(0), n)
    assert abs(gap - 0.03) < 1e-6, gap
    assert turn_over_panels(patterns.mesh_pattern(patterns.load("tshirt"), COARSE), before, body) is before  # none


def test_a_foreign_pattern_is_fitted_with_its_turned_panels_turned(body):
    # GarmentCode's files go through fit_placement's foreign path, which turns the panels turned by design: the same
    # pattern with the stitch sewn right side to right side is fitted the same, but for that panel's side out
    import dataclasses

    from garmentsim.cloth.fit import fit_placement

    def foreign(right_wrong):
        pat = patterns.load("tshirt")
        pat.properties = {k: v for k, v in (pat.properties or {}).items() if k != "deepiron"}
        pat.stitches = [dataclasses.replace(st, right_wrong=right_wrong) if {st.a.panel, st.b.panel} == {
            "front", "sleeve_r_front"} else st for st in pat.stitches]
        return patterns.mesh_pattern(pat, COARSE)

    plain, turned = foreign(False), foreign(True)
    a, b = fit_placement(plain, body), fit_placement(turned, body)
    lapel = turned.vertex_panel == turned.panel_names.index("sleeve_r_front")
    np.testing.assert_array_equal(a[~lapel], b[~lapel])
    f = turned.faces[lapel[turned.faces[:, 0]]]
    na = np.cross(a[f[:, 1]] - a[f[:, 0]], a[f[:, 2]] - a[f[:, 0]]).sum(0)
    nb = np.cross(b[f[:, 1]] - b[f[:, 0]], b[f[:, 2]] - b[f[:, 0]]).sum(0)
    assert na @ nb / np.linalg.norm(na) / np.linalg.norm(nb) < -0.99


def test_packed_constraint_sweeps_give_the_same_drape(body, monkeypatch):
    """The Gauss-Seidel sweep over packed constraint records is the five-array sweep, bit for bit (and the packed
    kernel is the one that ran)."""
    from garmentsim.cloth import solver as S

    out, used = {}, []
    real = S.wp.launch

    def launch(kernel, *a, **k):
        used.append(kernel.key)
        return real(kernel, *a, **k)

    monkeypatch.setattr(S.wp, "launch", launch)
    for packed in (True, False):
        monkeypatch.setattr(ClothSolver, "packed", packed)
        used.clear()
        d = simulate("tshirt", body, pose="walk", resolution=0.06,
                     config=SimConfig(dress_max_s=1.0, pose_s=0.3, settle_max_s=0.2))
        out[packed] = d.vertices
        names = set(used)
        assert ("solve_distance_constraints_packed" in names) == packed
        assert ("solve_distance_constraints_colored" in names) == (not packed)
    assert np.array_equal(out[True], out[False])
