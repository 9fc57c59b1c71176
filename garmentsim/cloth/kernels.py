"""Warp kernels of the cloth simulator: small-step XPBD (Gauss-Seidel over graph colors, or Jacobi sweeps with
Chebyshev acceleration), with contacts found once or twice per frame and resolved every substep.

Every kernel runs one thread per element and writes only its own element (a Jacobi sweep's particle also writes the
multipliers of the constraints it is first in; a Gauss-Seidel constraint moves its two particles, or their welded
groups, which no other constraint of its color touches), so results are deterministic on every device (the one
atomic, in :func:`count_moving`, adds integers). Per frame: :func:`find_body_contacts` and
:func:`find_cloth_contacts` query the BVHs, and :func:`select_weld_state` sets the sweeps' masses (a welded seam
group is one particle). Per substep: :func:`integrate_particles`, ``iterations`` sweeps
(:func:`solve_distance_constraints_colored` once per color, or :func:`solve_distance_constraints` +
:func:`apply_constraint_corrections`, or the fused
:func:`sweep_constraints_jacobi`), :func:`resolve_contacts`, :func:`finish_substep`.

A model may hold several independent garments (samples) in the same arrays: ``sample[i]`` is particle i's sample,
and each sample has its own row of run-time switches in the ``(N, CTRL_SIZE)`` array ``ctrl`` (see the ``CTRL_*``
indices), its own body meshes and its own cloth BVH, so that one captured graph steps every sample through its own
phases, and each sample's result is the same as when it is stepped alone.
"""

from __future__ import annotations

import warp as wp

# nothing differentiates through these kernels: no backward passes (it halves the cold compile on the CPU)
wp.set_module_options({"enable_backward": False})

CTRL_GRAVITY = wp.constant(0)  #: gravity scale (0 while the seams close)
CTRL_SEAM = wp.constant(1)  #: seam rest-length scale (1 -> 0 while the seams close)
CTRL_WELD = wp.constant(2)  #: 1: seam groups move as one
CTRL_HOLD = wp.constant(3)  #: 1: attachment vertices are held at their height
CTRL_FRICTION = wp.constant(4)  #: body friction coefficient
CTRL_DAMPING = wp.constant(5)  #: velocity damping rate [1/s]
CTRL_ACTIVE = wp.constant(6)  #: 0: the sample is frozen (finished; its particles keep their positions)
CTRL_THICKNESS = wp.constant(7)  #: cloth layer separation [m]
CTRL_BODY_OFFSET = wp.constant(8)  #: distance kept from the body surface [m]
CTRL_CLOTH_RADIUS = wp.constant(9)  #: cloth-contact search radius [m] (thickness + the frame's motion margin)
CTRL_SIZE = 10
CON_SEAM = wp.constant(1)  #: constraint kind: a seam (its rest length scaled by ``ctrl[s, CTRL_SEAM]``)
CON_GATHER = wp.constant(2)  #: constraint kind: an edge along the longer side of a gathered seam (slack when shorter)
MAX_CANDIDATES = wp.constant(8)  #: most cloth-contact candidates a particle keeps



@wp.kernel
def integrate_particles(
    q: wp.array(dtype=wp.vec3),
    qd: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=wp.float32),
    sample: wp.array(dtype=wp.int32),
    gravity: wp.vec3,
    ctrl: wp.array2d(dtype=wp.float32),
    dt: float,
    q_prev: wp.array(dtype=wp.vec3),
    q_pred: wp.array(dtype=wp.vec3),
):
    """Explicit prediction: ``v += g dt`` (damped), ``x* = x + v dt``; remembers ``x`` in ``q_prev``.

    Args:
        q: (V,) positions [m]. qd: (V,) velocities [m/s]. inv_mass: (V,) [1/kg]; 0 pins a particle.
        sample: (V,) each particle's sample. gravity: [m/s^2], scaled by ``ctrl[s, CTRL_GRAVITY]``.
        ctrl: (N, CTRL_SIZE) run-time switches per sample (gravity scale, damping rate ``ctrl[s, CTRL_DAMPING]``
            [1/s]). dt: substep [s].
        q_prev: (V,) out, positions at the substep start. q_pred: (V,) out, predicted positions (may alias ``q``).
    """
    i = wp.tid()
    x = q[i]
    q_prev[i] = x
    if inv_mass[i] == 0.0:
        q_pred[i] = x
        return
    s = sample[i]
    v = (qd[i] + gravity * (ctrl[s, CTRL_GRAVITY] * dt)) * wp.max(0.0, 1.0 - ctrl[s, CTRL_DAMPING] * dt)
    q_pred[i] = x + v * dt


