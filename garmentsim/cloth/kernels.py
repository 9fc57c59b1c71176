"""Warp kernels of the cloth simulator (XPBD with graph-colored Gauss-Seidel, body and cloth collisions).

Every kernel runs one thread per element, writes only its own element (no atomics), and is therefore deterministic on
every device.
"""

from __future__ import annotations

import warp as wp


@wp.kernel
def integrate_particles(
    q: wp.array(dtype=wp.vec3),
    qd: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=wp.float32),
    gravity: wp.vec3,
    damping: float,
    dt: float,
    q_prev: wp.array(dtype=wp.vec3),
    q_pred: wp.array(dtype=wp.vec3),
):
    """Explicit prediction: ``v += g dt`` (damped), ``x* = x + v dt``; remembers ``x`` in ``q_prev``.

    Args:
        q: (V,) positions [m]. qd: (V,) velocities [m/s]. inv_mass: (V,) [1/kg]; 0 pins a particle.
        gravity: [m/s^2]. damping: velocity damping rate [1/s]. dt: substep [s].
        q_prev: (V,) out, positions at the substep start. q_pred: (V,) out, predicted positions.
    """
    i = wp.tid()
    x = q[i]
    q_prev[i] = x
    if inv_mass[i] == 0.0:
        q_pred[i] = x
        return
    v = (qd[i] + gravity * dt) * wp.max(0.0, 1.0 - damping * dt)
    q_pred[i] = x + v * dt


@wp.kernel
def solve_distance_constraints(
    q: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=wp.float32),
    con_i: wp.array(dtype=wp.int32),
    con_j: wp.array(dtype=wp.int32),
    rest: wp.array(dtype=wp.float32),
    compliance: wp.array(dtype=wp.float32),
    lam: wp.array(dtype=wp.float32),
    offset: int,
    dt: float,
):
    """XPBD distance constraints of one color (they share no particle), updating both particles in place.

    Args:
        q: (V,) positions [m], updated. inv_mass: (V,) [1/kg].
        con_i, con_j: (C,) particle pairs. rest: (C,) rest lengths [m]. compliance: (C,) [m/N].
        lam: (C,) accumulated Lagrange multipliers [N s^2], updated. offset: first constraint of this color.
        dt: substep [s].
    """
    c = wp.tid() + offset
    i = con_i[c]
    j = con_j[c]
    wi = inv_mass[i]
    wj = inv_mass[j]
    d = q[i] - q[j]
    length = wp.length(d)
    if length < 1.0e-9 or wi + wj == 0.0:
        return
    n = d / length
    alpha = compliance[c] / (dt * dt)
    err = length - rest[c]
    dl = (-err - alpha * lam[c]) / (wi + wj + alpha)
    lam[c] = lam[c] + dl
    q[i] = q[i] + wi * dl * n
    q[j] = q[j] - wj * dl * n


@wp.func
def closest_on_triangle(p: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3) -> wp.vec3:
    """Closest point to ``p`` on triangle (a, b, c) (Ericson, Real-Time Collision Detection 5.1.5)."""
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = wp.dot(ab, ap)
    d2 = wp.dot(ac, ap)
    if d1 <= 0.0 and d2 <= 0.0:
        return a
    bp = p - b
    d3 = wp.dot(ab, bp)
    d4 = wp.dot(ac, bp)
    if d3 >= 0.0 and d4 <= d3:
        return b
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        return a + ab * (d1 / (d1 - d3))
    cp = p - c
    d5 = wp.dot(ab, cp)
    d6 = wp.dot(ac, cp)
    if d6 >= 0.0 and d5 <= d6:
        return c
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        return a + ac * (d2 / (d2 - d6))
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)))
    denom = 1.0 / (va + vb + vc)
    return a + ab * (vb * denom) + ac * (vc * denom)


@wp.func
def is_excluded(offsets: wp.array(dtype=wp.int32), faces: wp.array(dtype=wp.int32), v: int, f: int) -> bool:
    """Binary search of triangle ``f`` in vertex ``v``'s sorted exclusion list."""
    lo = offsets[v]
    hi = offsets[v + 1] - 1
    while lo <= hi:
        mid = (lo + hi) // 2
        g = faces[mid]
        if g == f:
            return True
        if g < f:
            lo = mid + 1
        else:
            hi = mid - 1
    return False


