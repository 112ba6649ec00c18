"""Model predictive control over a horizon, with the actuator limits as reachable forces.

Each tick the controller takes the observer's estimate ``(x, v, d)`` (Kalman filter with
latency compensation by default), reads the reference over the next ``N`` ticks from the
trajectories (preview), and solves

``min sum_k ((x_k - x_d,k) / x_s)^2 + ((F_k - F_ff,k) / f_s)^2 + ((F_k - F_k-1) / df_s)^2``

over the forces ``F_0 .. F_N-1`` (held over each tick) subject to the marble's model (mass,
drag, the estimated bias ``d`` as a constant force; exact zero-order hold) and to
``F_k`` in the force range the actuation map can reach **at the predicted position** ``x_k``
(``force_bounds`` of the map's own model: the paper's or the model-aware one). For the two
marbles (Eq 16-18) the decision variables are the magnets' cosines ``C_k`` in their box, with
``F_k = f0_k + R_k C_k`` at the predicted positions, so the shared field is planned as one.

The problem is a linear least-squares problem with box bounds only. Its normal equations
have a constant part, ``X = G^T G / x_s^2 + I / f_s^2 + D^T D / df_s^2`` (``G`` the forces'
effect on the positions, ``D`` the differences), built once; the tick builds only the
linear term and solves the box-constrained quadratic exactly by the active-set method of
:func:`sandbox.detlinalg.box_qp`, warm-started from the previous plan and its working set
(one marble: with ``X^-1`` kept). For two marbles the unconstrained plan is each marble's own
``X F_i = c_i`` turned into cosines through the map's per-tick 2x2 matrices; only when it
leaves the box is ``M^T X M`` (``M`` the force matrices) built and the active set run. All of
it is plain float arithmetic in a fixed order (no BLAS/LAPACK, which round differently by
CPU): the same bits on every machine. It replaced ``scipy.optimize.lsq_linear`` (BVLS),
which gives the same minimiser to rounding (``tests/control/test_cpu_determinism.py``). No
QP solver is needed for box constraints (OSQP would be the choice with general linear
constraints). The bounds use the positions predicted by the previous tick's plan (the
reference on the first tick), which keeps the problem convex.

If the solve fails or returns something non-finite, the tick falls back to a safe command
(feed-forward plus a PD on the estimate, clipped to the reachable range) and the note
``mpc_fallback:<why>`` goes to the log's ``reason`` column.

One run or an ensemble, one marble or two (issue 25): the plan's tick is one kernel over
members, :func:`_mpc_tick` (one marble, an entry a member: the free response, the linear
term, the warm start, the solve by :func:`sandbox.detlinalg.box_qp_core`, the planned
positions) or :func:`_mpc2_tick` (two marbles, two entries a member: each marble's free
response and linear term by the same :func:`_mpc_linear`, the unconstrained plan, else the
normal equations in cosines and the same ``box_qp_core``), its state in :class:`_Plans`
(arrays over members: the last plan, its working set or cosines, its positions). A run alone
calls it with one member (the Python source, on Python lists); an ensemble stacks its
members' controllers into one (:meth:`MPC.stack`, :class:`StackedMPC`: the observers
stacked, members with equal models sharing one set of matrices, the horizon per member) and
calls the same source compiled by numba from :data:`sandbox.jit.THRESHOLD` members on (on
arrays). The references of entries sharing a trajectory are read once a tick; Setup 1's
force bounds for every member and predicted tick are one call of the map's kernel, and so
are the paper two-marble map's force matrices (:func:`_paper_rows`, the map's own row
formula); other maps are asked member by member.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from sandbox import detlinalg as dl
from sandbox import jit
from sandbox.control.controller import ForceRequest
from sandbox.control.observer import (
    Estimate,
    Observer,
    discrete_model,
    observer_from_params,
    stack_observers,
)
from sandbox.detlinalg import _fsolve, box_qp_core, box_qp_error
from sandbox.errors import ConfigError, ParameterError
from sandbox.jit import Kernel, as_vector
from sandbox.magnetics.actuation import _two_marble_row

MAX_HORIZON = {1: 60, 2: 25}  # ticks, by number of marbles


_vec = as_vector  # the one float-vector helper (sandbox.jit)


class MPC:
    """Receding-horizon controller for one or two marbles.

    Parameters
    ----------
    observer : Observer
    mass_kg, drag_n_s_per_m : float
        The nominal marble's model.
    period_s : float
        Control period (the camera's frame period), s.
    horizon : int
        Ticks predicted (>= 1).
    x_scale_m, f_scale_n, df_scale_n : float
        Cost scales: position error (m), departure from the feed-forward (N), force change
        per tick (N).
    actuation_map : map with ``force_bounds`` (one marble) or ``force_matrix`` (two)
    trajectories : sequence of Trajectory
        One per marble; ``None`` entries fall back to a constant-acceleration extrapolation.
    n : int
        Number of controlled marbles (1, or 2 with the two-marble map).
    """

    def __init__(
        self,
        observer: Observer,
        mass_kg: float,
        drag_n_s_per_m: float,
        period_s: float,
        horizon: int,
        x_scale_m: float,
        f_scale_n: float,
        df_scale_n: float,
        actuation_map: Any,
        trajectories: Sequence[Any] = (),
        n: int = 1,
        max_iter: int = 50,
    ):
        # set with scipy's BVLS (one marble at 60 ticks about 2 ms; two marbles past a 33 ms
        # tick beyond about 25) and kept with detlinalg's solver: one marble at 60 ticks
        # 0.9 ms median, two at 25 about 0.7 ms (docs/performance.md, issue 24)
        if n not in MAX_HORIZON:
            raise ParameterError("control.kind", "mpc", "", "one or two marbles (its plan is "
                                 f"written for those; {n} given)")
        hmax = MAX_HORIZON[n]
        if not (isinstance(horizon, int) and 1 <= horizon <= hmax):
            raise ParameterError(
                "control.mpc_horizon_steps",
                horizon,
                "1",
                f"[1, {hmax}] for {n} marble(s) (longer does not solve within a tick)",
            )
        for name, v, unit in (
            ("control.mpc_x_scale_m", x_scale_m, "m"),
            ("control.mpc_f_scale_n", f_scale_n, "N"),
            ("control.mpc_df_scale_n", df_scale_n, "N"),
            ("camera period", period_s, "s"),
        ):
            if not (v > 0 and math.isfinite(v)):
                raise ParameterError(name, v, unit, "> 0")
        self.observer = observer
        self.m, self.c, self.T, self.N = float(mass_kg), float(drag_n_s_per_m), period_s, horizon
        self.xs, self.fs, self.dfs = x_scale_m, f_scale_n, df_scale_n
        self.map = actuation_map
        self.two = n == 2
        self.n = n
        self.trajectories = list(trajectories)
        self.max_iter = max_iter
        # the constant matrices: a pure function of the model, shared by an ensemble's
        # members (the products and the inverse on plain floats take milliseconds)
        (self._P, self._G, self._Gt, self._D, self._Gsum, self._X, self._w,
         self._Xf) = _matrices(self.m, self.c, period_s, horizon, x_scale_m, f_scale_n,
                                 df_scale_n, n == 1)
        self.reset()

    def reset(self) -> None:
        self.observer.reset()
        if "_plans_one" in self.__dict__:  # the tick kernel's state (one member)
            self._plans.reset()
        self.estimate: Estimate | None = None
        self.fallbacks = 0

    @property
    def _plans(self) -> _Plans:
        """The plan's state and tick (:class:`_Plans` of this one member: one entry, or two
        for two marbles), made on first use (an ensemble's members never use their own)."""
        p = self.__dict__.get("_plans_one")
        if p is None:
            p = self.__dict__["_plans_one"] = _Plans([self])
        return p

    @property
    def _f_last(self) -> np.ndarray:
        """The force the map delivered on the last tick (N, shape (n,)): the force-rate
        cost's start."""
        return np.array(self._plans.flast, float)

    @_f_last.setter
    def _f_last(self, v: Any) -> None:
        self._plans.flast[:] = _vec(v).tolist()

    def _key(self) -> tuple[float, ...]:
        """What fixes this controller's constant matrices (members sharing it share them)."""
        return (self.m, self.c, self.T, float(self.N), self.xs, self.fs, self.dfs,
                float(self.max_iter))

    @classmethod
    def stack(cls, ctls: Sequence[MPC]) -> StackedMPC:
        """One controller for an ensemble's members (MPCs of one marble, one entry each, or
        of two, two entries each in member order; their observers stacked by
        :func:`~sandbox.control.observer.stack_observers`): what each would do alone, entry
        by entry (:class:`StackedMPC`)."""
        if not ctls or any(type(c) is not MPC for c in ctls):
            raise ConfigError("MPC.stack: MPC controllers only")
        if len({c.n for c in ctls}) != 1:
            raise ConfigError("MPC.stack: members must plan the same number of marbles")
        return StackedMPC(ctls)

    # -- references ------------------------------------------------------------------------
    def _refs(self, t_s: float, x_d, v_d, a_d) -> tuple[np.ndarray, np.ndarray]:
        """Desired x at ticks 1..N (n, N) and feed-forward at ticks 0..N-1 (n, N)."""
        trs = [self.trajectories[i] if i < len(self.trajectories) else None
               for i in range(self.n)]
        return _references(t_s, self.T, self.N, trs, _vec(x_d), _vec(v_d), _vec(a_d),
                           [self.c] * self.n, [self.m] * self.n)

    # -- the problem -----------------------------------------------------------------------
    def _solve(self, est, xr: np.ndarray, ff: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forces at tick 0 (n,) and the predicted positions (n, N): the tick kernel for this
        one member (raises :class:`_TickFailure` where its plan fails)."""
        f, plan, fails = self._plans.solve(est, xr, ff, None)
        if fails:
            raise _TickFailure(fails[0])
        return f, plan

    def _fallback(self, est, ff: np.ndarray, x_d: np.ndarray, v_d: np.ndarray) -> np.ndarray:
        # feed-forward + a PD at about -6c / -1c, clipped to what the map can reach here
        f = ff[:, 0] - est.bias_n - 6 * self.c * (est.x_m - x_d) - self.c * (est.v_m_s - v_d)
        if not self.two:
            lo, hi = self.map.force_bounds(est.x_m)
            f = np.clip(f, lo, hi)
        return np.nan_to_num(f, nan=0.0)

    def update(self, t_s: float, x_m, x_d_m, v_d_m_s, a_d_m_s2):
        est = self.observer.update(t_s, x_m)
        self.estimate = est
        x_d, v_d, a_d = _vec(x_d_m), _vec(v_d_m_s), _vec(a_d_m_s2)
        # the tick kernel, one member (StackedMPC's, N = 1)
        f, notes = self._plans.step(t_s, est, x_d, v_d, a_d, None)
        if notes:  # the tick goes on: the safe command, and the log says why
            self.fallbacks += 1
            return ForceRequest(f, notes[0])
        return f

    def saturation(self, desired_n, achieved_n, saturated: bool = True) -> None:
        a = np.nan_to_num(_vec(achieved_n), nan=0.0)
        self.observer.input(a)
        self._f_last = a


@functools.lru_cache(maxsize=64)
def _matrices(m: float, c: float, T: float, N: int, xs: float, fs: float, dfs: float,
              inverse: bool) -> tuple[Any, ...]:
    """MPC's constant matrices for the model ``(m, c, T)``, horizon ``N`` and cost scales:
    ``P`` (N, 2), ``G``, ``G^T``, ``D`` (N, N), ``G``'s row sums, ``X``, the weights and
    ``X^-1`` (when ``inverse``: one marble's range-space solve), else ``X``'s Cholesky factor
    (two marbles' unconstrained plan). Read only: members share them."""
    phi_a, gam_a = discrete_model(m, c, T, bias=False)
    phi, gam = phi_a.tolist(), gam_a.tolist()
    # x_k (k = 1..N) = P[k-1] . z0 + sum_j G[k-1][j] (F_j + d), plain floats (no BLAS)
    pw = dl.eye(2)
    P: list[list[float]] = []
    g: list[float] = []
    for _ in range(N):
        g.append(dl.matvec(pw, gam)[0])  # effect on x_{k+1} of F_{0} ... shifted below
        pw = dl.matmul(phi, pw)
        P.append(list(pw[0]))
    G = [[g[k - j] if j <= k else 0.0 for j in range(N)] for k in range(N)]
    D = [[1.0 if j == k else (-1.0 if j == k - 1 else 0.0) for j in range(N)] for k in range(N)]
    Gt = dl.transpose(G)
    Gsum = [dl.fsum_lr(row) for row in G]
    # the constant part of the normal equations: X = G'G/xs^2 + I/fs^2 + D'D/dfs^2
    wx, wf, wd = 1.0 / (xs * xs), 1.0 / (fs * fs), 1.0 / (dfs**2)
    gtg, dtd = dl.matmul(Gt, G), dl.matmul(dl.transpose(D), D)
    X = [[wx * gtg[i][j] + (wf if i == j else 0.0) + wd * dtd[i][j] for j in range(N)]
         for i in range(N)]
    return P, G, Gt, D, Gsum, X, (wx, wf, wd), dl.spd_inverse(X) if inverse else dl.cholesky(X)


def _why(e: BaseException) -> str:
    """A fallback's reason, as the log's ``reason`` column carries it (60 characters)."""
    why = type(e).__name__ + (f" {e}" if str(e) else "")
    return why[:60]


class _TickFailure(Exception):
    """A plan that failed on this tick (:meth:`MPC._solve`); the reason is the
    failure's own (``"ValueError box_qp: need lo <= hi"``)."""


def _references(t_s: float, T: float, N: int, trs: Sequence[Any], x_d, v_d, a_d, c, m,
                groups: Sequence[tuple[Any, float, float, Any]] | None = None,
                ) -> tuple[np.ndarray, np.ndarray]:
    """The preview of every entry (a marble, or an ensemble's member): desired x at ticks
    1..N (n, N) and feed-forward ``c v_d + m a_d`` at ticks 0..N-1 (n, N).

    An entry's trajectory ``trs[i]`` is read at ``t_s + k T`` (k = 0..N); ``None``
    extrapolates its ``x_d, v_d, a_d`` at constant acceleration. ``groups`` (``(trajectory,
    c, m, entries)``) gives entries that share a trajectory and a model: each group's
    preview is computed once (the same floats as entry by entry)."""
    ks = np.arange(N + 1)
    # the times t_s + k T as Python floats (k T is exact either way; a float is a faster
    # argument than numpy's scalar, and the same number)
    t0 = float(t_s)
    n = len(trs)
    xr = np.empty((n, N + 1))
    ff = np.empty((n, N + 1))
    if groups is None:
        groups = [(tr, c[i], m[i], i) for i, tr in enumerate(trs)]
    for tr, ci, mi, idx in groups:
        if tr is not None:
            vals = np.array([tr(t0 + k * T) for k in range(N + 1)])
            xr[idx], vv, aa = vals[:, 0], vals[:, 1], vals[:, 2]
        else:
            i = idx
            tau = ks * T
            xr[i] = x_d[i] + v_d[i] * tau + 0.5 * a_d[i] * (tau * tau)
            vv, aa = v_d[i] + a_d[i] * tau, np.full(len(ks), a_d[i])
        ff[idx] = ci * vv + mi * aa
    return xr[:, 1:], ff[:, :-1]


def _bound_rows(lo_a: np.ndarray, hi_a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A map's force bounds as the plan's box: ``(min, max)`` of the two, entry by entry."""
    return np.minimum(lo_a, hi_a), np.maximum(lo_a, hi_a)


class _Plans:
    """The plans of ``M`` members (a run alone: one; an ensemble: its members) and their
    tick: the references, the force bounds (one marble) or the force matrices (two) at the
    predicted positions, then one call of the tick kernel, :func:`_mpc_tick` (one marble,
    an entry a member) or :func:`_mpc2_tick` (two marbles, two entries a member in member
    order): the Python source below :data:`sandbox.jit.THRESHOLD` members, its state in
    Python lists; numba's compilation of it from there on, in arrays.

    Members whose models (mass, drag, period, horizon, cost scales) agree share one set of
    constant matrices; the horizon may differ from member to member.
    """

    def __init__(self, ctls: Sequence[MPC]):
        self.ctls = list(ctls)
        M = self.M = len(self.ctls)
        nm = self.nm = self.ctls[0].n  # entries a member: its marbles
        self.N = max(c.N for c in self.ctls)
        self.T = self.ctls[0].T
        if any(c.T != self.T for c in self.ctls):
            raise ConfigError("MPC.stack: members must share the control period")
        N = self.N
        keys: dict[tuple[float, ...], int] = {}
        reps: list[MPC] = []
        mi = []
        for c in self.ctls:
            k = c._key()
            if k not in keys:
                keys[k] = len(reps)
                reps.append(c)
            mi.append(keys[k])
        S = len(reps)

        def pad2(rows: list[list[float]], n: int) -> np.ndarray:
            out = np.zeros((N, N))
            out[:n, :n] = np.array(rows, float).reshape(n, n)
            return out

        P0, P1, GS = np.zeros((S, N)), np.zeros((S, N)), np.zeros((S, N))
        G, GT, X, XF = (np.zeros((S, N, N)) for _ in range(4))
        W = np.zeros((S, 3))
        HZ, IT = np.zeros(S, np.int64), np.zeros(S, np.int64)
        for s, c in enumerate(reps):
            n = c.N
            P0[s, :n] = [row[0] for row in c._P]
            P1[s, :n] = [row[1] for row in c._P]
            GS[s, :n] = c._Gsum
            G[s], GT[s], X[s] = pad2(c._G, n), pad2(c._Gt, n), pad2(c._X, n)
            XF[s] = pad2(c._Xf, n)  # X^-1 (one marble), X's Cholesky factor (two)
            W[s] = c._w
            HZ[s], IT[s] = n, max(c.max_iter, 4 * nm * n + 20)
        self.hz = [c.N for c in self.ctls]
        self.numba = jit.path(M) == "numba"
        self._const = [np.array(mi, np.int64), P0, P1, GS, G, GT, X, XF, W, HZ, IT]
        # the previews, an entry a marble: entries sharing a trajectory (equal ones) and a
        # model, computed once
        self.trs = [c.trajectories[j] if j < len(c.trajectories) else None
                    for c in self.ctls for j in range(nm)]
        groups: list[tuple[Any, float, float, list[int]]] = []
        for e, tr in enumerate(self.trs):
            c = self.ctls[e // nm]
            for g in groups if tr is not None else ():
                if g[1] == c.c and g[2] == c.m and (g[0] is tr or _equal(g[0], tr)):
                    g[3].append(e)
                    break
            else:
                groups.append((tr, c.c, c.m, [e]))
        self.groups = [(tr, c_, m_, np.array(idx) if tr is not None else idx[0])
                       for tr, c_, m_, idx in groups]
        maps = [c.map for c in self.ctls]
        self.maps = maps
        self._s1: Any = None
        self._paper: list[list[Any]] | None = None
        if nm == 2:
            self._two_marble_maps(maps)
        else:
            # the force bounds: Setup 1's on-axis map for every member and every predicted
            # tick in one kernel call (its force at the current limits), else each member's
            # own map
            from sandbox.magnetics.actuation import Setup1Map

            if all(type(mp) is Setup1Map and (mp.model != "vector" or mp.vector is None)
                   for mp in maps):
                self._s1 = Setup1Map.stack([mp for mp in maps for _ in range(N)])
                imax = np.repeat(np.array([float(mp.max_current_a) for mp in maps]), N)
                self._imax = (-imax, imax)
        self.reset()

    def _two_marble_maps(self, maps: list[Any]) -> None:
        """Two marbles: the cosines' box of each member, and for the paper's two-marble map
        (``F = R C``, Eq 17) its rows' parameters, so that R at every member's predicted
        positions is one call of :func:`_paper_rows` (the map's own row formula); any other
        map is asked member by member (``force_matrix``)."""
        from sandbox.magnetics.actuation import TwoMarbleMap
        from sandbox.magnetics.onaxis import prefactor

        self.c_lo = [math.cos(math.radians(mp.angle_max_deg)) for mp in maps]
        self.c_hi = [math.cos(math.radians(mp.angle_min_deg)) for mp in maps]
        if all(type(mp) is TwoMarbleMap and mp.model == "paper" for mp in maps):
            # the map's R (TwoMarbleGeometry.matrix): A B_H = prefactor(chi, V, m) B_H
            self._paper = [[float(mp.magnet1_x_m) for mp in maps],
                           [float(mp.magnet2_x_m) for mp in maps],
                           [prefactor(mp.chi_eff, mp.volume_m3, mp.moment_a_m2) * mp.b_h_t
                            for mp in maps],
                           [c.N for c in self.ctls]]

    def reset(self) -> None:
        """No plan yet (the references bound the first tick), no force delivered yet."""
        M, N, nm = self.M, self.N, self.nm
        E = M * nm
        conv = (lambda a: a) if self.numba else (lambda a: a.tolist())
        if nm == 1:
            st = [np.zeros((M, N)), np.zeros((M, N), np.int64), np.zeros(M, bool),
                  np.zeros((M, N)), np.zeros((M, N)), np.zeros(M, bool)]
            scratch = [np.zeros(N), np.zeros(N), np.zeros(N), np.zeros(N),
                       np.zeros(N, np.int64), np.zeros(N), np.zeros(N), np.zeros(N),
                       np.zeros((N, N)), np.zeros(N, np.int64), np.zeros(N, np.int64)]
            self.fprev, self.side, self.has_prev, self.plan, self.xpred, self.has_pred = (
                conv(a) for a in st)
        else:
            n2 = 2 * N
            # the cosines of the last plan (shifted one tick: the warm start), the plan's
            # positions and those shifted (the next tick's force matrices are taken there)
            st = [np.zeros((M, n2)), np.zeros(M, bool), np.zeros((E, N)), np.zeros((E, N)),
                  np.zeros(M, bool)]
            scratch = [np.zeros((2, N)), np.zeros((2, N)), np.zeros((2, N)), np.zeros(N),
                       np.zeros(n2), np.zeros((n2, n2)), np.zeros(n2), np.zeros(n2),
                       np.zeros(n2), np.zeros(n2, np.int64), np.zeros(n2), np.zeros(n2),
                       np.zeros(n2), np.zeros((n2, n2)), np.zeros(n2, np.int64),
                       np.zeros(n2, np.int64)]
            self.uprev, self.has_prev, self.plan, self.xpred, self.has_pred = (
                conv(a) for a in st)
            self._rows = conv(np.zeros((E, N, 2)))
            self._f0 = conv(np.zeros((E, N)))  # the paper's model: F = R C, no offset
        out = [np.zeros(E), np.zeros(M, np.int64), np.zeros((M, 2))]
        self.f, self.status, self.info = (conv(a) for a in out)
        self._scratch = [conv(a) for a in scratch]
        self.flast = conv(np.zeros(E))
        if "_const_k" not in self.__dict__:
            self._const_k = [conv(a) for a in self._const]
            if nm == 2:
                self._box = [conv(np.array(self.c_lo)), conv(np.array(self.c_hi))]
                if self._paper is not None:
                    p = self._paper
                    self._paper_k = [conv(np.array(p[0])), conv(np.array(p[1])),
                                     conv(np.array(p[2])), conv(np.array(p[3], np.int64))]

    def _bounds(self, xp: np.ndarray, active: np.ndarray | None) -> tuple[Any, Any, dict]:
        """The plan's box at the predicted positions ``xp`` (M, N): lo, hi (M, N), and the
        members whose map failed there (member -> reason)."""
        bad: dict[int, str] = {}
        if self._s1 is not None:
            x = xp.reshape(-1)
            with np.errstate(all="ignore"):
                a = self._s1.force_many(self._imax[0], x)
                b = self._s1.force_many(self._imax[1], x)
            # the map's force_bounds (min and max over its limit commands), then the box
            lo, hi = _bound_rows(*_bound_rows(a, b))
            return lo.reshape(xp.shape), hi.reshape(xp.shape), bad
        lo, hi = np.zeros(xp.shape), np.zeros(xp.shape)
        for i, mp in enumerate(self.maps):
            if active is not None and not active[i]:
                continue
            n = self.hz[i]
            try:
                lo[i, :n], hi[i, :n] = _bound_rows(*mp.force_bounds(xp[i, :n]))
            except Exception as e:  # noqa: BLE001 - this member's tick falls back
                bad[i] = _why(e)
        return lo, hi, bad

    def _force_matrices(self, xp: np.ndarray, active: np.ndarray) -> tuple[Any, Any, dict]:
        """Two marbles: ``F ~ f0 + R C`` at the predicted positions ``xp`` (2 M, N), as the
        kernel takes them: ``f0`` (2 M, N) and R's rows (2 M, N, 2) (entry ``2 i + j``: marble
        j of member i), and the members whose map failed there (member -> reason). The
        paper's map: one call of :func:`_paper_rows`; another: each member's
        ``force_matrix`` tick by tick, linearised at the last plan's cosines."""
        bad: dict[int, str] = {}
        if self._paper is not None:
            _PAPER_ROWS(self.M, xp if self.numba else xp.tolist(), *self._paper_k, self._rows)
            return self._f0, self._rows, bad
        f0, rows = np.zeros((2 * self.M, self.N)), np.zeros((2 * self.M, self.N, 2))
        for i, mp in enumerate(self.maps):
            if not active[i]:
                continue
            u = np.asarray(self.uprev[i], float) if self.has_prev[i] else None
            try:
                for k in range(self.hz[i]):
                    off, R = mp.force_matrix(xp[2 * i : 2 * i + 2, k],
                                             None if u is None else u[2 * k : 2 * k + 2])
                    f0[2 * i : 2 * i + 2, k] = np.asarray(off, float)
                    rows[2 * i : 2 * i + 2, k] = np.asarray(R, float)
            except Exception as e:  # noqa: BLE001 - this member's tick falls back
                bad[i] = _why(e)
        if self.numba:
            return f0, rows, bad
        return f0.tolist(), rows.tolist(), bad

    def solve(self, est: Estimate, xr: np.ndarray, ff: np.ndarray, active: Any
              ) -> tuple[np.ndarray, np.ndarray, dict[int, str]]:
        """Every active member's plan for the estimate ``est`` and the preview ``xr, ff``
        (an entry a marble: (M nm, N)): the forces at tick 0 (M nm,), the planned positions
        (M nm, N) and the members whose plan failed (member -> reason; their plan state is
        reset)."""
        M, N, nm = self.M, self.N, self.nm
        conv = (lambda a: a) if self.numba else (lambda a: a.tolist())
        act = np.ones(M, bool) if active is None else np.array(active, bool)
        has = np.asarray(self.has_pred, bool)
        if nm > 1:
            has = np.repeat(has, nm)
        xp = np.where(has[:, None], np.asarray(self.xpred, float), xr) if has.any() else xr
        if nm == 1:
            lo, hi, bad = self._bounds(xp, act)
        else:
            f0, rows, bad = self._force_matrices(xp, act)
        for i in bad:
            act[i] = False
        xe, ve, be = (jit.entries(v, M * nm) for v in (est.x_m, est.v_m_s, est.bias_n))
        if nm == 1:
            _MPC_TICK(M, conv(act), conv(xe), conv(ve), conv(be), conv(xr), conv(ff),
                      conv(lo), conv(hi), self.flast, *self._const_k, self.fprev, self.side,
                      self.has_prev, self.plan, self.xpred, self.has_pred, self.f,
                      self.status, self.info, *self._scratch)
        else:
            _MPC2_TICK(M, conv(act), conv(xe), conv(ve), conv(be), conv(xr), conv(ff), f0,
                       rows, *self._box, self.flast, *self._const_k, self.uprev,
                       self.has_prev, self.plan, self.xpred, self.has_pred, self.f,
                       self.status, self.info, *self._scratch)
        fails = dict(bad)
        for i in range(M):
            code = int(self.status[i])
            if act[i] and code >= 2:
                e = (FloatingPointError("non-finite plan") if code == 4
                     else box_qp_error(code, self.info[i]))
                fails[i] = _why(e)
        for i in fails:
            self.has_prev[i] = False
            self.has_pred[i] = False
        return np.array(self.f, float), np.array(self.plan, float)[:, :N], fails

    def step(self, t_s: float, est: Estimate, x_d, v_d, a_d, active: Any
             ) -> tuple[np.ndarray, dict[int, str]]:
        """One tick: the forces (M nm,) and, for the members that fell back on this tick,
        the log's note (``mpc_fallback:<why>``)."""
        E, nm = self.M * self.nm, self.nm
        xd, vd, ad = (jit.entries(v, E) for v in (x_d, v_d, a_d))
        xr, ff = _references(t_s, self.T, self.N, self.trs, xd, vd, ad, None, None,
                             self.groups)
        f, _, fails = self.solve(est, xr, ff, active)
        notes: dict[int, str] = {}
        for i, why in fails.items():
            c = self.ctls[i]
            a, b = i * nm, i * nm + nm
            one = Estimate(est.x_m[a:b], est.v_m_s[a:b], est.bias_n[a:b])
            f[a:b] = c._fallback(one, ff[a:b], xd[a:b], vd[a:b])
            notes[i] = f"mpc_fallback:{why}"
        return f, notes

    def set_last(self, a: np.ndarray, active: Any) -> None:
        """The force delivered on this tick (N, (M nm,)) for the active entries."""
        vals = a.tolist()
        if active is None:
            self.flast[:] = a if self.numba else vals
            return
        for i in np.flatnonzero(active).tolist():
            self.flast[i] = vals[i]


def _equal(a: Any, b: Any) -> bool:
    """Whether two trajectories are equal (an ensemble's members' copies of one)."""
    try:
        return bool(a == b)
    except Exception:  # noqa: BLE001 - (one that cannot compare: its own group)
        return False


class StackedMPC:
    """MPCs of an ensemble's members as one controller (:meth:`MPC.stack`): one entry per
    member and marble (two-marble members: entries ``2 i, 2 i + 1``), the plans one tick
    kernel call (:class:`_Plans`), the observers stacked. ``update`` and ``saturation`` take
    ``active`` (by entry; members without a frame keep their plan); a member whose plan
    fails on a tick gets its fallback command, and :attr:`notes` (member ->
    ``mpc_fallback:<why>``) says so for that tick's log."""

    def __init__(self, ctls: Sequence[MPC]):
        self.nm = ctls[0].n
        self.observer = stack_observers([c.observer for c in ctls], self.nm)
        self._plans = _Plans(ctls)
        self.n = len(ctls)
        self.reset()

    def reset(self) -> None:
        self.observer.reset()
        self._plans.reset()
        self.estimate: Estimate | None = None
        self.notes: dict[int, str] = {}
        self.fallbacks = np.zeros(self.n, np.int64)

    def update(self, t_s: float, x_m, x_d_m, v_d_m_s, a_d_m_s2, active=None) -> np.ndarray:
        """Desired force per entry (N, shape (M nm,)) at ``t_s`` (s)."""
        if active is None:
            est = self.observer.update(t_s, x_m)
            members = None
        else:
            est = self.observer.update(t_s, x_m, active=active)
            # (a member's entries are active together: the lean loop's run_e)
            members = np.asarray(active, bool)[:: self.nm] if self.nm > 1 else active
        self.estimate = est
        f, self.notes = self._plans.step(t_s, est, x_d_m, v_d_m_s, a_d_m_s2, members)
        for i in self.notes:
            self.fallbacks[i] += 1
        return f

    def saturation(self, desired_n, achieved_n, saturated=True, active=None) -> None:
        """What the map delivered (N, shape (M nm,)): the observer's input and the next
        tick's force-rate start."""
        a = np.nan_to_num(_vec(achieved_n), nan=0.0)
        self.observer.input(a)
        self._plans.set_last(a, active)


@jit.scalar
def _mpc_linear(n, p0, p1, gs, gt, wx, wf, wd, xi, vi, bi, xri, ffi, fl, free, r1, gv):
    """One marble's free response and the normal equations' linear term over its ``n``
    ticks (both kernels' first step): ``free_k = P[k] . (x, v) + d sum_j G[k][j]``, ``r1 =
    x_d - free``, ``gv = G^T r1 / xs^2 + ff / fs^2 + D^T d0 / dfs^2`` (``d0 = (fl, 0, ...)``,
    the last force delivered)."""
    # x_k (k = 1..N) = P[k-1] . z0 + sum_j G[k-1][j] (F_j + d)
    for k in range(n):
        free[k] = p0[k] * xi + p1[k] * vi + bi * gs[k]
        r1[k] = xri[k] - free[k]
    for j in range(n):
        row = gt[j]
        acc = 0.0
        for k in range(n):
            acc += row[k] * r1[k]
        gv[j] = wx * acc + wf * ffi[j]
    gv[0] += wd * fl  # D^T d0: only d0[0] is non-zero, D[0][0] = 1


def _mpc_tick(active, xe, ve, be, xr, ff, lo, hi, flast, mi, P0, P1, GS, G, GT, X, XI, W, HZ,
              IT, fprev, side, has_prev, plan, xpred, has_pred, f, status, info, free, r1, gv,
              x, st, y, z, rhs, low, fr, fx):
    """One tick of every active entry's one-marble plan (the one definition; see
    :mod:`sandbox.jit`, and :class:`MPC` for the problem): the free response, the normal
    equations' linear term, the warm start from the last plan and its working set, the
    box-constrained solve (:func:`sandbox.detlinalg.box_qp_core`, the range-space form
    with ``X^-1``), the plan's positions. ``status``: 0/1 solved, 2/3 the solve failed
    (:func:`~sandbox.detlinalg.box_qp_error`), 4 a non-finite plan."""
    for i in range(len(xe)):
        if not active[i]:
            continue
        s = mi[i]
        n = HZ[s]
        p0 = P0[s]
        p1 = P1[s]
        gs = GS[s]
        wx = W[s][0]
        wf = W[s][1]
        wd = W[s][2]
        xi = xe[i]
        vi = ve[i]
        bi = be[i]
        loi = lo[i]
        hii = hi[i]
        _mpc_linear(n, p0, p1, gs, GT[s], wx, wf, wd, xi, vi, bi, xr[i], ff[i], flast[i], free,
                    r1, gv)
        fp = fprev[i]
        sd = side[i]
        if has_prev[i]:
            # a force that sat at its bound starts at the new bound: the working set
            # carries over (the bounds move with the predicted positions)
            for k in range(n):
                x[k] = loi[k] if sd[k] < 0 else (hii[k] if sd[k] > 0 else fp[k])
        else:
            for k in range(n):
                x[k] = 0.0
        code = box_qp_core(X[s], gv, loi, hii, x, n, IT[s], XI[s], True, st, y, z, rhs, low,
                           fr, fx, info[i])
        status[i] = code
        if code >= 2:
            continue
        # out of iterations (not seen) the plan is still feasible, as BVLS's was
        for k in range(n):
            kk = k + 1 if k + 1 < n else n - 1
            v = x[kk]
            sd[k] = -1 if v <= loi[kk] else (1 if v >= hii[kk] else 0)
            fp[k] = v
        has_prev[i] = True
        finite = True
        for k in range(n):
            if not math.isfinite(x[k]):
                finite = False
        if not finite:
            status[i] = 4
            continue
        pl = plan[i]
        g = G[s]
        for k in range(n):
            row = g[k]
            acc = 0.0
            for j in range(n):
                acc += row[j] * x[j]
            pl[k] = free[k] + acc
        # the plan's positions, shifted one tick, bound the next tick's forces
        xp = xpred[i]
        for k in range(n):
            xp[k] = pl[k + 1] if k + 1 < n else pl[n - 1]
        has_pred[i] = True
        f[i] = x[0]


_MPC_TICK = Kernel(_mpc_tick)


def _mpc2_tick(active, xe, ve, be, xr, ff, f0, rows, clo, chi, flast, mi, P0, P1, GS, G, GT, X,
               LOW, W, HZ, IT, uprev, has_prev, plan, xpred, has_pred, f, status, info, free,
               cv, fa, r1, u, H, gv, lov, hiv, st, y, z, rhs, low, fr, fx):
    """One tick of every active member's two-marble plan (the one definition; see
    :mod:`sandbox.jit`, and :class:`MPC` for the problem): member i's marbles are entries
    ``2 i, 2 i + 1`` of ``xe .. ff``, ``f0``, ``rows`` (R's rows, ``F_k ~ f0_k + R_k C_k``)
    and ``flast``. Each marble's free response and linear term (:func:`_mpc_linear`, as one
    marble's); the unconstrained plan, each marble's own ``X F = c`` (``LOW``: X's Cholesky
    factor) turned into cosines through the 2x2 ``R_k``; where that leaves the box or an
    ``R_k`` is singular, the normal equations in cosines ``H = sum_i M_i^T X M_i`` and the
    box-constrained solve (:func:`sandbox.detlinalg.box_qp_core`) warm-started from the
    last plan's cosines; the forces and the plan's positions. ``status``: -1 the
    unconstrained plan, 0/1 the box's solve, 2/3 it failed (:func:`~sandbox.detlinalg.
    box_qp_error`), 4 a non-finite plan."""
    for i in range(len(active)):
        if not active[i]:
            continue
        s = mi[i]
        n = HZ[s]
        n2 = 2 * n
        w = W[s]
        x_ = X[s]
        lw = LOW[s]
        a = 2 * i
        for j in range(2):
            e = a + j
            _mpc_linear(n, P0[s], P1[s], GS[s], GT[s], w[0], w[1], w[2], xe[e], ve[e], be[e],
                        xr[e], ff[e], flast[e], free[j], r1, cv[j])
        c_lo = clo[i]
        c_hi = chi[i]
        r0 = rows[a]
        q0 = rows[a + 1]
        g0 = f0[a]
        h0 = f0[a + 1]
        # F = f0 + M C is one-to-one while every R_k is invertible, so the unconstrained
        # plan is each marble's own X F_j = c_j; when its cosines are in the box it is the
        # answer, and no 2N x 2N system is built (the usual tick)
        for j in range(2):
            fj = fa[j]
            cj = cv[j]
            for k in range(n):
                fj[k] = cj[k]
            _fsolve(lw, n, fj)
        inside = True
        for k in range(n):
            p = r0[k][0]
            q = r0[k][1]
            r = q0[k][0]
            t = q0[k][1]
            det = p * t - q * r
            e0 = fa[0][k] - g0[k]
            e1 = fa[1][k] - h0[k]
            if det == 0.0 or not math.isfinite(det):
                inside = False
                break
            u0 = (t * e0 - q * e1) / det
            u1 = (p * e1 - r * e0) / det
            if not (c_lo <= u0 <= c_hi and c_lo <= u1 <= c_hi):
                inside = False
                break
            u[2 * k] = u0
            u[2 * k + 1] = u1
        if inside:
            status[i] = -1
        else:
            # the normal equations in cosines: H = sum_j M_j^T X M_j, g = sum_j M_j^T (c_j -
            # X f0_j), M_j's row k the 2 cosines of tick k (R_k's row j)
            for p in range(n2):
                gv[p] = 0.0
                lov[p] = c_lo
                hiv[p] = c_hi
                hp = H[p]
                for q in range(n2):
                    hp[q] = 0.0
            for j in range(2):
                rj = rows[a + j]
                fj = f0[a + j]
                cj = cv[j]
                for k in range(n):
                    xk = x_[k]
                    acc = 0.0
                    for m in range(n):
                        acc += xk[m] * fj[m]
                    wk = cj[k] - acc
                    for b in range(2):
                        rkb = rj[k][b]
                        gv[2 * k + b] += rkb * wk
                        hrow = H[2 * k + b]
                        for m in range(n):
                            t = rkb * xk[m]
                            hrow[2 * m] += t * rj[m][0]
                            hrow[2 * m + 1] += t * rj[m][1]
            up = uprev[i]
            if has_prev[i]:
                for p in range(n2):
                    u[p] = up[p]
            else:
                for p in range(n2):
                    u[p] = 0.0
            code = box_qp_core(H, gv, lov, hiv, u, n2, IT[s], H, False, st, y, z, rhs, low, fr,
                               fx, info[i])
            status[i] = code
            if code >= 2:
                continue
        # the cosines shifted one tick: the next tick's warm start (and linearisation)
        up = uprev[i]
        for p in range(n2 - 2):
            up[p] = u[p + 2]
        up[n2 - 2] = u[n2 - 2]
        up[n2 - 1] = u[n2 - 1]
        has_prev[i] = True
        finite = True
        for j in range(2):
            rj = rows[a + j]
            fj = f0[a + j]
            fk = fa[j]  # (the unconstrained forces are not needed any more)
            for k in range(n):
                v = fj[k] + rj[k][0] * u[2 * k] + rj[k][1] * u[2 * k + 1]
                fk[k] = v
                if not math.isfinite(v):
                    finite = False
        if not finite:
            status[i] = 4
            continue
        g = G[s]
        for j in range(2):
            fk = fa[j]
            fr_ = free[j]
            pl = plan[a + j]
            xp = xpred[a + j]
            for k in range(n):
                row = g[k]
                acc = 0.0
                for m in range(n):
                    acc += row[m] * fk[m]
                pl[k] = fr_[k] + acc
            # the plan's positions, shifted one tick: the next tick's force matrices
            for k in range(n):
                xp[k] = pl[k + 1] if k + 1 < n else pl[n - 1]
            f[a + j] = fk[0]
        has_pred[i] = True


_MPC2_TICK = Kernel(_mpc2_tick)


def _paper_rows(xp, x1, x2, ai, hz, rows):
    """R's rows (Eq 17) of every member's marbles at their predicted positions ``xp`` (2 M,
    N; entry ``2 i + j`` marble j of member i) over its horizon ``hz[i]``: the two-marble
    map's own row formula (:func:`~sandbox.magnetics.actuation._two_marble_row`, ``ai`` = A
    B_H), what ``TwoMarbleMap.force_matrix`` gives with the paper's model."""
    for e in range(len(xp)):
        i = e // 2
        xe = xp[e]
        re = rows[e]
        for k in range(hz[i]):
            r_a, r_b = _two_marble_row(xe[k], x1[i], x2[i], ai[i])
            rk = re[k]
            rk[0] = r_a
            rk[1] = r_b


_PAPER_ROWS = Kernel(_paper_rows)


def mpc_from_params(params, *, n: int = 1, actuation_map=None, trajectories=()) -> MPC:
    """``control.kind = mpc`` with the ``control.mpc_*`` settings and its observer."""
    if actuation_map is None:
        raise ParameterError("control.kind", "mpc", "", "a scenario with an actuation map")
    mk, ctl = params.marble, params.control
    return MPC(
        observer_from_params(params, state_feedback=True),
        mk.mass_kg,
        mk.drag_n_s_per_m,
        1.0 / params.camera.fps,
        ctl.mpc_horizon_steps,
        ctl.mpc_x_scale_m,
        ctl.mpc_f_scale_n,
        ctl.mpc_df_scale_n,
        actuation_map,
        trajectories,
        n=n,
    )
