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

import functools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from sandbox import detlinalg as dl
from sandbox.control.controller import _PI_SATURATION, _mask, _per, _vec
from sandbox.control.observer import (
    Estimate,
    Observer,
    discrete_model,
    observer_from_params,
    stack_observers,
)
from sandbox.errors import ConfigError, ParameterError
from sandbox.jit import Kernel, entries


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

    Array-first (issue 25): one entry per marble; the tick of every law is one kernel
    (:func:`_sf_tick`, its law chosen per entry by ``LAW``), the Python source for a run
    alone and numba's compilation of it for an ensemble (:mod:`sandbox.jit`). An ensemble
    stacks its members' controllers into one (:meth:`stack`: per-entry law, gains, model and
    clamp, their observers stacked), the single object being N = 1 of it. Each law's closed
    form is checked bit for bit in ``tests/control/test_fast_paths.py``.
    """

    uses_integral = True
    LAW = -1  # the kernel's law: 0 PID, 1 LQI, 2 sliding mode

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
        self._stacked: tuple[np.ndarray, ...] | None = None
        self.reset()

    def _gains(self) -> tuple[float, float, float]:
        """The law's three gains as the kernel reads them (``g0, g1, g2``)."""
        raise NotImplementedError

    def _entry(self) -> tuple[float, ...]:
        """This controller's per-entry parameters, in :func:`_sf_tick`'s order."""
        ki = float(self.ki_eff[0])
        lim = self.integral_limit_n
        # |integral| <= limit / |ki| (no clamp: inf, and min/max with inf are exact)
        bound = lim / abs(ki) if math.isfinite(lim) and ki != 0.0 else math.inf
        return (float(self.LAW), *self._gains(), self.c, self.m, ki, bound,
                float(self.uses_integral), float(self.compensate_bias))

    @classmethod
    def stack(cls, ctls: Sequence[StateFeedback], entries: int = 1) -> StateFeedback:
        """One controller for the members ``ctls`` (PID, LQI or sliding mode, ``entries`` each:
        one per marble, in member order; their observers stacked by
        :func:`~sandbox.control.observer.stack_observers`): what each would do alone, entry
        by entry (a member alone gives each of its marbles its one law, gains and model)."""
        if not ctls:
            raise ConfigError("StateFeedback.stack: no controllers")
        if entries < 1:
            raise ConfigError(f"StateFeedback.stack: entries = {entries}, need >= 1")
        one = StateFeedback.__new__(StateFeedback)
        one.observer = stack_observers([c.observer for c in ctls], entries)
        cols = np.array([c._entry() for c in ctls for _ in range(entries)], float).T
        one._stacked = tuple(np.ascontiguousarray(col) for col in cols)
        one.uses_integral = bool(cols[8].any())
        one.reset()
        return one

    def reset(self) -> None:
        self.observer.reset()
        self._n = -1
        self._t_last: float | None = None
        self.estimate: Estimate | None = None

    def _shape(self, n: int) -> None:
        if self._n != n:
            self._n = n
            self._int = np.zeros(n)
            self._exc = np.zeros(n)  # desired - achieved force of the last tick (anti-windup)
            self._started = np.zeros(n, bool)
            self._t_prev = np.zeros(n)
            per = self._stacked if self._stacked is not None else self._entry()
            law, g0, g1, g2, c, m, ki, bound, integ, comp = per
            self._p = (entries(law, n, np.int64), entries(g0, n), entries(g1, n),
                       entries(g2, n), entries(c, n), entries(m, n), entries(ki, n),
                       entries(bound, n), entries(integ, n, bool), entries(comp, n, bool))

    @property
    def integral(self) -> np.ndarray:
        """The integral of the error, m s, shape (n,)."""
        return self._int.copy() if self._n >= 0 else np.zeros(0)

    def update(self, t_s: float, x_m, x_d_m, v_d_m_s, a_d_m_s2, active=None) -> np.ndarray:
        """Desired force(s) in N, shape (n,), at ``t_s`` (s) from the measured position (m)
        through the observer and the reference; entries outside ``active`` (a bool array,
        default all) keep their integral."""
        if active is None:
            est = self.observer.update(t_s, x_m)
        else:
            stacked: Any = self.observer  # (stack_observers' kinds take ``active``)
            est = stacked.update(t_s, x_m, active=active)
        self.estimate = est
        xe = _vec(est.x_m)
        n = xe.shape[0]
        self._shape(n)
        if self.uses_integral:
            if self._t_last is not None and t_s < self._t_last:
                raise ParameterError("t_s", t_s, "s", f">= previous tick {self._t_last:g}")
            self._t_last = t_s
        f = np.empty(n)
        _SF_TICK(n, float(t_s), xe, _vec(est.v_m_s), _vec(est.bias_n), _per(x_d_m, n),
                 _per(v_d_m_s, n), _per(a_d_m_s2, n), _mask(active, n), *self._p, self._int,
                 self._started, self._t_prev, self._exc, f)
        return f

    def saturation(self, desired_n, achieved_n, saturated=True, active=None) -> None:
        """What the actuator delivered (N, shape (n,)): to the observer as its input, and
        the excess of a saturated tick to the anti-windup (rounding-level ones ignored)."""
        a = _vec(achieved_n)
        self.observer.input(a)
        d = _vec(desired_n)
        n = d.shape[0]
        self._shape(n)
        _PI_SATURATION(n, d, a, _mask(saturated, n), _mask(active, n), _NO[n] if n in _NO
                       else _NO.setdefault(n, np.zeros(n, bool)), self._exc)