@wp.kernel
def collide_body(
    q: wp.array(dtype=wp.vec3),
    q_prev: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=wp.float32),
    group: wp.array(dtype=wp.int32),
    meshes: wp.array(dtype=wp.uint64),
    body_disp: wp.array(dtype=wp.vec3),
    thickness: float,
    friction: float,
    query_dist: float,
    q_out: wp.array(dtype=wp.vec3),
):
    """Push particles out of the body to ``thickness`` above its surface, with Coulomb friction.

    The signed distance comes from the closest point and its normal on the vertex's collision-group mesh. Friction
    removes tangential motion relative to the body surface, up to ``friction`` times the penetration depth.

    Args:
        q: (V,) positions after the constraint solve [m]. q_prev: (V,) substep start positions [m].
        inv_mass: (V,). group: (V,) collision group. meshes: (G,) body mesh ids per group.
        body_disp: (Vb,) body vertex displacement during this substep [m] (zero when the body is still).
        thickness: offset from the body surface [m]. friction: coefficient. query_dist: search radius [m].
        q_out: (V,) out, corrected positions.
    """
    i = wp.tid()
    x = q[i]
    q_out[i] = x
    if inv_mass[i] == 0.0:
        return
    mesh = meshes[group[i]]
    query = wp.mesh_query_point_sign_normal(mesh, x, query_dist)
    if not query.result:
        return
    cp = wp.mesh_eval_position(mesh, query.face, query.u, query.v)
    nrm = wp.mesh_eval_face_normal(mesh, query.face)
    delta = x - cp
    dist = wp.length(delta)
    sd = query.sign * dist
    if sd >= thickness:
        return
    n = nrm
    if dist > 1.0e-7 and query.sign > 0.0:
        n = delta / dist
    depth = thickness - sd
    x_new = x + n * depth
    # friction against the body's own motion at the contact
    f = query.face
    ia = wp.mesh_get_index(mesh, f * 3 + 0)
    ib = wp.mesh_get_index(mesh, f * 3 + 1)
    ic = wp.mesh_get_index(mesh, f * 3 + 2)
    w = 1.0 - query.u - query.v
    surf = body_disp[ia] * query.u + body_disp[ib] * query.v + body_disp[ic] * w
    rel = (x_new - q_prev[i]) - surf
    tang = rel - wp.dot(rel, n) * n
    tl = wp.length(tang)
    if tl > 1.0e-9:
        x_new = x_new - tang * wp.min(1.0, friction * depth / tl)
    q_out[i] = x_new


@wp.kernel
def collide_cloth(
    q: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=wp.float32),
    cloth_mesh_id: wp.array(dtype=wp.uint64),
    tri: wp.array2d(dtype=wp.int32),
    excl_offsets: wp.array(dtype=wp.int32),
    excl_faces: wp.array(dtype=wp.int32),
    thickness: float,
    margin: float,
    q_out: wp.array(dtype=wp.vec3),
):
    """Vertex-triangle repulsion between cloth layers: each particle moves away from every non-neighboring
    triangle closer than ``thickness`` by half the overlap (the triangle's particles do their own half).

    Args:
        q: (V,) positions [m]. inv_mass: (V,). cloth_mesh_id: (1,) id of the BVH of the cloth triangles.
        tri: (F, 3) triangles. excl_offsets, excl_faces: CSR of triangles each vertex ignores (its 2-ring).
        thickness: layer separation [m]. margin: extra query padding for a BVH refit earlier in the frame [m].
        q_out: (V,) out, corrected positions.
    """
    i = wp.tid()
    x = q[i]
    q_out[i] = x
    if inv_mass[i] == 0.0:
        return
    r = wp.vec3(thickness, thickness, thickness)
    pad = r + wp.vec3(margin, margin, margin)
    query = wp.mesh_query_aabb(cloth_mesh_id[0], x - pad, x + pad)
    f = int(0)
    push = wp.vec3(0.0, 0.0, 0.0)
    count = float(0.0)
    while wp.mesh_query_aabb_next(query, f):
        ta = tri[f, 0]
        tb = tri[f, 1]
        tc = tri[f, 2]
        if ta != i and tb != i and tc != i:
            a = q[ta]
            b = q[tb]
            c = q[tc]
            lo = wp.min(wp.min(a, b), c) - r
            hi = wp.max(wp.max(a, b), c) + r
            near = x[0] >= lo[0] and x[0] <= hi[0] and x[1] >= lo[1] and x[1] <= hi[1] and x[2] >= lo[2]
            if near and x[2] <= hi[2]:
                if not is_excluded(excl_offsets, excl_faces, i, f):
                    cp = closest_on_triangle(x, a, b, c)
                    d = x - cp
                    dist = wp.length(d)
                    if dist < thickness:
                        n = wp.normalize(wp.cross(b - a, c - a))
                        if dist > 1.0e-7:
                            n = d / dist
                        push = push + n * (0.5 * (thickness - dist))
                        count = count + 1.0
    if count > 0.0:
        q_out[i] = x + push / count


