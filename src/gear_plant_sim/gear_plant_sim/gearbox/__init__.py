"""Gearbox plant core (SPEC.md v1): shaft FE, Ritz reduction, exact piecewise-LTI stepping.

Pure numpy/scipy (no rclpy). Public API: :class:`GearboxPlant` (implements
``gear_plant_sim.plant_core.Plant``) and :class:`GearboxParams`.
"""

from .params import GearboxParams
from .plant import GearboxPlant, build_core

__all__ = ['GearboxParams', 'GearboxPlant', 'build_core']
