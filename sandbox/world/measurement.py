"""What a camera reports for one frame: the world's camera and the rig's tracker make it, the
control loop reads it (:mod:`sandbox.control.plant` re-exports it). It lives here, below both,
so the world does not import the control layer.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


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
