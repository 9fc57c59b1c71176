"""Grade a pattern drafted for one body onto another (pattern grading by body landmarks).

A GarmentCode specification file is drafted for GarmentCode's body (its ``mean_all`` body is 172 cm tall with a
100 cm bust; our default body is 156 cm with a 78 cm bust): worn unchanged on a smaller body a dress hangs off the
shoulders. :func:`grade` redraws each panel for the target body, the way a pattern maker grades a size:

- **heights** map piecewise-linearly through the landmarks the two bodies share (floor, hips, waist, neck base;
  above the neck base one to one: a shift, so the head's panels are not squashed);
- **widths** (and depths) about the garment's axis scale by the ratio of the two bodies' girths at that height
  (hip, waist, bust; interpolated between them, constant above the bust and below the hips);
- the **body panels** (those reaching the garment's midline: bodices, skirt and pants pieces, waistbands) are
  redrawn in their own plane through that map (each outline corner moves where the map takes it, its plane keeps
  its orientation); the **other panels** (sleeves, cuffs, collars, hoods) keep their shape and scale by the
  height ratio. A stitch between the two kinds then joins edges of somewhat different lengths: a gather, which
  the mesher and the simulator support (:data:`patterns.spec.MAX_GATHER`).

Curved edges keep their edge-relative control points (a quadratic or cubic curve follows its endpoints); a circular
arc's radius scales with its chord. The graded panels are placed where the map takes them: around the target body
standing with its floor at ``target_floor`` (``properties["graded"]`` records it, and the simulator's fit then keeps
those heights instead of re-anchoring the garment by its own landmarks).

:class:`Measurements` are plain numbers (meters, heights above the floor); ``garmentsim.body.measure`` measures a
body mesh, :meth:`Measurements.from_garmentcode` reads GarmentCode's body files (``assets/bodies/*.yaml``).
"""

from __future__ import annotations

import copy
import os
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from .errors import PatternError
from .spec import Curvature, Edge, Pattern

#: Names of panels that may reach the garment's midline but are attached to its body, not part of it.
ATTACHED_NAMES = ("collar", "lapel", "hood")


@dataclass(frozen=True)
class Measurements:
    """What grading reads of a body standing in its rest pose: heights above the floor and girths, all [m].

    Attributes:
        height: Standing height.
        neck_height: Height of the neck base.
        bust_height: Height of the bust line.
        waist_height: Height of the waist line.
        hip_height: Height of the hip line (widest point of the seat).
        bust_girth: Bust circumference.
        waist_girth: Waist circumference.
        hip_girth: Hip circumference.
    """

    height: float
    neck_height: float
    bust_height: float
    waist_height: float
    hip_height: float
    bust_girth: float
    waist_girth: float
    hip_girth: float

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v) \
                    or v <= 0:
                raise PatternError(f"body measurement {f.name} must be a positive number of meters, got {v!r}")
            object.__setattr__(self, f.name, float(v))
        if not 0.5 <= self.height <= 2.5:
            unit = "centimeters" if self.height > 25 else "another unit"
            raise PatternError(f"body height {self.height:g} m is outside 0.5-2.5 m: measurements are in meters "
                               f"({self.height:g} looks like {unit})")
        order = [self.hip_height, self.waist_height, self.bust_height, self.neck_height, self.height]
        if any(b <= a for a, b in zip(order, order[1:], strict=False)):
            raise PatternError(f"body heights must rise hip < waist < bust < neck base < height, got "
                               f"{', '.join(f'{v * 100:.1f} cm' for v in order)}")

    @classmethod
    def from_dict(cls, d: dict) -> Measurements:
        """From a dict with these keys (extra keys, e.g. the rest of ``garmentsim.body.measure``'s, are ignored)."""
        missing = [f.name for f in fields(cls) if f.name not in d]
        if missing:
            raise PatternError(f"body measurements lack {', '.join(missing)}")
        return cls(**{f.name: d[f.name] for f in fields(cls)})

    @classmethod
    def from_garmentcode(cls, source: str | os.PathLike | dict) -> Measurements:
        """From a GarmentCode body file (``assets/bodies/*.yaml``, centimeters) or its ``body`` dict.

        GarmentCode's own definitions (``assets/bodies/body_params.py``): the waist is ``waist_line`` below the neck
        base (``height - head_l``), the hips ``hips_line`` below the waist, the bust line ``(2 vert_bust_line +
        bust_line) / 3`` below the neck base."""
        name = "body dict"
        if not isinstance(source, dict):
            import yaml

            path = Path(source)
            name = str(path)
            try:
                source = yaml.safe_load(path.read_text())
            except FileNotFoundError:
                raise PatternError(f"no GarmentCode body file at {path}") from None
            except OSError as e:
                raise PatternError(f"cannot read the GarmentCode body file {path}: {e.strerror or e}") from None
            except (yaml.YAMLError, UnicodeDecodeError) as e:
                raise PatternError(f"{path} is not a GarmentCode body file (not YAML: {e})") from None
        b = source.get("body", source) if isinstance(source, dict) else None
        need = ("height", "head_l", "waist_line", "hips_line", "bust_line", "bust", "waist", "hips")
        if not isinstance(b, dict) or any(k not in b for k in need):
            lacking = need if not isinstance(b, dict) else [k for k in need if k not in b]
            raise PatternError(f"{name} is not a GarmentCode body: it lacks {', '.join(lacking)}")
        v = {}
        for k in need + (("vert_bust_line",) if "vert_bust_line" in b else ()):
            try:
                v[k] = float(b[k]) / 100.0
            except (TypeError, ValueError):
                raise PatternError(f"{name}: GarmentCode body measurement {k} must be a number of centimeters, got "
                                   f"{b[k]!r}") from None
        neck = v["height"] - v["head_l"]
        waist = neck - v["waist_line"]
        bust_line = (2 * v["vert_bust_line"] + v["bust_line"]) / 3 if "vert_bust_line" in v else v["bust_line"]
        return cls(height=v["height"], neck_height=neck, bust_height=neck - bust_line, waist_height=waist,
                   hip_height=waist - v["hips_line"], bust_girth=v["bust"], waist_girth=v["waist"],
                   hip_girth=v["hips"])

    def to_dict(self) -> dict:
        return asdict(self)


