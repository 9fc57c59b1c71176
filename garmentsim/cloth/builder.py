"""``GarmentBuilder``: a ``PatternMesh`` plus a ``Body`` -> a ``ClothModel`` of static Warp arrays."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph  # noqa: F401
import warp as wp

from ..errors import SimulationError
from . import kernels as K
from .materials import Material, get_material
from .model import BEND, GATHER, SEAM, STRETCH, ClothModel, constraint_adjacency

SEAM_COMPLIANCE = 1.0e-6  # m/N: seams are nearly rigid once closed
#: The mesh resolution [m] at which a material's ``bend_stiffness`` holds as given (see :func:`bend_scale`).
BEND_REFERENCE_RESOLUTION = 0.02


def bend_scale(resolution: float) -> float:
    """Factor on the bending springs' compliance of a mesh of edge length ``resolution`` [m].

    A bending spring joins the two vertices opposite an interior edge; folding the two triangles by an angle
    ``theta`` shortens it by about ``a * theta**2 / 4`` (``a`` ~ the edge length ``h``), and a curvature ``kappa``
    folds each hinge by ``kappa * h``, so a spring of fixed stiffness resists a given curvature with an energy per
    area that falls as ``h**4``: at 1 cm the same material would be 16 times softer in bending than at 2 cm, and
    the pants' hem corners fold over while their seams close. Finer meshes than the reference get their springs
    stiffened by ``(reference / h)**4`` (compliance times ``(h / reference)**4``), so they bend as the 2 cm mesh
    does; the reference mesh is unchanged, bit for bit. Coarser meshes keep the reference stiffness: their
    triangles cannot fold finer than their own size, which stiffens them already, and softening them by up to
    ``(h / reference)**4`` (40 times at 5 cm) would let them crumple.
    """
    return min(1.0, (float(resolution) / BEND_REFERENCE_RESOLUTION) ** 4)


def interior_edges(faces: np.ndarray) -> np.ndarray:
    """(B, 4) int64 ``[i, j, k, l]`` for every edge (i, j) shared by two triangles with opposite vertices k and l
    (trimesh's face adjacency)."""
    import trimesh

    f = np.asarray(faces, np.int64)
    m = trimesh.Trimesh(np.zeros((int(f.max()) + 1, 3)), f, process=False, validate=False)
    return np.concatenate([m.face_adjacency_edges, m.face_adjacency_unshared], axis=1).astype(np.int64)


def greedy_colors(ci: np.ndarray, cj: np.ndarray, n_vertices: int) -> np.ndarray:
    """Color constraints (i, j) so that no two of one color share a vertex (greedy, deterministic)."""
    used = [0] * n_vertices
    colors = np.empty(len(ci), np.int64)
    for k, (a, b) in enumerate(zip(ci.tolist(), cj.tolist(), strict=True)):
        m = used[a] | used[b]
        c = (~m & (m + 1)).bit_length() - 1  # lowest free color
        colors[k] = c
        used[a] |= 1 << c
        used[b] |= 1 << c
    return colors


def seam_representatives(group: np.ndarray, offsets: np.ndarray, members: np.ndarray) -> np.ndarray:
    """(V,) int64: each seam particle's group's first member (the particle a welded group stands as), each other
    particle itself. ``group`` (V,) seam group or -1; ``offsets`` (G+1,) CSR offsets of ``members`` (M,)."""
    group = np.asarray(group)
    rep = np.arange(len(group))
    on = group >= 0
    rep[on] = np.asarray(members)[np.asarray(offsets)[group[on]]]
    return rep


def self_collision_exclusions(faces: np.ndarray, n_vertices: int, seam_pairs: np.ndarray, rings: int = 2):
    """Per vertex, the sorted triangles within ``rings`` rings of it on the garment with seams closed.

    Returns:
        ``(offsets (V+1,), faces (X,))`` int32 CSR arrays.
    """
    f = np.asarray(faces, np.int64)
    rows = np.concatenate([f[:, 0], f[:, 1], f[:, 2], f[:, 1], f[:, 2], f[:, 0]])
    cols = np.concatenate([f[:, 1], f[:, 2], f[:, 0], f[:, 0], f[:, 1], f[:, 2]])
    if len(seam_pairs):
        rows = np.concatenate([rows, seam_pairs[:, 0], seam_pairs[:, 1]])
        cols = np.concatenate([cols, seam_pairs[:, 1], seam_pairs[:, 0]])
    adj = sp.csr_matrix((np.ones(len(rows), bool), (rows, cols)), shape=(n_vertices, n_vertices))
    reach = adj + sp.identity(n_vertices, dtype=bool, format="csr")
    for _ in range(rings - 1):
        reach = reach @ (adj + sp.identity(n_vertices, dtype=bool, format="csr"))
    inc = sp.csr_matrix((np.ones(3 * len(f), bool), (f.ravel(), np.repeat(np.arange(len(f)), 3))),
                        shape=(n_vertices, len(f)))
    ex = (reach.astype(np.int32) @ inc.astype(np.int32)).tocsr()
    ex.sort_indices()
    return ex.indptr.astype(np.int32), ex.indices.astype(np.int32)


def seam_groups(seam_pairs: np.ndarray, n_vertices: int):
    """Connected components of the seam graph (a corner where several panels meet is one group).

    Returns:
        ``(weld_group (V,) int32 with -1 off seams, offsets (G+1,) int32, members (M,) int32)``.
    """
    if len(seam_pairs) == 0:
        return np.full(n_vertices, -1, np.int32), np.zeros(1, np.int32), np.zeros(0, np.int32)
    g = sp.csr_matrix((np.ones(len(seam_pairs)), (seam_pairs[:, 0], seam_pairs[:, 1])), shape=(n_vertices,) * 2)
    _, label = sp.csgraph.connected_components(g, directed=False)
    on = np.zeros(n_vertices, bool)
    on[seam_pairs.ravel()] = True
    uniq, comp = np.unique(label[on], return_inverse=True)
    weld = np.full(n_vertices, -1, np.int32)
    idx = np.flatnonzero(on)
    weld[idx] = comp
    order = np.argsort(comp, kind="stable")
    members = idx[order].astype(np.int32)
    offsets = np.concatenate([[0], np.cumsum(np.bincount(comp, minlength=len(uniq)))]).astype(np.int32)
    return weld, offsets, members


def collision_groups(pattern_mesh) -> tuple[np.ndarray, list[tuple[str, ...]]]:
    """Body-part filter: per vertex, the group of body parts its panel must not touch.

    A panel labeled ``leg.L`` never touches the right leg (and ``leg.R`` the left); ``arm.L`` never touches the
    right arm. Other panels may touch the whole body.
    """
    other = {"leg.L": ("leg.R",), "leg.R": ("leg.L",), "arm.L": ("arm.R",), "arm.R": ("arm.L",)}
    groups: list[tuple[str, ...]] = [()]
    per_panel = []
    for name in pattern_mesh.panel_names:
        ex = other.get(pattern_mesh.pattern.panels[name].label or "", ())
        if ex not in groups:
            groups.append(ex)
        per_panel.append(groups.index(ex))
    return np.asarray(per_panel, np.int32)[pattern_mesh.vertex_panel], groups


#: A stitch whose longer edge is this much longer than its partner is a gather; below it, ease (our T-shirt's sleeve
#: caps are 7 % longer than their armholes, GarmentCode's jumpsuit's and flare skirt's seams up to 10 %), which the
#: seam eases in by stretching and compressing both sides as any seam. GarmentCode's dresses gather their skirts onto
#: their bodices by 16-30 %.
GATHER_RATIO = 1.15


def gathered_edges(pm, edges: np.ndarray) -> np.ndarray:
    """Indices into ``edges`` ((E, 2) sorted mesh edges) of the boundary edges along the longer side of every
    gathered stitch (rest lengths at least :data:`GATHER_RATIO` times its partner's, and longer by half a mesh edge
    or more). Both sides of a stitch have
    the same vertex count and each keeps its own rest lengths, so welded they must meet halfway unless one gives:
    these edges resist stretching only, so the longer side gathers (folds) onto the shorter one instead of stretching
    it. The built-in patterns have no gathered stitch."""
    rest = pm.rest_2d
    out = []
    n = pm.n_vertices
    key = edges[:, 0] * n + edges[:, 1]
    for s in pm.pattern.stitches:
        va, vb = pm.edge_vertices[(s.a.panel, s.a.edge)], pm.edge_vertices[(s.b.panel, s.b.edge)]
        la = np.linalg.norm(np.diff(rest[va], axis=0), axis=1).sum()
        lb = np.linalg.norm(np.diff(rest[vb], axis=0), axis=1).sum()
        # a gather is a ratio, and a length to fold: a mismatch under half a mesh edge (GarmentCode's 4-5 mm junction
        # stitches, 1 mm apart) cannot make even one fold
        if max(la, lb) < GATHER_RATIO * min(la, lb) or abs(la - lb) < 0.5 * pm.resolution:
            continue
        v = va if la > lb else vb
        pair = np.sort(np.stack([v[:-1], v[1:]], axis=1), axis=1)
        want = pair[:, 0] * n + pair[:, 1]
        idx = np.minimum(np.searchsorted(key, want), len(key) - 1)
        if not np.array_equal(key[idx], want):  # consecutive outline samples are always joined by a mesh edge
            raise SimulationError(f"stitch {s.a.panel}:{s.a.edge} - {s.b.panel}:{s.b.edge}: its outline samples are "
                                  "not joined by mesh edges")
        out.append(idx)
    return np.concatenate(out) if out else np.zeros(0, np.int64)


_TOPOLOGY: dict = {}  # (id(pattern mesh), material) -> (pattern mesh, arrays); the mesh is kept to check identity


def _topology(pm, mat: Material) -> dict:
    """Everything of a model that the placement does not change (masses, constraints in color order, adjacency,
    collision groups, self-collision exclusions, seam groups), computed once per pattern mesh and material: every
    pose of a dataset reuses it."""
    key = (id(pm), repr(sorted(mat.to_dict().items())))
    hit = _TOPOLOGY.get(key)
    if hit is not None and hit[0] is pm:
        return hit[1]
    n = pm.n_vertices
    faces = pm.faces.astype(np.int64)
    rest = pm.rest_2d
    area = pm.face_areas
    mass = np.zeros(n)
    np.add.at(mass, faces.ravel(), np.repeat(area * mat.density / 3.0, 3))
    if (mass <= 0).any():
        raise SimulationError("pattern mesh has vertices without triangles")
    # stretch: mesh edges, with the area each edge represents
    edges = pm.edges
    e_rest = np.linalg.norm(rest[edges[:, 0]] - rest[edges[:, 1]], axis=1)
    e_area = np.zeros(len(edges))
    fe = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    fe_k = np.searchsorted(edges[:, 0] * n + edges[:, 1], fe[:, 0] * n + fe[:, 1])  # edges are sorted
    np.add.at(e_area, fe_k, np.tile(area / 3.0, 3))
    stretch_c = e_rest**2 / (mat.stretch_stiffness * e_area)
    bend = interior_edges(faces)
    b_rest = np.linalg.norm(rest[bend[:, 2]] - rest[bend[:, 3]], axis=1)
    bend_c = np.full(len(bend), bend_scale(pm.resolution) / mat.bend_stiffness)
    seams = pm.seam_pairs.astype(np.int64)
    ci = np.concatenate([edges[:, 0], bend[:, 2], seams[:, 0]])
    cj = np.concatenate([edges[:, 1], bend[:, 3], seams[:, 1]])
    c_rest = np.concatenate([e_rest, b_rest, np.zeros(len(seams))])  # seams: their gap in each placement
    c_comp = np.concatenate([stretch_c, bend_c, np.full(len(seams), SEAM_COMPLIANCE)])
    e_type = np.full(len(edges), STRETCH)
    e_type[gathered_edges(pm, edges)] = GATHER
    c_type = np.concatenate([e_type, np.full(len(bend), BEND), np.full(len(seams), SEAM)])
    c_type = c_type.astype(np.int8)
    # sorted by graph color: the constraints of one color share no particle and no seam group (Gauss-Seidel solves a
    # color at once, and a welded group moves as one particle: each group is colored as its first member)
    weld, w_off, w_mem = seam_groups(seams, n)
    rep = seam_representatives(weld, w_off, w_mem)
    colors = greedy_colors(rep[ci], rep[cj], n)
    order = np.lexsort((np.arange(len(ci)), colors))
    ci, cj, c_rest, c_comp, c_type, colors = (a[order] for a in (ci, cj, c_rest, c_comp, c_type, colors))
    first_seam = len(edges) + len(bend)
    slot = np.flatnonzero(order >= first_seam)  # where seam k went: order[slot] = first_seam + k
    seam_slot = slot[np.argsort(order[slot])]
    color_offsets = [0] + [int(o) for o in np.flatnonzero(np.diff(colors)) + 1] + [len(ci)]
    adj_off, adj = constraint_adjacency(ci, cj, n)  # the Jacobi gather: 2c (first particle) or 2c + 1 (second)
    groups, group_names = collision_groups(pm)
    ex_off, ex_f = self_collision_exclusions(faces, n, seams, rings=3)
    out = dict(mass=mass, edges=edges, e_rest=e_rest, seams=seams, ci=ci, cj=cj, c_rest=c_rest, c_comp=c_comp,
               c_type=c_type, seam_slot=seam_slot, color_offsets=color_offsets, adj_off=adj_off, adj=adj,
               groups=groups, group_names=group_names, ex_off=ex_off, ex_f=ex_f, weld=weld, w_off=w_off, w_mem=w_mem)
    if len(_TOPOLOGY) >= 8:
        _TOPOLOGY.pop(next(iter(_TOPOLOGY)))
    _TOPOLOGY[key] = (pm, out)
    return out


class GarmentBuilder:
    """Turns a meshed pattern into a simulation model (Newton-style: configure, then :meth:`finalize`).

    Args:
        pattern_mesh: The :class:`patterns.PatternMesh` (its ``positions_3d`` is the initial placement).
        body: The :class:`garmentsim.body.Body` the garment is dressed on (for the body-part filter).
        material: A :class:`Material` or preset name (default by garment: jersey for tshirt, denim for pants).
        positions: Optional (V, 3) initial positions overriding the pattern placement [m].
    """

    def __init__(self, pattern_mesh, body=None, *, material: Material | str | None = None,
                 positions: np.ndarray | None = None):
        self.pattern_mesh = pattern_mesh
        self.body = body
        self.material = get_material(material, pattern_mesh.pattern)
        self.positions = np.asarray(pattern_mesh.positions_3d if positions is None else positions, np.float64)
        if self.positions.shape != (pattern_mesh.n_vertices, 3):
            raise SimulationError(f"positions must be ({pattern_mesh.n_vertices}, 3), got {self.positions.shape}")

    def finalize(self, device: str = "cpu") -> ClothModel:
        pm, mat = self.pattern_mesh, self.material
        n = pm.n_vertices
        faces = pm.faces.astype(np.int64)
        t = _topology(pm, mat)
        seams = t["seams"]
        # seams start at their gap in the placement and close as the solver scales it to 0
        c_rest = t["c_rest"].copy()
        if len(seams):
            c_rest[t["seam_slot"]] = np.linalg.norm(self.positions[seams[:, 0]] - self.positions[seams[:, 1]], axis=1)
        ci, cj, c_comp, c_type = t["ci"], t["cj"], t["c_comp"], t["c_type"]
        color_offsets, adj_off, adj = t["color_offsets"], t["adj_off"], t["adj"]
        groups, group_names, ex_off, ex_f = t["groups"], t["group_names"], t["ex_off"], t["ex_f"]
        weld, w_off, w_mem, mass, edges, e_rest = t["weld"], t["w_off"], t["w_mem"], t["mass"], t["edges"], t["e_rest"]
        att = pm.attachment.astype(np.int32)
        hold_z = np.full(n, np.nan)
        hold_z[att] = self.positions[att, 2]

        def arr(x, dtype):
            return wp.array(x, dtype=dtype, device=device)

        return ClothModel(
            device=wp.get_device(device), material=mat, pattern_mesh=pm,
            particle_q0=arr(self.positions.astype(np.float32), wp.vec3),
            particle_inv_mass=arr((1.0 / mass).astype(np.float32), wp.float32),
            tri_indices=arr(faces.astype(np.int32), wp.int32),
            seam_pairs=arr(seams.astype(np.int32).reshape(-1, 2), wp.int32),
            con_i=arr(ci.astype(np.int32), wp.int32), con_j=arr(cj.astype(np.int32), wp.int32),
            con_rest=arr(c_rest.astype(np.float32), wp.float32),
            con_compliance=arr(c_comp.astype(np.float32), wp.float32),
            con_kind=arr(np.select([c_type == SEAM, c_type == GATHER], [K.CON_SEAM, K.CON_GATHER], 0).astype(np.int32),
                         wp.int32),
            particle_con_offsets=arr(adj_off.astype(np.int32), wp.int32), particle_cons=arr(adj.astype(np.int32),
                                                                                            wp.int32),
            particle_hold_z=arr(hold_z.astype(np.float32), wp.float32),
            vertex_group=arr(groups, wp.int32),
            excl_offsets=arr(ex_off, wp.int32), excl_faces=arr(ex_f, wp.int32),
            attachment=arr(att, wp.int32),
            weld_group=arr(weld, wp.int32), weld_offsets=arr(w_off, wp.int32), weld_members=arr(w_mem, wp.int32),
            particle_sample=arr(np.zeros(n, np.int32), wp.int32),
            sample_face_offset=arr(np.zeros(1, np.int32), wp.int32),
            sample_particles=[0, n], sample_faces=[0, len(faces)], sample_materials=[mat],
            color_offsets=color_offsets,
            group_names=group_names, edges=edges, edge_rest=e_rest, faces=faces, seam_pairs_np=seams,
            attachment_np=att.astype(np.int64),
        )
