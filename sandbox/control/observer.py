"""State observers in front of a controller: the raw measurement, or a Kalman filter.

The marble's model along the channel (Eq 1, 2): ``m dv/dt = F + d - c v``, ``dx/dt = v``,
with ``F`` the force the actuation map says it commanded (the input), ``c`` the drag
coefficient and ``d`` an unknown, slowly varying force (the map's model error, ripples). The
camera reports ``x`` of the frame exposed ``latency_s`` before the tick, with white noise and
pixel quantisation.

:class:`MarbleKalman` filters at the exposure times and then predicts, with the forces
applied since, across the latency to the tick's time (latency compensation). The process is
discretised exactly (matrix exponential, :func:`sandbox.detlinalg.expm`: plain floats, the
same bits on every CPU), so the filter is right at any tick spacing. The
measurement variance comes from the camera: ``noise_std_m^2 + pixel_size_m^2 / 12``.

:class:`RawObserver` (``observer.kind = none``) passes the measurement through and estimates
the velocity by a low-passed finite difference, for state-feedback controllers that need one.

Both take time as an argument (no clock inside) and work on arrays, one entry per marble.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from sandbox.detlinalg import expm
from sandbox.errors import ConfigError, ParameterError
from sandbox.jit import Kernel, entries
from sandbox.jit import as_vector as _vec


@dataclass(frozen=True)
class Estimate:
    """An observer's estimate at the tick's time.

    Attributes
    ----------
    x_m, v_m_s, bias_n : numpy.ndarray, shape (n,)
        Position (m), velocity (m/s) and estimated unmodelled force (N) of each marble.
    """

    x_m: np.ndarray
    v_m_s: np.ndarray
    bias_n: np.ndarray


@runtime_checkable
class Observer(Protocol):
    """What a controller needs from an observer."""

    def reset(self) -> None:
        """Forget the estimate and the input history."""
        ...

    def update(self, t_s: float, x_meas_m: Any) -> Estimate:
        """Take the measurement of the tick at ``t_s`` (s); return the estimate at ``t_s``."""
        ...

    def input(self, force_n: Any) -> None:
        """The force (N, shape (n,)) applied from the last update's time on."""
        ...


