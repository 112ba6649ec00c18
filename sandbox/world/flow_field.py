"""A correlated surface-flow field of the water: one field over the channel, felt by every
marble where it is (issue 17, item 7).

Each velocity component is a sum of ``N`` random Fourier modes (a random-phase spectral
field): ``u(r, t) = sigma / sqrt(N) sum_j [a_j(t) cos(k_j . r) + b_j(t) sin(k_j . r)]`` with
wave vectors ``k_j ~ Normal(0, I / l^2)`` drawn once and unit-variance Ornstein-Uhlenbeck
amplitudes ``a_j, b_j`` of correlation time ``tau`` (exact discretisation, started stationary).
Given the wave vectors, the covariance is exactly

    E[u(r) u(r')] = sigma^2 / N sum_j cos(k_j . (r - r')) exp(-|t - t'| / tau)

whose mean over the wave vectors is the Gaussian ``sigma^2 exp(-|r - r'|^2 / (2 l^2))``. The
field is not divergence-free (a surface flow need not be); x and y components are independent.
A marble moving at ``v`` in water moving at ``u`` feels drag ``-c (v - u)``: the force slot
is ``c u`` (:mod:`sandbox.world.forces.flow`). The generator is the run's own (draws only
when the flow is on).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


class FlowField:
    """The random field's state: wave vectors ``k`` (2, N, 2) in 1/m, amplitudes (2, N, 2).

    Parameters
    ----------
    speed_std_m_s : float
        sigma, m/s per axis.
    correlation_length_m : float
        l, m.
    correlation_s : float
        tau, s.
    modes : int
        N.
    rng : numpy.random.Generator
        The run's generator (wave vectors and the stationary start are drawn from it).
    """

    def __init__(
        self,
        speed_std_m_s: float,
        correlation_length_m: float,
        correlation_s: float,
        modes: int,
        rng: np.random.Generator,
    ):
        self.std = float(speed_std_m_s)
        self.tau = float(correlation_s)
        self.n = int(modes)
        self.k = rng.standard_normal((2, self.n, 2)) / float(correlation_length_m)
        self.amp = rng.standard_normal((2, self.n, 2))

    def advance(self, dt_s: float, rng: np.random.Generator) -> None:
        """One exact OU step of every amplitude (``4 N`` normal draws)."""
        a = math.exp(-dt_s / self.tau)
        s = math.sqrt(-math.expm1(-2.0 * dt_s / self.tau))
        self.amp = self.amp * a + s * rng.standard_normal(self.amp.shape)

    def velocity_m_s(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Water velocity at the points, (n, 2) in m/s."""
        x = np.asarray(x_m, float)[:, None, None]
        y = np.asarray(y_m, float)[:, None, None]
        ph = x * self.k[None, :, :, 0] + y * self.k[None, :, :, 1]  # (n, 2, N)
        u = self.amp[None, :, :, 0] * np.cos(ph) + self.amp[None, :, :, 1] * np.sin(ph)
        return self.std / math.sqrt(self.n) * u.sum(axis=-1)

    def covariance_m2_s2(self, dx_m: float, dy_m: float) -> np.ndarray:
        """Exact equal-time covariance of each component at separation (dx, dy), (2,) m^2/s^2."""
        ph = self.k[:, :, 0] * dx_m + self.k[:, :, 1] * dy_m
        return self.std**2 * np.cos(ph).mean(axis=1)

    def snapshot(self) -> dict[str, Any]:
        return {"amp": self.amp.copy()}

    def restore(self, s: dict[str, Any]) -> None:
        self.amp = np.array(s["amp"], float)
