"""Texture predictors that need no learning: UV projection + inpainting, the mean texture, the oracle projection.

Every predictor has ``predict(image, mask=None, pose=None, camera=None) -> (R, R, 3) uint8 atlas``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image

import patterns
from patterns.io_utils import atomic_write

from . import geometry as G
from .errors import UnwarpError

MAX_SIDE = 4096  # px: the working size; larger images are downscaled to it first (area filter)
LIMIT_SIDE = 16384  # px a side, and
LIMIT_PIXELS = 100_000_000  # pixels in all: larger images are refused, not downscaled


def check_image_size(width: int, height: int, what: str = "image") -> None:
    """Refuse an image over :data:`LIMIT_SIDE` pixels a side or :data:`LIMIT_PIXELS` in all (``what`` names it)."""
    if max(width, height) > LIMIT_SIDE or width * height > LIMIT_PIXELS:
        raise UnwarpError(f"{what} is {width}x{height} pixels ({width * height / 1e6:.0f} Mpx): more than deepiron "
                          f"takes ({LIMIT_SIDE} px a side, {LIMIT_PIXELS // 1_000_000} Mpx in all); downscale it first")


def working_size(width: int, height: int) -> tuple[int, int]:
    """``(width, height)`` of an image at the working size: at most :data:`MAX_SIDE` a side, the aspect kept."""
    k = MAX_SIDE / max(width, height)
    if k >= 1:
        return width, height
    return max(32, round(width * k)), max(32, round(height * k))


def to_working_size(a: np.ndarray) -> np.ndarray:
    """An (H, W) or (H, W, C) image (uint8, bool or float) downscaled to :func:`working_size` with an area filter
    (uint8 by PIL, without a float copy of the full image), or returned as it is when it is no larger."""
    h, w = a.shape[:2]
    size = working_size(w, h)
    if size == (w, h):
        return a
    if a.dtype == np.uint8:
        chans = [a] if a.ndim == 2 else [a[..., c] for c in range(a.shape[2])]
        out = [np.asarray(Image.fromarray(np.ascontiguousarray(c)).resize(size, Image.Resampling.BOX)) for c in chans]
        return out[0] if a.ndim == 2 else np.stack(out, -1)
    t = torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))
    t = t[None, None] if a.ndim == 2 else t.permute(2, 0, 1)[None]
    t = F.interpolate(t, size=size[::-1], mode="area")[0]
    out = (t[0] if a.ndim == 2 else t.permute(1, 2, 0)).numpy()
    return out >= 0.5 if a.dtype == bool else out


def fit_camera(camera, shape, working_shape):
    """``camera`` of an image of ``shape`` for its downscaled copy of ``working_shape`` (the same view, fewer
    pixels); a camera of another size, or None, is returned as it is (the predictors then refuse a mismatch)."""
    if camera is None or tuple(shape[:2]) == tuple(working_shape[:2]):
        return camera
    if (camera.height, camera.width) != tuple(shape[:2]):
        return camera
    return dataclasses.replace(camera, width=int(working_shape[1]), height=int(working_shape[0]))


def check_rgb(image, mask=None) -> tuple[np.ndarray, np.ndarray | None]:
    """A user image and optional mask -> ``(H, W, 3) float32 [0, 1], (H, W) bool or None``. RGBA: the alpha is the
    mask when none is given. Images over :data:`LIMIT_SIDE` a side or ``LIMIT_PIXELS`` are refused;
    those over ``MAX_SIDE`` are downscaled to it first (:func:`to_working_size`: the dense
    method's splat reads the image at this resolution)."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise UnwarpError(f"image must be (H, W, 3) RGB or (H, W, 4) RGBA, got shape {img.shape}")
    if min(img.shape[:2]) < 32:
        raise UnwarpError(f"image is {img.shape[1]}x{img.shape[0]} pixels; at least 32x32 is needed")
    check_image_size(img.shape[1], img.shape[0])
    m = None
    if mask is not None:
        m = np.asarray(mask)
        if m.ndim == 3:
            m = m[..., 0]
        if m.shape != img.shape[:2]:
            raise UnwarpError(f"mask is {m.shape[::-1]} but the image is {img.shape[1::-1]}")
        m = to_working_size(m)
        m = m > (127 if m.dtype == np.uint8 else 0.5)
        if m.sum() < 16:
            raise UnwarpError("garment mask is empty (fewer than 16 garment pixels)")
    img = to_working_size(img)
    f = img.astype(np.float32) / 255.0 if img.dtype == np.uint8 else img.astype(np.float32)
    if mask is None and img.shape[2] == 4:
        m = f[..., 3] >= 0.5
        if m.sum() < 16:
            m = None  # an opaque or empty alpha says nothing about the garment
    return np.clip(f[..., :3], 0, 1), m



def check_image(image, mask=None) -> tuple[np.ndarray, np.ndarray]:
    """Validate a user image and mask: ``(H, W, 3) float [0, 1], (H, W) bool``; as :func:`check_rgb`, but a mask (or
    an RGBA image whose alpha marks the garment) is required.

    Images over :data:`LIMIT_SIDE` a side or :data:`LIMIT_PIXELS` are refused; those over :data:`MAX_SIDE` are
    downscaled to it first (:func:`to_working_size`; a camera of the full image: :func:`fit_camera`).
    """
    f, m = check_rgb(image, mask)
    if m is None:  # no mask given: an RGB image, or an RGBA one whose alpha marks (almost) nothing
        if np.asarray(image).shape[2] != 4:
            raise UnwarpError("no garment mask: give a mask, or an RGBA image whose alpha marks the garment")
        raise UnwarpError("garment mask is empty (fewer than 16 garment pixels)")
    return f, m


MIN_COS = 0.3  # texels seen at more than ~72 degrees from their normal are not copied (grazing views smear)


def headlight(camera):
    """The projection's guess at unknown lights: one light from the camera's side, above it, and ambient light,
    with the mean intensities of the photos' light rigs (:meth:`garmentsim.render.Lights.random`)."""
    from garmentsim.render import Lights

    r, u, f = camera.basis()
    d = -f + 0.5 * u
    return Lights(np.array([d / np.linalg.norm(d)]), np.array([[0.77, 0.77, 0.77]]), np.full(3, 0.275))


def to_uint8(x: np.ndarray) -> np.ndarray:
    return (np.clip(x, 0, 1) * 255 + 0.5).astype(np.uint8)


def project_to_atlas(image: np.ndarray, visible: np.ndarray, px: np.ndarray, shading: np.ndarray,
                     regions: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Copy the image into the atlas and fill the rest.

    Args:
        image: (H, W, 3) float image. visible: (R, R) texels seen. px: (R, R, 2) their image coordinates.
        shading: (H, W, 3) RGB shading the image is divided by.
        regions: (R, R) panel index per texel (-1 outside), the fill's regions.
        mask: (H, W) garment mask of the image; texels landing within 2 pixels of its border are not copied (their
            bilinear samples would mix in the background).

    Returns:
        (R, R, 3) float atlas: ``image / shading`` at visible texels, a harmonic fill per panel elsewhere.
    """
    col, visible = projected_colors(image, visible, px, shading, mask)
    return np.clip(G.harmonic_fill(col, visible & (regions >= 0), regions), 0, 1)


def projected_colors(image: np.ndarray, visible: np.ndarray, px: np.ndarray, shading: np.ndarray,
                     mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(colors (R, R, 3), visible (R, R))``: ``image / shading`` sampled at every texel's image position, and the
    texels that are seen and land at least two pixels inside the garment mask (see :func:`project_to_atlas`)."""
    from scipy.ndimage import binary_erosion

    inner = binary_erosion(mask, iterations=2)
    r = np.clip(np.round(np.nan_to_num(px[..., 1])).astype(int), 0, mask.shape[0] - 1)
    c = np.clip(np.round(np.nan_to_num(px[..., 0])).astype(int), 0, mask.shape[1] - 1)
    visible = visible & inner[r, c]
    col = G.sample_image(image, px) / np.maximum(G.sample_image(shading, px), 0.05)
    col = np.where(visible[..., None], np.clip(col, 0, 1), 0.0)
    return col.astype(np.float32), visible


class MeanTexture:
    """The floor: the image's mean garment color on every texel."""

    name = "mean"

    def __init__(self, garment: str = "tshirt", res: int = 256):
        self.garment, self.res = garment, res
        self.atlas = patterns.Atlas(patterns.load(garment))
        self._mask = self.atlas.mask(res)

    def predict(self, image, mask=None, pose=None, camera=None) -> np.ndarray:
        img, m = check_image(image, mask)
        out = np.full((self.res, self.res, 3), 0.5, np.float32)
        out[self._mask] = img[m].mean(0)
        return to_uint8(out)


def view_of_drape(drape, camera, res: int, atlas_side: float, *, device: str = "cpu") -> dict:
    """What a projection needs of a drape seen from ``camera``, rendered with the :func:`headlight`.

    Args:
        drape: A :class:`garmentsim.Drape`. camera: The view. res: Atlas resolution R of the texel arrays.
        atlas_side: Atlas side [m] (``patterns.Atlas.side``).

    Returns:
        ``{"visible": (R, R) bool, "px": (R, R, 2) float32 (col, row) image position of every texel, "shading":
        (H, W, 3) float32, "coverage": (H, W) float32}``.
    """
    from garmentsim.render import Scene, render_correspondence

    corr = render_correspondence(Scene.from_drapes([drape], device), camera, supersample=2, ao_rays=4,
                                 lights=headlight(camera))
    face, bary = G.texel_surface(drape.uv, drape.faces, res)
    pts = G.texel_points(drape.vertices, drape.faces, face, bary)
    vis, px = G.texel_visibility(pts, G.texel_uv_grid(res), camera, corr.uv, corr.coverage, atlas_side,
                                 normals=G.texel_normals(drape.vertices, drape.faces, face), min_cos=MIN_COS)
    return dict(visible=vis, px=px.astype(np.float32), shading=corr.shading.astype(np.float32),
                coverage=corr.coverage.astype(np.float32))


class ProjectionBaseline:
    """UV projection + inpainting (Pix2Surf-like), using the pipeline's own drape of the known pose.

    Simulates the garment in the given pose with the pipeline's defaults, renders its correspondence from the given
    camera (the lights are unknown: a light from the camera's side, :func:`headlight`), copies every garment pixel
    of the image (divided by the simulated shading) onto the atlas texel it shows (not at grazing angles), and fills
    the texels it cannot see by a harmonic fill per sewing-pattern panel.

    Args:
        garment: Garment name. res: Atlas resolution of the prediction.
        resolution: Mesh edge of the method's own drape [m] (the pipeline default).
        device: Warp device for the simulation. cache_dir: Where own drapes are kept between runs (keyed by garment,
            pose and camera; the reference drape is never among its inputs).
    """

    name = "projection"

    def __init__(self, garment: str = "tshirt", res: int = 256, *, resolution: float | None = None,
                 device: str = "cpu", cache_dir: str | None = None):
        from garmentsim.cloth.drape import DEFAULT_RESOLUTION

        self.garment, self.res, self.device = garment, res, device
        self.resolution = DEFAULT_RESOLUTION if resolution is None else resolution
        self.atlas = patterns.Atlas(patterns.load(garment))
        self.regions = self.atlas.panel_id_image(res)
        self.cache_dir = Path(cache_dir) if cache_dir else None
        self._mem: dict[str, dict] = {}
        self._body = None

    def _key(self, pose, camera) -> str:
        s = json.dumps([self.garment, self.res, self.resolution, pose.to_dict(), camera.to_dict(), "headlight",
                        MIN_COS], sort_keys=True)
        return hashlib.sha256(s.encode()).hexdigest()[:20]

    def own_view(self, pose, camera) -> dict:
        """The method's own drape of ``pose`` (a :class:`garmentsim.Pose`, name, dict or JSON file) seen from
        ``camera``: texel visibility, image coordinates, shading."""
        from garmentsim.body.pose import as_pose

        pose = as_pose(pose)
        key = self._key(pose, camera)
        if key in self._mem:
            return self._mem[key]
        f = self.cache_dir / f"{key}.npz" if self.cache_dir else None
        if f is not None and f.is_file():
            with np.load(f) as z:
                view = {k: z[k] for k in z.files}
        else:
            from garmentsim import Body, simulate

            if self._body is None:
                self._body = Body.default()
            drape = simulate(self.garment, self._body, pose, resolution=self.resolution, device=self.device,
                             reuse_dress=True)  # one dress for every pose it drapes
            view = view_of_drape(drape, camera, self.res, self.atlas.side, device=self.device)
            if f is not None:

                atomic_write(f, lambda tmp: np.savez_compressed(tmp, **view))
        self._mem[key] = view
        return view

    def predict(self, image, mask=None, pose=None, camera=None) -> np.ndarray:
        if pose is None:
            raise UnwarpError("the projection baseline needs the pose of the image")
        img, m = check_image(image, mask)
        camera = fit_camera(camera, np.shape(image), img.shape) or default_camera_for(self.garment, pose, img.shape)
        if (camera.height, camera.width) != img.shape[:2]:
            raise UnwarpError(f"camera is {camera.width}x{camera.height} but the image is "
                              f"{img.shape[1]}x{img.shape[0]}")
        v = self.own_view(pose, camera)
        px = v["px"].astype(np.float64)
        return to_uint8(project_to_atlas(img, v["visible"], px, v["shading"], self.regions, m))


def default_camera_for(garment: str, pose, shape) -> object:
    """The camera :func:`garmentsim.render.photo` frames ``garment`` in ``pose`` with, for an image of ``shape``
    (square images only: another framing needs its camera given)."""
    from garmentsim import Body
    from garmentsim.body.pose import as_pose
    from garmentsim.render import default_camera

    if shape[0] != shape[1]:
        raise UnwarpError(f"image is {shape[1]}x{shape[0]}: without a camera only square images (framed as "
                          "garmentsim.render.photo frames them) can be projected")
    body = Body.default()
    return default_camera(garment, body.pose(as_pose(pose).clamped()), body=body, res=shape[1])


class OracleProjection:
    """An upper bound for visible texels, never a competitor: projection through the reference drape's true
    correspondence (the true folds, camera and shading). Built by the evaluator for one test case."""

    name = "oracle"

    def __init__(self, reference, atlas, res: int = 256):
        self.res = res
        self.regions = atlas.panel_id_image(res)
        face, bary = G.texel_surface(reference.uv, reference.faces, res)
        pts = G.texel_points(reference.vertices, reference.faces, face, bary)
        self.visible, self.px = G.texel_visibility(
            pts, G.texel_uv_grid(res), reference.camera, reference.corr.uv, reference.corr.coverage, atlas.side,
            normals=G.texel_normals(reference.vertices, reference.faces, face), min_cos=MIN_COS)
        self.shading = reference.corr.shading

    def predict(self, image, mask=None, pose=None, camera=None) -> np.ndarray:
        img, m = check_image(image, mask)
        return to_uint8(project_to_atlas(img, self.visible, self.px, self.shading, self.regions, m))
