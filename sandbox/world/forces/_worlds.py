"""Small worlds that exercise one effect each, for the registry's parity test."""

from __future__ import annotations

from typing import Any

from sandbox.magnetics.plant_io import ActuatorCommand
from sandbox.params import default_params, override
from sandbox.world.forces.registry import world_class


def quiet_params(**kv: Any) -> Any:
    """Default parameters without capillarity, camera noise or quantisation unless asked."""
    base: dict[str, Any] = {
        "capillary.enabled": False,
        "camera.noise_std_m": 0.0,
        "camera.pixel_size_m": 0.0,
    }
    base.update(kv)
    return override(default_params(), base)


def setup3_world(kernel: str, xs: tuple[float, ...] = (0.01,), **kv: Any) -> Any:
    """Setup 3 (two rotating magnets and the coil), ferrofluid marbles at ``xs`` (m)."""
    w = world_class().for_setup(
        quiet_params(**kv),
        3,
        kernel=kernel,
        initial_command=ActuatorCommand(0.8, (20.0, 160.0)),
    )
    for x in xs:
        w.add_ferrofluid_marble(x, 0.0002)
    w.apply(ActuatorCommand(1.2, (35.0, 140.0)))
    return w