@wp.kernel
def select_weld_state(
    inv_mass: wp.array(dtype=wp.float32),
    relax: wp.array(dtype=wp.float32),
    weld_inv_mass: wp.array(dtype=wp.float32),
    weld_relax: wp.array(dtype=wp.float32),
    weld_group: wp.array(dtype=wp.int32),
    sample: wp.array(dtype=wp.int32),
    ctrl: wp.array2d(dtype=wp.float32),
    w_out: wp.array(dtype=wp.float32),
    relax_out: wp.array(dtype=wp.float32),
    group_out: wp.array(dtype=wp.int32),
):
    """Start of a frame: the inverse mass, Jacobi relaxation and weld group each particle has in this frame's sweeps.
    A welded seam group (its sample's ``CTRL_WELD`` on, the group not refused) is one particle: each member gets the
    group's inverse mass (one over the members' summed mass) and its group index; any other particle its own
    inverse mass and -1.

    Args:
        inv_mass: (V,) [1/kg]. relax: (V,) Jacobi relaxation of the unwelded garment. weld_inv_mass: (V,) [1/kg]
            each seam particle's group's inverse mass. weld_relax: (V,) the relaxation of the welded garment.
        weld_group: (V,) seam group, -1 off seams or where the weld refused the group. sample: (V,) each particle's
            sample. ctrl: (N, CTRL_SIZE) run-time switches (weld).
        w_out: (V,) out, inverse mass in the sweeps [1/kg]. relax_out: (V,) out. group_out: (V,) out, the welded
            group or -1.
    """
    i = wp.tid()
    g = weld_group[i]
    if ctrl[sample[i], CTRL_WELD] > 0.0:
        relax_out[i] = weld_relax[i]
        if g >= 0:
            w_out[i] = weld_inv_mass[i]
            group_out[i] = g
            return
    else:
        relax_out[i] = relax[i]
    w_out[i] = inv_mass[i]
    group_out[i] = -1


@wp.func
def distance_step(
    q: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=wp.float32),
    i: int,
    j: int,
    rest: float,
    compliance: float,
    kind: int,
    sample: wp.array(dtype=wp.int32),
    ctrl: wp.array2d(dtype=wp.float32),
    lc: float,
    dt: float,
):
    """XPBD step of one distance constraint between particles ``i`` and ``j`` (rest length [m], compliance [m/N],
    kind, multiplier ``lc`` so far): returns ``dlambda * n`` [m kg] and the new multiplier (see
    :func:`constraint_delta`)."""
    wi = inv_mass[i]
    wj = inv_mass[j]
    d = q[i] - q[j]
    length = wp.length(d)
    if length < 1.0e-9 or wi + wj == 0.0:
        return wp.vec3(0.0, 0.0, 0.0), lc
    r = rest
    alpha = compliance / (dt * dt)
    if kind == CON_SEAM:
        r = r * ctrl[sample[i], CTRL_SEAM]
    if kind == CON_GATHER and length < r:  # gathered: the fabric folds along the seam instead of resisting
        return wp.vec3(0.0, 0.0, 0.0), lc
    dl = (-(length - r) - alpha * lc) / (wi + wj + alpha)
    return d * (dl / length), lc + dl


@wp.func
def move_particle(q: wp.array(dtype=wp.vec3), group: wp.array(dtype=wp.int32),
                  weld_offsets: wp.array(dtype=wp.int32), weld_members: wp.array(dtype=wp.int32), i: int,
                  delta: wp.vec3):
    """Move particle ``i`` by ``delta`` [m], or, when it is welded, every member of its seam group."""
    g = group[i]
    if g >= 0:
        for k in range(weld_offsets[g], weld_offsets[g + 1]):
            m = weld_members[k]
            q[m] = q[m] + delta
    else:
        q[i] = q[i] + delta


@wp.func
def constraint_delta(
    q: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=wp.float32),
    con_i: wp.array(dtype=wp.int32),
    con_j: wp.array(dtype=wp.int32),
    rest: wp.array(dtype=wp.float32),
    compliance: wp.array(dtype=wp.float32),
    kind: wp.array(dtype=wp.int32),
    sample: wp.array(dtype=wp.int32),
    ctrl: wp.array2d(dtype=wp.float32),
    c: int,
    first: int,
    dt: float,
    lam: wp.array(dtype=wp.float32),
):
    """XPBD step of distance constraint ``c`` from the current positions and its multiplier ``lam[c]`` (0 on the
    first sweep): returns ``dlambda * n`` (particle i moves by ``w_i`` times it, particle j by ``-w_j`` times it)
    [m kg] and the new multiplier [N s^2]; writes nothing. ``inv_mass`` is the sweeps' inverse mass
    (:func:`select_weld_state`: a welded particle's is its group's). A constraint inside one welded group (its seam)
    moves the group by ``+w n`` and ``-w n``: nothing."""
    lc = float(0.0)
    if first == 0:
        lc = lam[c]
    return distance_step(q, inv_mass, con_i[c], con_j[c], rest[c], compliance[c], kind[c], sample, ctrl, lc, dt)


