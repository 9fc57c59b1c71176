"""``DrapeReport``: quality measurements of a simulated garment and the gates a usable drape must pass."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field

import numpy as np
import warp as wp

from . import kernels as K

#: Default gates: name -> (report field, maximum allowed). The issue's gates (penetration p99 <= 2 mm, seam gap
#: <= 3 mm, stretch p95 <= 5 %, no NaN) plus one that catches a garment caught inside a limb: no cloth vertex deeper
#: than 10 mm in the body (the 99th percentile alone misses a single stuck vertex).
GATES = {
    "penetration": ("penetration_p99_mm", 2.0),
    "seam_gap": ("seam_gap_max_mm", 3.0),
    "strain": ("stretch_p95", 0.05),
    "deep_penetration": ("penetration_max_mm", 10.0),
}


@dataclass
class DrapeReport:
    """Quality of a drape. Lengths in millimeters, strain as a fraction.

    Attributes:
        penetration_max_mm, penetration_p99_mm: depth of cloth vertices inside the body.
        body_crossing_edges: cloth edges whose segment passes through the body surface.
        self_intersections: cloth edges crossing a non-adjacent cloth triangle.
        seam_gap_max_mm: largest distance between seam partners.
        stretch_p50, stretch_p95, stretch_max: edge stretch ``max(|e| / |e_rest| - 1, 0)`` over mesh edges (the
            strain gate); compression shows up as buckling, which real fabric does too.
        strain_p50, strain_p95, strain_max: absolute edge strain ``| |e| / |e_rest| - 1 |`` (stretch and
            compression).
        finite: no NaN or inf in the positions.
        frames, wall_time_s: per phase (dress, pose, settle).
        static: per phase, whether it ended static (True) or at its frame cap.
        failed: names of the failed gates (empty: the drape passes).
    """

    penetration_max_mm: float = 0.0
    penetration_p99_mm: float = 0.0
    body_crossing_edges: int = 0
    self_intersections: int = 0
    seam_gap_max_mm: float = 0.0
    stretch_p50: float = 0.0
    stretch_p95: float = 0.0
    stretch_max: float = 0.0
    strain_p50: float = 0.0
    strain_p95: float = 0.0
    strain_max: float = 0.0
    finite: bool = True
    frames: dict = field(default_factory=dict)
    wall_time_s: dict = field(default_factory=dict)
    static: dict = field(default_factory=dict)
    failed: list = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return not self.failed

    def to_dict(self) -> dict:
        return asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, d: dict) -> DrapeReport:
        return cls(**d)

    def summary(self) -> str:
        s = (f"penetration p99 {self.penetration_p99_mm:.2f} mm (max {self.penetration_max_mm:.1f}), "
             f"seam gap {self.seam_gap_max_mm:.2f} mm, stretch p95 {self.stretch_p95 * 100:.2f} % "
             f"(max {self.stretch_max * 100:.1f} %), |strain| p95 {self.strain_p95 * 100:.2f} %, "
             f"body-crossing edges {self.body_crossing_edges}, self-intersections {self.self_intersections}")
        return s + (f"; FAILED: {', '.join(self.failed)}" if self.failed else "; passes the gates")


def measure_drape(q: np.ndarray, model, body_mesh, *, gates: dict | None = None) -> DrapeReport:
    """Measure a drape: cloth positions ``q`` (V, 3) against the body's closed ``wp.Mesh`` at its current pose."""
    dev = model.device
    rep = DrapeReport()
    rep.finite = bool(np.all(np.isfinite(q)))
    if not rep.finite:
        rep.failed = ["nan"] + list((gates or GATES).keys())
        rep.penetration_max_mm = rep.penetration_p99_mm = rep.seam_gap_max_mm = math.inf
        rep.strain_p50 = rep.strain_p95 = rep.strain_max = math.inf
        rep.stretch_p50 = rep.stretch_p95 = rep.stretch_max = math.inf
        return rep
    qa = wp.array(q.astype(np.float32), dtype=wp.vec3, device=dev)
    sd = wp.zeros(len(q), dtype=wp.float32, device=dev)
    wp.launch(K.body_signed_distance, dim=len(q), inputs=[qa, body_mesh.id, 0.1], outputs=[sd], device=dev)
    depth = np.maximum(-sd.numpy(), 0.0) * 1000.0
    rep.penetration_max_mm = float(depth.max())
    rep.penetration_p99_mm = float(np.percentile(depth, 99))
    edges = wp.array(model.edges.astype(np.int32), dtype=wp.int32, device=dev)
    hits = wp.zeros(len(model.edges), dtype=wp.int32, device=dev)
    none = wp.full((1, 3), -1, dtype=wp.int32, device=dev)
    wp.launch(K.count_segment_hits, dim=len(model.edges), inputs=[qa, edges, body_mesh.id, none], outputs=[hits],
              device=dev)
    rep.body_crossing_edges = int(hits.numpy().sum())
    cloth = wp.Mesh(points=qa, indices=wp.array(model.faces.astype(np.int32).ravel(), dtype=wp.int32, device=dev))
    wp.launch(K.count_segment_hits, dim=len(model.edges), inputs=[qa, edges, cloth.id, model.tri_indices],
              outputs=[hits], device=dev)
    rep.self_intersections = int(hits.numpy().sum())
    sp = model.seam_pairs_np
    if len(sp):
        rep.seam_gap_max_mm = float(np.linalg.norm(q[sp[:, 0]] - q[sp[:, 1]], axis=1).max() * 1000.0)
    e = model.edges
    signed = np.linalg.norm(q[e[:, 0]] - q[e[:, 1]], axis=1) / model.edge_rest - 1.0
    for prefix, v in (("strain", np.abs(signed)), ("stretch", np.maximum(signed, 0.0))):
        setattr(rep, f"{prefix}_p50", float(np.percentile(v, 50)))
        setattr(rep, f"{prefix}_p95", float(np.percentile(v, 95)))
        setattr(rep, f"{prefix}_max", float(v.max()))
    rep.failed = [name for name, (attr, limit) in (gates or GATES).items() if getattr(rep, attr) > limit]
    return rep
