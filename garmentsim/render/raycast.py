"""The Warp ray caster: per-pixel correspondences (atlas UV, masks, shading) of a posed body wearing garments."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import warp as wp

from ..camera import Camera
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
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


class Scene:
    """A posed body and garments as Warp meshes (index 0 the body, then the garments) on one device.

    Args:
        body_vertices, body_faces: the posed body.
        garments: list of ``(vertices, faces, uv, panel)`` per garment (``panel`` (V,) int panel index per vertex).
    """

    def __init__(self, body_vertices, body_faces, garments, device="cpu"):
        self.device = wp.get_device(device)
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

    def _mesh(self, v, f):
        pts = wp.array(np.asarray(v, np.float32), dtype=wp.vec3, device=self.device)
        idx = wp.array(np.asarray(f, np.int32).ravel(), dtype=wp.int32, device=self.device)
        self._keep += [pts, idx]
        return wp.Mesh(points=pts, indices=idx)

    @classmethod
    def from_drapes(cls, drapes, device="cpu") -> Scene:
        d0 = drapes[0]
        return cls(d0.body_vertices, d0.body_faces, [(d.vertices, d.faces, d.uv, d.vertex_panel) for d in drapes],
                   device)


def _cast(scene: Scene, camera: Camera, ids: wp.array, ss: int, samples: np.ndarray | None = None,
          out: dict | None = None):
    """Cast the (listed) sub-pixel rays; ``out`` (arrays of a previous cast) is updated in place when given."""
    r, u, f = camera.basis()
    w, h = camera.width * ss, camera.height * ss
    n = w * h
    dev = scene.device
    if out is None:
        out = dict(obj=wp.zeros(n, dtype=wp.int32, device=dev), face=wp.zeros(n, dtype=wp.int32, device=dev),
                   bary=wp.zeros(n, dtype=wp.vec2, device=dev), depth=wp.zeros(n, dtype=wp.float32, device=dev),
                   normal=wp.zeros(n, dtype=wp.vec3, device=dev), pos=wp.zeros(n, dtype=wp.vec3, device=dev))
    idx = np.arange(n, dtype=np.int32) if samples is None else np.asarray(samples, np.int32)
    if len(idx) == 0:
        return out
    wp.launch(K.cast_primary, dim=len(idx),
              inputs=[wp.vec3(*camera.eye), wp.vec3(*r), wp.vec3(*u), wp.vec3(*f),
                      float(np.tan(np.deg2rad(camera.fov_y) / 2)), camera.width / camera.height, w, h, ids,
                      scene.vnormals, scene.voffset, 100.0, wp.array(idx, dtype=wp.int32, device=dev)],
              outputs=[out["obj"], out["face"], out["bary"], out["depth"], out["normal"], out["pos"]], device=dev)
    return out


def _shade(scene, hits, ids, lights: Lights, ao_rays: int, ao_radius: float, seed: int):
    dev = scene.device
    n = hits["obj"].shape[0]
    shade = wp.zeros(n, dtype=wp.vec3, device=dev)
    wp.launch(K.shade_samples, dim=n,
              inputs=[hits["obj"], hits["normal"], hits["pos"], ids,
                      wp.array(lights.directions.astype(np.float32), dtype=wp.vec3, device=dev),
                      wp.array(lights.colors.astype(np.float32), dtype=wp.vec3, device=dev),
                      wp.vec3(*np.asarray(lights.ambient, float)), int(ao_rays), float(ao_radius), int(seed)],
              outputs=[shade], device=dev)
    return shade


def _blocks(a: np.ndarray, h: int, w: int, ss: int) -> np.ndarray:
    """(h*ss*w*ss, ...) sub-sample array -> (h, w, ss*ss, ...)."""
    a = a.reshape(h, ss, w, ss, *a.shape[1:])
    a = np.moveaxis(a, 2, 1)
    return a.reshape(h, w, ss * ss, *a.shape[4:])


def render_correspondence(scene: Scene, camera: Camera, *, lights: Lights | None = None, supersample: int = 2,
                          ao_rays: int = 4, ao_radius: float = 0.05, seed: int = 0) -> Correspondence:
    """Ray cast one view: ``supersample x supersample`` rays per pixel, then resolve per pixel.

    The UV of a pixel comes from the garment panel seen by most of its sub-samples (averaged over those sub-samples
    only), so pixels straddling a seam never blend UVs of different panels.
    """
    lights = Lights.default() if lights is None else lights
    ss = max(int(supersample), 1)
    h, w = camera.height, camera.width
    hits = _cast(scene, camera, scene.ids, ss)
    shade_all = _shade(scene, hits, scene.ids, lights, ao_rays, ao_radius, seed).numpy()
    shade = shade_all
    obj = _blocks(hits["obj"].numpy(), h, w, ss)
    face = _blocks(hits["face"].numpy(), h, w, ss)
    bary = _blocks(hits["bary"].numpy(), h, w, ss)
    normal = _blocks(hits["normal"].numpy(), h, w, ss)
    depth = _blocks(hits["depth"].numpy(), h, w, ss)
    shade = _blocks(shade, h, w, ss)
    garment = obj >= 1
    cov = garment.mean(-1).astype(np.float32)
    body_cov = (obj == 0).mean(-1).astype(np.float32)
    # per sub-sample garment, panel and uv
    uv_s = np.full(obj.shape + (2,), np.nan, np.float32)
    panel_s = np.full(obj.shape, -1, np.int64)
    for g, (faces, uv, panel) in enumerate(scene.garments):
        sel = obj == g + 1
        if not sel.any():
            continue
        tri = faces[face[sel]]
        b = bary[sel]
        wts = np.stack([b[:, 0], b[:, 1], 1.0 - b[:, 0] - b[:, 1]], axis=1)  # Warp: p = u*v0 + v*v1 + w*v2
        uv_s[sel] = np.einsum("nk,nkc->nc", wts, uv[tri]).astype(np.float32)
        panel_s[sel] = panel[tri[:, 0]] + 1000 * g
    # majority panel per pixel (ties: the lowest sub-sample index)
    best = np.full((h, w), -1, np.int64)
    best_count = np.zeros((h, w), np.int64)
    for k in range(ss * ss):
        cand = panel_s[..., k]
        cnt = (panel_s == cand[..., None]).sum(-1)
        take = (cand >= 0) & (cnt > best_count)
        best[take], best_count[take] = cand[take], cnt[take]
    same = (panel_s == best[..., None]) & (best[..., None] >= 0)
    n_same = np.maximum(same.sum(-1), 1)
    uv_px = np.where(same[..., None], np.nan_to_num(uv_s), 0.0).sum(2) / n_same[..., None]
    uv_px[best < 0] = np.nan
    first = np.argmax(same, axis=-1)
    pick = np.take_along_axis
    face_px = np.where(best >= 0, pick(face, first[..., None], -1)[..., 0], -1).astype(np.int32)
    bary_px = pick(bary, first[..., None, None], 2)[:, :, 0].astype(np.float32)
    gid = np.where(best >= 0, best // 1000, -1).astype(np.int8)
    hit = obj >= 0
    n_hit = np.maximum(hit.sum(-1), 1)
    nrm = (normal * hit[..., None]).sum(2)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=-1, keepdims=True), 1e-9)
    dep = (depth * hit).sum(-1) / n_hit
    g_shade = (shade * garment[..., None]).sum(2) / np.maximum(garment.sum(-1), 1)[..., None]
    # body with the garment removed (what the garment covers), for compositing any texture
    # only the sub-samples that hit a garment need a second ray; elsewhere the first cast already saw the body
    obj_flat = hits["obj"].numpy()
    bhits = {k: wp.clone(v) for k, v in hits.items()}
    _cast(scene, camera, scene.body_ids, ss, np.flatnonzero(obj_flat >= 1), out=bhits)
    bshade = shade_all.copy()
    redo = np.flatnonzero(obj_flat >= 1)
    if len(redo):
        only = bhits["obj"].numpy()
        keep = np.full(len(only), -1, np.int32)
        keep[redo] = only[redo]  # shade just the re-cast samples
        sub = dict(bhits, obj=wp.array(keep, dtype=wp.int32, device=scene.device))
        bshade[redo] = _shade(scene, sub, scene.body_ids, lights, ao_rays, ao_radius, seed).numpy()[redo]
    bshade = _blocks(bshade, h, w, ss)
    bobj = _blocks(bhits["obj"].numpy(), h, w, ss) == 0
    b_cov = bobj.mean(-1).astype(np.float32)
    b_shade = (bshade * bobj[..., None]).sum(2) / np.maximum(bobj.sum(-1), 1)[..., None]
    return Correspondence(uv=uv_px.astype(np.float32), garment_id=gid, coverage=cov, body_coverage=body_cov,
                          face=face_px, bary=bary_px, normal=nrm.astype(np.float32), depth=dep.astype(np.float32),
                          shading=g_shade.astype(np.float32), body_shading=b_shade.astype(np.float32),
                          body_only_coverage=b_cov, camera=camera, lights=lights)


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