@wp.kernel
def hold_height(
    q: wp.array(dtype=wp.vec3),
    idx: wp.array(dtype=wp.int32),
    height: wp.array(dtype=wp.float32),
):
    """Keep attachment particles at their held height (z) while the garment settles; x and y stay free."""
    k = wp.tid()
    i = idx[k]
    x = q[i]
    q[i] = wp.vec3(x[0], x[1], height[k])


@wp.kernel
def update_velocities(
    q: wp.array(dtype=wp.vec3),
    q_prev: wp.array(dtype=wp.vec3),
    dt: float,
    max_speed: float,
    qd: wp.array(dtype=wp.vec3),
):
    """``v = (x - x_prev) / dt``, clamped to ``max_speed`` [m/s]."""
    i = wp.tid()
    v = (q[i] - q_prev[i]) / dt
    s = wp.length(v)
    if s > max_speed:
        v = v * (max_speed / s)
    qd[i] = v


@wp.kernel
def lerp_points(
    a: wp.array(dtype=wp.vec3),
    b: wp.array(dtype=wp.vec3),
    t: float,
    out: wp.array(dtype=wp.vec3),
):
    """``out = a + t (b - a)``: body positions between two frames."""
    i = wp.tid()
    out[i] = a[i] + t * (b[i] - a[i])


@wp.kernel
def sub_points(a: wp.array(dtype=wp.vec3), b: wp.array(dtype=wp.vec3), scale: float, out: wp.array(dtype=wp.vec3)):
    """``out = (a - b) * scale``."""
    i = wp.tid()
    out[i] = (a[i] - b[i]) * scale


@wp.kernel
def body_signed_distance(
    q: wp.array(dtype=wp.vec3),
    mesh: wp.uint64,
    max_dist: float,
    out: wp.array(dtype=wp.float32),
):
    """Signed distance [m] of each particle to the body (negative inside); ``max_dist`` where nothing is near."""
    i = wp.tid()
    query = wp.mesh_query_point_sign_winding_number(mesh, q[i], max_dist, 2.0, 0.5)
    if not query.result:
        out[i] = max_dist
        return
    cp = wp.mesh_eval_position(mesh, query.face, query.u, query.v)
    out[i] = query.sign * wp.length(q[i] - cp)


@wp.kernel
def count_segment_hits(
    q: wp.array(dtype=wp.vec3),
    seg: wp.array2d(dtype=wp.int32),
    mesh: wp.uint64,
    skip_tris: wp.array2d(dtype=wp.int32),
    out: wp.array(dtype=wp.int32),
):
    """1 where the segment (edge) crosses a triangle of ``mesh`` that does not contain either endpoint, else 0.

    ``skip_tris`` (F, 3) are the vertex indices of the mesh triangles in the particle numbering (for self tests;
    pass a (1, 3) array of -1 for an unrelated mesh such as the body).
    """
    e = wp.tid()
    ia = seg[e, 0]
    ib = seg[e, 1]
    a = q[ia]
    b = q[ib]
    d = b - a
    length = wp.length(d)
    out[e] = 0
    if length < 1.0e-9:
        return
    d = d / length
    t = float(0.0)
    start = a
    remaining = length
    for _k in range(8):
        query = wp.mesh_query_ray(mesh, start, d, remaining)
        if not query.result:
            return
        f = query.face
        skip = False
        if skip_tris.shape[0] > 1:
            for c in range(3):
                v = skip_tris[f, c]
                if v == ia or v == ib:
                    skip = True
        if not skip:
            if query.t > 1.0e-6 and query.t < remaining - 1.0e-6:
                out[e] = 1
                return
        t = query.t + 1.0e-5
        start = start + d * t
        remaining = remaining - t
        if remaining <= 0.0:
            return


@wp.kernel
def weld_seams(
    q: wp.array(dtype=wp.vec3),
    weld_group: wp.array(dtype=wp.int32),
    group_offsets: wp.array(dtype=wp.int32),
    group_members: wp.array(dtype=wp.int32),
    q_out: wp.array(dtype=wp.vec3),
):
    """Closed seams: every particle of a seam group (partners joined by stitches, corners included) moves to the
    group's mean position; other particles are copied.

    Args:
        q: (V,) positions [m]. weld_group: (V,) group index or -1. group_offsets: (G+1,) CSR offsets.
        group_members: (M,) particle indices. q_out: (V,) out.
    """
    i = wp.tid()
    g = weld_group[i]
    if g < 0:
        q_out[i] = q[i]
        return
    s = wp.vec3(0.0, 0.0, 0.0)
    a = group_offsets[g]
    b = group_offsets[g + 1]
    for k in range(a, b):
        s = s + q[group_members[k]]
    q_out[i] = s / float(b - a)
