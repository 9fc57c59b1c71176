"""Sewing patterns as data, read and written in GarmentCode's JSON specification format.

The file format is pygarment's ``*_specification.json``::

    {"pattern": {"panels": {name: panel}, "stitches": [[{"panel": A, "edge": i}, {"panel": B, "edge": j}], ...],
                 "panel_order": [...]},
     "parameters": {}, "parameter_order": [],
     "properties": {"curvature_coords": "relative", "units_in_meter": 100, ...}}

A panel is ``{"vertices": [[x, y], ...], "edges": [{"endpoints": [i, j], "curvature": ..., "label": ...}],
"translation": [x, y, z], "rotation": [rx, ry, rz], "label": ...}``. GarmentCode works in centimeters
(``units_in_meter``) with the y axis up and the body facing +z; rotations are XYZ Euler angles in degrees with
``R = Rz @ Ry @ Rx``.

Inside deepiron everything is meters and z-up with the body facing -y. The conversion happens here, at load and save:
panel 2D coordinates and circle radii are scaled to meters, and 3D placements are rotated by :data:`GC_TO_OURS`.
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import geometry
from .errors import PatternError
from .io_utils import atomic_write_text, check_output

#: Rotation taking GarmentCode world coordinates (y-up, facing +z) to deepiron's (z-up, facing -y): +90 deg about x.
GC_TO_OURS = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
LIBRARY = Path(__file__).parent / "library"
ATTACH_LABELS = ("neckline", "waistband", "attach")
_ROUND = 10  # decimals written to JSON, so that save(load(save(p))) is byte-identical


@dataclass(frozen=True)
class Curvature:
    """Curvature of an edge.

    Attributes:
        type: ``"quadratic"``, ``"cubic"`` or ``"circle"``.
        params: quadratic: ``((a, b),)``; cubic: ``((a1, b1), (a2, b2))`` in edge-relative coordinates (unitless);
            circle: ``(radius [m], large_arc, right)``.
    """

    type: str
    params: tuple


@dataclass(frozen=True)
class Edge:
    """One edge of a panel outline, from vertex ``endpoints[0]`` to ``endpoints[1]``."""

    endpoints: tuple[int, int]
    curvature: Curvature | None = None
    label: str | None = None

    @property
    def kind(self) -> str:
        return "line" if self.curvature is None else self.curvature.type


@dataclass
class Panel:
    """A flat piece of fabric.

    Attributes:
        name: Unique name within the pattern.
        vertices: (N, 2) float64 outline corner positions in the panel plane [m].
        edges: Outline edges, consecutive and closed (edge k ends where edge k+1 starts).
        translation: (3,) float64 placement of the panel origin in the world [m], z-up.
        rotation: (3, 3) float64 rotation from panel-local (x, y, 0) to world, z-up.
        label: Optional free label; deepiron reads ``torso``, ``arm.L``, ``arm.R``, ``leg.L``, ``leg.R`` as the body
            parts this panel may touch.
    """

    name: str
    vertices: np.ndarray
    edges: list[Edge]
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    label: str | None = None

    def edge_points(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        e = self.edges[k]
        return self.vertices[e.endpoints[0]], self.vertices[e.endpoints[1]]

    def edge_length(self, k: int) -> float:
        """Arc length of edge ``k`` [m]."""
        a, b = self.edge_points(k)
        e = self.edges[k]
        return geometry.edge_length(a, b, e.kind, e.curvature.params if e.curvature else None)

    def sample_edge(self, k: int, n_segments: int) -> np.ndarray:
        """(n_segments + 1, 2) points along edge ``k`` equally spaced in arc length [m]."""
        a, b = self.edge_points(k)
        e = self.edges[k]
        return geometry.sample_edge(a, b, e.kind, e.curvature.params if e.curvature else None, n_segments)

    def outline(self, spacing: float) -> np.ndarray:
        """Closed outline polyline (M, 2) with roughly ``spacing`` [m] between points (last point not repeated)."""
        parts = []
        for k in range(len(self.edges)):
            n = max(int(np.ceil(self.edge_length(k) / spacing)), 1 if self.edges[k].curvature is None else 8)
            parts.append(self.sample_edge(k, n)[:-1])
        return np.concatenate(parts)

    def to_world(self, pts2d: np.ndarray) -> np.ndarray:
        """Place panel-local points (N, 2) [m] into the world (N, 3) [m]."""
        pts2d = np.asarray(pts2d, float)
        return pts2d @ self.rotation[:, :2].T + self.translation

    @property
    def normal(self) -> np.ndarray:
        """World-space normal (3,) of the panel's outside: local +z for a counter-clockwise outline, local -z for a
        clockwise one (GarmentCode draws back panels mirrored instead of rotating them)."""
        return self.rotation[:, 2] * (1.0 if geometry.polygon_area(self.vertices) >= 0 else -1.0)


@dataclass(frozen=True)
class StitchSide:
    panel: str
    edge: int


@dataclass(frozen=True)
class Stitch:
    """A seam joining edge ``a`` to edge ``b``.

    By GarmentCode's convention the seam joins the fabric right side to right side: the *end* of edge ``a`` meets the
    *start* of edge ``b``. With ``right_wrong`` the starts meet.
    """

    a: StitchSide
    b: StitchSide
    right_wrong: bool = False


#: Longest ratio of the two edge lengths of one stitch. A stitch of unequal edges is a gather (or ease): both edges
#: get the same vertex count, each keeps its own rest lengths, and the seam gathers the longer side; beyond this
#: ratio the edges are taken for a mistake, not a gather.
MAX_GATHER = 3.0


@dataclass
class Pattern:
    """A garment's sewing pattern: panels, their placement around the body, and the stitches that join them."""

    name: str
    panels: dict[str, Panel]
    stitches: list[Stitch]
    panel_order: list[str] | None = None
    parameters: dict = field(default_factory=dict)
    parameter_order: list = field(default_factory=list)
    properties: dict = field(default_factory=dict)
    source: str | None = None

    def __post_init__(self):
        if self.panel_order is None:
            self.panel_order = list(self.panels)

    # ------------------------------------------------------------------ queries
    @property
    def ordered_panels(self) -> list[Panel]:
        return [self.panels[n] for n in self.panel_order]

    def attachment_edges(self) -> list[tuple[str, int]]:
        """(panel, edge) of edges labeled as attachment (neckline / waistband) for the simulator."""
        return [
            (p.name, k) for p in self.ordered_panels for k, e in enumerate(p.edges) if e.label in ATTACH_LABELS
        ]

    def content_hash(self) -> str:
        """Short stable hash of the pattern's geometry and stitches (for dataset metadata)."""
        return hashlib.sha256(json.dumps(self.to_spec(), sort_keys=True).encode()).hexdigest()[:16]

    def copy(self) -> Pattern:
        return copy.deepcopy(self)

    # ------------------------------------------------------------------ validation
    def validate(self) -> None:
        """Check the pattern; raise :class:`PatternError` naming the file, panel and edge of the first problem."""
        f = self.source
        for p in self.ordered_panels:
            nv, ne = len(p.vertices), len(p.edges)
            if ne < 2:
                raise PatternError("a panel needs at least 2 edges", file=f, panel=p.name)
            for k, e in enumerate(p.edges):
                i, j = e.endpoints
                if not (0 <= i < nv and 0 <= j < nv):
                    raise PatternError(f"endpoints {list(e.endpoints)} out of range (panel has {nv} vertices)",
                                       file=f, panel=p.name, edge=k)
                nxt = p.edges[(k + 1) % ne].endpoints[0]
                if j != nxt:
                    raise PatternError(f"outline is not closed: edge ends at vertex {j} but the next edge starts at "
                                       f"vertex {nxt}", file=f, panel=p.name, edge=k)
                if np.linalg.norm(p.vertices[j] - p.vertices[i]) < 1e-9:
                    raise PatternError("degenerate edge: zero length", file=f, panel=p.name, edge=k)
                if e.curvature is not None and e.curvature.type == "circle" and float(e.curvature.params[0]) <= 0:
                    raise PatternError("circle radius must be positive", file=f, panel=p.name, edge=k)
            # self-intersection, on a fine polyline of the true curves
            owner, pts = [], []
            scale = float(np.ptp(p.vertices, axis=0).max())
            for k in range(ne):
                s = p.sample_edge(k, 1 if p.edges[k].curvature is None else 24)[:-1]
                pts.append(s)
                owner += [k] * len(s)
            poly = np.concatenate(pts)
            hits = geometry.segments_intersect(poly)
            if hits:
                a, b = hits[0]
                raise PatternError(f"outline self-intersects: edge {owner[a]} crosses edge {owner[b]}",
                                   file=f, panel=p.name, edge=owner[a])
            if abs(geometry.polygon_area(poly)) < 1e-6 * scale * scale:
                raise PatternError("panel has zero area", file=f, panel=p.name)
        used: dict[tuple[str, int], int] = {}
        for s_id, s in enumerate(self.stitches):
            for side in (s.a, s.b):
                if side.panel not in self.panels:
                    raise PatternError(f"stitch {s_id} names missing panel '{side.panel}'", file=f, panel=side.panel)
                if not 0 <= side.edge < len(self.panels[side.panel].edges):
                    raise PatternError(f"stitch {s_id} names missing edge {side.edge} "
                                       f"(panel has {len(self.panels[side.panel].edges)} edges)",
                                       file=f, panel=side.panel, edge=side.edge)
                key = (side.panel, side.edge)
                if key in used:
                    raise PatternError(f"edge is stitched twice (stitches {used[key]} and {s_id})",
                                       file=f, panel=side.panel, edge=side.edge)
                used[key] = s_id
            la = self.panels[s.a.panel].edge_length(s.a.edge)
            lb = self.panels[s.b.panel].edge_length(s.b.edge)
            if max(la, lb) > MAX_GATHER * min(la, lb):
                raise PatternError(f"stitch {s_id} joins edges of different lengths: {la * 100:.1f} cm vs "
                                   f"'{s.b.panel}' edge {s.b.edge} {lb * 100:.1f} cm (a gather of more than "
                                   f"{MAX_GATHER:g}x)", file=f, panel=s.a.panel, edge=s.a.edge)

    # ------------------------------------------------------------------ I/O
    def to_spec(self) -> dict:
        """The GarmentCode specification dict (cm-like units given by ``units_in_meter``, y-up)."""
        props = dict(self.properties)
        units = float(props.get("units_in_meter", 100))
        props.update(curvature_coords="relative", units_in_meter=props.get("units_in_meter", 100),
                     normalized_edge_loops=True)
        props.setdefault("normalize_panel_translation", False)

        def r(x):
            return [round(float(v), _ROUND) + 0.0 for v in np.ravel(x)]

        panels = {}
        for p in self.ordered_panels:
            edges = []
            for e in p.edges:
                d: dict = {"endpoints": [int(e.endpoints[0]), int(e.endpoints[1])]}
                if e.curvature is not None:
                    c = e.curvature
                    if c.type == "circle":
                        params = [round(float(c.params[0]) * units, _ROUND), bool(c.params[1]), bool(c.params[2])]
                    else:
                        params = [r(q) for q in c.params]
                    d["curvature"] = {"type": c.type, "params": params}
                if e.label is not None:
                    d["label"] = e.label
                edges.append(d)
            r_gc = GC_TO_OURS.T @ p.rotation
            panel = {
                "translation": r(GC_TO_OURS.T @ p.translation * units),
                "rotation": r(rotation_to_euler_xyz(r_gc)),
                "vertices": [r(v * units) for v in p.vertices],
                "edges": edges,
            }
            if p.label is not None:
                panel["label"] = p.label
            panels[p.name] = panel
        stitches = []
        for s in self.stitches:
            st: list = [{"panel": s.a.panel, "edge": int(s.a.edge)}, {"panel": s.b.panel, "edge": int(s.b.edge)}]
            if s.right_wrong:
                st.append("right_wrong")
            stitches.append(st)
        return {
            "pattern": {"panels": panels, "stitches": stitches, "panel_order": list(self.panel_order)},
            "parameters": copy.deepcopy(self.parameters),
            "parameter_order": list(self.parameter_order),
            "properties": props,
        }

    def save(self, path: str | os.PathLike, *, force: bool = False) -> Path:
        """Write the pattern as a GarmentCode specification JSON, atomically.

        Args:
            path: Output file.
            force: Overwrite an existing file.
        """
        path = check_output(path, force)
        atomic_write_text(path, json.dumps(self.to_spec(), indent=2) + "\n")
        return path

    @classmethod
    def from_spec(cls, spec: dict, *, name: str = "pattern", source: str | None = None) -> Pattern:
        """Build a pattern from a GarmentCode specification dict; validates it."""
        pattern = _parse_spec(spec, name=name, source=source)
        pattern.validate()
        return pattern


