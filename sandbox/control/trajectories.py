"""Desired trajectories with first and second derivatives (for the feed-forward of Eq 14).

Every trajectory maps time ``t_s`` to ``(x_m, v_m_s, a_m_s2)``. Compose them with
:class:`Piecewise`, :class:`Sum` and :class:`FadeIn` (the identification experiment's
multi-sine, :func:`multisine`); load a measured or hand-drawn one with :class:`FromCSV`. The
same scalar call serves a run alone and an ensemble (which reads each distinct trajectory once
a tick for the members that share it).

The paper's trajectories: Eq 15 ``x_d = 3 sin(2 pi t / 50)`` cm is ``Sine(0.03, 50)``;
Eq 19 is ``Sine(0.015, 50, offset_m=0.03)`` and ``Sine(0.01, 100, offset_m=-0.025,
phase_rad=pi/2)``; Fig 10 is ``Sine(0.02, 80)``. Fig 9's printed formulas are garbled (a
``0.1 t sin(...)`` term would grow without bound, contradicting the captions); the captions
say the centre of the oscillation moves at a constant rate and then holds, which
:func:`moving_centre_sine` implements (the values: the ``mixing-a`` and ``mixing-b``
scenarios' ``task.*`` parameters).
"""

from __future__ import annotations

import bisect
import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from sandbox.errors import ConfigError, ParameterError


class Trajectory(Protocol):
    """A desired position and its derivatives as a function of time."""

    def __call__(self, t_s: float) -> tuple[float, float, float]:
        """Return ``(x_m, v_m_s, a_m_s2)`` at ``t_s``."""
        ...


@dataclass(frozen=True)
class Sine:
    """``x = offset + amplitude sin(2 pi t / period + phase)``.

    Examples
    --------
    >>> x, v, a = Sine(0.03, 50.0)(12.5)   # Eq 15 at its first peak
    >>> round(x, 12), abs(round(v, 12))
    (0.03, 0.0)
    """

    amplitude_m: float
    period_s: float
    offset_m: float = 0.0
    phase_rad: float = 0.0

    def __post_init__(self) -> None:
        if not (self.period_s > 0 and math.isfinite(self.period_s)):
            raise ParameterError("period_s", self.period_s, "s", "> 0")

    def __call__(self, t_s: float) -> tuple[float, float, float]:
        w = 2 * math.pi / self.period_s
        ph = w * t_s + self.phase_rad
        s, c = math.sin(ph), math.cos(ph)
        return (
            self.offset_m + self.amplitude_m * s,
            self.amplitude_m * w * c,
            -self.amplitude_m * w * w * s,
        )


@dataclass(frozen=True)
class Constant:
    """A fixed set-point ``x_m``."""

    x_m: float

    def __call__(self, t_s: float) -> tuple[float, float, float]:
        return (self.x_m, 0.0, 0.0)


@dataclass(frozen=True)
class _Move:
    """From ``x0_m`` at ``t0_s`` to ``x1_m`` at ``t1_s``, held outside; the subclass's
    :meth:`_between` is the path inside."""

    x0_m: float
    x1_m: float
    t0_s: float
    t1_s: float

    def __post_init__(self) -> None:
        if not self.t1_s > self.t0_s:
            raise ParameterError("t1_s", self.t1_s, "s", f"> t0_s = {self.t0_s:g}")

    def __call__(self, t_s: float) -> tuple[float, float, float]:
        if t_s <= self.t0_s:
            return (self.x0_m, 0.0, 0.0)
        if t_s >= self.t1_s:
            return (self.x1_m, 0.0, 0.0)
        return self._between(t_s)

    def _between(self, t_s: float) -> tuple[float, float, float]:
        raise NotImplementedError


@dataclass(frozen=True)
class Ramp(_Move):
    """From ``x0_m`` at ``t0_s`` to ``x1_m`` at ``t1_s`` at constant speed, held outside."""

    def _between(self, t_s: float) -> tuple[float, float, float]:
        v = (self.x1_m - self.x0_m) / (self.t1_s - self.t0_s)
        return (self.x0_m + v * (t_s - self.t0_s), v, 0.0)


