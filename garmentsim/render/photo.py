"""A synthetic photo of a drape: the garment textured with an atlas image, on the body, from a default camera.

    drape = garmentsim.simulate("tshirt", pose="walk")
    image, mask = garmentsim.render.photo(drape, texture="stripes")   # (H, W, 3) uint8, (H, W) bool

The default camera (:func:`default_camera`) depends only on the garment and the posed body, so a method that knows
the pose can rebuild it (the pose-aware unwarper does, when it is given a pose and no camera).
"""

from __future__ import annotations

import numpy as np

from ..camera import Camera, frame_legs, frame_torso
from ..errors import SimulationError


def default_camera(garment: str, body_vertices: np.ndarray, *, body=None, res: int = 256,
                   azimuth: float = 0.0) -> Camera:
    """The camera deepiron frames a garment with: the torso and upper arms for tops, hips and legs for pants.

    Args:
        garment: Garment name (``"pants"`` frames the legs; anything else the torso).
        body_vertices: (V, 3) the posed body [m]. body: Its :class:`garmentsim.Body` (default: the default body).
        res: Image side [px]. azimuth: Viewpoint about the vertical axis [deg] (0: the front).
    """
    from ..body import Body

    body = Body.default() if body is None else body
    frame = frame_legs if garment == "pants" else frame_torso
    return frame(body, np.asarray(body_vertices, float), azimuth=azimuth, width=res, height=res)


def photo(drape, texture="stripes", *, camera: Camera | None = None, res: int = 256, azimuth: float = 0.0,
          background=(1.0, 1.0, 1.0), device: str = "cpu", texture_res: int = 1024):
    """Render the drape textured: the input image a user would give the unwarper, and its garment mask.

    Args:
        drape: A :class:`garmentsim.Drape`.
        texture: ``"checks"``, ``"stripes"``, ``"photo"``, an image file, or an (R, R, 3) atlas image (uint8, or
            float in [0, 1]).
        camera: The camera (default: :func:`default_camera` at ``res`` and ``azimuth``).
        background: RGB in [0, 1], or an (H, W, 3) image.
        device: Warp device of the ray caster. texture_res: Resolution of a named texture.

    Returns:
        ``(image (H, W, 3) uint8, mask (H, W) bool)``: the mask marks pixels covered by the garment.
    """
    from .raycast import Scene, render_correspondence, render_textured

    garment = drape.meta.get("garment", "tshirt")
    tex = drape_texture(drape, texture, texture_res)
    cam = camera or default_camera(garment, drape.body_vertices, res=res, azimuth=azimuth)
    corr = render_correspondence(Scene.from_drapes([drape], device), cam)
    return render_textured(corr, tex, background=background), corr.coverage >= 0.5


def drape_texture(drape, texture, res: int = 1024) -> np.ndarray:
    """(R, R, 3) atlas image of a drape's garment: a named texture (``checks``, ``stripes``, ``photo``) made at
    ``res``, an image file, or an atlas array (checked square)."""
    import patterns

    from .cli import texture_image

    if isinstance(texture, np.ndarray):
        if texture.ndim != 3 or texture.shape[2] < 3 or texture.shape[0] != texture.shape[1]:
            raise SimulationError(f"texture of shape {texture.shape}: expected a square (R, R, 3) atlas image")
        return texture[..., :3]
    atlas = (patterns.Atlas(patterns.load(drape.meta.get("garment", "tshirt"))) if drape.pattern_mesh is None
             else drape.pattern_mesh.atlas)
    return texture_image(str(texture), atlas, res)


def orbit(drape, path, texture="stripes", *, frames: int = 24, res: int = 256, device: str = "cpu",
          seconds: float = 3.0, force: bool = False, progress: bool = False):
    """Write an orbit GIF of the textured drape: ``frames`` views all around the body (the picture a user shares).

    Args:
        drape: A :class:`garmentsim.Drape`. path: Output ``.gif``. texture: As :func:`photo`.
        frames: Views, evenly spaced in azimuth. res: Frame side [px]. seconds: Length of one loop.
        force: Overwrite an existing file. progress: A tqdm bar over the frames.

    Returns:
        The written path.
    """
    from pathlib import Path

    from PIL import Image
    from tqdm.auto import tqdm

    from patterns.io_utils import atomic_write, check_output

    from .raycast import Scene, render_correspondence, render_textured

    out = check_output(path, force)
    if Path(out).suffix.lower() != ".gif":
        raise SimulationError(f"file {out}: an orbit is written as .gif")
    garment = drape.meta.get("garment", "tshirt")
    tex = drape_texture(drape, texture)
    scene = Scene.from_drapes([drape], device)
    ims = []
    for k in tqdm(range(frames), desc="orbit", unit="frame", disable=not progress):
        cam = default_camera(garment, drape.body_vertices, res=res, azimuth=360.0 * k / frames)
        ims.append(Image.fromarray(render_textured(render_correspondence(scene, cam), tex)))
    atomic_write(out, lambda tmp: ims[0].save(tmp, format="GIF", save_all=True, append_images=ims[1:],
                                              duration=int(1000 * seconds / frames), loop=0))
    return out
