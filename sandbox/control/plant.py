"""The plant interface: the one seam between the simulated world and the real rig.

A control loop only ever talks to a :class:`Plant`. :class:`sandbox.world.World` implements
it in simulation; ``hardware.rig.RigPlant`` implements it on the rig. The same controller,
actuation map and trajectory therefore run on either.

Three declared interfaces, no probing:

* :class:`Plant`: what the loop needs of any plant (time, measure, apply, advance, actual
  actuator values, events, and :attr:`Plant.simulated`: the plant's simulation side, or None);
* :class:`SimulatedPlant`: a :class:`Plant` that also knows the truth (true positions, full
  state, per-actuator energy, a rendering, snapshots); the world is one;
* :class:`ActuationMap`: desired forces and measured positions to actuator commands (the
  paper's Setup 1/2/3 and two-marble maps).

The loop reads truth only through ``plant.simulated`` (None on the rig), so a plant declares
what it is instead of being asked with ``hasattr``.

:class:`Measurement` (what a camera reports) is defined in :mod:`sandbox.magnetics.plant_io`
beside :class:`ActuatorCommand`, below the world that makes it, and re-exported here
(control sits above the world).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

from sandbox.magnetics.plant_io import ActuationResult, ActuatorCommand, Measurement

__all__ = [
    "ActuationMap",
    "ActuationResult",
    "ActuatorCommand",
    "Measurement",
    "Plant",
    "PlantEvent",
    "SimulatedPlant",
]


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

    def pop_events(self) -> list[PlantEvent]:
        """Events since the last call (the rig reports none)."""
        ...

    @property
    def simulated(self) -> SimulatedPlant | None:
        """The plant's simulation side (itself, for the world), or None on the rig."""
        ...


@runtime_checkable
class PlantEvent(Protocol):
    """Something that happened in the plant (``kind`` names it, ``data`` its figures)."""

    @property
    def t_s(self) -> float: ...

    @property
    def kind(self) -> str: ...

    @property
    def data(self) -> dict[str, Any]: ...


@runtime_checkable
class SimulatedPlant(Plant, Protocol):
    """A :class:`Plant` that knows its own truth: the simulated world.

    Everything here is for logs, metrics, images and experiments (reset, branching); a
    controller never sees it.
    """

    @property
    def kernel(self) -> str:
        """Who does the per-step arithmetic: ``"c"`` or ``"python"`` (same bits)."""
        ...

    def log_columns(self) -> dict[str, float]:
        """Extra plant columns for the log (e.g. ``re0``, the Reynolds number); may be empty."""
        ...

    def true_x_m(self) -> np.ndarray:
        """True x of every marble in id order, m, shape (n_marbles,)."""
        ...

    def state(self) -> dict[str, Any]:
        """True state, arrays in id order (SI units in the keys)."""
        ...

    def energy_j(self) -> dict[str, float]:
        """Energy used per actuator and ``total``, in J."""
        ...

    def render(self, overlays: Mapping[str, Any] | None = None) -> np.ndarray:
        """A top view as an ``(H, W, 3)`` BGR uint8 image."""
        ...

    def snapshot(self) -> dict[str, Any]:
        """The plant's state as plain values (see :meth:`restore`)."""
        ...

    def restore(self, snap: dict[str, Any]) -> None:
        """Return to a :meth:`snapshot`."""
        ...


@runtime_checkable
class ActuationMap(Protocol):
    """Desired forces to actuator commands (the controller's simplified model, not the plant)."""

    def command(self, f_des_n: np.ndarray, x_m: np.ndarray) -> ActuationResult:
        """Command that gives ``f_des_n`` (N, shape (n,)) at measured ``x_m`` (m, shape (n,))."""
        ...

    def force(self, command: ActuatorCommand, x_m: np.ndarray) -> np.ndarray:
        """Force along x, in N, that the map's model predicts for ``command`` at ``x_m``."""
        ...