@wp.kernel
def solve_distance_constraints(
    q: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=wp.float32),
    con_i: wp.array(dtype=wp.int32),
    con_j: wp.array(dtype=wp.int32),
    rest: wp.array(dtype=wp.float32),
    compliance: wp.array(dtype=wp.float32),
    kind: wp.array(dtype=wp.int32),
    sample: wp.array(dtype=wp.int32),
    ctrl: wp.array2d(dtype=wp.float32),
    first: int,
    dt: float,
    lam: wp.array(dtype=wp.float32),
    corr: wp.array(dtype=wp.vec3),
):
    """One Jacobi sweep of XPBD distance constraints ``C = |x_i - x_j| - rest``, one thread per constraint: every
    constraint computes its multiplier step from the same positions; :func:`apply_constraint_corrections` gathers
    them per particle.

    Args:
        q: (V,) positions [m]. inv_mass: (V,) the sweeps' inverse masses [1/kg] (:func:`select_weld_state`).
        con_i, con_j: (C,) particle pairs. rest: (C,) rest lengths [m] (seams: their initial gap, scaled by
            ``ctrl[s, CTRL_SEAM]``). compliance: (C,) [m/N]. kind: (C,) 0, :data:`CON_SEAM` or :data:`CON_GATHER`.
        sample: (V,) each particle's sample. ctrl: (N, CTRL_SIZE) run-time switches. first: 1 on the first sweep
            of a substep (multipliers start at 0). dt: substep [s].
        lam: (C,) accumulated Lagrange multipliers [N s^2], updated.
        corr: (C,) out, ``dlambda * n``: particle i moves by ``w_i corr``, particle j by ``-w_j corr`` [m kg].
    """
    c = wp.tid()
    n, lnew = constraint_delta(q, inv_mass, con_i, con_j, rest, compliance, kind, sample, ctrl, c, first, dt, lam)
    lam[c] = lnew
    corr[c] = n


@wp.func
def gather_corrections(adj_offsets: wp.array(dtype=wp.int32), adj: wp.array(dtype=wp.int32),
                       corr: wp.array(dtype=wp.vec3), p: int) -> wp.vec3:
    """The sum of the corrections of row ``p`` of an adjacency CSR (a particle's constraints, or a welded group's),
    in its order."""
    total = wp.vec3(0.0, 0.0, 0.0)
    for k in range(adj_offsets[p], adj_offsets[p + 1]):
        e = adj[k]
        c = e >> 1
        if (e & 1) == 0:
            total = total + corr[c]
        else:
            total = total - corr[c]
    return total


@wp.kernel
def apply_constraint_corrections(
    q: wp.array(dtype=wp.vec3),
    q_older: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=wp.float32),
    relax: wp.array(dtype=wp.float32),
    group: wp.array(dtype=wp.int32),
    group_adj_offsets: wp.array(dtype=wp.int32),
    group_adj: wp.array(dtype=wp.int32),
    adj_offsets: wp.array(dtype=wp.int32),
    adj: wp.array(dtype=wp.int32),
    corr: wp.array(dtype=wp.vec3),
    omega: float,
    q_out: wp.array(dtype=wp.vec3),
):
    """Gather the constraint corrections of each particle (Jacobi), in a fixed order, with Chebyshev
    acceleration (Wang 2015): ``x_new = omega (x + dx) + (1 - omega) x_older``. A welded particle gathers the
    corrections of every member of its group (members in group order), so the group moves as one particle.

    Args:
        q: (V,) positions of this sweep [m]. q_older: (V,) positions one sweep earlier [m] (unused when
            ``omega`` is 1). inv_mass: (V,) the sweeps' inverse masses [1/kg]. relax: (V,) per-particle relaxation
            (under-relaxes particles with many constraints, which Jacobi would otherwise over-correct).
        group: (V,) the welded group of each particle or -1 (:func:`select_weld_state`). group_adj_offsets: (G+1,)
            CSR offsets into group_adj, each group's members' ``adj`` entries, member after member, in one list.
        adj_offsets: (V+1,) CSR offsets. adj: (2C,) ``2 c`` where the particle is constraint c's first particle,
            ``2 c + 1`` where it is the second. corr: (C,) from :func:`solve_distance_constraints`.
        omega: Chebyshev weight of this sweep (1: plain Jacobi).
        q_out: (V,) out, corrected positions.
    """
    i = wp.tid()
    g = group[i]
    total = wp.vec3(0.0, 0.0, 0.0)
    if g >= 0:
        total = gather_corrections(group_adj_offsets, group_adj, corr, g)
    else:
        total = gather_corrections(adj_offsets, adj, corr, i)
    x = q[i] + total * (inv_mass[i] * relax[i])
    if omega != 1.0:
        x = q_older[i] + (x - q_older[i]) * omega
    q_out[i] = x