# ---------------------------------------------------------------------------------------------------------- rotations
def euler_xyz_to_rotation(deg) -> np.ndarray:
    """GarmentCode rotation: XYZ Euler angles [deg] -> (3, 3) matrix ``Rz @ Ry @ Rx``."""
    x, y, z = np.deg2rad(np.asarray(deg, float))
    cx, sx, cy, sy, cz, sz = np.cos(x), np.sin(x), np.cos(y), np.sin(y), np.cos(z), np.sin(z)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def rotation_to_euler_xyz(r: np.ndarray) -> np.ndarray:
    """Inverse of :func:`euler_xyz_to_rotation`: (3, 3) matrix -> XYZ Euler angles [deg]."""
    sy = -float(np.clip(r[2, 0], -1.0, 1.0))
    y = np.arcsin(sy)
    if abs(sy) < 1 - 1e-9:
        x = np.arctan2(r[2, 1], r[2, 2])
        z = np.arctan2(r[1, 0], r[0, 0])
    else:  # gimbal lock: put everything in x
        z = 0.0
        x = np.arctan2(-r[1, 2], r[1, 1])
    return np.rad2deg([x, y, z])


# ---------------------------------------------------------------------------------------------------------- parsing
def _num(value, what: str, file, panel=None, edge=None, shape=None) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise PatternError(f"{what} must be numeric, got {value!r}", file=file, panel=panel, edge=edge) from None
    if shape is not None and arr.shape != shape:
        raise PatternError(f"{what} must have shape {list(shape)}, got {list(arr.shape)}", file=file, panel=panel,
                           edge=edge)
    if not np.all(np.isfinite(arr)):
        raise PatternError(f"{what} is not finite", file=file, panel=panel, edge=edge)
    return arr


