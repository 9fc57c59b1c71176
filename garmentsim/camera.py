"""Pinhole cameras and framing helpers (torso for T-shirts, legs for pants)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .errors import BodyError


@dataclass
class Camera:
    """A look-at pinhole camera, z-up world, meters.

    Attributes:
        eye: (3,) camera center [m].
        target: (3,) point looked at [m].
        up: (3,) approximate up direction.
        fov_y: Vertical field of view [deg].
        width, height: Image size [px].
    """

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    fov_y: float = 40.0
    width: int = 256
    height: int = 256

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit ``(right, up, forward)`` vectors of the image plane."""
        f = np.asarray(self.target, float) - np.asarray(self.eye, float)
        f /= np.linalg.norm(f)
        r = np.cross(f, np.asarray(self.up, float))
        if np.linalg.norm(r) < 1e-9:
            raise BodyError("camera up is parallel to the viewing direction")
        r /= np.linalg.norm(r)
        return r, np.cross(r, f), f

    def pixel_rays(self, supersample: int = 1) -> np.ndarray:
        """(H*s, W*s, 3) unit ray directions through (sub)pixel centers; row 0 is the top of the image."""
        r, u, f = self.basis()
        s = int(supersample)
        h, w = self.height * s, self.width * s
        t = np.tan(np.deg2rad(self.fov_y) / 2)
        ys = (1 - 2 * (np.arange(h) + 0.5) / h) * t
        xs = (2 * (np.arange(w) + 0.5) / w - 1) * t * self.width / self.height
        d = f[None, None] + xs[None, :, None] * r[None, None] + ys[:, None, None] * u[None, None]
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def project(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) pixel coordinates ``(col, row)`` of world points (N, 3) in front of the camera."""
        r, u, f = self.basis()
        p = np.asarray(points, float) - np.asarray(self.eye, float)
        z = p @ f
        t = np.tan(np.deg2rad(self.fov_y) / 2)
        x = (p @ r) / (z * t * self.width / self.height)
        y = (p @ u) / (z * t)
        return np.stack([(x + 1) * self.width / 2 - 0.5, (1 - y) * self.height / 2 - 0.5], axis=1)

    def to_dict(self) -> dict:
        d = asdict(self)
        return {k: (list(map(float, v)) if isinstance(v, tuple | list | np.ndarray) else v) for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict) -> Camera:
        return cls(tuple(d["eye"]), tuple(d["target"]), tuple(d.get("up", (0, 0, 1))), float(d.get("fov_y", 40.0)),
                   int(d.get("width", 256)), int(d.get("height", 256)))


def frame_points(points: np.ndarray, *, azimuth: float = 0.0, elevation: float = 5.0, fov_y: float = 40.0,
                 width: int = 256, height: int = 256, margin: float = 1.12) -> Camera:
    """A camera that frames ``points`` (N, 3).

    Args:
        azimuth: Rotation of the viewpoint about the vertical axis [deg]; 0 looks at the body's front (from -y),
            90 at its left side, 180 at its back.
        elevation: Viewpoint height angle above the horizontal [deg].
        margin: Extra room around the points (1 = tight).
    """
    p = np.asarray(points, float)
    if p.ndim != 2 or len(p) == 0:
        raise BodyError("cannot frame an empty point set")
    target = 0.5 * (p.min(0) + p.max(0))
    a, e = np.deg2rad(azimuth), np.deg2rad(elevation)
    d = np.array([np.sin(a) * np.cos(e), -np.cos(a) * np.cos(e), np.sin(e)])
    cam = Camera(tuple(target + d), tuple(target), (0.0, 0.0, 1.0), fov_y, width, height)
    r, u, f = cam.basis()
    q = p - target
    half_w, half_h = np.abs(q @ r).max(), np.abs(q @ u).max()
    depth = (q @ f).min()
    t = np.tan(np.deg2rad(fov_y) / 2)
    dist = margin * max(half_h / t, half_w / (t * width / height)) - depth
    return Camera(tuple(target - f * dist), tuple(target), (0.0, 0.0, 1.0), fov_y, width, height)


def frame_torso(body, vertices: np.ndarray | None = None, **kw) -> Camera:
    """Frame the torso and upper arms of a (posed) body: the view for T-shirts."""
    v = body.rest_vertices if vertices is None else vertices
    sel = body.part_mask("torso", "upperarm.L", "upperarm.R")
    if not sel.any() or not body.posable:
        z = v[:, 2]
        sel = (z > z.min() + 0.45 * np.ptp(z)) & (z < z.min() + 0.85 * np.ptp(z))
    return frame_points(v[sel], **kw)


def frame_legs(body, vertices: np.ndarray | None = None, **kw) -> Camera:
    """Frame the hips and legs of a (posed) body: the view for pants."""
    v = body.rest_vertices if vertices is None else vertices
    sel = body.part_mask("leg.L", "leg.R")
    if body.posable and sel.any():
        z_hip = v[body.part_mask("thigh.L", "thigh.R"), 2].max()
        sel = sel | (body.part_mask("torso") & (v[:, 2] > z_hip - 0.25) & (v[:, 2] < z_hip + 0.05))
    else:
        z = v[:, 2]
        sel = z < z.min() + 0.6 * np.ptp(z)
    return frame_points(v[sel], **kw)
