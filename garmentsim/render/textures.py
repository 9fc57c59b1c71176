"""Atlas textures at true physical scale: checks, stripes and a photo print (for tests, docs and training pairs)."""

from __future__ import annotations

import numpy as np


def _atlas_xy(atlas, res: int) -> np.ndarray:
    """(R, R, 2) atlas coordinates in meters of pixel centers (x right, y up)."""
    c = (np.arange(res) + 0.5) / res
    return np.stack(np.meshgrid(c, c[::-1]), axis=-1) * atlas.side


def checkerboard(atlas, res: int = 512, *, square: float = 0.04, colors=((235, 235, 235), (40, 40, 40))) -> np.ndarray:
    """(R, R, 3) uint8 checks of ``square`` meters on every panel, outside the panels mid grey."""
    xy = _atlas_xy(atlas, res)
    k = (np.floor(xy[..., 0] / square) + np.floor(xy[..., 1] / square)).astype(int) % 2
    img = np.where(k[..., None] == 0, np.array(colors[0], np.uint8), np.array(colors[1], np.uint8))
    img[~atlas.mask(res)] = 128
    return img.astype(np.uint8)


def stripes(atlas, res: int = 512, *, width: float = 0.025, angle_deg: float = 0.0,
            colors=((200, 30, 40), (245, 240, 230))) -> np.ndarray:
    """(R, R, 3) uint8 stripes ``width`` meters wide; angle 0 gives horizontal stripes on every panel."""
    xy = _atlas_xy(atlas, res)
    a = np.deg2rad(angle_deg)
    t = -xy[..., 0] * np.sin(a) + xy[..., 1] * np.cos(a)
    k = np.floor(t / width).astype(int) % 2
    img = np.where(k[..., None] == 0, np.array(colors[0], np.uint8), np.array(colors[1], np.uint8))
    img[~atlas.mask(res)] = 128
    return img.astype(np.uint8)


def photo_print(atlas, res: int = 512, *, image: np.ndarray | None = None, tile: float = 0.3) -> np.ndarray:
    """(R, R, 3) uint8 all-over print of a photo tiled every ``tile`` meters (default photo: matplotlib's sample
    portrait, which ships with matplotlib)."""
    if image is None:
        import matplotlib.cbook
        from PIL import Image

        with matplotlib.cbook.get_sample_data("grace_hopper.jpg") as fh:
            image = np.asarray(Image.open(fh).convert("RGB"))
    img = np.asarray(image)
    h, w = img.shape[:2]
    xy = _atlas_xy(atlas, res)
    u = np.mod(xy[..., 0] / tile, 1.0)
    v = np.mod(xy[..., 1] / (tile * h / w), 1.0)
    out = img[((1 - v) * (h - 1)).astype(int), (u * (w - 1)).astype(int)].copy()
    out[~atlas.mask(res)] = 128
    return out.astype(np.uint8)