def _parse_curvature(raw, start, end, absolute: bool, units: float, file, panel, k) -> Curvature | None:
    if raw is None:
        return None
    if isinstance(raw, list):  # legacy: one quadratic control point
        raw = {"type": "quadratic", "params": [raw]}
    if not isinstance(raw, dict) or "type" not in raw:
        raise PatternError(f"curvature must be a dict with 'type' and 'params', got {raw!r}", file=file, panel=panel,
                           edge=k)
    kind, params = raw["type"], raw.get("params")
    if kind in ("quadratic", "cubic"):
        n = 1 if kind == "quadratic" else 2
        pts = _num(params, f"{kind} curvature params", file, panel, k)
        if pts.shape != (n, 2):
            raise PatternError(f"{kind} curvature needs {n} control point(s) [[a, b]], got {params!r}", file=file,
                               panel=panel, edge=k)
        if absolute:
            pts = geometry.abs_to_rel(start * units, end * units, pts)
        return Curvature(kind, tuple(tuple(float(v) for v in p) for p in pts))
    if kind == "circle":
        if not isinstance(params, (list, tuple)) or len(params) != 3:
            raise PatternError(f"circle curvature needs [radius, large_arc, right], got {params!r}", file=file,
                               panel=panel, edge=k)
        radius = float(_num(params[0], "circle radius", file, panel, k)) / units
        return Curvature("circle", (radius, bool(params[1]), bool(params[2])))
    raise PatternError(f"unknown curvature type {kind!r} (expected quadratic, cubic or circle)", file=file,
                       panel=panel, edge=k)


