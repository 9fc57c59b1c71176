"""``ClothModel``: the static Warp arrays of a garment ready to simulate, and ``ClothState``: what changes."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import warp as wp

from .materials import Material

STRETCH, BEND, SEAM, GATHER = 0, 1, 2, 3  #: constraint types (GATHER: a stretch edge slack when shorter)


@dataclass(eq=False)
class ClothModel:
    """A finalized garment (built by :class:`GarmentBuilder`). Arrays live on :attr:`device`.

    Constraints of every kind (stretch edges, bending springs across interior edges, seams) are XPBD distance
    constraints ``C = |x_i - x_j| - rest``, sorted by graph color (:attr:`color_offsets`): the constraints of one color
    share no particle. The Gauss-Seidel solver sweeps color by color; the Jacobi solver computes all constraints at
    once and lets each particle gather its own corrections (:attr:`particle_cons`).
    """

    device: object
    material: Material
    pattern_mesh: object
    #: (V,) vec3 initial positions [m].
    particle_q0: wp.array = None
    #: (V,) float32 inverse masses [1/kg].
    particle_inv_mass: wp.array = None
    #: (F, 3) int32 triangle vertex indices.
    tri_indices: wp.array = None
    #: (S, 2) int32 seam vertex pairs.
    seam_pairs: wp.array = None
    #: (C,) int32 first / second particle of each distance constraint.
    con_i: wp.array = None
    con_j: wp.array = None
    #: (C,) float32 rest length [m] (seam rest lengths shrink to 0 while dressing).
    con_rest: wp.array = None
    #: (C,) float32 XPBD compliance [m/N].
    con_compliance: wp.array = None
    #: (C,) int32 constraint kind: 0; ``kernels.CON_SEAM`` (1) for seams (their rest length, the initial gap, is
    #: scaled while the seams close); ``kernels.CON_GATHER`` (2) for the edges along the longer side of a gathered
    #: stitch, which resist stretching only (that side folds onto the shorter one instead of stretching it).
    con_kind: wp.array = None
    #: (V+1,) int32 CSR offsets into :attr:`particle_cons`.
    particle_con_offsets: wp.array = None
    #: (2C,) int32 each particle's constraints, in order: ``2 c`` if it is constraint c's first particle, else
    #: ``2 c + 1``.
    particle_cons: wp.array = None
    #: (V,) float32 height [m] at which attachment particles are held while dressing; NaN for the others.
    particle_hold_z: wp.array = None
    #: (V,) int32 collision group (index into :attr:`group_names`): which body parts a vertex may touch.
    vertex_group: wp.array = None
    #: (V+1,) int32 offsets into :attr:`excl_faces`.
    excl_offsets: wp.array = None
    #: (X,) int32 sorted triangles that vertex v never self-collides with (its seam-aware 3-ring).
    excl_faces: wp.array = None
    #: (A,) int32 attachment vertices (neckline / waistband).
    attachment: wp.array = None
    #: (V,) int32 seam group of each particle (-1 off seams): partners and multi-panel corners weld together.
    weld_group: wp.array = None
    #: (G+1,) int32 CSR offsets and (M,) int32 members of the seam groups.
    weld_offsets: wp.array = None
    weld_members: wp.array = None
    #: (V,) int32 the sample (garment) each particle belongs to (a batched model holds several, see
    #: :func:`concatenate_models`; a built model holds one, sample 0).
    particle_sample: wp.array = None
    #: (N,) int32 index of each sample's first triangle.
    sample_face_offset: wp.array = None
    # host-side metadata
    sample_particles: list = field(default_factory=list)  #: (N+1) particle index where each sample starts (+ end)
    sample_faces: list = field(default_factory=list)  #: (N+1) triangle index where each sample starts (+ the end)
    sample_materials: list = field(default_factory=list)  #: (N,) each sample's :class:`Material`
    color_offsets: list = field(default_factory=list)  #: constraint index where each color starts (+ the end)
    group_names: list = field(default_factory=list)  #: each group's excluded body parts, e.g. ('leg.R',)
    edges: np.ndarray = None  #: (E, 2) int64 mesh edges
    edge_rest: np.ndarray = None  #: (E,) float64 rest lengths [m]
    faces: np.ndarray = None  #: (F, 3) int64
    seam_pairs_np: np.ndarray = None
    attachment_np: np.ndarray = None

    @property
    def sample_count(self) -> int:
        return len(self.sample_particles) - 1

    @property
    def particle_count(self) -> int:
        return self.particle_q0.shape[0]

    @property
    def tri_count(self) -> int:
        return self.tri_indices.shape[0]

    def state(self) -> ClothState:
        """A new state at the initial (placed) positions, at rest."""
        q = wp.clone(self.particle_q0)
        return ClothState(particle_q=q, particle_qd=wp.zeros_like(q))


def constraint_adjacency(ci: np.ndarray, cj: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Each particle's constraints for the Jacobi gather, in constraint order: ``2 c`` where it is constraint c's
    first particle, ``2 c + 1`` where it is the second.

    Returns:
        ``(offsets (n+1,) int32, codes (2C,) int32)`` CSR arrays.
    """
    ends = np.concatenate([ci, cj]).astype(np.int64)
    code = np.concatenate([2 * np.arange(len(ci)), 2 * np.arange(len(ci)) + 1])
    order = np.lexsort((code, ends))
    offsets = np.concatenate([[0], np.cumsum(np.bincount(ends, minlength=n))])
    return offsets.astype(np.int32), code[order].astype(np.int32)


