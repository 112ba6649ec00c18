"""Magnetic model: sources, fields and gradients, forces, and the controllers' actuation maps.

Depends on numpy and scipy only. Everything is SI: positions in m, fields in T, gradients in
T/m, moments in A m^2, forces in N, angles in degrees about the channel axis x (0 deg = +z).
"""

from sandbox.magnetics.actuation import (
    Setup1Map,
    Setup2Map,
    Setup3Map,
    TwoMarbleMap,
    build_actuation_map,
)
from sandbox.magnetics.fields import dipole_field_and_gradient, loop_field, numerical_gradient
from sandbox.magnetics.force import (
    MarbleMaterial,
    dipole_dipole_forces,
    effective_susceptibility,
    induced_moments,
    langevin_susceptibility,
    marble_force,
)
from sandbox.magnetics.model import FieldModel, build_field_model, magnet_layout
from sandbox.magnetics.plant_io import ActuationResult, ActuatorCommand
from sandbox.magnetics.sources import (
    HelmholtzPair,
    PointDipole,
    UniformCoil,
    moment_from_cylinder,
    moment_vector,
)
from sandbox.physics import MU0

__all__ = [
    "MU0",
    "ActuationResult",
    "ActuatorCommand",
    "FieldModel",
    "HelmholtzPair",
    "MarbleMaterial",
    "PointDipole",
    "Setup1Map",
    "Setup2Map",
    "Setup3Map",
    "TwoMarbleMap",
    "UniformCoil",
    "build_actuation_map",
    "build_field_model",
    "dipole_dipole_forces",
    "dipole_field_and_gradient",
    "effective_susceptibility",
    "induced_moments",
    "langevin_susceptibility",
    "loop_field",
    "magnet_layout",
    "marble_force",
    "moment_from_cylinder",
    "moment_vector",
    "numerical_gradient",
]