def _parse_spec(spec: dict, *, name: str, source: str | None) -> Pattern:
    f = source
    if not isinstance(spec, dict) or not isinstance(spec.get("pattern"), dict):
        raise PatternError("top level must be an object with a 'pattern' object", file=f)
    props = dict(spec.get("properties") or {})
    units = float(props.get("units_in_meter", 100))
    if units <= 0:
        raise PatternError(f"properties.units_in_meter must be positive, got {units}", file=f)
    absolute = props.get("curvature_coords", "relative") == "absolute"
    pat = spec["pattern"]
    raw_panels = pat.get("panels")
    if not isinstance(raw_panels, dict) or not raw_panels:
        raise PatternError("pattern.panels must be a non-empty object", file=f)
    panels: dict[str, Panel] = {}
    for pname, rp in raw_panels.items():
        if not isinstance(rp, dict):
            raise PatternError("panel must be an object", file=f, panel=pname)
        for key in ("vertices", "edges"):
            if key not in rp:
                raise PatternError(f"missing key '{key}'", file=f, panel=pname)
        verts = _num(rp["vertices"], "vertices", f, pname)
        if verts.ndim != 2 or verts.shape[1] != 2 or len(verts) < 2:
            raise PatternError(f"vertices must be a list of [x, y] pairs, got shape {list(verts.shape)}", file=f,
                               panel=pname)
        verts = verts / units
        edges = []
        if not isinstance(rp["edges"], list):
            raise PatternError("edges must be a list", file=f, panel=pname)
        for k, re_ in enumerate(rp["edges"]):
            if not isinstance(re_, dict) or "endpoints" not in re_:
                raise PatternError("edge needs 'endpoints'", file=f, panel=pname, edge=k)
            ep = re_["endpoints"]
            if (not isinstance(ep, (list, tuple)) or len(ep) != 2
                    or not all(isinstance(i, int) and not isinstance(i, bool) for i in ep)):
                raise PatternError(f"endpoints must be two vertex indices, got {ep!r}", file=f, panel=pname, edge=k)
            if not all(0 <= i < len(verts) for i in ep):
                raise PatternError(f"endpoints {ep} out of range (panel has {len(verts)} vertices)", file=f,
                                   panel=pname, edge=k)
            curv = _parse_curvature(re_.get("curvature"), verts[ep[0]], verts[ep[1]], absolute, units, f, pname, k)
            edges.append(Edge((ep[0], ep[1]), curv, re_.get("label")))
        t_gc = _num(rp.get("translation", [0, 0, 0]), "translation", f, pname, shape=(3,))
        rot = rp.get("rotation", [0, 0, 0])
        r_arr = _num(rot, "rotation", f, pname)
        if r_arr.shape == (3,):
            r_gc = euler_xyz_to_rotation(r_arr)
        elif r_arr.shape in ((9,), (3, 3)):
            r_gc = r_arr.reshape(3, 3)
        else:
            raise PatternError(f"rotation must be 3 Euler angles or a 3x3 matrix, got {rot!r}", file=f, panel=pname)
        panels[pname] = Panel(pname, verts, edges, GC_TO_OURS @ t_gc / units, GC_TO_OURS @ r_gc, rp.get("label"))
    stitches = []
    for s_id, rs in enumerate(pat.get("stitches") or []):
        if not isinstance(rs, list) or len(rs) not in (2, 3):
            raise PatternError(f"stitch {s_id} must be [side, side] or [side, side, 'right_wrong'], got {rs!r}",
                               file=f)
        sides = []
        for side in rs[:2]:
            if not isinstance(side, dict) or "panel" not in side or "edge" not in side:
                raise PatternError(f"stitch {s_id} side must be {{'panel': name, 'edge': index}}, got {side!r}",
                                   file=f)
            if side["panel"] not in panels:
                raise PatternError(f"stitch {s_id} names missing panel '{side['panel']}'", file=f,
                                   panel=str(side["panel"]))
            e = side["edge"]
            if not isinstance(e, int) or not 0 <= e < len(panels[side["panel"]].edges):
                raise PatternError(f"stitch {s_id} names missing edge {e!r} "
                                   f"(panel has {len(panels[side['panel']].edges)} edges)",
                                   file=f, panel=side["panel"], edge=e if isinstance(e, int) else None)
            sides.append(StitchSide(side["panel"], e))
        flag = rs[2] if len(rs) == 3 else None
        if flag not in (None, "right_wrong"):
            raise PatternError(f"stitch {s_id}: unknown flag {flag!r} (only 'right_wrong' is defined)", file=f)
        stitches.append(Stitch(sides[0], sides[1], flag == "right_wrong"))
    order = pat.get("panel_order") or sorted(panels)
    missing = [n for n in order if n not in panels]
    if missing:
        raise PatternError(f"panel_order names missing panel '{missing[0]}'", file=f, panel=missing[0])
    order = list(order) + [n for n in panels if n not in order]
    props["curvature_coords"] = "relative"
    return Pattern(name, panels, stitches, order, spec.get("parameters") or {}, spec.get("parameter_order") or [],
                   props, source)