def height_map(source: Measurements, target: Measurements):
    """Piecewise-linear ``z -> z'`` [m] (heights above the floor) through floor, hips, waist and neck base, one to one
    (a shift) above the neck base."""
    zs = np.array([0.0, source.hip_height, source.waist_height, source.neck_height])
    zt = np.array([0.0, target.hip_height, target.waist_height, target.neck_height])

    def f(z):
        z = np.asarray(z, float)
        below = z <= zs[-1]
        out = np.where(below, np.interp(z, zs, zt, left=np.nan), z - zs[-1] + zt[-1])
        slope0 = zt[1] / zs[1]  # below the floor (a hem on the ground): the first segment's slope
        return np.where(z < 0, z * slope0, out)

    return f


def width_scale(source: Measurements, target: Measurements):
    """``z -> s`` (source heights [m]): the target's girth over the source's at that height, through the hips,
    waist and bust lines, constant above the bust line and below the hip line."""
    zs = np.array([source.hip_height, source.waist_height, source.bust_height])
    ratio = np.array([target.hip_girth / source.hip_girth, target.waist_girth / source.waist_girth,
                      target.bust_girth / source.bust_girth])
    return lambda z: np.interp(np.asarray(z, float), zs, ratio)


def reaches_midline(name: str, x: np.ndarray, axis_x: float, tol: float = 0.03) -> bool:
    """Is a panel named ``name``, whose points lie at ``x`` (N,) [m] across the body, one of the garment's body
    panels: reaching the midline ``axis_x`` within ``tol`` [m], and not a collar, lapel or hood
    (:data:`ATTACHED_NAMES`; a back collar reaches the midline too, but it is attached to the garment's body)?"""
    attached = any(k in name.lower() for k in ATTACHED_NAMES)
    return bool(not attached and x.min() <= axis_x + tol and x.max() >= axis_x - tol)


def midline_panels(pattern: Pattern, axis_x: float | None = None, tol: float = 0.03) -> dict[str, bool]:
    """Per panel: does its placed outline reach the garment's midline (``axis_x``, default the middle of the placed
    pattern's x-range) within ``tol`` [m]? (:func:`reaches_midline`.)"""
    outlines = {p.name: p.to_world(p.outline(0.01)) for p in pattern.ordered_panels}
    if axis_x is None:
        allx = np.concatenate([o[:, 0] for o in outlines.values()])
        axis_x = 0.5 * (allx.min() + allx.max())
    return {name: reaches_midline(name, o[:, 0], axis_x, tol) for name, o in outlines.items()}