@dataclass(frozen=True)
class Smooth(_Move):
    """From ``x0_m`` at ``t0_s`` to ``x1_m`` at ``t1_s`` with a half-cosine speed profile (no
    jump in speed at either end: peak speed ``pi/2`` times the mean), held outside.

    Examples
    --------
    >>> x, v, a = Smooth(0.0, 0.01, 0.0, 10.0)(5.0)
    >>> round(x, 12), round(v * 1e3, 6)
    (0.005, 1.570796)
    """

    def _between(self, t_s: float) -> tuple[float, float, float]:
        d, T = self.x1_m - self.x0_m, self.t1_s - self.t0_s
        ph = math.pi * (t_s - self.t0_s) / T
        return (
            self.x0_m + 0.5 * d * (1.0 - math.cos(ph)),
            0.5 * d * math.pi / T * math.sin(ph),
            0.5 * d * (math.pi / T) ** 2 * math.cos(ph),
        )


@dataclass(frozen=True)
class Steps:
    """Piecewise-constant set-points: ``values_m[i]`` from ``times_s[i]`` on.

    The derivatives are zero (a step has no finite feed-forward).
    """

    times_s: tuple[float, ...]
    values_m: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.times_s) != len(self.values_m) or not self.times_s:
            raise ParameterError("values_m", len(self.values_m), "", "one value per time")
        if any(b <= a for a, b in zip(self.times_s, self.times_s[1:], strict=False)):
            raise ParameterError("times_s", self.times_s, "s", "strictly increasing")

    def __call__(self, t_s: float) -> tuple[float, float, float]:
        i = bisect.bisect_right(self.times_s, t_s) - 1  # (as Piecewise: searchsorted's index)
        return (self.values_m[max(i, 0)], 0.0, 0.0)


@dataclass(frozen=True)
class Sum:
    """The sum of several trajectories (e.g. a moving centre plus an oscillation)."""

    parts: tuple[Trajectory, ...]

    def __call__(self, t_s: float) -> tuple[float, float, float]:
        x = v = a = 0.0
        for p in self.parts:
            dx, dv, da = p(t_s)
            x, v, a = x + dx, v + dv, a + da
        return (x, v, a)


@dataclass(frozen=True)
class FadeIn:
    """``x = centre + w(t) x_inner(t)``, ``w(t) = sin^2(pi t / (2 ramp))`` for ``t < ramp``,
    0 before 0 and 1 after ``ramp`` (``ramp_s`` 0: no fade).

    The derivatives are exact (product rule), so the feed-forward of Eq 14 sees a consistent
    trajectory: an oscillation that starts without a step. Positions in m, times in s.
    """

    inner: Trajectory
    ramp_s: float
    centre_m: float = 0.0

    def __post_init__(self) -> None:
        if not (self.ramp_s >= 0.0 and math.isfinite(self.ramp_s)):
            raise ParameterError("ramp_s", self.ramp_s, "s", ">= 0")

    def _window(self, t: float) -> tuple[float, float, float]:
        if self.ramp_s <= 0.0 or t >= self.ramp_s:
            return 1.0, 0.0, 0.0
        if t <= 0.0:
            return 0.0, 0.0, 0.0
        q = math.pi / (2.0 * self.ramp_s)
        s, c = math.sin(q * t), math.cos(q * t)
        return s * s, 2.0 * q * s * c, 2.0 * q * q * (c * c - s * s)

    def __call__(self, t_s: float) -> tuple[float, float, float]:
        x, v, a = self.inner(t_s)
        g, dg, ddg = self._window(t_s)
        return (
            self.centre_m + g * x,
            g * v + dg * x,
            g * a + 2.0 * dg * v + ddg * x,
        )


