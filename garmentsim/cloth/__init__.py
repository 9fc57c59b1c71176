"""Our Warp cloth simulator: builder -> model -> solver, the drape protocol and its quality report."""

from .builder import GarmentBuilder
from .drape import DEFAULT_RESOLUTION, Drape, Dressed, SimConfig, clear_caches, dress_garment, simulate, simulate_many
from .materials import MATERIALS, Material, get_material
from .model import ClothModel, ClothState, concatenate_models
from .report import GATES, DrapeReport, measure_drape
from .solver import BodyCollider, ClothSolver

__all__ = ["BodyCollider", "ClothModel", "ClothSolver", "ClothState", "DEFAULT_RESOLUTION", "Drape", "DrapeReport",
           "Dressed", "GATES", "GarmentBuilder", "MATERIALS", "Material", "SimConfig", "clear_caches",
           "concatenate_models", "dress_garment", "get_material", "measure_drape", "simulate", "simulate_many"]
