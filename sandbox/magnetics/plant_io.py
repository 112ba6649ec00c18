"""The plant's inputs and outputs: actuator commands (what an actuation map produces and a
plant, world or rig, applies) and camera measurements (what the plant reports back).

:class:`Measurement` lives here, below the world and the control layer, so that the world
(which makes them) does not import :mod:`sandbox.control.plant` (which re-exports it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class ActuatorCommand:
    """One set of actuator set-points.

    Attributes
    ----------
    coil_current_a : float
        Helmholtz coil current in A (signed; positive gives B along +z).
    magnet_angles_deg : tuple of float
        Angle of each permanent magnet about the channel axis x, in degrees
        (Eq 9: 0 deg is the moment along +z). Empty when the setup has no rotating magnet;
        fixed magnets are listed too so the tuple always has one entry per magnet.
    coil_currents_a : tuple of float
        Currents of an array's small coils in A (:mod:`sandbox.arrays`), one per coil; empty
        for the paper's setups (the world's actuators follow them when its field model has
        small coils; empty keeps the previous ones).
    """

    coil_current_a: float = 0.0
    magnet_angles_deg: tuple[float, ...] = ()
    coil_currents_a: tuple[float, ...] = ()

    def as_dict(self) -> dict[str, float]:
        """Flat mapping with the unit in each key (``coil_current_a``, ``magnet1_angle_deg``...)."""
        out = {"coil_current_a": float(self.coil_current_a)}
        for i, a in enumerate(self.magnet_angles_deg):
            out[f"magnet{i + 1}_angle_deg"] = float(a)
        for i, a in enumerate(self.coil_currents_a):
            out[f"coil{i + 1}_current_a"] = float(a)
        return out


@dataclass(frozen=True)
class ActuationResult:
    """What an actuation map returns.

    Attributes
    ----------
    command : ActuatorCommand
        The (clipped) command to apply.
    saturated : bool
        True if an actuator limit was hit, or the request was ill-conditioned and clipped.
    force_n : numpy.ndarray, shape (n_marbles,)
        The force along x, in N, that the map's *own simplified model* predicts for the
        clipped command (equals the desired force when not saturated). Controllers use it
        for anti-windup.
    reason : str
        Empty, or a short word on why it saturated ("current_limit", "angle_limit",
        "singular", ...).
    """

    command: ActuatorCommand
    saturated: bool
    force_n: np.ndarray = field(default_factory=lambda: np.zeros(0))
    reason: str = ""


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
