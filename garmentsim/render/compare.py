"""Cross-checks of the ray caster against pyvista (VTK) renders of the same textured mesh from the same camera."""

from __future__ import annotations

import numpy as np

from ..camera import Camera


def pyvista_render(layers: list[dict], camera: Camera, *, lighting: bool = False) -> np.ndarray:
    """Render mesh layers with pyvista from exactly ``camera``; returns (H, W, 3) uint8.

    Each layer: ``vertices``, ``faces`` and either ``color`` or ``texture`` (an (R, R, 3) uint8 atlas image) with
    ``uv``. With ``lighting=False`` colors and textures are shown unlit (flat), for exact comparisons.
    """
    import pyvista as pv

    from ..viz import _quiet_vtk, polydata

    _quiet_vtk()
    pl = pv.Plotter(off_screen=True, window_size=(camera.width, camera.height))
    pl.set_background("black")
    for layer in layers:
        mesh = polydata(layer["vertices"], layer["faces"])
        kw = dict(lighting=lighting, smooth_shading=False)
        if "texture" in layer:
            mesh.active_texture_coordinates = np.asarray(layer["uv"], np.float64)
            kw["texture"] = pv.numpy_to_texture(np.ascontiguousarray(layer["texture"]))
            kw["interpolate_before_map"] = False
        else:
            kw["color"] = layer["color"]
        pl.add_mesh(mesh, **kw)
    pl.camera.position = tuple(camera.eye)
    pl.camera.focal_point = tuple(camera.target)
    pl.camera.up = tuple(camera.up)
    pl.camera.view_angle = camera.fov_y
    pl.camera.clipping_range = (0.01, 50.0)
    img = pl.screenshot(return_img=True)[..., :3]
    pl.close()
    return img


def gradient_atlas(resolution: int = 256) -> np.ndarray:
    """(R, R, 3) uint8 texture whose red channel is u and green channel is v (row 0 is v = 1)."""
    u = (np.arange(resolution) + 0.5) / resolution
    img = np.zeros((resolution, resolution, 3), np.uint8)
    img[..., 0] = (u[None, :] * 255).astype(np.uint8)
    img[..., 1] = (u[::-1, None] * 255).astype(np.uint8)
    img[..., 2] = 64
    return img


def compare_with_pyvista(drape, camera: Camera, *, device: str = "cpu") -> dict:
    """Garment-mask IoU and texture-placement error of our render vs pyvista's for one drape and camera."""
    from .raycast import Scene, render_correspondence, render_textured

    corr = render_correspondence(Scene.from_drapes([drape], device), camera, supersample=1, ao_rays=0)
    ref = pyvista_render([dict(vertices=drape.body_vertices, faces=drape.body_faces, color=(0, 0, 1.0)),
                          dict(vertices=drape.vertices, faces=drape.faces, color=(1.0, 0, 0))], camera)
    ref_mask = (ref[..., 0] > 128) & (ref[..., 2] < 128)
    ours = corr.garment_mask
    iou = float((ours & ref_mask).sum() / max((ours | ref_mask).sum(), 1))
    tex = gradient_atlas()
    ref_tex = pyvista_render([dict(vertices=drape.body_vertices, faces=drape.body_faces, color=(0, 0, 0)),
                              dict(vertices=drape.vertices, faces=drape.faces, texture=tex, uv=drape.uv)], camera)
    flat = corr.shading.copy()
    flat[:] = 1.0
    corr.shading = flat
    ours_tex = render_textured(corr, tex, body_color=(0, 0, 0), background=(0, 0, 0))
    both = ours & ref_mask
    # compare away from mask borders (anti-aliasing and one-pixel silhouette differences)
    from scipy.ndimage import binary_erosion

    core = binary_erosion(both, iterations=2)
    diff = np.abs(ours_tex[core][:, :2].astype(float) - ref_tex[core][:, :2].astype(float)) / 255.0
    return {"iou": iou, "uv_color_error_mean": float(diff.mean()), "uv_color_error_p95": float(np.percentile(diff, 95)),
            "pixels": int(core.sum()), "ours": ours_tex, "ref": ref_tex, "ref_mask": ref_mask, "ours_mask": ours}
