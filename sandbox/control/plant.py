"""The plant interface: the one seam between the simulated world and the real rig.

A control loop only ever talks to a :class:`Plant`. :class:`sandbox.world.World` implements
it in simulation; ``hardware.rig.RigPlant`` implements it on the rig. The same controller,
actuation map and trajectory therefore run on either.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from sandbox.magnetics.commands import ActuatorCommand


@dataclass(frozen=True)
class Measurement:
    """What the camera reports for one frame.

    Attributes
    ----------
    t_s : float
        Exposure time of the frame, in s (plant clock).
    x_m : numpy.ndarray, shape (n_marbles,)
        Measured x of each tracked marble along the channel, in m; NaN where not found.
    valid : bool
        False when no new frame arrived (the loop then holds, then zeroes, its output).
    y_m : numpy.ndarray, shape (n_marbles,)
        Measured y across the channel, in m (NaN where unknown).
    """

    t_s: float
    x_m: np.ndarray
    valid: bool = True
    y_m: np.ndarray = field(default_factory=lambda: np.zeros(0))


@runtime_checkable
class Plant(Protocol):
    """What a control loop needs from a plant (world or rig).

    Time is the plant's: simulated seconds in the world, a monotonic clock on the rig.
    """

    @property
    def t_s(self) -> float:
        """Current plant time in s."""
        ...

    def measure(self) -> Measurement:
        """The newest camera measurement (with its latency and noise)."""
        ...

    def apply(self, command: ActuatorCommand) -> None:
        """Send actuator set-points (the plant's actuators follow with their own dynamics)."""
        ...

    def advance_to(self, t_s: float) -> None:
        """Run (simulation) or wait (rig) until plant time ``t_s``."""
        ...

    def actuator_state(self) -> dict[str, float]:
        """Actual actuator values with units in the keys (``coil_current_a``, ...)."""
        ...
