"""Source of the built-in garments ``tshirt.json`` and ``pants.json``.

The JSON files are the shipped data; this script is how they were drafted. Regenerate them with
``python -m patterns.library.design`` after editing a measurement here.

Drafting conventions: every panel is drawn in centimeters as seen from the *front* of the body (x towards the body's
left, y up), in its own 3D frame ``(origin, ex, ey)``. A panel that faces backwards is the x-mirror of its front view,
so that all panels keep a counter-clockwise outline whose front side faces away from the body. With that convention
every stitch below uses GarmentCode's default (right side to right side) orientation.

The measurements come from the default body (anny, female, 1.56 m; see docs/patterns.md): bust 78 cm, waist 63 cm,
hip 90 cm, crotch height 73 cm, neck base at z = 0.50 m, armpit at z = 0.33 m, shoulder tip at x = 0.17 m.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from patterns import geometry
from patterns.spec import Curvature, Edge, Panel, Pattern, Stitch, StitchSide

HERE = Path(__file__).parent


@dataclass
class Draft:
    """A panel outline in front-view centimeters. Edge k runs from ``pts[k]`` to ``pts[k+1]`` (cyclic).

    ``edges[k] = (edge_name, kind, absolute_control_points_cm, label)``.
    """

    pts: list
    edges: list = field(default_factory=list)

    def mirrored(self) -> Draft:
        """x-mirror with the loop reversed, so the outline stays counter-clockwise."""
        n = len(self.pts)
        pts = [(-self.pts[(-i) % n][0], self.pts[(-i) % n][1]) for i in range(n)]
        edges = []
        for i in range(n):
            name, kind, ctrl, label = self.edges[n - 1 - i]
            edges.append((name, kind, [(-x, y) for x, y in ctrl[::-1]], label))
        return Draft(pts, edges)

    def to_panel(self, name: str, origin, ex, ey, label: str) -> Panel:
        pts = np.asarray(self.pts, float)
        n = len(pts)
        edges = []
        for k, (_, kind, ctrl, elabel) in enumerate(self.edges):
            a, b = pts[k], pts[(k + 1) % n]
            curv = None
            if kind is not None:
                rel = geometry.abs_to_rel(a, b, np.asarray(ctrl, float))
                curv = Curvature(kind, tuple(tuple(round(float(v), 6) for v in p) for p in rel))
            edges.append(Edge((k, (k + 1) % n), curv, elabel))
        ex, ey = np.asarray(ex, float), np.asarray(ey, float)
        ex, ey = ex / np.linalg.norm(ex), ey / np.linalg.norm(ey)
        rot = np.stack([ex, ey, np.cross(ex, ey)], axis=1)
        return Panel(name, pts / 100.0, edges, np.asarray(origin, float), rot, label)

    def edge_index(self, edge_name: str) -> int:
        return [e[0] for e in self.edges].index(edge_name)


def _stitches(drafts: dict[str, Draft], pairs) -> list[Stitch]:
    return [Stitch(StitchSide(pa, drafts[pa].edge_index(ea)), StitchSide(pb, drafts[pb].edge_index(eb)))
            for (pa, ea), (pb, eb) in pairs]


def _mirror_frame(origin, ex, ey):
    """Frame of a right-side panel, given the left-side panel's frame, when the right one is drafted x-mirrored."""
    m = np.diag([-1.0, 1.0, 1.0])
    return m @ origin, -(m @ ex), m @ ey


def tshirt() -> Pattern:
    hem_z, y_front, y_back = -0.03, -0.21, 0.16
    body = Draft(
        pts=[(-23.5, 0), (23.5, 0), (22.5, 28.5), (18.5, 47.5), (7.5, 52.5), (-7.5, 52.5), (-18.5, 47.5),
             (-22.5, 28.5)],
        edges=[
            ("hem", None, [], "hem"),
            ("side_l", None, [], None),
            ("armhole_l", "cubic", [(19.0, 28.5), (18.5, 33.0)], None),
            ("shoulder_l", None, [], None),
            ("neck", "cubic", [(7.5, 43.0), (-7.5, 43.0)], "neckline"),
            ("shoulder_r", None, [], None),
            ("armhole_r", "cubic", [(-18.5, 33.0), (-19.0, 28.5)], None),
            ("side_r", None, [], None),
        ],
    )
    back_front_view = Draft(list(body.pts), [e if e[0] != "neck" else ("neck", "cubic", [(7.5, 50.5), (-7.5, 50.5)],
                                                                        "neckline") for e in body.edges])
    # sleeve half, cap up as on a cutting table: y along the arm towards the shoulder, x across it (the top seam at
    # x = 0, the underarm seam on the -x side); cap top at the origin
    sleeve = Draft(
        pts=[(0, 0), (-16.0, -10.0), (-15.0, -17.5), (0, -19.0)],
        edges=[
            ("cap", "cubic", [(-7.5, 0.0), (-10.06, -9.2)], None),
            ("underarm", None, [], None),
            ("hem", None, [], "hem"),
            ("top", None, [], None),
        ],
    )
    # left arm of the A-posed body: shoulder joint (0.148, -0.017, 0.419) -> elbow (0.312, -0.021, 0.236)
    d = np.array([0.164, 0.0, -0.183])
    d /= np.linalg.norm(d)
    up = np.array([-d[2], 0.0, d[0]])  # across the arm, towards its top side
    cap_top = np.array([0.195, 0.0, 0.447])
    x, z = np.array([1.0, 0, 0]), np.array([0, 0, 1.0])
    drafts, panels = {}, []

    def add(name, draft, origin, ex, ey, label):
        drafts[name] = draft
        panels.append(draft.to_panel(name, origin, ex, ey, label))

    add("front", body, [0, y_front, hem_z], x, z, "torso")
    add("back", back_front_view.mirrored(), [0, y_back, hem_z], -x, z, "torso")
    o_f, o_b = cap_top + [0, -0.13, 0], cap_top + [0, 0.09, 0]
    add("sleeve_l_front", sleeve, o_f, up, -d, "arm.L")
    add("sleeve_l_back", sleeve.mirrored(), o_b, -up, -d, "arm.L")
    add("sleeve_r_front", sleeve.mirrored(), *_mirror_frame(o_f, up, -d), "arm.R")
    add("sleeve_r_back", sleeve, *_mirror_frame(o_b, -up, -d), "arm.R")
    stitches = _stitches(drafts, [
        (("front", "side_l"), ("back", "side_l")),
        (("front", "side_r"), ("back", "side_r")),
        (("front", "shoulder_l"), ("back", "shoulder_l")),
        (("front", "shoulder_r"), ("back", "shoulder_r")),
        (("front", "armhole_l"), ("sleeve_l_front", "cap")),
        (("back", "armhole_l"), ("sleeve_l_back", "cap")),
        (("front", "armhole_r"), ("sleeve_r_front", "cap")),
        (("back", "armhole_r"), ("sleeve_r_back", "cap")),
        (("sleeve_l_front", "top"), ("sleeve_l_back", "top")),
        (("sleeve_l_front", "underarm"), ("sleeve_l_back", "underarm")),
        (("sleeve_r_front", "top"), ("sleeve_r_back", "top")),
        (("sleeve_r_front", "underarm"), ("sleeve_r_back", "underarm")),
    ])
    return Pattern("tshirt", {p.name: p for p in panels}, stitches, [p.name for p in panels],
                   properties={"curvature_coords": "relative", "units_in_meter": 100,
                               "normalize_panel_translation": False, "normalized_edge_loops": True,
                               "deepiron": {"garment": "tshirt", "body": "anny female default"}})