def grade(pattern: Pattern, source: Measurements, target: Measurements, *, source_floor: float = 0.0,
          target_floor: float | None = None) -> Pattern:
    """The pattern redrawn for the ``target`` body (see the module's docstring); ``pattern`` is left as it is.

    Args:
        pattern: Placed around the ``source`` body (z-up).
        source: The body the pattern was drafted for.
        target: The body to grade it onto.
        source_floor: Height [m] of the source body's floor in the pattern's frame (GarmentCode places its files
            with the floor at 0; our built-in patterns are placed on our default body, whose floor is at -0.84 m).
        target_floor: Height [m] of the target body's floor in the graded pattern's frame (default:
            ``source_floor``).

    Returns:
        A new, validated :class:`Pattern` named ``<name>_graded``, with ``properties["graded"]`` recording both
        bodies' measurements and floors.

    Raises:
        PatternError: If the graded pattern is invalid (e.g. a stitch becomes a gather beyond ``MAX_GATHER``).
    """
    if not isinstance(source, Measurements) or not isinstance(target, Measurements):
        raise PatternError("grade needs source and target Measurements (patterns.grade.Measurements)")
    zmap, wscale = height_map(source, target), width_scale(source, target)
    z0 = float(source_floor)
    z1 = z0 if target_floor is None else float(target_floor)
    core = midline_panels(pattern)
    placed = np.concatenate([p.to_world(p.vertices) for p in pattern.ordered_panels if core[p.name]]
                            or [p.to_world(p.vertices) for p in pattern.ordered_panels])
    axis = 0.5 * (placed.min(0) + placed.max(0))[:2]
    k_other = target.height / source.height

    def body_map(p: np.ndarray) -> np.ndarray:
        """(N, 3) source placement -> (N, 3) graded placement [m]."""
        s = wscale(p[:, 2] - z0)[:, None]
        return np.column_stack([axis + s * (p[:, :2] - axis), z1 + zmap(p[:, 2] - z0)])

    group_center = _group_centers(pattern, core)
    out = pattern.copy()
    out.name = f"{pattern.name}_graded"
    for p in out.ordered_panels:
        r2 = p.rotation[:, :2]
        if core[p.name]:
            world = p.to_world(p.vertices)
            c = world.mean(0)
            t_new = p.translation + body_map(c[None])[0] - c
            new_v = (body_map(world) - t_new) @ r2  # the mapped corners, in the panel's own plane
            p.edges = [_regrade_edge(e, p.vertices, new_v) for e in p.edges]
            p.vertices, p.translation = new_v, t_new
        else:  # keeps its shape: the panels stitched to it scale as one by the height ratio about their common
            # centroid, which the body map moves (a sleeve's front and back panels stay face to face)
            c = group_center[p.name]
            new_v = k_other * p.vertices
            p.edges = [_regrade_edge(e, p.vertices, new_v) for e in p.edges]
            p.vertices = new_v
            p.translation = body_map(c[None])[0] + k_other * (p.translation - c)
    out.properties = copy.deepcopy(dict(pattern.properties))
    out.properties["graded"] = {"source": source.to_dict(), "target": target.to_dict(), "source_floor": z0,
                                "target_floor": z1}
    out.validate()
    return out


def _group_centers(pattern: Pattern, core: dict[str, bool]) -> dict[str, np.ndarray]:
    """Per non-body panel, the placed centroid [m] of its group: the non-body panels joined to it by stitches."""
    names = [n for n, c in core.items() if not c]
    parent = {n: n for n in names}

    def root(n):
        while parent[n] != n:
            n = parent[n]
        return n

    for st in pattern.stitches:
        a, b = st.a.panel, st.b.panel
        if a in parent and b in parent:
            parent[root(a)] = root(b)
    groups: dict[str, list[np.ndarray]] = {}
    for n in names:
        q = pattern.panels[n]
        groups.setdefault(root(n), []).append(q.to_world(q.vertices))
    centers = {r: np.concatenate(v).mean(0) for r, v in groups.items()}
    return {n: centers[root(n)] for n in names}


def _regrade_edge(e: Edge, old_v: np.ndarray, new_v: np.ndarray) -> Edge:
    """An edge on moved corners: edge-relative curves unchanged, a circle's radius scaled with its chord."""
    if e.curvature is None or e.curvature.type != "circle":
        return e
    i, j = e.endpoints
    chord_old = np.linalg.norm(old_v[j] - old_v[i])
    chord_new = np.linalg.norm(new_v[j] - new_v[i])
    r, large, right = e.curvature.params
    return Edge(e.endpoints, Curvature("circle", (float(r) * chord_new / chord_old, large, right)), e.label)


__all__ = ["ATTACHED_NAMES", "Measurements", "grade", "height_map", "midline_panels", "reaches_midline",
           "width_scale"]
