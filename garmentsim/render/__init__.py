"""The Warp ray caster, per-pixel correspondences, textured rendering, the correspondence dataset and exports."""

from .export import export
from .photo import default_camera, orbit, photo
from .raycast import Correspondence, Lights, Scene, render_correspondence, render_textured, sample_texture

__all__ = ["Correspondence", "Lights", "Scene", "default_camera", "export", "orbit", "photo", "render_correspondence",
           "render_textured", "sample_texture"]