def pants() -> Pattern:
    waist_z, y_front, y_back = 0.10, -0.20, 0.19
    front = Draft(
        pts=[(-6.0, -27), (5.0, -86), (22.0, -86), (23.5, -18), (18.5, 0), (0, 0)],
        edges=[
            ("inseam", "quadratic", [(-1.5, -55.0)], None),
            ("hem", None, [], "hem"),
            ("outseam", None, [], None),
            ("hip", "cubic", [(24.8, -7.0), (18.5, -5.0)], None),
            ("waist", None, [], "waistband"),
            ("crotch", "cubic", [(0.0, -16.0), (-1.5, -25.5)], None),
        ],
    )
    back = Draft(
        pts=[(-10.0, -28.5), (2.0, -86), (23.0, -86), (24.5, -18), (18.5, 0), (0, 3)],
        edges=[
            ("inseam", "quadratic", [(-5.0, -56.0)], None),
            ("hem", None, [], "hem"),
            ("outseam", None, [], None),
            ("hip", "cubic", [(24.6, -11.0), (17.7, -4.94)], None),
            ("waist", None, [], "waistband"),
            ("crotch", "cubic", [(0.0, -15.0), (-3.0, -27.0)], None),
        ],
    )
    # Sideways shifts put each leg's crotch points at the body's midline and its inseams between the legs; the
    # left and right pieces sit 1.5 cm apart in depth where their crotch extensions overlap.
    shift_f, shift_b, dy = 0.05, 0.08, 0.015
    x, z = np.array([1.0, 0, 0]), np.array([0, 0, 1.0])
    drafts, panels = {}, []

    def add(name, draft, origin, ex, ey, label):
        drafts[name] = draft
        panels.append(draft.to_panel(name, origin, ex, ey, label))

    add("front_l", front, [shift_f, y_front, waist_z], x, z, "leg.L")
    add("back_l", back.mirrored(), [shift_b, y_back, waist_z], -x, z, "leg.L")
    add("front_r", front.mirrored(), [-shift_f, y_front - dy, waist_z], x, z, "leg.R")
    add("back_r", back, [-shift_b, y_back + dy, waist_z], -x, z, "leg.R")
    stitches = _stitches(drafts, [
        (("front_l", "outseam"), ("back_l", "outseam")),
        (("front_l", "hip"), ("back_l", "hip")),
        (("front_l", "inseam"), ("back_l", "inseam")),
        (("front_r", "outseam"), ("back_r", "outseam")),
        (("front_r", "hip"), ("back_r", "hip")),
        (("front_r", "inseam"), ("back_r", "inseam")),
        (("front_l", "crotch"), ("front_r", "crotch")),
        (("back_l", "crotch"), ("back_r", "crotch")),
    ])
    return Pattern("pants", {p.name: p for p in panels}, stitches, [p.name for p in panels],
                   properties={"curvature_coords": "relative", "units_in_meter": 100,
                               "normalize_panel_translation": False, "normalized_edge_loops": True,
                               "deepiron": {"garment": "pants", "body": "anny female default"}})


def main() -> None:
    for pattern in (tshirt(), pants()):
        pattern.validate()
        for s in pattern.stitches:
            la = pattern.panels[s.a.panel].edge_length(s.a.edge)
            lb = pattern.panels[s.b.panel].edge_length(s.b.edge)
            print(f"{pattern.name}: {s.a.panel}[{s.a.edge}] {la * 100:5.1f} cm <-> {s.b.panel}[{s.b.edge}] "
                  f"{lb * 100:5.1f} cm")
        print("wrote", pattern.save(HERE / f"{pattern.name}.json", force=True))


if __name__ == "__main__":
    main()
