"""Export a drape as textured OBJ+MTL+PNG or GLB (Blender and MeshLab open them textured)."""

from __future__ import annotations

import os

import numpy as np


def export(drape, path: str | os.PathLike, *, texture: np.ndarray | str | None = None, with_body: bool = False,
           force: bool = False):
    """Write the draped garment with its atlas UVs and texture.

    Args:
        drape: A :class:`garmentsim.cloth.Drape`.
        path: ``.obj`` (MTL and PNG beside it) or ``.glb``.
        texture: (R, R, 3) uint8 atlas image, a PNG path, or None for a checkerboard.
        with_body: Also write the posed body as ``<stem>_body.obj`` (untextured).
        force: Overwrite existing files.
    """
    from pathlib import Path

    import patterns
    from patterns.export import write_textured_mesh

    if texture is None:
        from .textures import checkerboard

        atlas = patterns.Atlas(patterns.load(drape.meta.get("garment", "tshirt"))) if drape.pattern_mesh is None \
            else drape.pattern_mesh.atlas
        texture = checkerboard(atlas, 1024)
    elif isinstance(texture, (str, os.PathLike)):
        from PIL import Image

        texture = np.asarray(Image.open(texture).convert("RGB"))
    outs = write_textured_mesh(drape.vertices, drape.faces, drape.uv, texture, path, force=force)
    if with_body:
        import trimesh

        from patterns.io_utils import atomic_write, check_output

        p = check_output(Path(path).with_name(Path(path).stem + "_body.obj"), force)
        tm = trimesh.Trimesh(drape.body_vertices, drape.body_faces, process=False)
        atomic_write(p, lambda tmp: tm.export(tmp, file_type="obj"))
        outs.append(p)
    return outs
