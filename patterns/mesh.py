"""Simulation-ready triangle meshes of sewing patterns, with seam-consistent boundaries and atlas UVs."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .errors import PatternError
from .geometry import polygon_area
from .spec import Pattern

DEFAULT_RESOLUTION = 0.015  # m, target edge length
#: Memory one mesh vertex costs along the pipeline (meshing, the cloth model and solver state, rendering) [bytes]:
#: a generous bound, used only to refuse resolutions that cannot fit before any work starts.
BYTES_PER_VERTEX = 4096
#: The most vertices a mesh may have (about 1.3 mm on the T-shirt, 100 times the 1 cm benchmark mesh): finer meshes
#: take hours to simulate before their first frame is done, so they are refused before any work starts.
MAX_VERTICES = 1_000_000
_MESH_DENSITY = 1.6  # vertices of a mesh_pattern mesh over those of an equilateral one (built-in patterns: 1.6)


def edge_segment_counts(pattern: Pattern, resolution: float) -> dict[tuple[str, int], int]:
    """Number of segments per (panel, edge) at target spacing ``resolution`` [m].

    Both edges of a stitch get the count of the longer one, so their vertices pair one to one. Curved edges at least
    one spacing long get at least 2 segments. An edge shorter than half the spacing, with the short edges next to it
    (a run of them along the outline) shorter than half the spacing in all, gets none: the mesh cannot resolve it,
    so the run's ends become one outline vertex at their middle (:func:`mesh_pattern`), and a stitch of two such
    edges one seam pair there. A run that is longer in all (a curve drawn as many short straight edges) keeps one
    segment per edge. GarmentCode rounds its seam junctions with edges of 1-5 mm; kept as one segment each at a 2 cm
    mesh, the jumpsuit's 4 mm underarm edges between two stitches ended 88 % stretched by a 3.6 mm misfit, and split
    in two they had made edges of 0.4 mm, stretched 280 % by a millimetre.
    """
    counts = {}
    half = 0.5 * resolution
    for p in pattern.ordered_panels:
        lengths = [p.edge_length(k) for k in range(len(p.edges))]
        short = [length < half for length in lengths]
        for k, e in enumerate(p.edges):
            n = int(np.ceil(lengths[k] / resolution - 1e-9))
            counts[(p.name, k)] = max(n, 1 if e.curvature is None or lengths[k] < resolution else 2)
        for run in _short_runs(short):
            if sum(lengths[k] for k in run) < half:
                for k in run:
                    counts[(p.name, k)] = 0
    for s in pattern.stitches:
        ka, kb = (s.a.panel, s.a.edge), (s.b.panel, s.b.edge)
        counts[ka] = counts[kb] = max(counts[ka], counts[kb])
    return counts


def _short_runs(flags: list[bool]) -> list[list[int]]:
    """Maximal runs of consecutive True entries of a closed outline's per-edge ``flags`` (wrapping round), as lists of
    edge indices in outline order; one run of every edge when all are True."""
    n = len(flags)
    if all(flags):
        return [list(range(n))]
    start = next(k for k in range(n) if not flags[k])  # begin after a False entry, so no run wraps the list's end
    runs, cur = [], []
    for i in range(1, n + 1):
        k = (start + i) % n
        if flags[k]:
            cur.append(k)
        elif cur:
            runs.append(cur)
            cur = []
    if cur:
        runs.append(cur)
    return runs


def triangulate_polygon(boundary: np.ndarray, max_area: float,
                        min_angle: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """Quality constrained Delaunay triangulation of a simple closed polygon (libigl's Triangle).

    Args:
        boundary: (B, 2) polygon vertices in order (closing edge implied) [m].
        max_area: Maximum triangle area [m^2].
        min_angle: Minimum angle [deg] (Triangle's ``q`` switch).

    Returns:
        ``(V (N, 2), F (M, 3))``; the first B rows of V are ``boundary`` unchanged (no Steiner points on the boundary),
        triangles are counter-clockwise.
    """
    b = len(boundary)
    edges = np.stack([np.arange(b), (np.arange(b) + 1) % b], axis=1).astype(np.int64)
    import igl.triangle  # imported here: patterns' other modules (and training machines) do without libigl

    v, f, *_ = igl.triangle.triangulate(np.ascontiguousarray(boundary, dtype=np.float64), edges,
                                        flags=f"pq{min_angle:g}a{max_area:.12f}YQ")
    if len(v) < b or not np.allclose(v[:b], boundary):
        raise PatternError("triangulation moved boundary vertices")
    a = v[f[:, 1]] - v[f[:, 0]]
    c = v[f[:, 2]] - v[f[:, 0]]
    flip = (a[:, 0] * c[:, 1] - a[:, 1] * c[:, 0]) < 0
    f[flip] = f[flip][:, [0, 2, 1]]
    return v, f.astype(np.int64)


@dataclass(eq=False)
class PatternMesh:
    """A pattern meshed for simulation. All panels share one vertex array.

    Attributes:
        pattern: The source :class:`Pattern`.
        resolution: Target edge length used for meshing [m].
        rest_2d: (V, 2) float64 panel-local rest positions [m] (the 2D pattern coordinates).
        faces: (F, 3) int64 triangles, counter-clockwise in the panel plane.
        vertex_panel: (V,) int32 panel index (into ``panel_names``) of each vertex.
        face_panel: (F,) int32 panel index of each triangle.
        panel_names: Panel names in ``pattern.panel_order``.
        edge_vertices: (panel, edge) -> ordered int64 vertex indices along that edge, start to end inclusive (one
            vertex for an edge shorter than half the resolution).
        seam_pairs: (S, 2) int64 vertex pairs joined by the stitches (one partner per seam vertex and stitch).
        seam_stitch: (S,) int32 index of the stitch each pair belongs to.
        boundary: (B,) int64 indices of all outline vertices.
        attachment: (A,) int64 indices of vertices on attachment edges (neckline / waistband).
        positions_3d: (V, 3) float64 initial world positions from the panel placements [m], z-up.
        uv: (V, 2) float64 texture-atlas coordinates in [0, 1], v up.
    """

    pattern: Pattern
    resolution: float
    rest_2d: np.ndarray
    faces: np.ndarray
    vertex_panel: np.ndarray
    face_panel: np.ndarray
    panel_names: list[str]
    edge_vertices: dict[tuple[str, int], np.ndarray]
    seam_pairs: np.ndarray
    seam_stitch: np.ndarray
    boundary: np.ndarray
    attachment: np.ndarray
    positions_3d: np.ndarray
    uv: np.ndarray

    @property
    def n_vertices(self) -> int:
        return len(self.rest_2d)

    @functools.cached_property
    def atlas(self):
        from .atlas import Atlas

        return Atlas(self.pattern)

    @functools.cached_property
    def edges(self) -> np.ndarray:
        """(E, 2) int64 unique undirected mesh edges, sorted."""
        e = np.concatenate([self.faces[:, [0, 1]], self.faces[:, [1, 2]], self.faces[:, [2, 0]]])
        return np.unique(np.sort(e, axis=1), axis=0)

    @functools.cached_property
    def face_areas(self) -> np.ndarray:
        """(F,) float64 rest triangle areas [m^2]."""
        a = self.rest_2d[self.faces[:, 1]] - self.rest_2d[self.faces[:, 0]]
        b = self.rest_2d[self.faces[:, 2]] - self.rest_2d[self.faces[:, 0]]
        return 0.5 * np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])

    @functools.cached_property
    def min_angles(self) -> np.ndarray:
        """(F,) float64 smallest interior angle of each triangle [deg]."""
        p = self.rest_2d[self.faces]
        ang = []
        for i in range(3):
            u = p[:, (i + 1) % 3] - p[:, i]
            v = p[:, (i + 2) % 3] - p[:, i]
            c = (u * v).sum(1) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
            ang.append(np.degrees(np.arccos(np.clip(c, -1, 1))))
        return np.min(ang, axis=0)

    def panel_vertices(self, name: str) -> np.ndarray:
        """Indices of the vertices of panel ``name``."""
        return np.flatnonzero(self.vertex_panel == self.panel_names.index(name))

    def to_trimesh(self, *, positions: np.ndarray | None = None):
        """A ``trimesh.Trimesh`` of the 3D placement (or ``positions``) with the atlas UVs attached."""
        import trimesh

        verts = self.positions_3d if positions is None else positions
        vis = trimesh.visual.TextureVisuals(uv=self.uv)
        return trimesh.Trimesh(verts, self.faces, visual=vis, process=False)


def pattern_area(pattern: Pattern) -> float:
    """Total panel area of ``pattern`` [m²] (outlines sampled every 5 mm)."""
    return float(sum(abs(polygon_area(p.outline(0.005))) for p in pattern.ordered_panels))


def estimate_vertex_count(pattern: Pattern, resolution: float) -> int:
    """Vertices a mesh of ``pattern`` at edge length ``resolution`` [m] will have, about: an equilateral
    triangulation holds one vertex per sqrt(3)/2 * resolution² of area, and the triangulator's area bound makes
    the triangles smaller than equilateral ones (1.6 times as many vertices on the built-in patterns)."""
    return int(_MESH_DENSITY * pattern_area(pattern) / (np.sqrt(3) / 2 * resolution**2))


def max_mesh_vertices() -> int:
    """The most vertices this machine's memory can carry through the pipeline (:data:`BYTES_PER_VERTEX` each)."""
    import os

    try:
        mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # not a POSIX system: assume 16 GiB
        mem = 16 << 30
    return int(mem // BYTES_PER_VERTEX)


def check_resolution(pattern: Pattern, resolution, *, default: float | None = None) -> int:
    """Refuse a mesh resolution before any work: not a positive number, or a mesh of more vertices
    (:func:`estimate_vertex_count`) than :data:`MAX_VERTICES` or this machine's memory can carry
    (:func:`max_mesh_vertices`). Cheap (the pattern's area only).

    Args:
        pattern: The pattern to mesh. resolution: Mesh edge length [m].
        default: The default resolution of the command or function the resolution was given to, named in the
            message (None: none is named).

    Returns:
        The estimated vertex count.

    Raises:
        PatternError: naming the resolution, the estimate, the limit and the finest resolution within it.
    """
    hint = f" (default {default:g} m)" if default is not None else ""
    try:
        r = float(resolution)
    except (TypeError, ValueError):
        raise PatternError(f"resolution must be a number of meters, got {resolution!r}{hint}") from None
    if not (r > 0 and np.isfinite(r)):
        raise PatternError(f"resolution must be positive, got {resolution}{hint}")
    est, memory = estimate_vertex_count(pattern, r), max_mesh_vertices()
    cap = min(MAX_VERTICES, memory)
    if est > cap:
        finest = np.sqrt(_MESH_DENSITY * pattern_area(pattern) / (np.sqrt(3) / 2 * cap))
        digits = 1 - int(np.floor(np.log10(finest)))  # 2 significant digits, rounded up: within the limit
        finest = np.ceil(finest * 10**digits) / 10**digits
        limit = (f"this machine's memory can carry ({cap:,})" if memory < MAX_VERTICES else
                 f"the {cap:,} a mesh may have")
        raise PatternError(f"resolution {r:g} m: the {pattern.name} mesh would have about {est:,} vertices, more than "
                           f"{limit}; use a resolution of at least {finest:g} m{hint}")
    return est


def mesh_pattern(pattern: Pattern, resolution: float = DEFAULT_RESOLUTION, *, min_angle: float = 30.0) -> PatternMesh:
    """Mesh every panel of ``pattern`` with target edge length ``resolution`` [m].

    Each edge is sampled at equal arc-length spacing; both edges of a stitch get the same vertex count; an edge
    shorter than half the spacing is not resolved (:func:`edge_segment_counts`: its ``edge_vertices`` entry is the one
    vertex its start and end share). Panels are triangulated with a quality constrained Delaunay triangulation (max
    area of an equilateral triangle of side ``resolution``, min angle ``min_angle``) that keeps the boundary samples
    unchanged. A resolution whose mesh would be too large is refused first (:func:`check_resolution`).
    """
    check_resolution(pattern, resolution)
    counts = edge_segment_counts(pattern, resolution)
    max_area = np.sqrt(3) / 4 * resolution**2
    verts, faces, vpanel, fpanel, boundary = [], [], [], [], []
    edge_vertices: dict[tuple[str, int], np.ndarray] = {}
    offset = 0
    names = list(pattern.panel_order)
    for pid, p in enumerate(pattern.ordered_panels):
        loop, starts = [], []
        for k in range(len(p.edges)):
            starts.append(sum(len(x) for x in loop))
            if counts[(p.name, k)]:  # an unresolved edge (no segment) adds no sample: its start is the next edge's
                loop.append(p.sample_edge(k, counts[(p.name, k)])[:-1])
        bnd = np.concatenate(loop) if loop else np.zeros((0, 2))
        if len(bnd) < 3:
            raise PatternError(f"panel {p.name!r} is smaller than the mesh resolution {resolution:g} m (its outline "
                               f"has {len(bnd)} samples); use a finer resolution")
        nb = len(bnd)
        zero = [counts[(p.name, k)] == 0 for k in range(len(p.edges))]
        for run in _short_runs(zero):
            # the run's one vertex (the next edge's first sample) goes to the middle of its ends: the same point
            # whichever way round the outline runs, so a mirrored panel meshes as the mirror image, and the two
            # edges around the run take up half its length each (as do their partners where two panels' junction
            # edges are sewn to each other)
            start, end = p.sample_edge(run[0], 1)[0], p.sample_edge(run[-1], 1)[-1]
            bnd[starts[run[0]] % nb] = 0.5 * (start + end)
        if abs(polygon_area(bnd)) < 0.01 * resolution**2:
            raise PatternError(f"panel {p.name!r} is thinner than the mesh resolution {resolution:g} m can hold (its "
                               f"outline encloses {abs(polygon_area(bnd)) * 1e4:.2g} cm2); use a finer resolution")
        v, f = triangulate_polygon(bnd, max_area, min_angle)
        if polygon_area(bnd) < 0:  # a clockwise outline (GarmentCode's back panels) is seen from its outside
            f = f[:, ::-1]  # from local -z: its triangles face that way
        for k in range(len(p.edges)):
            n = counts[(p.name, k)]
            idx = (starts[k] + np.arange(n + 1)) % nb
            edge_vertices[(p.name, k)] = idx + offset
        verts.append(v)
        faces.append(f + offset)
        vpanel.append(np.full(len(v), pid, np.int32))
        fpanel.append(np.full(len(f), pid, np.int32))
        boundary.append(np.arange(nb) + offset)
        offset += len(v)
    rest = np.concatenate(verts)
    vpanel = np.concatenate(vpanel)
    pairs, pstitch = [], []
    for s_id, s in enumerate(pattern.stitches):
        ia = edge_vertices[(s.a.panel, s.a.edge)]
        ib = edge_vertices[(s.b.panel, s.b.edge)]
        if not s.right_wrong:
            ia = ia[::-1]
        pairs.append(np.stack([ia, ib], axis=1))
        pstitch.append(np.full(len(ia), s_id, np.int32))
    att = [edge_vertices[k] for k in pattern.attachment_edges()]
    pos3 = np.zeros((len(rest), 3))
    for pid, p in enumerate(pattern.ordered_panels):
        sel = vpanel == pid
        pos3[sel] = p.to_world(rest[sel])
    pm = PatternMesh(
        pattern=pattern,
        resolution=float(resolution),
        rest_2d=rest,
        faces=np.concatenate(faces),
        vertex_panel=vpanel,
        face_panel=np.concatenate(fpanel),
        panel_names=names,
        edge_vertices=edge_vertices,
        seam_pairs=np.concatenate(pairs) if pairs else np.zeros((0, 2), np.int64),
        seam_stitch=np.concatenate(pstitch) if pstitch else np.zeros(0, np.int32),
        boundary=np.concatenate(boundary),
        attachment=np.unique(np.concatenate(att)) if att else np.zeros(0, np.int64),
        positions_3d=pos3,
        uv=np.zeros((len(rest), 2)),
    )
    pm.uv = pm.atlas.uv_of(pm)
    return pm


def write_obj(pm: PatternMesh, path, *, positions: np.ndarray | None = None, texture: np.ndarray | None = None,
              flat: bool = False, force: bool = False):
    """Write an OBJ with atlas UVs plus its MTL and texture PNG beside it (or a ``.glb``), atomically.

    Args:
        pm: The pattern mesh.
        path: Output ``.obj`` (``<stem>.mtl`` and ``<stem>.png`` go next to it) or ``.glb``.
        positions: (V, 3) vertex positions [m] (default: the initial 3D placement).
        texture: (H, W, 3) uint8 atlas image (default: one color per panel with a 5 cm grid).
        flat: Write the flat 2D atlas layout (z = 0) instead of 3D positions.
        force: Overwrite existing files.

    Returns:
        The list of written paths.
    """
    from .atlas import panel_color_texture
    from .export import write_textured_mesh

    if flat:
        verts = np.concatenate([pm.atlas.layout_positions(pm), np.zeros((pm.n_vertices, 1))], axis=1)
    else:
        verts = pm.positions_3d if positions is None else positions
    img = panel_color_texture(pm.atlas) if texture is None else texture
    return write_textured_mesh(verts, pm.faces, pm.uv, img, path, force=force)