@wp.kernel
def solve_distance_constraints_colored(
    q: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=wp.float32),
    group: wp.array(dtype=wp.int32),
    weld_offsets: wp.array(dtype=wp.int32),
    weld_members: wp.array(dtype=wp.int32),
    con_i: wp.array(dtype=wp.int32),
    con_j: wp.array(dtype=wp.int32),
    rest: wp.array(dtype=wp.float32),
    compliance: wp.array(dtype=wp.float32),
    kind: wp.array(dtype=wp.int32),
    sample: wp.array(dtype=wp.int32),
    ctrl: wp.array2d(dtype=wp.float32),
    offset: int,
    first: int,
    dt: float,
    lam: wp.array(dtype=wp.float32),
):
    """Gauss-Seidel XPBD: the distance constraints of one color (they share no particle, and no seam group: the
    coloring treats a group as one vertex), updating both particles in place; a welded particle's correction moves
    every member of its group. Arguments as :func:`solve_distance_constraints` and
    :func:`apply_constraint_corrections`; ``offset`` is the color's first constraint, ``lam`` (C,) the multipliers,
    updated in place."""
    c = wp.tid() + offset
    n, lnew = constraint_delta(q, inv_mass, con_i, con_j, rest, compliance, kind, sample, ctrl, c, first, dt, lam)
    lam[c] = lnew
    i = con_i[c]
    j = con_j[c]
    move_particle(q, group, weld_offsets, weld_members, i, inv_mass[i] * n)
    move_particle(q, group, weld_offsets, weld_members, j, -(inv_mass[j] * n))


@wp.struct
class PackedConstraint:
    """A distance constraint's data in one record (the Gauss-Seidel sweep reads them together): particles ``i``,
    ``j``, rest length [m], compliance [m/N] and kind (0, :data:`CON_SEAM`, :data:`CON_GATHER`)."""

    i: wp.int32
    j: wp.int32
    rest: wp.float32
    compliance: wp.float32
    kind: wp.int32


@wp.kernel
def pack_constraints(con_i: wp.array(dtype=wp.int32), con_j: wp.array(dtype=wp.int32),
                     rest: wp.array(dtype=wp.float32), compliance: wp.array(dtype=wp.float32),
                     kind: wp.array(dtype=wp.int32), out: wp.array(dtype=PackedConstraint)):
    """The model's constraint arrays (C,) as (C,) :class:`PackedConstraint` records."""
    c = wp.tid()
    rec = PackedConstraint()
    rec.i = con_i[c]
    rec.j = con_j[c]
    rec.rest = rest[c]
    rec.compliance = compliance[c]
    rec.kind = kind[c]
    out[c] = rec


@wp.kernel
def solve_distance_constraints_packed(
    q: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=wp.float32),
    group: wp.array(dtype=wp.int32),
    weld_offsets: wp.array(dtype=wp.int32),
    weld_members: wp.array(dtype=wp.int32),
    con: wp.array(dtype=PackedConstraint),
    sample: wp.array(dtype=wp.int32),
    ctrl: wp.array2d(dtype=wp.float32),
    offset: int,
    first: int,
    dt: float,
    lam: wp.array(dtype=wp.float32),
):
    """:func:`solve_distance_constraints_colored` on packed constraint records: the same arithmetic in the same
    order (so the same positions, bit for bit), one record read per constraint instead of five arrays."""
    c = wp.tid() + offset
    rec = con[c]
    lc = float(0.0)
    if first == 0:
        lc = lam[c]
    n, lnew = distance_step(q, inv_mass, rec.i, rec.j, rec.rest, rec.compliance, rec.kind, sample, ctrl, lc, dt)
    lam[c] = lnew
    move_particle(q, group, weld_offsets, weld_members, rec.i, inv_mass[rec.i] * n)
    move_particle(q, group, weld_offsets, weld_members, rec.j, -(inv_mass[rec.j] * n))


