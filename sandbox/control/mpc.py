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
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from sandbox import detlinalg as dl
from sandbox.control.controller import ForceRequest
from sandbox.control.observer import Estimate, Observer, discrete_model, observer_from_params
from sandbox.errors import ParameterError
from sandbox.jit import as_vector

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
        hmax = MAX_HORIZON[min(n, 2)]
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
        phi_a, gam_a = discrete_model(self.m, self.c, period_s, bias=False)
        phi, gam = phi_a.tolist(), gam_a.tolist()
        # x_k (k = 1..N) = P[k-1] . z0 + sum_j G[k-1][j] (F_j + d), plain floats (no BLAS)
        pw = dl.eye(2)
        P: list[list[float]] = []
        g: list[float] = []
        for _ in range(horizon):
            g.append(dl.matvec(pw, gam)[0])  # effect on x_{k+1} of F_{0} ... shifted below
            pw = dl.matmul(phi, pw)
            P.append(list(pw[0]))
        N = horizon
        G = [[g[k - j] if j <= k else 0.0 for j in range(N)] for k in range(N)]
        D = [[1.0 if j == k else (-1.0 if j == k - 1 else 0.0) for j in range(N)] for k in range(N)]
        self._P, self._G, self._Gt, self._D = P, G, dl.transpose(G), D
        self._Gsum = [dl.fsum_lr(row) for row in G]
        # the constant part of the normal equations: X = G'G/xs^2 + I/fs^2 + D'D/dfs^2
        wx, wf, wd = 1.0 / (self.xs * self.xs), 1.0 / (self.fs * self.fs), 1.0 / (self.dfs**2)
        gtg, dtd = dl.matmul(self._Gt, G), dl.matmul(dl.transpose(D), D)
        self._X = [
            [wx * gtg[i][j] + (wf if i == j else 0.0) + wd * dtd[i][j] for j in range(N)]
            for i in range(N)
        ]
        self._w = (wx, wf, wd)
        self._factors: dict[tuple[int, ...], list[list[float]]] = {}  # X is constant
        self._Xinv = dl.spd_inverse(self._X) if n == 1 else None
        self.reset()

    def reset(self) -> None:
        self.observer.reset()
        self._x_pred: np.ndarray | None = None
        self._f_last = np.zeros(self.n)
        self._u_prev: np.ndarray | None = None
        self._f_prev: list[float] | None = None  # one marble: the last plan, shifted
        self._side_prev: list[int] = []  # and which of its forces sat at a bound (-1, 0, +1)
        self.estimate: Estimate | None = None
        self.fallbacks = 0

    # -- references ------------------------------------------------------------------------
    def _refs(self, t_s: float, x_d, v_d, a_d) -> tuple[np.ndarray, np.ndarray]:
        """Desired x at ticks 1..N (n, N) and feed-forward at ticks 0..N-1 (n, N)."""
        ks = np.arange(self.N + 1)
        xr = np.empty((self.n, self.N + 1))
        ff = np.empty((self.n, self.N + 1))
        for i in range(self.n):
            tr = self.trajectories[i] if i < len(self.trajectories) else None
            if tr is not None:
                vals = np.array([tr(t_s + k * self.T) for k in ks])
                xr[i], vv, aa = vals[:, 0], vals[:, 1], vals[:, 2]
            else:
                tau = ks * self.T
                xr[i] = x_d[i] + v_d[i] * tau + 0.5 * a_d[i] * (tau * tau)
                vv, aa = v_d[i] + a_d[i] * tau, np.full(len(ks), a_d[i])
            ff[i] = self.c * vv + self.m * aa
        return xr[:, 1:], ff[:, :-1]

    # -- the problem -----------------------------------------------------------------------
    def _linear(self, r1: list[float], ff: list[float], f_last: float) -> list[float]:
        """The linear term of the normal equations for one marble's forces:
        ``G^T r1 / xs^2 + ff / fs^2 + D^T d0 / dfs^2`` (``d0 = (f_last, 0, ...)``)."""
        wx, wf, wd = self._w
        Gt = self._Gt
        out = [wx * dl.dot(Gt[j], r1) + wf * ff[j] for j in range(self.N)]
        out[0] += wd * f_last  # D^T d0: only d0[0] is non-zero, D[0][0] = 1
        return out

    def _interior(self, cs, f0, Rs, c_lo: float, c_hi: float) -> list[float] | None:
        """The two marbles' unconstrained plan in cosines (2N), None if it leaves the box or
        an ``R_k`` is singular."""
        N = self.N
        key = tuple(range(N))
        low = self._factors.get(key)
        if low is None:
            low = self._factors[key] = dl.cholesky(self._X)
        fa, fb = (dl.factored_solve(low, c) for c in cs)
        u: list[float] = []
        for k in range(N):
            (p, q), (r, t) = Rs[k]
            det = p * t - q * r
            e0, e1 = fa[k] - f0[0][k], fb[k] - f0[1][k]
            if det == 0.0 or not math.isfinite(det):
                return None
            u0, u1 = (t * e0 - q * e1) / det, (p * e1 - r * e0) / det
            if not (c_lo <= u0 <= c_hi and c_lo <= u1 <= c_hi):
                return None
            u += (u0, u1)
        return u

    def _solve(self, est, xr: np.ndarray, ff: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forces at tick 0 (n,) and the predicted positions (n, N)."""
        N, G, P, X = self.N, self._G, self._P, self._X
        xp = self._x_pred if self._x_pred is not None else xr
        xs_l, vs_l, bs_l = est.x_m.tolist(), est.v_m_s.tolist(), est.bias_n.tolist()
        free = [
            [P[k][0] * xs_l[i] + P[k][1] * vs_l[i] + bs_l[i] * self._Gsum[k] for k in range(N)]
            for i in range(self.n)
        ]
        xr_l, ff_l, fl = xr.tolist(), ff.tolist(), self._f_last.tolist()
        if not self.two:
            lo_a, hi_a = self.map.force_bounds(xp[0])
            lo = np.minimum(lo_a, hi_a).tolist()
            hi = np.maximum(lo_a, hi_a).tolist()
            r1 = [a - b for a, b in zip(xr_l[0], free[0], strict=True)]
            gv = self._linear(r1, ff_l[0], fl[0])
            x0 = self._f_prev
            if x0 is not None and self._side_prev:
                # a force that sat at its bound starts at the new bound: the working set
                # carries over (the bounds move with the predicted positions)
                x0 = [lo[k] if sd < 0 else (hi[k] if sd > 0 else v)
                      for k, (v, sd) in enumerate(zip(x0, self._side_prev, strict=True))]
            x, _ = dl.box_qp(X, gv, lo, hi, x0, max(self.max_iter, 4 * N + 20),
                            self._factors, self._Xinv)
            side = [-1 if v <= a else (1 if v >= b else 0) for v, a, b in zip(x, lo, hi,
                                                                             strict=True)]
            self._side_prev = [*side[1:], side[-1]]
            # out of iterations (not seen) the plan is still feasible, as BVLS's was
            f = [x]
            self._f_prev = [*x[1:], x[-1]]
        else:
            # decision: cosines C_k (2 per tick); F_i,k = f0_i,k + R_k[i] . C_k, so the
            # normal equations are H = sum_i M_i^T X M_i, g = sum_i M_i^T (c_i - X f0_i)
            c_lo = math.cos(math.radians(self.map.angle_max_deg))
            c_hi = math.cos(math.radians(self.map.angle_min_deg))
            f0 = [[0.0] * N for _ in range(2)]
            Rs: list[list[list[float]]] = []
            c_lin = self._u_prev
            for k in range(N):
                ck = None if c_lin is None else c_lin[2 * k : 2 * k + 2]
                off, R = self.map.force_matrix(xp[:, k], ck)
                off_l, R_l = np.asarray(off, float).tolist(), np.asarray(R, float).tolist()
                f0[0][k], f0[1][k] = off_l
                Rs.append(R_l)
            n2 = 2 * N
            cs = []
            for i in range(2):
                r1 = [a - b for a, b in zip(xr_l[i], free[i], strict=True)]
                cs.append(self._linear(r1, ff_l[i], fl[i]))
            # F = f0 + M C is one-to-one while every R_k is invertible, so the unconstrained
            # plan is each marble's own X F_i = c_i (X's factor is kept); when its cosines are
            # in the box it is the answer, and no 2N x 2N system is built (the usual tick)
            u = self._interior(cs, f0, Rs, c_lo, c_hi)
            if u is None:
                H = [[0.0] * n2 for _ in range(n2)]
                gv = [0.0] * n2
                for i in range(2):
                    xf = [dl.dot(row, f0[i]) for row in X]
                    w = [a - b for a, b in zip(cs[i], xf, strict=True)]
                    ra = [Rs[m][i][0] for m in range(N)]
                    rb = [Rs[m][i][1] for m in range(N)]
                    for k in range(N):
                        Xk = X[k]
                        for a, rka in enumerate((ra[k], rb[k])):
                            gv[2 * k + a] += rka * w[k]
                            row = H[2 * k + a]
                            m2 = 0
                            for xkm, rma, rmb in zip(Xk, ra, rb, strict=True):
                                t = rka * xkm
                                row[m2] += t * rma
                                row[m2 + 1] += t * rmb
                                m2 += 2
                x0 = None if self._u_prev is None else self._u_prev.tolist()
                u, _ = dl.box_qp(H, gv, [c_lo] * n2, [c_hi] * n2, x0,
                                 max(self.max_iter, 4 * n2 + 20))
            self._u_prev = np.array([*u[2:], *u[-2:]])
            f = [
                [f0[i][k] + Rs[k][i][0] * u[2 * k] + Rs[k][i][1] * u[2 * k + 1] for k in range(N)]
                for i in range(2)
            ]
        if not all(math.isfinite(v) for row in f for v in row):
            raise FloatingPointError("non-finite plan")
        x_plan = [
            [free[i][k] + dl.dot(G[k], f[i]) for k in range(N)] for i in range(len(f))
        ]
        return np.array([row[0] for row in f]), np.array(x_plan)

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
        xr, ff = self._refs(t_s, x_d, v_d, a_d)
        try:
            f, plan = self._solve(est, xr, ff)
        except Exception as e:  # the tick must go on: safe command, say why in the log
            self.fallbacks += 1
            self._x_pred = None
            self._u_prev = None
            self._f_prev = None
            self._side_prev = []
            why = type(e).__name__ + (f" {e}" if str(e) else "")
            return ForceRequest(self._fallback(est, ff, x_d, v_d), f"mpc_fallback:{why[:60]}")
        # the plan's positions, shifted one tick, bound the next tick's forces
        self._x_pred = np.concatenate([plan[:, 1:], plan[:, -1:]], axis=1)
        return f

    def saturation(self, desired_n, achieved_n, saturated: bool = True) -> None:
        a = np.nan_to_num(_vec(achieved_n), nan=0.0)
        self.observer.input(a)
        self._f_last = a


def mpc_from_params(params, *, n: int = 1, actuation_map=None, trajectories=()) -> MPC:
    """``control.kind = mpc`` with the ``control.mpc_*`` settings and its observer."""
    if actuation_map is None:
        raise ParameterError("control.kind", "mpc", "", "a scenario with an actuation map")
    mk, ctl = params.marble, params.control
    return MPC(
        observer_from_params(params, n, actuation_map, state_feedback=True),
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