def multisine(
    amplitudes_m: Sequence[float],
    periods_s: Sequence[float],
    phases_rad: Sequence[float],
    centre_m: float = 0.0,
    ramp_s: float = 2.0,
) -> FadeIn:
    """``x = centre + w(t) sum_i a_i sin(2 pi t / T_i + phi_i)``, ``w`` the fade-in of
    :class:`FadeIn` over ``ramp_s``: a :class:`Sum` of :class:`Sine` (the identification
    experiment's excitation, :mod:`sandbox.tasks.identify`). Amplitudes in m, periods in s.

    Examples
    --------
    >>> tr = multisine((0.01, 0.002), (30.0, 3.0), (0.0, 0.5), ramp_s=4.0)
    >>> tr(0.0)  # faded in from rest
    (0.0, 0.0, 0.0)
    >>> tr(10.0) == Sum((Sine(0.01, 30.0), Sine(0.002, 3.0, phase_rad=0.5)))(10.0)
    True
    """
    if not (len(amplitudes_m) == len(periods_s) == len(phases_rad)) or not amplitudes_m:
        raise ParameterError("phases_rad", len(phases_rad), "",
                             f"one amplitude, period and phase per component "
                             f"({len(amplitudes_m)} amplitudes, {len(periods_s)} periods)")
    parts = tuple(Sine(float(a), float(T), phase_rad=float(ph))
                  for a, T, ph in zip(amplitudes_m, periods_s, phases_rad, strict=True))
    return FadeIn(Sum(parts), float(ramp_s), float(centre_m))


@dataclass(frozen=True)
class Piecewise:
    """``segments[i]`` applies from ``starts_s[i]`` on (each sees absolute time)."""

    starts_s: tuple[float, ...]
    segments: tuple[Trajectory, ...]

    def __call__(self, t_s: float) -> tuple[float, float, float]:
        # bisect_right: np.searchsorted(side="right")'s index on a sorted sequence, without
        # making it an array on every call (a tick reads a reference per member)
        i = bisect.bisect_right(self.starts_s, t_s) - 1
        return self.segments[max(i, 0)](t_s)


class FromCSV:
    """A trajectory from a CSV file with columns ``t_s,x_m`` (a cubic spline through them).

    Derivatives come from the spline; outside the time range the ends are held.
    """

    def __init__(self, path: str | Path):
        from scipy.interpolate import CubicSpline

        path = Path(path)
        try:
            with path.open(newline="") as fh:
                rows = list(csv.DictReader(fh))
        except OSError as e:
            raise ConfigError(f"trajectory {path}: cannot read ({e.strerror})") from None
        try:
            t = np.array([float(r["t_s"]) for r in rows])
            x = np.array([float(r["x_m"]) for r in rows])
        except (KeyError, ValueError, TypeError):
            raise ConfigError(f"trajectory {path}: needs numeric columns t_s,x_m") from None
        if len(t) < 2 or np.any(np.diff(t) <= 0):
            raise ConfigError(f"trajectory {path}: needs >= 2 rows with increasing t_s")
        self.t0, self.t1 = float(t[0]), float(t[-1])
        self._s = CubicSpline(t, x, bc_type="natural")

    def __call__(self, t_s: float) -> tuple[float, float, float]:
        if t_s <= self.t0 or t_s >= self.t1:
            return (float(self._s(min(max(t_s, self.t0), self.t1))), 0.0, 0.0)
        return (float(self._s(t_s)), float(self._s(t_s, 1)), float(self._s(t_s, 2)))


def moving_centre_sine(
    c0_m: float, c1_m: float, t_move_s: float, amplitude_m: float, period_s: float
) -> Trajectory:
    """Centre from ``c0_m`` to ``c1_m`` over ``[0, t_move_s]``, then held, plus a sine."""
    return Sum((Ramp(c0_m, c1_m, 0.0, t_move_s), Sine(amplitude_m, period_s)))


def eq19() -> tuple[Trajectory, Trajectory]:
    """Eq 19: ``3 + 1.5 sin(2 pi t/50)`` cm and ``-2.5 + cos(2 pi t/100)`` cm."""
    return (
        Sine(0.015, 50.0, offset_m=0.03),
        Sine(0.01, 100.0, offset_m=-0.025, phase_rad=math.pi / 2),
    )
