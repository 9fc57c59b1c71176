"""The Warp ray caster, per-pixel correspondences, textured rendering, the correspondence dataset and exports."""

from .raycast import Correspondence, Lights, Scene, render_correspondence, render_textured, sample_texture

__all__ = ["Correspondence", "Lights", "Scene", "render_correspondence", "render_textured", "sample_texture"]
