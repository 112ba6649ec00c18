"""State-feedback controllers on the observer's estimate: PID, LQI, sliding mode.

Every one sees ``(x, v, d)`` from its observer (:mod:`sandbox.control.observer`; a Kalman
filter with latency compensation by default, ``observer.kind = auto``) and adds the
feed-forward of Eq 14, ``C xd' + m xd''``, and the estimated bias ``-d`` to its feedback. The
sign convention is Eq 14's: the error is ``e = x - x_d``. They work on arrays (one entry per
controlled marble; the two-marble map turns the forces into the two magnets' angles, Eq 16-18)
and take time as an argument.

* :class:`PID`: ``kp e + ki int e + kd (v - xd')``, conditional-integration anti-windup.
* :class:`LQI`: the discrete LQR of ``[int e, e, e']`` on the nominal marble's model (mass,
  drag, one control period), weights by Bryson's rule (``control.lqi_*``).
* :class:`SlidingMode`: ``s = e' + lambda e``; the equivalent control of the marble's model
  plus ``-K sat(s / phi)`` (a boundary layer of width ``phi``, no chattering).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sandbox import detlinalg as dl
from sandbox.control.controller import _vec
from sandbox.control.observer import Estimate, Observer, discrete_model, observer_from_params
from sandbox.errors import ParameterError


class StateFeedback:
    """Shared machinery: observer, feed-forward, bias compensation, anti-windup integral.

    Parameters
    ----------
    observer : Observer
    mass_kg, drag_n_s_per_m : float
        The nominal marble's mass (kg) and drag coefficient (N s/m).
    compensate_bias : bool
        Subtract the observer's force-bias estimate.
    integral_limit_n : float
        Clamp on the integral's force contribution, N.

    The per-tick arithmetic is on Python floats, one entry per marble (for one or two
    marbles numpy's per-call overhead would dominate the tick): each law is one ``law1``
    (its closed form is checked bit for bit in ``tests/control/test_fast_paths.py``).
    """

    uses_integral = True

    def __init__(
        self,
        observer: Observer,
        mass_kg: float,
        drag_n_s_per_m: float,
        *,
        compensate_bias: bool = True,
        integral_limit_n: float = math.inf,
    ):
        self.observer = observer
        self.m, self.c = float(mass_kg), float(drag_n_s_per_m)
        self.compensate_bias = compensate_bias
        self.integral_limit_n = float(integral_limit_n)
        self.ki_eff = np.zeros(1)  # force per (m s) of the integral, for anti-windup
        self.reset()

    def reset(self) -> None:
        self.observer.reset()
        self._int: list[float] = []
        self._t_prev: float | None = None
        self._exc: list[float] = []  # desired - achieved force of the last tick (anti-windup)
        self.estimate: Estimate | None = None

    @property
    def integral(self) -> np.ndarray:
        """The integral of the error, m s, shape (n,)."""
        return np.array(self._int, float)

    def _integrate(self, t_s: float, e: list[float]) -> None:
        n = len(e)
        if len(self._int) != n:
            self._int = [0.0] * n
            self._exc = [0.0] * n
        if self._t_prev is not None:
            dt = t_s - self._t_prev
            if dt < 0:
                raise ParameterError("t_s", t_s, "s", f">= previous tick {self._t_prev:g}")
            step = [ei * dt for ei in e]
            exc = self._exc
            if len(exc) == n and any(exc):
                # integrating would push the request further past what the actuator delivers
                ki = float(self.ki_eff[0])
                step = [0.0 if (ki * s) * x > 0 else s for s, x in zip(step, exc, strict=True)]
            integ = [a + s for a, s in zip(self._int, step, strict=True)]
            lim = self._limit()
            if lim is not None:
                integ = [min(max(v, -lim), lim) for v in integ]
            self._int = integ
        self._t_prev = t_s

    def _limit(self) -> float | None:
        """``integral_limit_n / |ki|`` in m s (None: no clamp), for the current gain."""
        ki = float(self.ki_eff[0])
        if not math.isfinite(self.integral_limit_n) or ki == 0.0:
            return None
        return self.integral_limit_n / abs(ki)

    def law1(self, e: float, de: float, integral: float) -> float:
        """Feedback force (N) of one marble from its error (m), error rate (m/s) and integral
        (m s), on floats."""
        raise NotImplementedError

    def update(self, t_s: float, x_m, x_d_m, v_d_m_s, a_d_m_s2) -> np.ndarray:
        est = self.observer.update(t_s, x_m)
        self.estimate = est
        x_d, v_d, a_d = _floats(x_d_m), _floats(v_d_m_s), _floats(a_d_m_s2)
        xe, ve = est.x_m.tolist(), est.v_m_s.tolist()
        e = [a - b for a, b in zip(xe, x_d, strict=True)]
        de = [a - b for a, b in zip(ve, v_d, strict=True)]
        if self.uses_integral:
            self._integrate(t_s, e)
        integ = self._int if self.uses_integral else [0.0] * len(e)
        c, m, law1 = self.c, self.m, self.law1
        f = [
            law1(ei, dei, ii) + c * vi + m * ai
            for ei, dei, ii, vi, ai in zip(e, de, integ, v_d, a_d, strict=True)
        ]
        if self.compensate_bias:
            f = [fi - bi for fi, bi in zip(f, est.bias_n.tolist(), strict=True)]
        return np.array(f)

    def saturation(self, desired_n, achieved_n, saturated: bool = True) -> None:
        a = _vec(achieved_n)
        self.observer.input(a)
        if not saturated:
            if any(self._exc) or len(self._exc) != len(a):
                self._exc = [0.0] * len(a)
            return
        d = _floats(desired_n)
        self._exc = [
            (di - ai) if abs(di - ai) > 1e-9 * abs(di) else 0.0
            for di, ai in zip(d, a.tolist(), strict=True)
        ]


def _floats(a) -> list[float]:
    """A vector (array_like, shape (n,)) as a list of Python floats."""
    return _vec(a).tolist()


class PID(StateFeedback):
    """``F = kp e + ki int e + kd e' + C xd' + m xd'' - d`` (gains <= 0: N/m, N/(m s), N s/m)."""

    def __init__(self, kp: float, ki: float, kd: float, observer: Observer, mass_kg, drag, **kw):
        for name, v, unit in (
            ("control.kp", kp, "N/m"),
            ("control.ki", ki, "N/(m s)"),
            ("control.kd", kd, "N s/m"),
        ):
            if not (v <= 0 and math.isfinite(v)):
                raise ParameterError(name, v, unit, "<= 0 (error is x - x_d)")
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        super().__init__(observer, mass_kg, drag, **kw)
        self.ki_eff = np.array([self.ki])

    def law1(self, e, de, integral):
        return self.kp * e + self.ki * integral + self.kd * de


def lqi_gains(
    mass_kg: float,
    drag_n_s_per_m: float,
    period_s: float,
    q_int: float,
    q_pos: float,
    q_vel: float,
    r: float,
) -> np.ndarray:
    """Discrete LQR gains ``[k_int, k_pos, k_vel]`` for ``[int e, e, e']`` (u = -K z).

    The model is the marble's over one control period (exact zero-order hold) with the
    integrator ``int e += e dt``; weights ``Q = diag(q_int, q_pos, q_vel)``, ``R = r``.
    The Riccati equation and the gain are solved by :mod:`sandbox.detlinalg` (plain floats,
    the same bits on every CPU; it agrees with ``scipy.linalg.solve_discrete_are``).
    """
    phi2, gam2 = discrete_model(mass_kg, drag_n_s_per_m, period_s, bias=False)
    a = np.zeros((3, 3))
    a[0, 0], a[0, 1] = 1.0, period_s
    a[1:, 1:] = phi2
    b = np.zeros((3, 1))
    b[1:, 0] = gam2
    q = [[q_int, 0.0, 0.0], [0.0, q_pos, 0.0], [0.0, 0.0, q_vel]]
    k = dl.dlqr_gain(a.tolist(), b.tolist(), q, [[float(r)]])
    return np.array(k[0])


class LQI(StateFeedback):
    """LQR with integral action on the linearised (here linear) marble model."""

    def __init__(self, gains: np.ndarray, observer: Observer, mass_kg, drag, **kw):
        self.k_int, self.k_pos, self.k_vel = (float(g) for g in gains)
        super().__init__(observer, mass_kg, drag, **kw)
        self.ki_eff = np.array([-self.k_int])

    def law1(self, e, de, integral):
        return -(self.k_int * integral + self.k_pos * e + self.k_vel * de)


class SlidingMode(StateFeedback):
    """``F = C xd' + m xd'' + (c - m lambda) e' - d - K sat((e' + lambda e) / phi)``."""

    uses_integral = False

    def __init__(
        self, lam: float, gain_n: float, boundary_m_s: float, observer, mass_kg, drag, **kw
    ):
        self.lam, self.gain, self.phi = float(lam), float(gain_n), float(boundary_m_s)
        super().__init__(observer, mass_kg, drag, **kw)

    def law1(self, e, de, integral):
        s = de + self.lam * e
        return (self.c - self.m * self.lam) * de - self.gain * min(max(s / self.phi, -1.0), 1.0)


def _common(params, n: int, actuation_map: Any) -> tuple[Observer, float, float]:
    mk = params.marble
    obs = observer_from_params(params, n, actuation_map, state_feedback=True)
    return obs, mk.mass_kg, mk.drag_n_s_per_m


def pid_from_params(params, *, n: int = 1, actuation_map=None, trajectories=()) -> PID:
    """``control.kind = pid``: gains ``kp_per_c, ki_per_c, kd_per_c`` times ``c``."""
    obs, m, c = _common(params, n, actuation_map)
    ctl = params.control
    return PID(
        ctl.kp_per_c * c,
        ctl.ki_per_c * c,
        ctl.kd_per_c * c,
        obs,
        m,
        c,
        integral_limit_n=ctl.integral_limit_n,
    )


def lqi_from_params(params, *, n: int = 1, actuation_map=None, trajectories=()) -> LQI:
    """``control.kind = lqi``: Bryson weights ``1/x_max^2`` from ``control.lqi_*``."""
    obs, m, c = _common(params, n, actuation_map)
    ctl = params.control
    k = lqi_gains(
        m,
        c,
        1.0 / params.camera.fps,
        1.0 / ctl.lqi_int_max_m_s**2,
        1.0 / ctl.lqi_x_max_m**2,
        1.0 / ctl.lqi_v_max_m_s**2,
        1.0 / ctl.lqi_f_max_n**2,
    )
    return LQI(k, obs, m, c, integral_limit_n=ctl.integral_limit_n)


def smc_from_params(params, *, n: int = 1, actuation_map=None, trajectories=()) -> SlidingMode:
    """``control.kind = smc``: ``smc_lambda_per_s``, ``smc_gain_n``, ``smc_boundary_m_s``."""
    obs, m, c = _common(params, n, actuation_map)
    ctl = params.control
    return SlidingMode(ctl.smc_lambda_per_s, ctl.smc_gain_n, ctl.smc_boundary_m_s, obs, m, c)
