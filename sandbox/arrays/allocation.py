"""Force allocation for N marbles: actuator states within their limits that give the wanted
forces, each tick (an :class:`~sandbox.control.plant.ActuationMap`).

:class:`ArrayMap` solves, at the measured marble positions,

    min  sum_i ((F_i(u) - f_i) / f_s)^2  +  w_slew sum_k ((u_k - u_prev,k) / S_k)^2
                                           +  w_home sum_k ((u_k - h_k) / S_k)^2
    s.t. lo_k <= u_k <= hi_k  and  |u_k - u_prev,k| <= rate_k * period

with ``S_k`` half the range of state k and ``h_k`` its home: 0 A for a current (the coil
energy ``I^2 R``), the middle of the range for an angle (which keeps a redundant array away
from its limits: without it the solution drifts along the null space into a corner where it
saturates). Solved by Levenberg-Marquardt, warm-started from the last tick's command, each
step a box-constrained quadratic programme (:func:`sandbox.detlinalg.box_qp`).

``F_i`` is the full vector model of the layout's point dipoles, coil pair and small coils
with the marble's nominal ``chi_eff`` (Eq 3), times the nominal Langevin law's
``chi(|B|) / chi_eff`` when the marble's magnetisation is Langevin (as the plant's). The
marbles sit on the channel axis, as every map assumes, or (``wall_y_m``, the default when a
magnet is off the axis) at the wall their lateral force presses them to. ``F_i`` is
quadratic in the actuators' features (:mod:`sandbox.arrays.basis`). A rotating magnet on
the channel axis whose range lies in [0, 180] deg (or [-180, 0]) is solved in its cosine, as
Eq 16-18 are (there its force is linear in the cosine but for the small, even sine terms);
any other in its angle (beside the channel the sine acts to first order, and the cosine's
square-root singularity at 0 and 180 deg would stall the solver).
When the warm start ends saturated the solve is repeated from the middle of every range (a
start at a stationary point, such as an on-axis magnet at 0 deg, cannot move by itself), and
the better answer kept.

Everything on this path is Python floats and ``math``: no numpy ufunc, no BLAS/LAPACK, so the
same bits on every CPU. The result (:class:`ArrayResult`) says per marble how much of the
wanted force could not be met and which limit was in the way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sandbox.arrays.basis import dipole_basis
from sandbox.arrays.layout import Layout
from sandbox.detlinalg import box_qp, cholesky_solve
from sandbox.errors import check_range
from sandbox.magnetics.loops import loop_basis
from sandbox.magnetics.plant_io import ActuationResult, ActuatorCommand
from sandbox.physics import MU0

_DEG = math.pi / 180.0


@dataclass(frozen=True)
class ArrayResult(ActuationResult):
    """An :class:`ActuationResult` with the per-marble saturation report.

    Attributes
    ----------
    shortfall_n : tuple of float
        Wanted minus achieved force (the map's model) per marble, N.
    saturated_marbles : tuple of int
        Indices of the marbles whose force could not be met (beyond the tolerance).
    iterations : int
        Levenberg-Marquardt steps taken this tick.
    """

    shortfall_n: tuple[float, ...] = ()
    saturated_marbles: tuple[int, ...] = ()
    iterations: int = 0


@dataclass
class _Var:
    kind: str  # "cos", "angle" (magnets), "current" (coil pair or small coil)
    lo: float
    hi: float
    rate: float  # per second, in the variable's angle/current units (deg/s or A/s)
    index: int  # magnet index, or small-coil index (-1: the coil pair)
    sign: float = 1.0  # the sine's sign on a cosine-solved magnet
    scale: float = 1.0
    home: float = 0.0  # the state the secondary objective pulls towards


@dataclass
class ArrayMap:
    """Force allocation over a :class:`~sandbox.arrays.layout.Layout` (module docstring).

    Parameters
    ----------
    layout : Layout
        The nominal actuators (positions, moments, limits).
    chi_eff : float
        The marbles' nominal effective susceptibility (linear law).
    volume_m3 : float
        The marbles' nominal ferrofluid volume, m^3.
    period_s : float
        Control period, s: the slew limit per tick is ``rate * period_s``.
    force_scale_n : float
        Force that counts as one unit in the least squares, N.
    slew_weight, home_weight : float
        Weights of the secondary objectives (movement per tick, and distance from home: the
        coil current, the angle from mid-range, in units of the half range); small, so they
        choose among exact solutions.
    max_iter : int
        Levenberg-Marquardt steps per tick at most.
    rel_tol : float
        A marble is saturated when ``|shortfall| > rel_tol |f| + rel_tol force_scale_n``.
    """

    layout: Layout
    chi_eff: float
    volume_m3: float
    period_s: float = 1.0 / 30.0
    force_scale_n: float = 1e-7
    slew_weight: float = 1e-7
    home_weight: float = 1e-6
    max_iter: int = 10
    rel_tol: float = 1e-3
    #: the marbles' magnetisation law (:class:`~sandbox.magnetics.onaxis.LangevinLaw`, the
    #: secant ``chi(|B|) / chi_eff``); None: linear
    law: Any = None
    #: None: the marbles on the channel axis; else the distance from the axis at which a
    #: wall stops a marble, m (``channel.width_m / 2`` minus its radius): see ``_wall_sides``
    wall_y_m: float | None = None
    _sides: list[float] = field(default_factory=list, repr=False)
    _rho_cache: list[tuple[float, float, float]] = field(default_factory=list, repr=False)
    _vars: list[_Var] = field(default_factory=list, repr=False)
    _u: list[float] = field(default_factory=list, repr=False)

    def __post_init__(self) -> None:
        check_range("period_s", self.period_s, "s", 0.0, None, lo_open=True)
        check_range("force_scale_n", self.force_scale_n, "N", 0.0, None, lo_open=True)
        self.pre = self.chi_eff * self.volume_m3 / MU0
        L = self.layout
        self._vars = []
        for k, m in enumerate(L.magnets):
            if not m.rotating:
                continue
            lo, hi = m.angle_min_deg, m.angle_max_deg
            on_axis = m.position_m[1] == 0.0 and m.position_m[2] == 0.0
            if on_axis and (0.0 <= lo and hi <= 180.0 or -180.0 <= lo and hi <= 0.0):
                sign = 1.0 if hi > 0.0 else -1.0
                c_lo, c_hi = math.cos(hi * _DEG), math.cos(lo * _DEG)
                if sign < 0:
                    c_lo, c_hi = math.cos(lo * _DEG), math.cos(hi * _DEG)
                self._vars.append(_Var("cos", c_lo, c_hi, m.rate_deg_s, k, sign,
                                       max(0.5 * (c_hi - c_lo), 1e-9), 0.5 * (c_lo + c_hi)))
            else:
                self._vars.append(_Var("angle", lo, hi, m.rate_deg_s, k, 1.0,
                                       max(0.5 * (hi - lo), 1e-9), 0.5 * (lo + hi)))
        h = L.helmholtz
        if h is not None and h.controlled:
            s = max(0.5 * (h.current_max_a - h.current_min_a), 1e-9)
            home = min(max(0.0, h.current_min_a), h.current_max_a)
            self._vars.append(_Var("current", h.current_min_a, h.current_max_a,
                                   h.slew_a_per_s, -1, 1.0, s, home))
        for j, c in enumerate(L.coils):
            self._vars.append(_Var("current", -c.current_max_a, c.current_max_a,
                                   c.slew_a_per_s, j, 1.0, c.current_max_a, 0.0))
        self._kinds = [{"cos": 0, "angle": 1}.get(v.kind, 2) for v in self._vars]
        self._signs = [v.sign for v in self._vars]
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the layout's rest state (the warm start of the first tick)."""
        L = self.layout
        u = []
        for v in self._vars:
            if v.kind == "cos":
                u.append(min(max(math.cos(L.magnets[v.index].angle_deg * _DEG), v.lo), v.hi))
            elif v.kind == "angle":
                u.append(min(max(L.magnets[v.index].angle_deg, v.lo), v.hi))
            elif v.index < 0:
                assert L.helmholtz is not None
                u.append(min(max(L.helmholtz.current_a, v.lo), v.hi))
            else:
                u.append(0.0)
        self._u = u
        self._sides = []
        self._rho_cache = []

    @property
    def n_states(self) -> int:
        """Number of actuator states the map solves for."""
        return len(self._vars)

    # ------------------------------------------------------------------ the model
    def _features(self, u: list[float]) -> list[float]:
        """Feature values: ``(cos, sin)`` per solved magnet, the current per coil."""
        w: list[float] = []
        for v, x in zip(self._vars, u, strict=True):
            if v.kind == "cos":
                w += [x, v.sign * math.sqrt(max(1.0 - x * x, 0.0))]
            elif v.kind == "angle":
                w += [math.cos(x * _DEG), math.sin(x * _DEG)]
            else:
                w.append(x)
        return w

    def _basis(self, x_m: list[float], y_m: list[float] | None = None):
        """Per marble ``(b0, d0x, d0y, feats_x, feats_y)`` at ``(x, y, 0)`` (y = 0 unless
        given): the fixed field (T) and its x- and y-derivatives (T/m), and per feature its
        ``(beta, dbeta/dx)`` and ``(beta, dbeta/dy)`` as 6-tuples."""
        L = self.layout
        h = L.helmholtz
        out = []
        ys = [0.0] * len(x_m) if y_m is None else y_m
        for x, y in zip(x_m, ys, strict=True):
            b0 = [0.0, 0.0, 0.0]
            dx0 = [0.0, 0.0, 0.0]
            dy0 = [0.0, 0.0, 0.0]
            if h is not None and not h.controlled:
                k = h.k_t_per_a * h.current_a
                if h.angle_deg != 0.0:
                    b0[0] += k * math.sin(h.angle_deg * _DEG)
                    b0[2] += k * math.cos(h.angle_deg * _DEG)
                else:
                    b0[2] += k
            for m in L.magnets:
                if m.rotating:
                    continue
                by, byx, byy, bz, bzx, bzy = dipole_basis(x, y, 0.0, *m.position_m)
                c, s = math.cos(m.angle_deg * _DEG), math.sin(m.angle_deg * _DEG)
                mc, ms = m.moment_a_m2 * c, -m.moment_a_m2 * s
                for a in range(3):
                    b0[a] += mc * bz[a] + ms * by[a]
                    dx0[a] += mc * bzx[a] + ms * byx[a]
                    dy0[a] += mc * bzy[a] + ms * byy[a]
            fx: list[tuple[float, ...]] = []
            fy: list[tuple[float, ...]] = []
            for v in self._vars:
                if v.kind in ("cos", "angle"):
                    m = L.magnets[v.index]
                    by, byx, byy, bz, bzx, bzy = dipole_basis(x, y, 0.0, *m.position_m)
                    M = m.moment_a_m2
                    # features cos (moment +z) and sin (moment -y)
                    for bb, dd, ee, sg in ((bz, bzx, bzy, M), (by, byx, byy, -M)):
                        fx.append((sg * bb[0], sg * bb[1], sg * bb[2],
                                   sg * dd[0], sg * dd[1], sg * dd[2]))
                        fy.append((sg * bb[0], sg * bb[1], sg * bb[2],
                                   sg * ee[0], sg * ee[1], sg * ee[2]))
                elif v.index < 0:
                    assert h is not None
                    a_ = h.angle_deg * _DEG
                    kk = (h.k_t_per_a * math.sin(a_), 0.0, h.k_t_per_a * math.cos(a_))
                    fx.append((*kk, 0.0, 0.0, 0.0))
                    fy.append((*kk, 0.0, 0.0, 0.0))
                else:
                    cl = L.coils[v.index]
                    bb, dd, ee = loop_basis(x, y, 0.0, cl.position_m[0], cl.position_m[1],
                                            cl.position_m[2], cl.radius_m, cl.turns)
                    fx.append((*bb, *dd))
                    fy.append((*bb, *ee))
            out.append((tuple(b0), tuple(dx0), tuple(dy0), fx, fy))
        return out

    def _rho(self, basis, u: list[float], cached: bool = False) -> list[float] | None:
        """The Langevin law's ``chi(|B|) / chi_eff`` per marble at state ``u`` (None: linear).
        A tick holds it at its warm start's value (it changes by far less than the force's
        tolerance over one tick's change of |B|). Per marble the last root-find's value and
        slope are kept: within 1e-3 of that |B| the first-order step from it is used (its
        error, about (1e-3)^2 of the ratio's curvature, is below 1e-7), else a new
        root-find (``cached``: the ticks' path; the queries ``force`` and ``force_bounds``
        root-find every time and leave the cache alone)."""
        if self.law is None:
            return None
        w = self._features(u)
        out = []
        if not cached:
            for b0, _dx, _dy, feats, _fy in basis:
                B0, B1, B2 = b0
                for wf, ft in zip(w, feats, strict=True):
                    B0 += wf * ft[0]
                    B1 += wf * ft[1]
                    B2 += wf * ft[2]
                out.append(self.law.ratio(math.sqrt(B0 * B0 + B1 * B1 + B2 * B2))[0])
            return out
        cache = self._rho_cache
        if len(cache) != len(basis):
            cache[:] = [(-1.0, 1.0, 0.0)] * len(basis)
        for i, (b0, _dx, _dy, feats, _fy) in enumerate(basis):
            B0, B1, B2 = b0
            for wf, ft in zip(w, feats, strict=True):
                B0 += wf * ft[0]
                B1 += wf * ft[1]
                B2 += wf * ft[2]
            bm = math.sqrt(B0 * B0 + B1 * B1 + B2 * B2)
            b_at, r_at, d_at = cache[i]
            if abs(bm - b_at) <= 1e-3 * b_at:
                out.append(r_at + d_at * (bm - b_at))
            else:
                r_at, d_at = self.law.ratio(bm)
                cache[i] = (bm, r_at, d_at)
                out.append(r_at)
        return out

    def _eval(self, basis, u: list[float], jac: bool, axis: int = 0,
              rho: list[float] | None = None):
        """Forces (N) per marble along x (``axis`` 0) or y (1) and, with ``jac``, dF_i/du_k
        (N per variable unit); ``rho`` the law's ratio per marble (default: at ``u``)."""
        w = self._features(u)
        pre = self.pre
        forces: list[float] = []
        jrows: list[list[float]] = []
        kinds = self._kinds
        if rho is None:
            rho = self._rho(basis, u)
        for m_i, entry in enumerate(basis):
            b0 = entry[0]
            d0 = entry[1 + axis]
            feats = entry[3 + axis]
            B0, B1, B2 = b0
            D0, D1, D2 = d0
            for wf, (e0, e1, e2, h0, h1, h2) in zip(w, feats, strict=True):
                B0 += wf * e0
                B1 += wf * e1
                B2 += wf * e2
                D0 += wf * h0
                D1 += wf * h1
                D2 += wf * h2
            k = pre if rho is None else pre * rho[m_i]
            forces.append(k * (B0 * D0 + B1 * D1 + B2 * D2))
            if not jac:
                continue
            g = [k * (e0 * D0 + e1 * D1 + e2 * D2 + B0 * h0 + B1 * h1 + B2 * h2)
                 for e0, e1, e2, h0, h1, h2 in feats]
            row = []
            f = 0
            for kind, sign, x in zip(kinds, self._signs, u, strict=True):
                if kind == 0:  # cosine
                    s = math.sqrt(max(1.0 - x * x, 0.0))
                    row.append(g[f] - g[f + 1] * sign * x / max(s, 1e-6))
                    f += 2
                elif kind == 1:  # angle, deg
                    row.append((-g[f] * w[f + 1] + g[f + 1] * w[f]) * _DEG)
                    f += 2
                else:
                    row.append(g[f])
                    f += 1
            jrows.append(row)
        return forces, jrows

    def _to_command(self, u: list[float]) -> ActuatorCommand:
        L = self.layout
        angles = [m.angle_deg for m in L.magnets]
        current = L.helmholtz.current_a if L.helmholtz is not None else 0.0
        coils = [0.0] * len(L.coils)
        for v, x in zip(self._vars, u, strict=True):
            if v.kind == "cos":
                angles[v.index] = v.sign * math.degrees(math.acos(min(max(x, -1.0), 1.0)))
            elif v.kind == "angle":
                angles[v.index] = x
            elif v.index < 0:
                current = x
            else:
                coils[v.index] = x
        return ActuatorCommand(float(current), tuple(angles), tuple(coils))

    def _from_command(self, command: ActuatorCommand) -> list[float]:
        u = []
        for v in self._vars:
            if v.kind == "cos":
                u.append(math.cos(float(command.magnet_angles_deg[v.index]) * _DEG))
            elif v.kind == "angle":
                u.append(float(command.magnet_angles_deg[v.index]))
            elif v.index < 0:
                u.append(float(command.coil_current_a))
            else:
                u.append(float(command.coil_currents_a[v.index]))
        return u

    # ------------------------------------------------------------------ the protocol
    def force(self, command: ActuatorCommand, x_m) -> np.ndarray:
        """Force along x (N) per marble that this map's model predicts for ``command``."""
        xs = [float(v) for v in np.asarray(x_m, float).ravel().tolist()]
        return np.array(self._eval(self._basis(xs, self._ys(xs)), self._from_command(command),
                                   False)[0])

    def jacobian(self, command: ActuatorCommand, x_m) -> np.ndarray:
        """``dF_i / d u_k`` at ``command`` (N per unit of each state in :meth:`state_names`'
        order: per unit cosine, degree or ampere), shape (n_marbles, n_states)."""
        xs = [float(v) for v in np.asarray(x_m, float).ravel().tolist()]
        return np.array(self._eval(self._basis(xs, self._ys(xs)), self._from_command(command),
                                   True)[1])

    def force_bounds(self, x_m) -> tuple[np.ndarray, np.ndarray]:
        """Least and greatest force (N, one per point of ``x_m``) over the corners of the
        actuators' box (all of them up to 6 states; beyond, each state at either limit with
        the others at home, and all at one limit), each point on its own: what the other
        marbles need is not taken into account (model-based controllers' force range)."""
        import itertools

        xs = [float(v) for v in np.asarray(x_m, float).ravel().tolist()]
        basis = self._basis(xs, self._ys(xs))
        vs = self._vars
        if len(vs) <= 6:
            corners = [list(c) for c in itertools.product(*((v.lo, v.hi) for v in vs))]
        else:
            home = [min(max(v.home, v.lo), v.hi) for v in vs]
            corners = [[v.lo for v in vs], [v.hi for v in vs]]
            for k, v in enumerate(vs):
                for b in (v.lo, v.hi):
                    c = list(home)
                    c[k] = b
                    corners.append(c)
        fs = [self._eval(basis, c, False)[0] for c in corners]
        lo = [min(f[i] for f in fs) for i in range(len(xs))]
        hi = [max(f[i] for f in fs) for i in range(len(xs))]
        return np.array(lo), np.array(hi)

    def state_names(self) -> list[str]:
        """What each solved state is (``magnet1_cos``, ``magnet3_angle_deg``, ...)."""
        L = self.layout
        out = []
        for v in self._vars:
            if v.kind == "cos":
                out.append(f"{L.magnets[v.index].name}_cos")
            elif v.kind == "angle":
                out.append(f"{L.magnets[v.index].name}_angle_deg")
            elif v.index < 0:
                assert L.helmholtz is not None
                out.append(f"{L.helmholtz.name}_current_a")
            else:
                out.append(f"{L.coils[v.index].name}_current_a")
        return out

    def state_bounds(self) -> tuple[list[float], list[float], list[float]]:
        """``(lo, hi, half range)`` of each solved state (the static limits)."""
        return ([v.lo for v in self._vars], [v.hi for v in self._vars],
                [v.scale for v in self._vars])

    def _tick_box(self, u_prev: list[float]) -> tuple[list[float], list[float]]:
        """Static limits intersected with what the slew rates reach in one period."""
        lo, hi = [], []
        for v, x in zip(self._vars, u_prev, strict=True):
            step = v.rate * self.period_s
            if v.kind == "cos":
                th = math.degrees(math.acos(min(max(x, -1.0), 1.0)))
                a_lo = max(th - step, 0.0)
                a_hi = min(th + step, 180.0)
                c_a, c_b = math.cos(a_hi * _DEG), math.cos(a_lo * _DEG)
                lo.append(max(v.lo, c_a))
                hi.append(min(v.hi, c_b))
            else:
                lo.append(max(v.lo, x - step))
                hi.append(min(v.hi, x + step))
            if lo[-1] > hi[-1]:  # a start outside the limits: back in at the nearest
                lo[-1] = hi[-1] = min(max(x, v.lo), v.hi)
        return lo, hi

    def command(self, f_des_n, x_m) -> ArrayResult:
        """Actuator states for the wanted forces ``f_des_n`` (N, one per marble) at the measured
        ``x_m`` (m): warm-started from the last tick's command (module docstring)."""
        f = [float(v) for v in np.asarray(f_des_n, float).ravel().tolist()]
        xs = [float(v) for v in np.asarray(x_m, float).ravel().tolist()]
        u_prev = list(self._u)
        if not all(math.isfinite(v) for v in f + xs) or len(f) != len(xs):
            cmd = self._to_command(u_prev)
            return ArrayResult(cmd, True, np.full(len(xs), np.nan), "nonfinite",
                               tuple(math.nan for _ in xs), tuple(range(len(xs))), 0)
        basis = self._wall_basis(xs, u_prev)
        rho = self._rho(basis, u_prev, cached=True)
        u, forces, iters, lo, hi, c = self._solve(f, basis, u_prev, u_prev, rho=rho)
        sat = self._short(f, forces)[1]
        if sat:
            mid = [min(max(0.5 * (v.lo + v.hi), a), b)
                   for v, a, b in zip(self._vars, lo, hi, strict=True)]
            alt = self._solve(f, basis, u_prev, mid, 4 * self.max_iter, rho=rho)
            iters += alt[2]
            if alt[5] < c:
                u, forces = alt[0], alt[1]
        self._u = u
        short, sat = self._short(f, forces)
        reason = ""
        if sat:
            reason = self._reason(u, lo, hi)
        return ArrayResult(self._to_command(u), bool(sat), np.array(forces), reason, short, sat,
                           iters)

    @classmethod
    def stack(cls, maps: list[ArrayMap]) -> StackedArrayMap:
        """One map for an ensemble's members (each its own :class:`ArrayMap`: its layout's
        solve and its warm start), for the lean loop's tick (:meth:`StackedArrayMap.
        command_batch`)."""
        return StackedArrayMap(list(maps))

    def _ys(self, xs: list[float]) -> list[float] | None:
        """Where the map takes the marbles across the channel: on the axis, or at the wall the
        last tick's lateral force pressed them to."""
        if self.wall_y_m is None:
            return None
        sides = self._sides if len(self._sides) == len(xs) else [0.0] * len(xs)
        return [s * self.wall_y_m for s in sides]

    def _wall_basis(self, xs: list[float], u: list[float]):
        """The basis at the marbles' y for this tick (:meth:`_basis`). With ``wall_y_m`` a
        lateral magnet presses a marble against one wall (micronewtons across, against
        tenths of one along) and its x force there differs from the axis': the side is the one
        the lateral force of the state ``u`` pushes the marble to, kept while that force
        still presses it there."""
        if self.wall_y_m is None:
            return self._basis(xs)
        n = len(xs)
        if len(self._sides) != n:
            self._sides = [0.0] * n
        basis = self._basis(xs, [s * self.wall_y_m for s in self._sides])
        # only the sign matters: the law's ratio (> 0) is left out (a root-find per marble)
        fy = self._eval(basis, u, False, axis=1, rho=[1.0] * n)[0]
        tiny = 1e-3 * self.force_scale_n
        new = [1.0 if v > tiny else (-1.0 if v < -tiny else s)
               for v, s in zip(fy, self._sides, strict=True)]
        if new != self._sides:
            self._sides = new
            basis = self._basis(xs, [s * self.wall_y_m for s in new])
        return basis

    def _short(self, f: list[float], forces: list[float]):
        short = tuple(fi - gi for fi, gi in zip(f, forces, strict=True))
        sat = tuple(i for i, (fi, s) in enumerate(zip(f, short, strict=True))
                    if abs(s) > self.rel_tol * (abs(fi) + self.force_scale_n))
        return short, sat

    def _reason(self, u: list[float], lo: list[float], hi: list[float]) -> str:
        kinds = []
        for v, x, a, b in zip(self._vars, u, lo, hi, strict=True):
            tol = 1e-9 * v.scale
            at_lim = x <= v.lo + tol or x >= v.hi - tol
            at_tick = x <= a + tol or x >= b - tol
            if at_lim:
                kinds.append("current_limit" if v.kind == "current" else "angle_limit")
            elif at_tick:
                kinds.append("slew")
        if not kinds:
            return "unreachable"
        return "+".join(sorted(set(kinds)))

    def _solve(self, f: list[float], basis, u_prev: list[float], u_start: list[float],
               max_iter: int | None = None, rho: list[float] | None = None):
        lo, hi = self._tick_box(u_prev)
        vs = self._vars
        n = len(vs)
        sc = [v.scale for v in vs]
        fs = self.force_scale_n
        ws, wh = self.slew_weight, self.home_weight
        home = [v.home / v.scale for v in vs]
        u = [min(max(x, a), b) for x, a, b in zip(u_start, lo, hi, strict=True)]

        def cost(uu: list[float], forces: list[float]) -> float:
            c = 0.0
            for fi, gi in zip(f, forces, strict=True):
                r = (gi - fi) / fs
                c += r * r
            for k in range(n):
                d = (uu[k] - u_prev[k]) / sc[k]
                e = uu[k] / sc[k] - home[k]
                c += ws * d * d + wh * e * e
            return c

        forces, jac = self._eval(basis, u, True, 0, rho)
        c0 = cost(u, forces)
        lam = -1.0
        iters = 0
        for _ in range(self.max_iter if max_iter is None else max_iter):
            iters += 1
            # scaled Jacobian and residuals: x_k = u_k / S_k, r_i = (F_i - f_i) / f_s
            js = [[row[k] * sc[k] / fs for k in range(n)] for row in jac]
            r = [(gi - fi) / fs for fi, gi in zip(f, forces, strict=True)]
            hmat = [[0.0] * n for _ in range(n)]
            g = [0.0] * n
            for row, ri in zip(js, r, strict=True):
                for a in range(n):
                    ra = row[a]
                    if ra == 0.0:
                        continue
                    g[a] -= ra * ri
                    ha = hmat[a]
                    for b in range(a, n):
                        ha[b] += ra * row[b]
            for a in range(n):
                for b in range(a):
                    hmat[a][b] = hmat[b][a]
            if lam < 0.0:
                lam = 1e-12 * max(max(hmat[a][a] for a in range(n)), 1e-12)
            xk = [u[k] / sc[k] for k in range(n)]
            xp = [u_prev[k] / sc[k] for k in range(n)]
            for a in range(n):
                g[a] -= ws * (xk[a] - xp[a]) + wh * (xk[a] - home[a])
            dlo = [lo[k] / sc[k] - xk[k] for k in range(n)]
            dhi = [hi[k] / sc[k] - xk[k] for k in range(n)]
            improved = small = False
            while lam < 1e12:
                hl = [list(rw) for rw in hmat]
                for a in range(n):
                    hl[a][a] += ws + wh + lam
                try:
                    # most ticks: the unconstrained step stays in the box (one factor, no
                    # active-set bookkeeping); else the box QP
                    step = cholesky_solve(hl, g)
                    if any(not dlo[k] <= step[k] <= dhi[k] for k in range(n)):
                        step = box_qp(hl, g, dlo, dhi)[0]
                except ArithmeticError:
                    lam *= 10.0
                    continue
                un = [min(max(u[k] + step[k] * sc[k], lo[k]), hi[k]) for k in range(n)]
                fn, jn = self._eval(basis, un, True, 0, rho)
                cn = cost(un, fn)
                if cn < c0:
                    improved = True
                    # done when every force is met to 1/20 of the saturation tolerance: the
                    # secondary objectives go on converging over the next ticks (warm start)
                    small = (max(abs(s) for s in step) < 1e-8 or c0 - cn < 1e-14 * (1.0 + c0)
                             or all(abs(a - b) <= 0.05 * self.rel_tol * (abs(b) + fs)
                                    for a, b in zip(fn, f, strict=True)))
                    u, forces, jac, c0 = un, fn, jn, cn
                    lam = max(lam * 0.1, 1e-15)
                    break
                lam *= 10.0
            if not improved or small:
                break
        return u, forces, iters, lo, hi, c0


class StackedArrayMap:
    """An ensemble's members' :class:`ArrayMap` as one map of the lean loop's tick
    (:class:`sandbox.ensemble._Lockstep`): :meth:`command_batch` is each member's
    :meth:`ArrayMap.command`, the one definition of the allocation (its Levenberg-Marquardt
    solve in Python floats, warm-started from that member's last tick), member by member.

    ``reasons`` is the table of the ``reason`` codes :meth:`command_batch` returns (the
    strings :meth:`ArrayMap.command` gives, in the order first seen; ``""`` is code 0).
    """

    def __init__(self, maps: list[ArrayMap]):
        if not maps:
            raise ValueError("ArrayMap.stack: no maps")
        self.maps = maps
        self.n_angles = len(maps[0].layout.magnets)
        self.reasons: list[str] = [""]
        self._codes: dict[str, int] = {"": 0}

    def code(self, reason: str) -> int:
        """The code of ``reason`` in :attr:`reasons` (a new one appended)."""
        c = self._codes.get(reason)
        if c is None:
            c = self._codes[reason] = len(self.reasons)
            self.reasons.append(reason)
        return c

    def command_batch(self, f_des_n, x_m) -> tuple[Any, ...]:
        """:meth:`ArrayMap.command` of every member: ``f_des_n``, ``x_m`` (N nm,) in member
        order (member i's marbles at i nm .. i nm + nm - 1); returns ``(coil current_a (N,),
        magnet angles_deg (N, magnets), saturated (N,), force_n (N nm,), reason (N,))``
        (codes of :attr:`reasons`)."""
        n = len(self.maps)
        f = np.asarray(f_des_n, float).ravel()
        x = np.asarray(x_m, float).ravel()
        nm = x.shape[0] // n
        cur = np.empty(n)
        ang = np.empty((n, self.n_angles))
        sat = np.empty(n, bool)
        force = np.empty(n * nm)
        reason = np.empty(n, np.int8)
        fl, xl = f.tolist(), x.tolist()
        for i, m in enumerate(self.maps):
            r = m.command(fl[i * nm:(i + 1) * nm], xl[i * nm:(i + 1) * nm])
            cmd = r.command
            cur[i] = cmd.coil_current_a
            ang[i] = cmd.magnet_angles_deg
            sat[i] = r.saturated
            force[i * nm:(i + 1) * nm] = r.force_n
            reason[i] = self.code(r.reason)
        return cur, ang, sat, force, reason


def array_map_for(layout: Layout, params: Any, **kw: Any) -> ArrayMap:
    """An :class:`ArrayMap` with the nominal marble of ``params`` (its volume, ``chi_eff``
    and magnetisation law: Langevin by default, as the plant's) and the control period of
    ``params.camera`` (the loop's tick). ``law=None`` forces the linear law."""
    from sandbox.magnetics.actuation import LangevinLaw
    from sandbox.magnetics.force import MarbleMaterial

    period = kw.pop("period_s", None)
    if period is None:
        period = 1.0 / float(params.camera.fps)
    mk = params.marble
    if "law" not in kw:
        kw["law"] = LangevinLaw.of(MarbleMaterial(mk.chi, mk.demagnetisation, mk.magnetisation,
                                                  mk.saturation_t))
    if "wall_y_m" not in kw:
        r = (3.0 * float(mk.volume_m3) / (4.0 * math.pi)) ** (1.0 / 3.0)
        gap = 0.5 * float(params.channel.width_m) - r
        # a layout with magnets off the axis presses the marbles to a wall (see _wall_sides)
        off = any(m.position_m[1] != 0.0 or m.position_m[2] != 0.0 for m in layout.magnets)
        kw["wall_y_m"] = gap if (off or layout.coils) and gap > 0.0 else None
    return ArrayMap(layout, float(mk.chi_eff), float(mk.volume_m3), period, **kw)
