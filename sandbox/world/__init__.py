"""The simulated plant: pymunk world, actuator dynamics, camera model, rendering.

SI units at every public boundary; the engine's units (mm, mg, s) stay inside
:mod:`sandbox.world` (:mod:`sandbox.world.units`).
"""

from sandbox.world.actuators import Actuators
from sandbox.world.camera import CameraModel, Frame
from sandbox.world.capillary_law import (
    capillary_length_m,
    cheerios_force_n,
    sigma,
    washburn_volume_m3,
)
from sandbox.world.render import pixel_mapping, render, world_to_px
from sandbox.world.world import (
    F_UNIT_N,
    FERROFLUID,
    L_UNIT_M,
    LIQUID,
    M_UNIT_KG,
    Event,
    World,
)

__all__ = [
    "FERROFLUID",
    "F_UNIT_N",
    "LIQUID",
    "L_UNIT_M",
    "M_UNIT_KG",
    "Actuators",
    "CameraModel",
    "Event",
    "Frame",
    "World",
    "capillary_length_m",
    "cheerios_force_n",
    "pixel_mapping",
    "render",
    "sigma",
    "washburn_volume_m3",
    "world_to_px",
]