_NO: dict[int, np.ndarray] = {}  # PIFeedForward's "anti-windup rounding" flag: never here


def _sf_tick(t, xe, ve, be, xd, vd, ad, active, law, g0, g1, g2, c, m, ki, bound, integ_on,
             comp, integral, started, t_prev, excess, f):
    """:meth:`StateFeedback.update`'s tick for every entry after its observer (the one
    definition of PID, LQI and sliding mode; see :mod:`sandbox.jit`): the integral of the
    active entries moves on, every entry's force goes to ``f``."""
    for i in range(xe.shape[0]):
        e = xe[i] - xd[i]
        de = ve[i] - vd[i]
        g = 0.0
        if integ_on[i]:
            if active[i]:
                if started[i]:
                    step = e * (t - t_prev[i])
                    # integrating would push the request further past what the actuator gives
                    if (ki[i] * step) * excess[i] > 0:
                        step = 0.0
                    g = integral[i] + step
                    b = bound[i]
                    g = -b if -b > g else g
                    g = b if b < g else g
                    integral[i] = g
                started[i] = True
                t_prev[i] = t
            g = integral[i]
        if law[i] == 0:  # PID: kp e + ki int e + kd e'
            fb = g0[i] * e + g1[i] * g + g2[i] * de
        elif law[i] == 1:  # LQI: -(k_int int e + k_pos e + k_vel e')
            fb = -(g0[i] * g + g1[i] * e + g2[i] * de)
        else:  # sliding mode: (c - m lambda) e' - K sat((e' + lambda e) / phi)
            s = (de + g0[i] * e) / g2[i]
            s = -1.0 if -1.0 > s else s
            s = 1.0 if 1.0 < s else s
            fb = (c[i] - m[i] * g0[i]) * de - g1[i] * s
        v = fb + c[i] * vd[i] + m[i] * ad[i]
        if comp[i]:
            v = v - be[i]
        f[i] = v


_SF_TICK = Kernel(_sf_tick)


class PID(StateFeedback):
    """``F = kp e + ki int e + kd e' + C xd' + m xd'' - d`` (gains <= 0: N/m, N/(m s), N s/m)."""

    LAW = 0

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

    def _gains(self):
        return self.kp, self.ki, self.kd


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
    return np.array(_lqi_gains(float(mass_kg), float(drag_n_s_per_m), float(period_s),
                               float(q_int), float(q_pos), float(q_vel), float(r)))


@functools.lru_cache(maxsize=256)
def _lqi_gains(mass_kg, drag_n_s_per_m, period_s, q_int, q_pos, q_vel, r) -> tuple[float, ...]:
    # cached: an ensemble's members share their nominal model, and the Riccati solve on
    # plain floats takes milliseconds (a pure function of its floats: the same bits)
    phi2, gam2 = discrete_model(mass_kg, drag_n_s_per_m, period_s, bias=False)
    a = np.zeros((3, 3))
    a[0, 0], a[0, 1] = 1.0, period_s
    a[1:, 1:] = phi2
    b = np.zeros((3, 1))
    b[1:, 0] = gam2
    q = [[q_int, 0.0, 0.0], [0.0, q_pos, 0.0], [0.0, 0.0, q_vel]]
    k = dl.dlqr_gain(a.tolist(), b.tolist(), q, [[float(r)]])
    return tuple(float(v) for v in k[0])


class LQI(StateFeedback):
    """LQR with integral action on the linearised (here linear) marble model."""

    LAW = 1

    def __init__(self, gains: np.ndarray, observer: Observer, mass_kg, drag, **kw):
        self.k_int, self.k_pos, self.k_vel = (float(g) for g in gains)
        super().__init__(observer, mass_kg, drag, **kw)
        self.ki_eff = np.array([-self.k_int])

    def _gains(self):
        return self.k_int, self.k_pos, self.k_vel


class SlidingMode(StateFeedback):
    """``F = C xd' + m xd'' + (c - m lambda) e' - d - K sat((e' + lambda e) / phi)``."""

    uses_integral = False
    LAW = 2

    def __init__(
        self, lam: float, gain_n: float, boundary_m_s: float, observer, mass_kg, drag, **kw
    ):
        self.lam, self.gain, self.phi = float(lam), float(gain_n), float(boundary_m_s)
        super().__init__(observer, mass_kg, drag, **kw)

    def _gains(self):
        return self.lam, self.gain, self.phi


def _common(params) -> tuple[Observer, float, float]:
    mk = params.marble
    obs = observer_from_params(params, state_feedback=True)
    return obs, mk.mass_kg, mk.drag_n_s_per_m


def pid_from_params(params, *, n: int = 1, actuation_map=None, trajectories=()) -> PID:
    """``control.kind = pid``: gains ``kp_per_c, ki_per_c, kd_per_c`` times ``c``."""
    obs, m, c = _common(params)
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
    obs, m, c = _common(params)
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
    obs, m, c = _common(params)
    ctl = params.control
    return SlidingMode(ctl.smc_lambda_per_s, ctl.smc_gain_n, ctl.smc_boundary_m_s, obs, m, c)
