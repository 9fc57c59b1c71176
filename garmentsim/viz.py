"""pyvista previews: offscreen PNGs (or an interactive window) of bodies and garments."""

from __future__ import annotations

import os

import numpy as np

VIEWS = {  # camera direction from the target, z-up, body facing -y
    "front": np.array([0.0, -1.0, 0.05]),
    "back": np.array([0.0, 1.0, 0.05]),
    "side": np.array([1.0, 0.0, 0.05]),
    "three-quarter": np.array([0.7, -0.75, 0.15]),
}
BODY_COLOR = "#d9b38c"


def polydata(vertices: np.ndarray, faces: np.ndarray):
    import pyvista as pv

    f = np.hstack([np.full((len(faces), 1), 3, np.int64), np.asarray(faces, np.int64)]).ravel()
    return pv.PolyData(np.asarray(vertices, np.float64), f)


def _quiet_vtk():
    import vtk

    vtk.vtkObject.GlobalWarningDisplayOff()  # offscreen rendering warns about the missing X server


def render_views(layers: list[dict], *, views=("front", "side"), size=(420, 640), target=None, distance=None,
                 titles: list[str] | None = None) -> np.ndarray:
    """Render mesh layers offscreen from several views; returns one (H, W*len(views), 3) uint8 image.

    Args:
        layers: dicts with ``vertices``, ``faces`` and optional pyvista ``add_mesh`` keywords (``color``,
            ``scalars``, ``texture``, ``opacity`` ...). Extra key ``uv`` attaches texture coordinates; a layer with
            ``segments`` (N, 2, 3) instead draws line segments.
        views: names from :data:`VIEWS` or (3,) direction vectors.
        target: Look-at point (default: center of all layers' bounds).
        distance: Camera distance [m] (default: fits the bounds).
    """
    import pyvista as pv

    _quiet_vtk()
    allv = np.concatenate([np.asarray(layer["vertices"] if "vertices" in layer else layer["segments"]).reshape(-1, 3)
                           for layer in layers])
    lo, hi = allv.min(0), allv.max(0)
    target = (lo + hi) / 2 if target is None else np.asarray(target, float)
    distance = 2.2 * float(np.max(hi - lo)) + 0.3 if distance is None else distance
    imgs = []
    for k, view in enumerate(views):
        d = VIEWS[view] if isinstance(view, str) else np.asarray(view, float)
        d = d / np.linalg.norm(d)
        pl = pv.Plotter(off_screen=True, window_size=size)
        pl.set_background("white")
        for layer in layers:
            kw = {k2: v for k2, v in layer.items() if k2 not in ("vertices", "faces", "uv", "segments")}
            if "segments" in layer:  # (N, 2, 3) line segments
                pl.add_mesh(pv.line_segments_from_points(np.asarray(layer["segments"], float).reshape(-1, 3)), **kw)
                continue
            mesh = polydata(layer["vertices"], layer["faces"])
            if "uv" in layer:
                mesh.active_texture_coordinates = np.asarray(layer["uv"], np.float64)
            if "scalars" in kw and not isinstance(kw["scalars"], str):
                mesh["scalars"] = np.asarray(kw.pop("scalars"))
                kw["scalars"] = "scalars"
                kw.setdefault("show_scalar_bar", False)
            kw.setdefault("smooth_shading", True)
            pl.add_mesh(mesh, **kw)
        pl.camera_position = [tuple(target + distance * d), tuple(target), (0.0, 0.0, 1.0)]
        pl.camera.view_angle = 30.0
        if titles:
            pl.add_text(titles[k] if k < len(titles) else "", font_size=10, color="black")
        imgs.append(pl.screenshot(return_img=True))
        pl.close()
    return np.concatenate(imgs, axis=1)


def save_image(img: np.ndarray, path: str | os.PathLike, *, force: bool = True):
    from PIL import Image

    from patterns.io_utils import atomic_write, check_output

    path = check_output(path, force)
    atomic_write(path, lambda tmp: Image.fromarray(img).save(tmp, format="PNG"))
    return path


def grid(images: list[np.ndarray], cols: int, labels: list[str] | None = None) -> np.ndarray:
    """Tile equally sized images into a grid, with an optional label drawn on each."""
    from PIL import Image, ImageDraw

    h, w = images[0].shape[:2]
    rows = (len(images) + cols - 1) // cols
    out = np.full((rows * h, cols * w, 3), 255, np.uint8)
    for i, im in enumerate(images):
        r, c = divmod(i, cols)
        tile = Image.fromarray(im[..., :3])
        if labels:
            ImageDraw.Draw(tile).text((8, 8), labels[i], fill=(0, 0, 0))
        out[r * h:(r + 1) * h, c * w:(c + 1) * w] = np.asarray(tile)
    return out


def with_column_titles(image: np.ndarray, titles: list[str], height: int = 18) -> np.ndarray:
    """``image`` (H, W, 3) uint8 with a white band of ``height`` pixels on top naming its equally wide columns."""
    from PIL import Image, ImageDraw

    band = Image.new("RGB", (image.shape[1], height), "white")
    d = ImageDraw.Draw(band)
    w = image.shape[1] // len(titles)
    for k, t in enumerate(titles):
        d.text((k * w + 4, 3), t, fill="black")
    return np.concatenate([np.asarray(band), image[..., :3]], 0)
