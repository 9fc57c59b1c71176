"""``ClothModel``: the static Warp arrays of a garment ready to simulate, and ``ClothState``: what changes."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import warp as wp

from .materials import Material

STRETCH, BEND, SEAM = 0, 1, 2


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
    #: (C,) int32 1 for seam constraints (their rest length, the initial gap, is scaled while the seams close).
    con_is_seam: wp.array = None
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
    # host-side metadata
    color_offsets: list = field(default_factory=list)  #: constraint index where each color starts (+ the end)
    group_names: list = field(default_factory=list)  #: each group's excluded body parts, e.g. ('leg.R',)
    edges: np.ndarray = None  #: (E, 2) int64 mesh edges
    edge_rest: np.ndarray = None  #: (E,) float64 rest lengths [m]
    faces: np.ndarray = None  #: (F, 3) int64
    seam_pairs_np: np.ndarray = None
    attachment_np: np.ndarray = None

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


@dataclass(eq=False)
class ClothState:
    """What changes during simulation.

    Attributes:
        particle_q: (V,) vec3 positions [m].
        particle_qd: (V,) vec3 velocities [m/s].
    """

    particle_q: wp.array
    particle_qd: wp.array