@wp.func
def gather_deltas(q: wp.array(dtype=wp.vec3), inv_mass: wp.array(dtype=wp.float32),
                  adj_offsets: wp.array(dtype=wp.int32), adj: wp.array(dtype=wp.int32),
                  con_i: wp.array(dtype=wp.int32), con_j: wp.array(dtype=wp.int32), rest: wp.array(dtype=wp.float32),
                  compliance: wp.array(dtype=wp.float32), kind: wp.array(dtype=wp.int32),
                  sample: wp.array(dtype=wp.int32), ctrl: wp.array2d(dtype=wp.float32), first: int, dt: float,
                  lam_in: wp.array(dtype=wp.float32), p: int, writer: int, lam_out: wp.array(dtype=wp.float32)
                  ) -> wp.vec3:
    """The sum of the constraint steps of row ``p`` of an adjacency CSR (a particle's constraints, or a welded
    group's) in its order (each computed from the same positions); the multiplier of a constraint is written by the
    thread of its first particle (``writer``), so each is written once."""
    total = wp.vec3(0.0, 0.0, 0.0)
    for k in range(adj_offsets[p], adj_offsets[p + 1]):
        e = adj[k]
        c = e >> 1
        dn, lnew = constraint_delta(q, inv_mass, con_i, con_j, rest, compliance, kind, sample, ctrl, c, first, dt,
                                    lam_in)
        if (e & 1) == 0:
            total = total + dn
            if con_i[c] == writer:
                lam_out[c] = lnew
        else:
            total = total - dn
    return total


@wp.kernel
def sweep_constraints_jacobi(
    q: wp.array(dtype=wp.vec3),
    q_older: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=wp.float32),
    relax: wp.array(dtype=wp.float32),
    group: wp.array(dtype=wp.int32),
    group_adj_offsets: wp.array(dtype=wp.int32),
    group_adj: wp.array(dtype=wp.int32),
    adj_offsets: wp.array(dtype=wp.int32),
    adj: wp.array(dtype=wp.int32),
    con_i: wp.array(dtype=wp.int32),
    con_j: wp.array(dtype=wp.int32),
    rest: wp.array(dtype=wp.float32),
    compliance: wp.array(dtype=wp.float32),
    kind: wp.array(dtype=wp.int32),
    sample: wp.array(dtype=wp.int32),
    ctrl: wp.array2d(dtype=wp.float32),
    first: int,
    dt: float,
    omega: float,
    lam_in: wp.array(dtype=wp.float32),
    lam_out: wp.array(dtype=wp.float32),
    q_out: wp.array(dtype=wp.vec3),
):
    """One Jacobi sweep in one launch, one thread per particle: each particle computes the step of each of its
    constraints (of every member of its group, when welded) from the same positions (a constraint is computed by
    each thread that needs it, identically) and sums them in a fixed order, with Chebyshev acceleration: the
    positions of :func:`solve_distance_constraints` followed by :func:`apply_constraint_corrections`, whose
    arguments these are, less ``corr`` and plus:

    Args:
        lam_in: (C,) multipliers after the previous sweep [N s^2]. lam_out: (C,) out, after this one, written by each
            constraint's first particle (a second buffer: the other particle still reads ``lam_in``).
    """
    i = wp.tid()
    g = group[i]
    total = wp.vec3(0.0, 0.0, 0.0)
    if g >= 0:
        total = gather_deltas(q, inv_mass, group_adj_offsets, group_adj, con_i, con_j, rest, compliance, kind,
                              sample, ctrl, first, dt, lam_in, g, i, lam_out)
    else:
        total = gather_deltas(q, inv_mass, adj_offsets, adj, con_i, con_j, rest, compliance, kind, sample, ctrl,
                              first, dt, lam_in, i, i, lam_out)
    x = q[i] + total * (inv_mass[i] * relax[i])
    if omega != 1.0:
        x = q_older[i] + (x - q_older[i]) * omega
    q_out[i] = x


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
def find_body_contacts(
    q: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=wp.float32),
    sample: wp.array(dtype=wp.int32),
    group: wp.array(dtype=wp.int32),
    meshes: wp.array2d(dtype=wp.uint64),
    body_disp: wp.array(dtype=wp.vec3),
    query_dist: float,
    contact_point: wp.array(dtype=wp.vec3),
    contact_normal: wp.array(dtype=wp.vec3),
    contact_disp: wp.array(dtype=wp.vec3),
):
    """Once per frame: each particle's closest point on its collision-group body mesh (the body at the end of the
    frame) becomes a contact plane that :func:`resolve_contacts` enforces every substep.

    Args:
        q: (V,) positions [m]. inv_mass: (V,). sample: (V,) each particle's sample. group: (V,) collision group.
        meshes: (N, G) body mesh ids per sample and group.
        body_disp: (Vb,) body vertex displacement per substep during this frame [m] (all samples' bodies).
        query_dist: search radius [m].
        contact_point: (V,) out, closest body point [m]. contact_normal: (V,) out, outward unit normal, zero where
            there is no body within ``query_dist``. contact_disp: (V,) out, body displacement per substep at the
            contact [m] (for friction).
    """
    i = wp.tid()
    zero = wp.vec3(0.0, 0.0, 0.0)
    contact_normal[i] = zero
    contact_point[i] = q[i]
    contact_disp[i] = zero
    if inv_mass[i] == 0.0:
        return
    x = q[i]
    mesh = meshes[sample[i], group[i]]
    query = wp.mesh_query_point_sign_normal(mesh, x, query_dist)
    if not query.result:
        return
    cp = wp.mesh_eval_position(mesh, query.face, query.u, query.v)
    n = wp.mesh_eval_face_normal(mesh, query.face)
    delta = x - cp
    dist = wp.length(delta)
    if dist > 1.0e-7 and query.sign > 0.0:
        n = delta / dist
    f = query.face
    ia = wp.mesh_get_index(mesh, f * 3 + 0)
    ib = wp.mesh_get_index(mesh, f * 3 + 1)
    ic = wp.mesh_get_index(mesh, f * 3 + 2)
    w = 1.0 - query.u - query.v
    contact_point[i] = cp
    contact_normal[i] = n
    contact_disp[i] = body_disp[ia] * query.u + body_disp[ib] * query.v + body_disp[ic] * w