def concatenate_models(models: list[ClothModel], device=None) -> ClothModel:
    """One model that steps several garments (samples) at once in the same kernels: particles, triangles and seam
    groups are concatenated with their index offsets; the constraints are ordered color by color, and within a color
    sample by sample, so every particle sees its own constraints in the same order as in its own model, and each
    sample's result is what its own model gives. The samples may differ in garment, mesh and material.

    Args:
        models: Single-sample models (from :meth:`GarmentBuilder.finalize`).
        device: Warp device (default: the first model's).

    Returns:
        The batched :class:`ClothModel`; sample s owns particles ``sample_particles[s]:sample_particles[s + 1]``.
    """
    if not models:
        raise ValueError("concatenate_models needs at least one model")
    dev = wp.get_device(device if device is not None else models[0].device)
    host = [{k: getattr(m, k).numpy() for k in _DEVICE_FIELDS} for m in models]
    nv = np.cumsum([0] + [m.particle_count for m in models])
    nf = np.cumsum([0] + [m.tri_count for m in models])
    nw = np.cumsum([0] + [len(h["weld_offsets"]) - 1 for h in host])
    nx = np.cumsum([0] + [len(h["excl_faces"]) for h in host])
    names: list = []
    for m in models:
        names += [g for g in m.group_names if g not in names]
    # constraints, color by color and sample by sample within a color
    n_colors = max(len(m.color_offsets) - 1 for m in models)
    pick, color_offsets = [], [0]  # (sample, first, end): each sample's slice of each color, in batched order
    for c in range(n_colors):
        size = 0
        for k, m in enumerate(models):
            if c + 1 < len(m.color_offsets):
                pick.append((k, m.color_offsets[c], m.color_offsets[c + 1]))
                size += m.color_offsets[c + 1] - m.color_offsets[c]
        color_offsets.append(color_offsets[-1] + size)

    def cons(key, shift=False):
        return np.concatenate([host[k][key][a:b] + (nv[k] if shift else 0) for k, a, b in pick])

    ci, cj = cons("con_i", True), cons("con_j", True)
    adj_off, adj = constraint_adjacency(ci, cj, int(nv[-1]))
    weld = np.concatenate([np.where(h["weld_group"] >= 0, h["weld_group"] + nw[k], -1) for k, h in enumerate(host)])
    n_members = np.cumsum([0] + [len(h["weld_members"]) for h in host])
    weld_off = np.concatenate([[0]] + [h["weld_offsets"][1:] + n_members[k] for k, h in enumerate(host)])
    group = np.concatenate([np.asarray([names.index(g) for g in m.group_names], np.int32)[h["vertex_group"]]
                            for m, h in zip(models, host, strict=True)])
    excl_off = np.concatenate([[0]] + [h["excl_offsets"][1:] + nx[k] for k, h in enumerate(host)])

    def cat(key, shift=None):
        return np.concatenate([h[key] + (shift[k] if shift is not None else 0) for k, h in enumerate(host)])

    def arr(x, dtype):
        return wp.array(np.ascontiguousarray(x), dtype=dtype, device=dev)

    sample = np.repeat(np.arange(len(models), dtype=np.int32), np.diff(nv))
    return ClothModel(
        device=dev, material=models[0].material, pattern_mesh=models[0].pattern_mesh,
        particle_q0=arr(cat("particle_q0"), wp.vec3), particle_inv_mass=arr(cat("particle_inv_mass"), wp.float32),
        tri_indices=arr(cat("tri_indices", nv).astype(np.int32), wp.int32),
        seam_pairs=arr(cat("seam_pairs", nv).astype(np.int32).reshape(-1, 2), wp.int32),
        con_i=arr(ci.astype(np.int32), wp.int32), con_j=arr(cj.astype(np.int32), wp.int32),
        con_rest=arr(cons("con_rest"), wp.float32), con_compliance=arr(cons("con_compliance"), wp.float32),
        con_kind=arr(cons("con_kind"), wp.int32),
        particle_con_offsets=arr(adj_off, wp.int32), particle_cons=arr(adj, wp.int32),
        particle_hold_z=arr(cat("particle_hold_z"), wp.float32), vertex_group=arr(group, wp.int32),
        excl_offsets=arr(excl_off.astype(np.int32), wp.int32),
        excl_faces=arr(cat("excl_faces", nf).astype(np.int32), wp.int32),
        attachment=arr(cat("attachment", nv).astype(np.int32), wp.int32),
        weld_group=arr(weld.astype(np.int32), wp.int32), weld_offsets=arr(weld_off.astype(np.int32), wp.int32),
        weld_members=arr(cat("weld_members", nv).astype(np.int32), wp.int32),
        particle_sample=arr(sample, wp.int32), sample_face_offset=arr(nf[:-1].astype(np.int32), wp.int32),
        sample_particles=[int(x) for x in nv], sample_faces=[int(x) for x in nf],
        sample_materials=[m.material for m in models], color_offsets=color_offsets, group_names=names,
        edges=np.concatenate([m.edges + nv[k] for k, m in enumerate(models)]),
        edge_rest=np.concatenate([m.edge_rest for m in models]),
        faces=np.concatenate([m.faces + nv[k] for k, m in enumerate(models)]),
        seam_pairs_np=np.concatenate([m.seam_pairs_np.reshape(-1, 2) + nv[k] for k, m in enumerate(models)]),
        attachment_np=np.concatenate([m.attachment_np + nv[k] for k, m in enumerate(models)]),
    )


_DEVICE_FIELDS = ("particle_q0", "particle_inv_mass", "tri_indices", "seam_pairs", "con_i", "con_j", "con_rest",
                  "con_compliance", "con_kind", "particle_hold_z", "vertex_group", "excl_offsets", "excl_faces",
                  "attachment", "weld_group", "weld_offsets", "weld_members")


@dataclass(eq=False)
class ClothState:
    """What changes during simulation.

    Attributes:
        particle_q: (V,) vec3 positions [m].
        particle_qd: (V,) vec3 velocities [m/s].
    """

    particle_q: wp.array
    particle_qd: wp.array