def discrete_model(
    mass_kg: float, drag_n_s_per_m: float, dt_s: float, bias: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of the marble's model over ``dt_s``.

    State ``[x, v]`` or ``[x, v, d]`` (with the force bias ``d``), input the force in N.

    Returns
    -------
    Phi : numpy.ndarray, shape (k, k)
    Gamma : numpy.ndarray, shape (k,)
        ``z(t + dt) = Phi z(t) + Gamma F`` for ``F`` held over the interval.
    """
    k = 3 if bias else 2
    a = np.zeros((k + 1, k + 1))
    a[0, 1] = 1.0
    if mass_kg > 0:
        a[1, 1] = -drag_n_s_per_m / mass_kg
        a[1, k] = 1.0 / mass_kg
        if bias:
            a[1, 2] = 1.0 / mass_kg
        e = np.array(expm((a * dt_s).tolist()))
        return e[:k, :k], e[:k, k]
    # massless limit (overdamped): v = (F + d) / c, x integrates it
    phi, gam = np.eye(k), np.zeros(k)
    if drag_n_s_per_m > 0:
        gam[0] = dt_s / drag_n_s_per_m
        if bias:
            phi[0, 2] = dt_s / drag_n_s_per_m
    return phi, gam


class RawObserver:
    """The measurement as it is, the velocity from a low-passed finite difference.

    Array-first (issue 25): one entry per marble; an ensemble stacks its members' observers
    into one (:meth:`stack`, a filter time constant per entry) and the tick is one kernel
    (:func:`_raw_tick`) for a single run and for N members.

    Parameters
    ----------
    filter_s : float or array_like
        Time constant of the first-order low-pass on the difference quotient, in s (0: none).
    """

    def __init__(self, filter_s: float | np.ndarray = 0.1):
        a = np.asarray(filter_s, float)
        if not (np.all(a >= 0) and np.all(np.isfinite(a))):
            raise ParameterError("observer.velocity_filter_s", filter_s, "s", ">= 0")
        self.filter_s = float(a) if a.ndim == 0 else a
        self.reset()

    @classmethod
    def stack(cls, obs: Sequence[RawObserver], entries: int = 1) -> RawObserver:
        """One observer for the members ``obs`` (``entries`` each: one per marble), entries
        in member order, each with its member's time constant."""
        return cls(np.concatenate([np.broadcast_to(np.asarray(o.filter_s, float), (entries,))
                                   for o in obs]))

    def reset(self) -> None:
        self._started = np.zeros(0, bool)
        self._t = np.zeros(0)
        self._x = np.zeros(0)
        self._v = np.zeros(0)

    def update(self, t_s: float, x_meas_m: Any, active: Any = None) -> Estimate:
        """The estimate at ``t_s`` (s) from the measurement (m, shape (n,)); entries outside
        ``active`` (a bool array, default all) keep their state."""
        x = np.array(x_meas_m, float, ndmin=1)
        n = x.shape[0]
        if self._started.shape != (n,):
            self._started = np.zeros(n, bool)
            self._t, self._x, self._v = np.zeros(n), np.zeros(n), np.zeros(n)
            self._filt = entries(self.filter_s, n)
        v = np.empty(n)
        _RAW_TICK(n, float(t_s), x, _all(active, n), self._filt, self._started, self._t,
                  self._x, self._v, v)
        return Estimate(x, v, np.zeros(n))

    def input(self, force_n: Any) -> None:
        return None


def _raw_tick(t, x, active, filt, started, t_prev, x_prev, v, v_out):
    """:meth:`RawObserver.update` for every entry (the one definition; see
    :mod:`sandbox.jit`): the low-passed difference quotient of the active entries moves on,
    every entry's velocity goes to ``v_out``."""
    for i in range(x.shape[0]):
        if active[i]:
            if not started[i]:
                v[i] = 0.0
                started[i] = True
            else:
                dt = t - t_prev[i]
                if dt > 0:
                    raw = (x[i] - x_prev[i]) / dt
                    w = dt / (filt[i] + dt)
                    v[i] = v[i] + w * (raw - v[i])
            t_prev[i] = t
            x_prev[i] = x[i]
        v_out[i] = v[i]


def _kf_predict(pg, f, z, out):
    """:class:`MarbleKalman`'s prediction over one input segment for every entry: ``out =
    Phi z + Gamma f`` (``pg``: Phi's 9 entries row by row, then Gamma's 3; ``out`` may be
    ``z``)."""
    p00, p01, p02, p10, p11, p12 = pg[0], pg[1], pg[2], pg[3], pg[4], pg[5]
    p20, p21, p22, g0, g1, g2 = pg[6], pg[7], pg[8], pg[9], pg[10], pg[11]
    for i in range(z.shape[0]):
        z0, z1, z2, fi = z[i, 0], z[i, 1], z[i, 2], f[i]
        out[i, 0] = p00 * z0 + p01 * z1 + p02 * z2 + g0 * fi
        out[i, 1] = p10 * z0 + p11 * z1 + p12 * z2 + g1 * fi
        out[i, 2] = p20 * z0 + p21 * z1 + p22 * z2 + g2 * fi


def _kf_correct(k, x, z):
    """:class:`MarbleKalman`'s measurement update for every entry, gain ``k`` (3,)."""
    k0, k1, k2 = k[0], k[1], k[2]
    for i in range(z.shape[0]):
        z0 = z[i, 0]
        z[i, 0] = z0 + k0 * (x[i] - z0)
        z[i, 1] = z[i, 1] + k1 * (x[i] - z0)
        z[i, 2] = z[i, 2] + k2 * (x[i] - z0)


_RAW_TICK = Kernel(_raw_tick)
_KF_PREDICT = Kernel(_kf_predict)
_KF_CORRECT = Kernel(_kf_correct)


def _all(active: Any, n: int) -> np.ndarray:
    """A bool mask (None: every entry) as an (n,) bool array."""
    if active is None:
        return np.ones(n, bool)
    return entries(active, n, bool)


_ZERO3 = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def _ab3(a, b):
    return tuple(
        tuple(a[r][0] * b[0][c] + a[r][1] * b[1][c] + a[r][2] * b[2][c] for c in range(3))
        for r in range(3)
    )


def _abt3(a, b):
    return tuple(
        tuple(a[r][0] * b[c][0] + a[r][1] * b[c][1] + a[r][2] * b[c][2] for c in range(3))
        for r in range(3)
    )


def _add3(a, b):
    return tuple(tuple(a[r][c] + b[r][c] for c in range(3)) for r in range(3))


def _close3(a, b, rel: float = 1e-9) -> bool:
    return all(
        abs(a[r][c] - b[r][c]) <= rel * (abs(a[r][r] * a[c][c]) ** 0.5 + 1e-300)
        for r in range(3)
        for c in range(3)
    )


class MarbleKalman:
    """Kalman filter on ``[x, v, d]`` per marble with latency compensation.

    Parameters
    ----------
    mass_kg, drag_n_s_per_m : float
        The nominal marble's mass (kg) and drag coefficient ``c`` (N s/m).
    meas_var_m2 : float
        Variance of a position measurement, m^2.
    latency_s : float
        Time from exposure to the tick that sees the frame, s (``latency_frames / fps``).
    force_std_n : float
        Unmodelled force, white, held over each tick: its standard deviation in N.
    bias : bool
        Estimate the force bias ``d`` (random walk).
    bias_rate_n_sqrt_s : float
        Random-walk rate of ``d`` in N/sqrt(s).
    """

    def __init__(
        self,
        mass_kg: float,
        drag_n_s_per_m: float,
        meas_var_m2: float,
        latency_s: float = 0.0,
        force_std_n: float = 3e-8,
        bias: bool = True,
        bias_rate_n_sqrt_s: float = 5e-8,
    ):
        for name, v, unit in (
            ("marble.mass_kg", mass_kg, "kg"),
            ("marble.drag_n_s_per_m", drag_n_s_per_m, "N s/m"),
            ("observer measurement variance", meas_var_m2, "m^2"),
            ("observer latency", latency_s, "s"),
            ("observer.force_std_n", force_std_n, "N"),
            ("observer.bias_rate_n_sqrt_s", bias_rate_n_sqrt_s, "N/s^0.5"),
        ):
            if not (v >= 0 and math.isfinite(v)):
                raise ParameterError(name, v, unit, ">= 0 and finite")
        self.m, self.c = float(mass_kg), float(drag_n_s_per_m)
        # a noise-free camera would make the update singular; keep a floor (1 um^2)
        self.r = max(float(meas_var_m2), 1e-12)
        self.latency_s = float(latency_s)
        self.q_f = float(force_std_n) ** 2
        self.bias = bool(bias)
        self.q_b = float(bias_rate_n_sqrt_s) ** 2
        self.k = 3 if bias else 2
        self._cache: dict[float, Any] = {}  # dt -> (Phi, Gamma, Q) as float tuples, [Phi Gamma]
        self.reset()

    def _key(self) -> tuple[float, ...]:
        return (self.m, self.c, self.r, self.latency_s, self.q_f, float(self.bias), self.q_b)

    @classmethod
    def stack(cls, obs: Sequence[MarbleKalman], entries: int = 1) -> MarbleKalman:
        """One filter for the members ``obs`` (``entries`` each: one per marble, entries in
        member order).

        The covariance and the gain depend only on the model and the tick times, which
        members in lockstep share (and a member's marbles share alone): the members must have
        the same filter parameters (else a one-line ConfigError); each entry's state is its
        own, so any number of entries a member is the same filter (``entries`` is taken for
        the other observers' sake)."""
        keys = {o._key() for o in obs}
        if len(keys) != 1:
            raise ConfigError("MarbleKalman.stack: members' filter parameters differ")
        one = copy.copy(obs[0])  # its parameters as they are (no round trip through sqrt)
        one._cache = {}
        one.reset()
        return one

    # The covariance (shared by every entry: it depends only on the tick times) is on Python
    # floats, unrolled for the three states (without the bias its row and column stay zero);
    # once it has converged for a tick spacing it is frozen (steady-state gain) until the
    # spacing changes (a missing frame). Each entry's state moves in the kernels
    # _kf_predict and _kf_correct (sandbox.jit: compiled for an ensemble's N entries).
    def reset(self) -> None:
        self._z = np.zeros((0, 3))  # filtered state [x, v, d] at the exposure time, per entry
        self._p = _ZERO3
        self._tau: float | None = None  # exposure time of the filtered state
        self._inputs: list[tuple[float, np.ndarray]] = []  # (start time, force), in order
        self._t_last: float | None = None
        self._steady: tuple[float, tuple[float, float, float]] | None = None  # (dt, gain)
        self._p_post = _ZERO3

    def _step(self, dt: float):
        key = round(dt, 12)
        got = self._cache.get(key)
        if got is None:
            phi3, gam3, q3 = np.zeros((3, 3)), np.zeros(3), np.zeros((3, 3))
            phi, gam = discrete_model(self.m, self.c, dt, self.bias)
            phi3[: self.k, : self.k], gam3[: self.k] = phi, gam
            q3[: self.k, : self.k] = self.q_f * np.outer(gam, gam)
            if self.bias:
                q3[2, 2] += self.q_b * dt
            got = (
                tuple(map(tuple, phi3.tolist())),
                tuple(gam3.tolist()),
                tuple(map(tuple, q3.tolist())),
                np.concatenate([phi3.ravel(), gam3]),
            )
            if len(self._cache) < 64:
                self._cache[key] = got
        return got

    def _force(self, t: float, n: int) -> np.ndarray:
        f = np.zeros(n)
        lim = t + 1e-12
        for t0, u in self._inputs:
            if t0 <= lim:
                f = u
            else:
                break
        return f

    def _segments(self, t0: float, t1: float) -> list[tuple[float, float]]:
        """Sub-intervals of [t0, t1] over which the input is constant."""
        a, b = t0 + 1e-12, t1 - 1e-12
        inner = [ti for ti, _ in self._inputs if a < ti < b]
        if not inner:  # the usual case: one segment
            return [(t0, t1)] if t1 - t0 > 1e-12 else []
        cuts = [t0, *inner, t1]
        return [(a, b) for a, b in zip(cuts[:-1], cuts[1:], strict=True) if b - a > 1e-12]

    def _propagate(self, z: np.ndarray, t0: float, t1: float, with_p: bool):
        """``z`` (n, 3) predicted from ``t0`` to ``t1`` in place; the input segments."""
        n = z.shape[0]
        segs = self._segments(t0, t1)
        for a, b in segs:
            phi, _gam, q, pg = self._step(b - a)
            _KF_PREDICT(n, pg, self._force(a, n), z, z)
            if with_p:
                self._p = _add3(_abt3(_ab3(phi, self._p), phi), q)
        return segs

    def update(self, t_s: float, x_meas_m: Any, active: Any = None) -> Estimate:
        """The estimate at ``t_s`` (s) from the measurement (m, shape (n,)) of the frame
        exposed ``latency_s`` before. Every entry moves on (the filter's tick times are
        shared): ``active`` is accepted for the stacked controllers' call and not used, an
        ensemble's ended members' entries are carried along unread."""
        xs = np.array(x_meas_m, float, ndmin=1)
        n = xs.shape[0]
        tau = t_s - self.latency_s
        if self._t_last is not None and t_s < self._t_last:
            raise ParameterError("t_s", t_s, "s", f">= previous tick {self._t_last:g}")
        if self._tau is None or self._z.shape[0] != n:
            self._z = np.zeros((n, 3))
            self._z[:, 0] = xs
            self._p = ((self.r, 0.0, 0.0), (0.0, 2e-3**2, 0.0), (0.0, 0.0, (3e-7) ** 2 * self.bias))
            self._steady = None
        else:
            dt = tau - self._tau
            st = self._steady
            steady = st is not None and abs(st[0] - dt) < 1e-12
            segs = self._propagate(self._z, self._tau, tau, not steady)
            if steady and st is not None:
                k0, k1, k2 = st[1]
            else:
                p = self._p
                s = p[0][0] + self.r
                k0, k1, k2 = p[0][0] / s, p[1][0] / s, p[2][0] / s
                new = (
                    (p[0][0] - k0 * k0 * s, p[0][1] - k0 * k1 * s, p[0][2] - k0 * k2 * s),
                    (p[1][0] - k1 * k0 * s, p[1][1] - k1 * k1 * s, p[1][2] - k1 * k2 * s),
                    (p[2][0] - k2 * k0 * s, p[2][1] - k2 * k1 * s, p[2][2] - k2 * k2 * s),
                )
                new = tuple(  # type: ignore[assignment]
                    tuple(0.5 * (new[r][c] + new[c][r]) for c in range(3)) for r in range(3)
                )
                # converged for this spacing (one input segment): freeze the gain
                if len(segs) == 1 and _close3(new, self._p_post):
                    self._steady = (dt, (k0, k1, k2))
                else:
                    self._steady = None
                self._p = self._p_post = new
            _KF_CORRECT(n, np.array((k0, k1, k2)), xs, self._z)
        self._tau, self._t_last = tau, t_s
        # forces applied before the exposure are no longer needed (keep the one in force)
        while len(self._inputs) > 1 and self._inputs[1][0] <= tau + 1e-12:
            self._inputs.pop(0)
        now = self._z.copy()
        self._propagate(now, tau, t_s, False)
        return Estimate(now[:, 0].copy(), now[:, 1].copy(), now[:, 2].copy())

    def input(self, force_n: Any) -> None:
        if self._t_last is None:
            return
        a = _vec(force_n)
        f = np.where(np.isfinite(a), a, 0.0)
        if self._inputs and abs(self._inputs[-1][0] - self._t_last) < 1e-12:
            self._inputs[-1] = (self._t_last, f)
        else:
            self._inputs.append((self._t_last, f))


def measurement_variance(params) -> float:
    """Camera position variance in m^2: white noise plus uniform pixel quantisation."""
    cam = params.camera
    return cam.noise_std_m**2 + cam.pixel_size_m**2 / 12.0


def resolved_kind(params, state_feedback: bool) -> str:
    """``observer.kind`` with ``auto`` resolved: kalman for state feedback, else none."""
    k = params.observer.kind
    if k == "auto":
        return "kalman" if state_feedback else "none"
    return k


def observer_from_params(params, state_feedback=False):
    """The observer of ``observer.kind`` for the nominal marble and camera."""
    ob, mk, cam = params.observer, params.marble, params.camera
    if resolved_kind(params, state_feedback) == "kalman":
        return MarbleKalman(
            mk.mass_kg,
            mk.drag_n_s_per_m,
            measurement_variance(params),
            latency_s=cam.latency_frames / cam.fps,
            force_std_n=ob.force_std_n,
            bias=ob.bias,
            bias_rate_n_sqrt_s=ob.bias_rate_n_sqrt_s,
        )
    return RawObserver(ob.velocity_filter_s)


def stack_observers(obs: Sequence[Any], entries: int = 1) -> Any:
    """One observer for an ensemble's members (``entries`` each: one per marble, in member
    order): :meth:`RawObserver.stack`, or for Kalman filters :class:`_KalmanGroups` (one
    :meth:`MarbleKalman.stack` per parameter set, split where members skip a tick); a
    one-line ConfigError for any other mix."""
    kinds = {type(o) for o in obs}
    if kinds == {RawObserver}:
        return RawObserver.stack(obs, entries)
    if kinds == {MarbleKalman}:
        return _KalmanGroups(obs, entries)
    raise ConfigError(f"stack_observers: cannot stack {sorted(k.__name__ for k in kinds)}")


class _KalmanGroups:
    """Stacked Kalman filters of an ensemble's members: one :meth:`MarbleKalman.stack` (a
    *part*) per set of entries that share their filter parameters and their history of tick
    times (the covariance and gain depend on nothing else), the estimates gathered in member
    order.

    The parts start as one per parameter set (a sweep over the nominal mass has several).
    An ``update`` whose ``active`` leaves some of a part's entries out (a member without a
    frame holds, an ended member) splits the part in two, each a copy of its filter with its
    own entries' states and inputs; the left-out part is not called, so each entry's filter
    is its run alone's, which was not called on that tick either. ``input`` goes to the
    parts the last ``update`` moved (run_loop's saturation follows that tick's update)."""

    def __init__(self, obs: Sequence[MarbleKalman], entries: int = 1):
        groups: dict[tuple[float, ...], list[int]] = {}
        for i, o in enumerate(obs):
            groups.setdefault(o._key(), []).append(i)
        self.n = len(obs) * entries
        self._filters = [MarbleKalman.stack([obs[i] for i in idx], entries)
                         for idx in groups.values()]
        self._groups = [(np.array(idx)[:, None] * entries + np.arange(entries)).ravel()
                        for idx in groups.values()]
        self.reset()

    def reset(self) -> None:
        for o in self._filters:
            o.reset()
        self.parts = list(zip(self._groups, self._filters, strict=True))
        self._part = np.empty(self.n, np.int64)  # entry -> its part
        for j, (idx, _) in enumerate(self.parts):
            self._part[idx] = j
        self._moved: list[int] = list(range(len(self.parts)))
        self._est = (np.zeros(self.n), np.zeros(self.n), np.zeros(self.n))

    def _split(self, active: np.ndarray) -> list[int]:
        """The parts with every entry in ``active`` (those with some split first)."""
        k = len(self.parts)
        on = np.bincount(self._part, weights=active, minlength=k)
        size = np.bincount(self._part, minlength=k)
        for j in np.flatnonzero((on > 0) & (on < size)).tolist():
            idx, o = self.parts[j]
            sel = active[idx]
            self.parts[j] = (idx[sel], _kalman_part(o, sel))
            self.parts.append((idx[~sel], _kalman_part(o, ~sel)))
            self._part[idx[~sel]] = len(self.parts) - 1
            on = np.append(on, 0)
        return np.flatnonzero(on > 0).tolist()

    def update(self, t_s: float, x_meas_m: Any, active: Any = None) -> Estimate:
        x = np.array(x_meas_m, float, ndmin=1)
        if active is None or len(self.parts) == 1 and np.all(active):
            moved = list(range(len(self.parts)))
        else:
            moved = self._split(_all(active, self.n))
        self._moved = moved
        if len(self.parts) == 1 and moved:  # one filter over every entry: as it is
            return self.parts[0][1].update(t_s, x)
        xe, ve, be = self._est
        for j in moved:
            idx, o = self.parts[j]
            est = o.update(t_s, x[idx])
            xe[idx], ve[idx], be[idx] = est.x_m, est.v_m_s, est.bias_n
        # (a left-out entry's estimate is the last one it had: not read)
        return Estimate(xe.copy(), ve.copy(), be.copy())

    def input(self, force_n: Any) -> None:
        a = _vec(force_n)
        if len(self.parts) == 1:
            if self._moved:
                self.parts[0][1].input(a)
            return
        for j in self._moved:
            idx, o = self.parts[j]
            o.input(a[idx])


def _kalman_part(o: MarbleKalman, sel: np.ndarray) -> MarbleKalman:
    """A copy of the stacked filter ``o`` over its entries ``sel`` (a bool mask): the shared
    covariance, tick times and input times as they are, the entries' states and inputs."""
    new = copy.copy(o)
    new._cache = dict(o._cache)
    if o._z.shape[0]:
        new._z = o._z[sel].copy()
    new._inputs = [(t, u[sel].copy()) for t, u in o._inputs]
    return new


class Observed:
    """A controller that sees the observer's position estimate instead of the measurement.

    Parameters
    ----------
    inner : Controller
        Any controller (e.g. :class:`~sandbox.control.controller.PIFeedForward`).
    observer : Observer
        Gets the measurement and, through :meth:`saturation`, the force the map delivered.
    """

    def __init__(self, inner: Any, observer: Observer):
        self.inner, self.observer = inner, observer
        self.estimate: Estimate | None = None

    @classmethod
    def stack(cls, ctls: Sequence[Observed], entries: int = 1) -> Observed:
        """One for an ensemble's members (``entries`` each: one per marble, in member order):
        their inner controllers stacked (``type(inner).stack``, which knows its members'
        entries), their observers too (:func:`stack_observers`)."""
        inner = [c.inner for c in ctls]
        return cls(type(inner[0]).stack(inner),
                   stack_observers([c.observer for c in ctls], entries))

    def reset(self) -> None:
        self.inner.reset()
        self.observer.reset()
        self.estimate = None

    def update(self, t_s: float, x_m, x_d_m, v_d_m_s, a_d_m_s2, active=None):
        if active is None:  # (a user's observer or controller need not take ``active``)
            self.estimate = self.observer.update(t_s, x_m)
            return self.inner.update(t_s, self.estimate.x_m, x_d_m, v_d_m_s, a_d_m_s2)
        stacked: Any = self.observer  # (stack_observers' kinds take ``active``)
        self.estimate = stacked.update(t_s, x_m, active=active)
        return self.inner.update(t_s, self.estimate.x_m, x_d_m, v_d_m_s, a_d_m_s2, active=active)

    def saturation(self, desired_n, achieved_n, saturated=True, active=None) -> None:
        if active is None:
            self.inner.saturation(desired_n, achieved_n, saturated)
        else:
            self.inner.saturation(desired_n, achieved_n, saturated, active=active)
        self.observer.input(achieved_n)


# -- parameter block (sandbox.params registry) -----------------------------------------------
# The ``observer.*`` parameter block of the tree, declared beside the code that reads it;
# sandbox.params assembles the tree from its registry (docs/architecture.md, "Parameters: blocks
# beside their owners"). The imports are here so that the section stands alone.

from dataclasses import dataclass  # noqa: E402

from sandbox.params import Block, p, register_block  # noqa: E402


@register_block("observer")
@dataclass(frozen=True)
class ObserverBlock(Block):
    """State observer in front of the controller (issue 16, ``sandbox/control/observer.py``)."""

    kind: str = p(
        "auto",
        "",
        "none: the raw (latent, noisy) camera position; kalman: a Kalman filter on the marble "
        "model with latency compensation (noise from camera.noise_std_m and pixel_size_m); "
        "auto: kalman for pid/lqi/smc/mpc, none for pi_ff and user classes",
        "issue 16",
        choices=("auto", "none", "kalman"),
    )
    force_std_n: float = p(
        3e-8,
        "N",
        "kalman: unmodelled force, white, standard deviation per tick",
        "chosen: about the ripple and map errors (tuned, docs/controllers.md)",
        0.0,
        1e-3,
    )
    bias: bool = p(
        True, "", "kalman: estimate a slowly varying force bias (the maps' model error)", "issue 16"
    )
    bias_rate_n_sqrt_s: float = p(
        5e-8,
        "N/s^0.5",
        "kalman: random-walk rate of the force bias",
        "chosen (tuned, docs/controllers.md)",
        0.0,
        1e-3,
    )
    velocity_filter_s: float = p(
        0.1,
        "s",
        "none: time constant of the low-pass on the finite-difference velocity (state feedback)",
        "chosen: three frames",
        0.0,
        10.0,
    )