@wp.kernel
def find_cloth_contacts(
    q: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=wp.float32),
    sample: wp.array(dtype=wp.int32),
    cloth_mesh_ids: wp.array(dtype=wp.uint64),
    face_offset: wp.array(dtype=wp.int32),
    tri: wp.array2d(dtype=wp.int32),
    excl_offsets: wp.array(dtype=wp.int32),
    excl_faces: wp.array(dtype=wp.int32),
    ctrl: wp.array2d(dtype=wp.float32),
    candidates: wp.array2d(dtype=wp.int32),
):
    """Once per frame: each particle's nearest non-neighboring cloth triangles of its own sample within the radius
    ``ctrl[s, CTRL_CLOTH_RADIUS]`` (the layer thickness plus the motion a frame may bring), nearest first (ties:
    lower triangle index first), for :func:`resolve_contacts`. The list depends on the geometry alone, not on the
    BVH's shape, so rebuilding a tree never changes a result.

    Args:
        q: (V,) positions [m]. inv_mass: (V,). sample: (V,) each particle's sample. cloth_mesh_ids: (N,) per
            sample, the id of the BVH of its cloth triangles (built or refit on ``q``). face_offset: (N,) each
            sample's first triangle (its BVH numbers its own triangles from 0). tri: (F, 3) triangles.
            excl_offsets, excl_faces: CSR of the triangles each particle ignores (its seam-aware ring neighborhood).
            ctrl: (N, CTRL_SIZE) run-time switches (the search radius [m]).
        candidates: (V, K) out (K <= MAX_CANDIDATES), triangle indices, -1 where there are fewer than K.
    """
    i = wp.tid()
    kmax = wp.min(candidates.shape[1], MAX_CANDIDATES)
    ids = wp.vector(-1, -1, -1, -1, -1, -1, -1, -1, dtype=wp.int32)
    dists = wp.vector(length=MAX_CANDIDATES, dtype=wp.float32)
    if inv_mass[i] == 0.0:
        for k in range(candidates.shape[1]):
            candidates[i, k] = -1
        return
    x = q[i]
    radius = ctrl[sample[i], CTRL_CLOTH_RADIUS]
    r = wp.vec3(radius, radius, radius)
    query = wp.mesh_query_aabb(cloth_mesh_ids[sample[i]], x - r, x + r)
    f0 = face_offset[sample[i]]
    local = int(0)
    f = int(0)
    found = int(0)
    worst = float(0.0)  # distance of the farthest kept candidate
    while wp.mesh_query_aabb_next(query, local):
        f = local + f0
        ta = tri[f, 0]
        tb = tri[f, 1]
        tc = tri[f, 2]
        a = q[ta]
        b = q[tb]
        c = q[tc]
        lo = wp.min(wp.min(a, b), c) - r
        hi = wp.max(wp.max(a, b), c) + r
        inside = x[0] >= lo[0] and x[0] <= hi[0] and x[1] >= lo[1] and x[1] <= hi[1] and x[2] >= lo[2]
        if inside and x[2] <= hi[2] and ta != i and tb != i and tc != i:
            if not is_excluded(excl_offsets, excl_faces, i, f):
                dist = wp.length(x - closest_on_triangle(x, a, b, c))
                keep = found < kmax  # a full list takes f only if it sorts before the last kept candidate
                if not keep:
                    keep = dist < worst or (dist == worst and f < ids[kmax - 1])
                if dist < radius and keep:
                    # insert f, keeping the list sorted by distance (ties: lower triangle index first)
                    slot = wp.min(found, kmax - 1)
                    while slot > 0 and (dists[slot - 1] > dist or (dists[slot - 1] == dist and ids[slot - 1] > f)):
                        ids[slot] = ids[slot - 1]
                        dists[slot] = dists[slot - 1]
                        slot = slot - 1
                    ids[slot] = f
                    dists[slot] = dist
                    if found < kmax:
                        found = found + 1
                    worst = dists[found - 1]
    for k in range(MAX_CANDIDATES):
        if k < kmax:
            candidates[i, k] = ids[k]


