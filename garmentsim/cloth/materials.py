"""Fabric presets in SI units."""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from ..errors import SimulationError


@dataclass(frozen=True)
class Material:
    """A fabric.

    Attributes:
        name: Preset name.
        density: Areal density [kg/m^2].
        stretch_stiffness: In-plane (stretch and shear) stiffness of the sheet [N/m]; each mesh edge is a spring of
            ``k_e = stretch_stiffness * A_e / L_e^2`` [N/m] (``A_e``: the rest area it stands for, a third of each
            triangle beside it; ``L_e``: its rest length), solved as the XPBD compliance ``1 / k_e`` [m/N].
        bend_stiffness: Stiffness of the bending springs [N/m] of a 2 cm mesh: one spring across every interior
            edge, between the two vertices opposite it, resisting the fold of the two triangles; finer meshes get
            stiffer springs so that they bend alike (:func:`garmentsim.cloth.builder.bend_scale`).
        friction: Coulomb friction coefficient against the body.
        damping: Velocity damping rate [1/s].
        thickness: Collision offset between cloth layers, and the least offset from the body [m] (a coarse mesh
            keeps more: :func:`garmentsim.cloth.solver.body_offset`).
    """

    name: str
    density: float
    stretch_stiffness: float
    bend_stiffness: float
    friction: float
    damping: float
    thickness: float

    def to_dict(self) -> dict:
        return asdict(self)


MATERIALS = {
    # 180 g/m^2 single jersey, soft drape
    "cotton_jersey": Material("cotton_jersey", density=0.18, stretch_stiffness=2.0e3, bend_stiffness=4.0,
                              friction=0.4, damping=1.0, thickness=0.004),
    # 350 g/m^2 denim twill, stiff
    "denim": Material("denim", density=0.35, stretch_stiffness=8.0e3, bend_stiffness=40.0, friction=0.5,
                      damping=1.0, thickness=0.004),
}
DEFAULT_MATERIAL = {"tshirt": "cotton_jersey", "pants": "denim"}


def garment_kind(pattern) -> str:
    """The built-in garment a pattern is a draft of (``"tshirt"``, ``"pants"``), from its specification's
    ``properties.deepiron.garment`` (kept when the file is copied, renamed or edited), else its name."""
    own = (getattr(pattern, "properties", None) or {}).get("deepiron") or {}
    return str(own.get("garment", pattern.name))


def get_material(m: Material | str | None, garment=None) -> Material:
    """The material ``m`` (a :class:`Material`, a preset name, or None for the garment's default).

    Args:
        m: Material, preset name or None. garment: A :class:`patterns.Pattern` (its :func:`garment_kind` picks the
            default: denim for pants, cotton jersey otherwise) or a garment name.
    """
    if isinstance(m, Material):
        return m
    if m is None:
        kind = garment if isinstance(garment, str) or garment is None else garment_kind(garment)
        m = DEFAULT_MATERIAL.get(kind or "", "cotton_jersey")
    if m not in MATERIALS:
        raise SimulationError(f"unknown material '{m}' (presets: {', '.join(MATERIALS)})")
    return MATERIALS[m]


# A training dataset's material variation (``deepiron dataset generate --material-jitter``): real cloth is rarely the
# preset, so each pose may drape another fabric near it. Wider in stiffness than the test protocol's perturbation
# (unwarp.protocol: x [0.5, 2]), so that the test fabrics lie inside the training range, not at its edge.
MATERIAL_JITTER = {"stiffness_factor": (0.4, 2.5), "density_factor": (0.7, 1.3), "friction_factor": (0.5, 1.5)}


def jitter_material(material: Material, rng: np.random.Generator, *,
                    stiffness_factor=MATERIAL_JITTER["stiffness_factor"],
                    density_factor=MATERIAL_JITTER["density_factor"],
                    friction_factor=MATERIAL_JITTER["friction_factor"], suffix: str = "jittered") -> Material:
    """A copy of ``material`` with its stretch and bend stiffness each scaled by a log-uniform factor of
    ``stiffness_factor``, its density and friction by uniform factors of their ranges (drawn in that order from the
    NumPy generator ``rng``); named ``<name>~<suffix>``. The defaults: :data:`MATERIAL_JITTER`."""
    lo, hi = np.log(stiffness_factor)
    return replace(
        material, name=f"{material.name}~{suffix}",
        stretch_stiffness=material.stretch_stiffness * float(np.exp(rng.uniform(lo, hi))),
        bend_stiffness=material.bend_stiffness * float(np.exp(rng.uniform(lo, hi))),
        density=material.density * float(rng.uniform(*density_factor)),
        friction=material.friction * float(rng.uniform(*friction_factor)))
