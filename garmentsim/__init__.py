"""Cloth simulation stage: the posable body, our Warp cloth simulator and the Warp ray caster.

Wings: ``body/`` (the posable body), ``cloth/`` (builder, model, solver, kernels, drape, report) and ``render/``
(ray caster, dataset, export).
"""

from .body import Body, Pose, named_pose, sample_pose
from .errors import BodyError, SimulationError

__all__ = ["Body", "BodyError", "Pose", "SimulationError", "named_pose", "sample_pose"]