@wp.kernel
def resolve_contacts(
    q: wp.array(dtype=wp.vec3),
    q_prev: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=wp.float32),
    sample: wp.array(dtype=wp.int32),
    tri: wp.array2d(dtype=wp.int32),
    candidates: wp.array2d(dtype=wp.int32),
    contact_point: wp.array(dtype=wp.vec3),
    contact_normal: wp.array(dtype=wp.vec3),
    contact_disp: wp.array(dtype=wp.vec3),
    ctrl: wp.array2d(dtype=wp.float32),
    q_out: wp.array(dtype=wp.vec3),
):
    """Every substep: cloth-cloth repulsion against the candidate triangles (each particle moves away from a
    triangle closer than the layer thickness ``ctrl[s, CTRL_THICKNESS]`` by half the overlap, averaged), then the
    body contact plane: the particle is pushed to ``ctrl[s, CTRL_BODY_OFFSET]`` above it, with Coulomb friction
    against the body's own motion.

    Args:
        q: (V,) positions after the constraint sweeps [m]. q_prev: (V,) substep start [m]. inv_mass: (V,).
        sample: (V,) each particle's sample. tri: (F, 3). candidates: (V, K) from :func:`find_cloth_contacts`.
        contact_point, contact_normal, contact_disp: (V,) from :func:`find_body_contacts`.
        ctrl: (N, CTRL_SIZE) run-time switches (layer thickness, body offset [m], friction).
        q_out: (V,) out, corrected positions.
    """
    i = wp.tid()
    x = q[i]
    if inv_mass[i] == 0.0:
        q_out[i] = x
        return
    s = sample[i]
    cloth_thickness = ctrl[s, CTRL_THICKNESS]
    body_thickness = ctrl[s, CTRL_BODY_OFFSET]
    push = wp.vec3(0.0, 0.0, 0.0)
    count = float(0.0)
    for k in range(candidates.shape[1]):
        f = candidates[i, k]
        if f < 0:
            break
        a = q[tri[f, 0]]
        b = q[tri[f, 1]]
        c = q[tri[f, 2]]
        d = x - closest_on_triangle(x, a, b, c)
        dist = wp.length(d)
        if dist < cloth_thickness:
            n = wp.normalize(wp.cross(b - a, c - a))
            if dist > 1.0e-7:
                n = d / dist
            push = push + n * (0.5 * (cloth_thickness - dist))
            count = count + 1.0
    if count > 0.0:
        x = x + push / count
    n = contact_normal[i]
    if wp.dot(n, n) > 0.0:
        sd = wp.dot(x - contact_point[i], n)
        if sd < body_thickness:
            depth = body_thickness - sd
            x = x + n * depth
            rel = (x - q_prev[i]) - contact_disp[i]
            tang = rel - wp.dot(rel, n) * n
            tl = wp.length(tang)
            if tl > 1.0e-9:
                x = x - tang * wp.min(1.0, ctrl[s, CTRL_FRICTION] * depth / tl)
    q_out[i] = x