def builtin_names() -> list[str]:
    """Names of the garments shipped in ``patterns/library``."""
    return sorted(p.stem for p in LIBRARY.glob("*.json"))


def check_garment(name: str | os.PathLike, *, files: bool = True) -> str:
    """``name`` as a string if it names a built-in garment (or, with ``files``, an existing file); cheap (nothing is
    read), for commands to check their ``--garment`` before any work.

    Raises:
        PatternError: an unknown garment, naming the built-in ones; a path-like name (a folder in it, or a ``.json``
            suffix) that is no file is named as a missing file.
    """
    s = str(name)
    if s in builtin_names() or (files and Path(s).is_file()):
        return s
    known = ", ".join(builtin_names())
    if files and (os.sep in s or "/" in s or s.endswith(".json")):
        raise PatternError(f"no such garment or file (built-in garments: {known})", file=s)
    raise PatternError(f"unknown garment '{s}' (built-in garments: {known}" +
                       ("; or a GarmentCode specification JSON)" if files else ")"))


def load(name_or_path: str | os.PathLike | Pattern) -> Pattern:
    """Load a built-in garment (``"tshirt"``, ``"pants"``) or a GarmentCode specification file.

    Raises:
        PatternError: an unknown garment (:func:`check_garment`), or the file is missing, is not JSON, or the pattern
            is invalid; the message names file/panel/edge.
    """
    if isinstance(name_or_path, Pattern):
        return name_or_path
    s = check_garment(name_or_path)
    path = LIBRARY / f"{s}.json" if s in builtin_names() else Path(s)
    try:
        spec = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise PatternError(f"malformed JSON: {e.msg} at line {e.lineno} column {e.colno}", file=str(path)) from None
    except (OSError, UnicodeDecodeError) as e:
        raise PatternError(f"cannot read: {e}", file=str(path)) from None
    name = path.stem[: -len("_specification")] if path.stem.endswith("_specification") else path.stem
    return Pattern.from_spec(spec, name=name, source=str(path))
