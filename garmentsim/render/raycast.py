"""The Warp ray caster: per-pixel correspondences (atlas UV, masks, shading) of a posed body wearing garments."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import warp as wp

from ..camera import Camera
from ..kernel_cache import ensure_loaded
from . import kernels as K


@dataclass
class Lights:
    """Directional lights plus ambient light.

    Attributes:
        directions: (L, 3) unit vectors towards the lights (world, z-up).
        colors: (L, 3) RGB intensities.
        ambient: (3,) RGB ambient intensity (scaled by ambient occlusion).
    """

    directions: np.ndarray
    colors: np.ndarray
    ambient: np.ndarray = field(default_factory=lambda: np.array([0.35, 0.35, 0.35]))

    @classmethod
    def default(cls) -> Lights:
        d = np.array([[-0.4, -0.8, 0.6], [0.7, -0.3, 0.4]])
        return cls(d / np.linalg.norm(d, axis=1, keepdims=True), np.array([[0.62, 0.6, 0.57], [0.2, 0.22, 0.25]]),
                   np.array([0.3, 0.3, 0.3]))

    @classmethod
    def random(cls, rng: np.random.Generator, camera: Camera | None = None) -> Lights:
        """1-3 seeded lights from the camera's side of the body, slightly tinted."""
        n = int(rng.integers(1, 4))
        fwd = np.array([0.0, -1.0, 0.0]) if camera is None else -camera.basis()[2]
        dirs, cols = [], []
        for k in range(n):
            d = fwd + rng.normal(scale=0.7, size=3)
            d[2] = abs(d[2]) + 0.2
            dirs.append(d / np.linalg.norm(d))
            cols.append(rng.uniform(0.8, 1.0, size=3) * (0.6 if k == 0 else 0.25))
        return cls(np.array(dirs), np.array(cols), np.full(3, rng.uniform(0.2, 0.35)))

    def to_dict(self) -> dict:
        return {"directions": self.directions.tolist(), "colors": self.colors.tolist(),
                "ambient": np.asarray(self.ambient).tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> Lights:
        return cls(np.asarray(d["directions"], float), np.asarray(d["colors"], float), np.asarray(d["ambient"], float))


@dataclass
class Correspondence:
    """Per-pixel correspondences of one view (H x W). Row 0 is the top of the image.

    Attributes:
        uv: (H, W, 2) float32 atlas UV of the garment seen at each pixel (NaN where there is none).
        garment_id: (H, W) int8 garment index (-1: none).
        coverage: (H, W) float32 fraction of the pixel's sub-samples that hit a garment.
        body_coverage: (H, W) float32 fraction that hit the body.
        face: (H, W) int32 garment triangle at the pixel (-1: none). bary: (H, W, 2) float32 its barycentrics.
        normal: (H, W, 3) float32 mean unit normal facing the camera. depth: (H, W) float32 camera-axis depth [m]
            (0 on the background).
        shading: (H, W, 3) float32 RGB shading factor of the garment (Lambert + ambient * occlusion).
        body_shading: (H, W, 3) float32 shading of the body with the garment removed (for compositing).
        body_only_coverage: (H, W) float32 body coverage with the garment removed.
        camera, lights: How it was rendered.
    """

    uv: np.ndarray
    garment_id: np.ndarray
    coverage: np.ndarray
    body_coverage: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    normal: np.ndarray
    depth: np.ndarray
    shading: np.ndarray
    body_shading: np.ndarray
    body_only_coverage: np.ndarray
    camera: Camera
    lights: Lights

    @property
    def garment_mask(self) -> np.ndarray:
        return self.coverage >= 0.5

    @property
    def body_mask(self) -> np.ndarray:
        return (self.body_coverage >= 0.5) & ~self.garment_mask


def vertex_normals(vertices, faces) -> np.ndarray:
    """(V, 3) area-weighted unit vertex normals."""
    v, f = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    # each face's normal added to its corners in face order, corner 0 first (the order of an np.add.at per corner,
    # so the same sums), by bincount: several times faster than np.add.at
    idx = f.T.ravel()
    n = np.stack([np.bincount(idx, weights=np.tile(fn[:, c], 3), minlength=len(v)) for c in range(3)], axis=1)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


class Scene:
    """A posed body and garments as Warp meshes (index 0 the body, then the garments) on one device.

    Args:
        body_vertices, body_faces: the posed body.
        garments: list of ``(vertices, faces, uv, panel)`` per garment (``panel`` (V,) int panel index per vertex).
    """

    def __init__(self, body_vertices, body_faces, garments, device="cpu"):
        self.device = wp.get_device(device)
        ensure_loaded(K, self.device)  # says so first when the render kernels compile
        self._keep = []
        self.meshes = [self._mesh(body_vertices, body_faces)]
        self.garments = []
        for v, f, uv, panel in garments:
            self.meshes.append(self._mesh(v, f))
            self.garments.append((np.asarray(f, np.int64), np.asarray(uv, np.float64), np.asarray(panel)))
        self.ids = wp.array([m.id for m in self.meshes], dtype=wp.uint64, device=self.device)
        self.body_ids = wp.array([self.meshes[0].id], dtype=wp.uint64, device=self.device)
        normals = [vertex_normals(body_vertices, body_faces)] + [vertex_normals(v, f) for v, f, _, _ in garments]
        self.vnormals = wp.array(np.concatenate(normals).astype(np.float32), dtype=wp.vec3, device=self.device)
        self.voffset = wp.array(np.cumsum([0] + [len(n) for n in normals[:-1]]).astype(np.int32), dtype=wp.int32,
                                device=self.device)
        # the garments' triangles, UVs and panels for the resolve kernel, concatenated (indices offset per garment)
        faces = [f for f, _, _ in self.garments]
        uvs = [uv for _, uv, _ in self.garments]
        v_off = np.cumsum([0] + [len(uv) for uv in uvs])
        dev = self.device
        self.g_face_offset = wp.array(np.cumsum([0] + [len(f) for f in faces])[:-1].astype(np.int32), dtype=wp.int32,
                                      device=dev)
        self.g_tri = wp.array(np.concatenate([f + v_off[g] for g, f in enumerate(faces)] + [np.zeros((0, 3))])
                              .astype(np.int32), dtype=wp.int32, device=dev)
        self.g_uv = wp.array(np.concatenate(uvs + [np.zeros((0, 2))]), dtype=wp.vec2d, device=dev)
        self.g_panel = wp.array(np.concatenate([np.asarray(p) for _, _, p in self.garments] + [np.zeros(0)])
                                .astype(np.int32), dtype=wp.int32, device=dev)

    def _mesh(self, v, f):
        pts = wp.array(np.asarray(v, np.float32), dtype=wp.vec3, device=self.device)
        idx = wp.array(np.asarray(f, np.int32).ravel(), dtype=wp.int32, device=self.device)
        self._keep += [pts, idx]
        # on CUDA the tree is built on the device (the default builds it on the host: ~10 ms for the body, per scene);
        # the closest hit along a ray does not depend on the tree
        return wp.Mesh(points=pts, indices=idx, bvh_constructor="lbvh" if self.device.is_cuda else None)

    @classmethod
    def from_drapes(cls, drapes, device="cpu") -> Scene:
        d0 = drapes[0]
        return cls(d0.body_vertices, d0.body_faces, [(d.vertices, d.faces, d.uv, d.vertex_panel) for d in drapes],
                   device)


def _cast(scene: Scene, camera: Camera, ids: wp.array, ss: int, only_over: wp.array | None = None,
          out: dict | None = None):
    """Cast one ray per sub-pixel; with ``only_over`` (a previous cast's mesh indices) only where that cast saw a
    garment, updating ``out`` (a copy of that cast's arrays) in place."""
    r, u, f = camera.basis()
    w, h = camera.width * ss, camera.height * ss
    n = w * h
    dev = scene.device
    if out is None:
        out = dict(obj=wp.zeros(n, dtype=wp.int32, device=dev), face=wp.zeros(n, dtype=wp.int32, device=dev),
                   bary=wp.zeros(n, dtype=wp.vec2, device=dev), depth=wp.zeros(n, dtype=wp.float32, device=dev),
                   normal=wp.zeros(n, dtype=wp.vec3, device=dev), pos=wp.zeros(n, dtype=wp.vec3, device=dev))
    wp.launch(K.cast_primary, dim=n,
              inputs=[wp.vec3(*camera.eye), wp.vec3(*r), wp.vec3(*u), wp.vec3(*f),
                      float(np.tan(np.deg2rad(camera.fov_y) / 2)), camera.width / camera.height, w, h, ids,
                      scene.vnormals, scene.voffset, 100.0,
                      wp.empty(0, dtype=wp.int32, device=dev) if only_over is None else only_over],
              outputs=[out["obj"], out["face"], out["bary"], out["depth"], out["normal"], out["pos"]], device=dev)
    return out


def _shade(scene, hits, ids, lights: Lights, ao_rays: int, ao_radius: float, seed: int,
           only_over: wp.array | None = None, out: wp.array | None = None):
    dev = scene.device
    n = hits["obj"].shape[0]
    shade = wp.zeros(n, dtype=wp.vec3, device=dev) if out is None else out
    wp.launch(K.shade_samples, dim=n,
              inputs=[hits["obj"], hits["normal"], hits["pos"], ids,
                      wp.array(lights.directions.astype(np.float32), dtype=wp.vec3, device=dev),
                      wp.array(lights.colors.astype(np.float32), dtype=wp.vec3, device=dev),
                      wp.vec3(*np.asarray(lights.ambient, float)), int(ao_rays), float(ao_radius), int(seed),
                      wp.empty(0, dtype=wp.int32, device=dev) if only_over is None else only_over],
              outputs=[shade], device=dev)
    return shade


#: the fields of a :class:`Correspondence` that :func:`render_correspondence_device` returns, with their dtypes
DEVICE_FIELDS = {"uv": wp.vec2, "garment_id": wp.int32, "coverage": wp.float32, "body_coverage": wp.float32,
                 "face": wp.int32, "bary": wp.vec2, "normal": wp.vec3, "depth": wp.float32, "shading": wp.vec3,
                 "body_shading": wp.vec3, "body_only_coverage": wp.float32}


def render_correspondence_device(scene: Scene, camera: Camera, *, lights: Lights | None = None,
                                 supersample: int = 2, ao_rays: int = 4, ao_radius: float = 0.05,
                                 seed: int = 0) -> dict[str, wp.array]:
    """:func:`render_correspondence` without leaving the device: ``(H * W,)`` Warp arrays on the scene's device,
    one per :data:`DEVICE_FIELDS` entry (row-major, row 0 at the top; ``garment_id`` int32), for consumers on the
    same device (``wp.to_torch`` shares the memory)."""
    lights = Lights.default() if lights is None else lights
    ss = max(int(supersample), 1)
    h, w = camera.height, camera.width
    dev = scene.device
    hits = _cast(scene, camera, scene.ids, ss)
    shade = _shade(scene, hits, scene.ids, lights, ao_rays, ao_radius, seed)
    # the body with the garment removed (what the garment covers, for compositing any texture): only the sub-samples
    # that hit a garment need a second ray; elsewhere the first cast already saw the body
    behind = {k: wp.clone(v) for k, v in hits.items()}
    _cast(scene, camera, scene.body_ids, ss, only_over=hits["obj"], out=behind)
    body_shade = _shade(scene, behind, scene.body_ids, lights, ao_rays, ao_radius, seed, only_over=hits["obj"],
                        out=wp.clone(shade))
    out = {k: wp.empty(h * w, dtype=t, device=dev) for k, t in DEVICE_FIELDS.items()}
    wp.launch(K.resolve_pixels, dim=h * w,
              inputs=[w, ss, hits["obj"], hits["face"], hits["bary"], hits["normal"], hits["depth"], shade,
                      behind["obj"], body_shade, scene.g_face_offset, scene.g_tri, scene.g_uv, scene.g_panel],
              outputs=[out[k] for k in DEVICE_FIELDS], device=dev)
    return out


def render_correspondence(scene: Scene, camera: Camera, *, lights: Lights | None = None, supersample: int = 2,
                          ao_rays: int = 4, ao_radius: float = 0.05, seed: int = 0) -> Correspondence:
    """Ray cast one view: ``supersample x supersample`` rays per pixel, then resolve per pixel, all on the scene's
    device (:func:`render_correspondence_device`); the result is copied to the host once.

    The UV of a pixel comes from the garment panel seen by most of its sub-samples (averaged over those sub-samples
    only), so pixels straddling a seam never blend UVs of different panels.
    """
    lights = Lights.default() if lights is None else lights
    h, w = camera.height, camera.width
    arrays = render_correspondence_device(scene, camera, lights=lights, supersample=supersample, ao_rays=ao_rays,
                                          ao_radius=ao_radius, seed=seed)
    img = {}
    for k, a in arrays.items():  # one copy to the host per field
        x = a.numpy()
        img[k] = x.reshape((h, w) + x.shape[1:])
    img["garment_id"] = img["garment_id"].astype(np.int8)
    return Correspondence(**img, camera=camera, lights=lights)


def sample_texture(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup of an (R, R, C) atlas image at UVs (..., 2) (v up; NaN -> 0); returns (..., C) float32."""
    img = np.asarray(image, np.float32)
    if img.max() > 1.0:
        img = img / 255.0
    hgt, wid = img.shape[:2]
    u = np.nan_to_num(uv[..., 0]) * wid - 0.5
    v = (1.0 - np.nan_to_num(uv[..., 1])) * hgt - 0.5
    x0 = np.clip(np.floor(u).astype(int), 0, wid - 1)
    y0 = np.clip(np.floor(v).astype(int), 0, hgt - 1)
    x1, y1 = np.clip(x0 + 1, 0, wid - 1), np.clip(y0 + 1, 0, hgt - 1)
    fx, fy = np.clip(u - x0, 0, 1)[..., None], np.clip(v - y0, 0, 1)[..., None]
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bot = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    out = top * (1 - fy) + bot * fy
    return np.where(np.isnan(uv[..., :1]), 0.0, out).astype(np.float32)


def render_textured(corr: Correspondence, atlas_image: np.ndarray, body_color=(0.85, 0.7, 0.55),
                    background=(1.0, 1.0, 1.0)) -> np.ndarray:
    """Paste an atlas texture onto a correspondence: (H, W, 3) uint8 RGB.

    Args:
        corr: The correspondence of a view.
        atlas_image: (R, R, 3) texture in atlas layout (uint8 or float in [0, 1]).
        body_color: RGB of the body, or an (H, W, 3) image painted where the body is.
        background: RGB, or an (H, W, 3) background image.
    """
    tex = sample_texture(atlas_image, corr.uv)[..., :3]
    garment = tex * corr.shading
    bc = np.broadcast_to(np.asarray(body_color, np.float32), corr.shading.shape)
    bg = np.broadcast_to(np.asarray(background, np.float32), corr.shading.shape)
    if bg.max() > 1.0:
        bg = bg / 255.0
    body = bc * corr.body_shading
    behind = corr.body_only_coverage[..., None] * body + (1 - corr.body_only_coverage[..., None]) * bg
    a = corr.coverage[..., None]
    img = a * garment + (1 - a) * behind
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