@wp.kernel
def finish_substep(
    q: wp.array(dtype=wp.vec3),
    q_prev: wp.array(dtype=wp.vec3),
    sample: wp.array(dtype=wp.int32),
    weld_group: wp.array(dtype=wp.int32),
    weld_offsets: wp.array(dtype=wp.int32),
    weld_members: wp.array(dtype=wp.int32),
    hold_z: wp.array(dtype=wp.float32),
    ctrl: wp.array2d(dtype=wp.float32),
    dt: float,
    max_speed: float,
    q_out: wp.array(dtype=wp.vec3),
    qd_out: wp.array(dtype=wp.vec3),
):
    """End of a substep: welded seam groups move to their mean position, held attachment particles keep their
    height, and velocities become ``(x - x_prev) / dt`` (clamped to ``max_speed``). The particles of a frozen
    sample (``ctrl[s, CTRL_ACTIVE]`` 0) go back to the substep start, at rest.

    Args:
        q: (V,) positions [m]. q_prev: (V,) substep start [m]. sample: (V,) each particle's sample.
        weld_group: (V,) seam group or -1. weld_offsets: (G+1,) CSR offsets. weld_members: (M,) particles.
        hold_z: (V,) held height [m] of attachment particles, NaN for the others. ctrl: (N, CTRL_SIZE) run-time
            switches (weld, hold, active).
        dt: substep [s]. max_speed: [m/s].
        q_out: (V,) out, positions [m]. qd_out: (V,) out, velocities [m/s].
    """
    i = wp.tid()
    s = sample[i]
    if ctrl[s, CTRL_ACTIVE] == 0.0:
        q_out[i] = q_prev[i]
        qd_out[i] = wp.vec3(0.0, 0.0, 0.0)
        return
    x = q[i]
    g = weld_group[i]
    if g >= 0 and ctrl[s, CTRL_WELD] > 0.0:
        total = wp.vec3(0.0, 0.0, 0.0)
        a = weld_offsets[g]
        b = weld_offsets[g + 1]
        for k in range(a, b):
            total = total + q[weld_members[k]]
        x = total / float(b - a)
    hz = hold_z[i]
    if ctrl[s, CTRL_HOLD] > 0.0 and not wp.isnan(hz):
        x = wp.vec3(x[0], x[1], hz)
    q_out[i] = x
    v = (x - q_prev[i]) / dt
    sp = wp.length(v)
    if sp > max_speed:
        v = v * (max_speed / sp)
    qd_out[i] = v


@wp.kernel
def count_moving(
    q: wp.array(dtype=wp.vec3),
    q_ref: wp.array(dtype=wp.vec3),
    sample: wp.array(dtype=wp.int32),
    tol: float,
    counts: wp.array2d(dtype=wp.int32),
):
    """Per-frame motion statistics per sample without a host copy of the positions: ``counts[s, 0]`` += particles
    of sample s that moved more than ``tol`` [m] since ``q_ref``, ``counts[s, 1]`` += those with a non-finite
    position; then ``q_ref = q``. (Integer atomics: the totals are exact and deterministic.)"""
    i = wp.tid()
    x = q[i]
    s = sample[i]
    if not (wp.isfinite(x[0]) and wp.isfinite(x[1]) and wp.isfinite(x[2])):
        wp.atomic_add(counts, s, 1, 1)
        wp.atomic_add(counts, s, 0, 1)
    elif wp.length(x - q_ref[i]) > tol:
        wp.atomic_add(counts, s, 0, 1)
    q_ref[i] = x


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
def query_body_surface(
    q: wp.array(dtype=wp.vec3),
    mesh: wp.uint64,
    sd_out: wp.array(dtype=wp.float32),
    face_out: wp.array(dtype=wp.int32),
    point_out: wp.array(dtype=wp.vec3),
):
    """Each particle's closest point on the body, whatever its distance: signed distance [m] (negative inside, the
    sign from the winding number, so no search radius can turn a deep vertex into an outside one), the closest face
    and the closest point [m]. The particle's own position and face -1 where the body has no faces."""
    i = wp.tid()
    query = wp.mesh_query_point_sign_winding_number(mesh, q[i], 1.0e6, 2.0, 0.5)
    if not query.result:
        sd_out[i] = 1.0e6
        face_out[i] = -1
        point_out[i] = q[i]
        return
    cp = wp.mesh_eval_position(mesh, query.face, query.u, query.v)
    sd_out[i] = query.sign * wp.length(q[i] - cp)
    face_out[i] = query.face
    point_out[i] = cp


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


