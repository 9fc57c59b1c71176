"""Textured mesh files: OBJ + MTL + PNG, or a single GLB, written atomically via trimesh."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .io_utils import atomic_write, check_output


def write_textured_mesh(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, texture: np.ndarray,
                        path: str | os.PathLike, *, force: bool = False) -> list[Path]:
    """Write a UV-textured triangle mesh.

    Args:
        vertices: (V, 3) positions [m]. faces: (F, 3). uv: (V, 2) texture coordinates (v up).
        texture: (H, W, 3) uint8 image.
        path: ``.obj`` (then ``<stem>.mtl`` and ``<stem>.png`` go beside it) or ``.glb`` (texture embedded).
        force: Overwrite existing files.

    Returns:
        The written paths.
    """
    import trimesh
    from PIL import Image

    path = Path(path)
    img = Image.fromarray(np.asarray(texture, np.uint8))
    tm = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False,
                         visual=trimesh.visual.TextureVisuals(uv=np.asarray(uv, np.float64),
                                                              material=trimesh.visual.material.SimpleMaterial(
                                                                  image=img)))
    if path.suffix.lower() == ".glb":
        out = check_output(path, force)
        atomic_write(out, lambda tmp: tm.export(tmp, file_type="glb"))
        return [out]
    outs = [check_output(path.with_suffix(s), force) for s in (".obj", ".mtl", ".png")]
    obj, files = trimesh.exchange.obj.export_obj(tm, include_texture=True, return_texture=True,
                                                 mtl_name=outs[1].name)
    png_name = next(k for k in files if k.endswith(".png"))
    mtl = files[outs[1].name].decode().replace(png_name, outs[2].name)
    atomic_write(outs[2], lambda tmp: img.save(tmp, format="PNG"))
    for out, text in ((outs[1], mtl), (outs[0], obj)):
        atomic_write(out, lambda tmp, text=text: Path(tmp).write_text(text))
    return outs
