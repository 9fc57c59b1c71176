"""Cloth simulation stage: the posable body, our Warp cloth simulator and the Warp ray caster.

Wings: ``body/`` (the posable body), ``cloth/`` (builder, model, solver, kernels, drape, report) and ``render/``
(ray caster, dataset, export).
"""

# The package version (pyproject.toml's). It goes up with every change to what a drape, render or sample gives: a
# resumable folder (dataset, test set, gap bank) refuses to go on under another one (patterns.io_utils.claim_folder).
# 0.2.0: the pose phase below 2 cm in one more sweep a substep (40 x 5 at 1 cm). 0.3.0: a panel turned over by
# design (a lapel) placed turned over.
__version__ = "0.3.0"

from . import render  # noqa: E402 (garmentsim.render.photo / export)
from .body import Body, Pose, named_pose, sample_pose  # noqa: E402
from .cloth import Drape, DrapeReport, simulate, simulate_many  # noqa: E402
from .errors import BodyError, SimulationError  # noqa: E402

__all__ = ["Body", "BodyError", "Drape", "DrapeReport", "Pose", "SimulationError", "__version__", "named_pose",
           "render", "sample_pose", "simulate", "simulate_many"]
