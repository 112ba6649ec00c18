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
step a box-constrained quadratic programme (:func:`sandbox.detlinalg.box_qp_core`).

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

The tick is one kernel, ``_alloc_tick`` (:mod:`sandbox.jit`'s pattern): a plain Python
function that loops over ensemble members with scalar float arithmetic and ``math``
(``sqrt``, ``cos``, ``sin``, ``acos``, ``tanh`` in the Langevin law: libm, as CPython's
``math``), with the Cholesky steps and the box QP of :func:`sandbox.detlinalg.box_qp_core`.
:meth:`ArrayMap.command` runs it for one member in Python (on lists); an ensemble's
:meth:`StackedArrayMap.command_batch` for all members at once, numba's compilation of the
same source from :data:`sandbox.jit.THRESHOLD` members on (``tests/arrays/
test_allocation_kernel.py`` checks the two give the same bits, member by member). No numpy
ufunc, no BLAS/LAPACK on the path, so the same bits on every CPU. The result
(:class:`ArrayResult`) says per marble how much of the wanted force could not be met and which
limit was in the way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sandbox.arrays.basis import dipole_basis
from sandbox.arrays.layout import Layout
from sandbox.detlinalg import _chol_sub, _fsolve, box_qp_core, box_qp_error
from sandbox.errors import check_range
from sandbox.jit import Kernel, path, scalar
from sandbox.magnetics.loops import loop_basis
from sandbox.magnetics.onaxis import LangevinLaw, langevin_ratio
from sandbox.magnetics.plant_io import ActuationResult, ActuatorCommand
from sandbox.physics import MU0, sphere_radius_m

_DEG = math.pi / 180.0
_RAD = 180.0 / math.pi  # math.degrees' factor (the same bits)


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
    #: the law's cache per marble, flat: the last root-find's |B| (T), ratio and slope (1/T)
    _rho_cache: list[float] = field(default_factory=list, repr=False)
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
        self._kind_codes = [{"cos": 0, "angle": 1}.get(v.kind, 2) for v in self._vars]
        self._sp, self._isp = self._spec()
        self._nf = _n_feats(len(self._vars), self._isp)
        self.reset()

    def _spec(self) -> tuple[list[float], list[int]]:
        """This map's float and int rows of the tick kernel (the ``_F_*`` / ``_I_*`` layout)."""
        L = self.layout
        h = L.helmholtz
        law = self.law
        if law is not None and not isinstance(law, LangevinLaw):
            raise TypeError(f"ArrayMap: law must be a LangevinLaw or None, got {type(law)!r}")
        sp = [self.pre, self.force_scale_n, self.slew_weight, self.home_weight, self.rel_tol,
              0.0 if self.wall_y_m is None else self.wall_y_m,
              h.k_t_per_a if h is not None else 0.0, h.current_a if h is not None else 0.0,
              h.angle_deg if h is not None else 0.0,
              law.chi0 if law is not None else 0.0, law.sat_t if law is not None else 0.0,
              law.demag_c if law is not None else 0.0, law.chi_eff if law is not None else 0.0]
        isp = [int(self.wall_y_m is not None), int(h is not None),
               int(h is not None and h.controlled), int(law is not None), int(self.max_iter)]
        for v, kind in zip(self._vars, self._kind_codes, strict=True):
            sp += [v.lo, v.hi, v.rate * self.period_s, v.sign, v.scale, v.home,
                   v.home / v.scale]
            isp += [kind, v.index]
        for m in L.magnets:
            sp += [*m.position_m, m.moment_a_m2, m.angle_deg]
        isp += [int(m.rotating) for m in L.magnets]
        for c in L.coils:
            sp += [*c.position_m, c.radius_m, c.turns]
        return [float(v) for v in sp], isp

    def _scratch(self, nm: int, arrays: bool = False) -> tuple[Any, ...]:
        """The tick kernel's scratch for ``nm`` marbles (lists; numpy arrays for numba)."""
        nv, nf = len(self._vars), max(self._nf, 1)
        cols = 6 + 6 * nf

        def z(*shape: int, dtype: type = float) -> Any:
            if arrays:
                return np.zeros(shape, dtype)
            zero = dtype(0)
            return [zero] * shape[0] if len(shape) == 1 else [[zero] * shape[1]
                                                              for _ in range(shape[0])]

        lm = (z(nf), z(nf), z(nm, nv), z(nm), z(nm, nv), z(nv), z(nv, nv), z(nv, nv), z(nv),
              z(nv), z(nv), z(nv), z(nv), z(nm), z(nv, dtype=int), z(nv), z(nv), z(nv),
              z(nv, nv), z(nv, dtype=int), z(nv, dtype=int), z(2),
              np.arange(nv) if arrays else list(range(nv)))
        return (z(nm, cols), z(nm, cols), z(nm), z(nm), z(nm), z(nm), z(nm), z(nv), z(nv), z(nm),
                z(nv), z(nv), z(nv), z(nm, dtype=int), z(nm), lm)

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
        self._u = [float(x) for x in u]
        self._sides = []
        self._rho_cache = []

    @property
    def n_states(self) -> int:
        """Number of actuator states the map solves for."""
        return len(self._vars)

    # ------------------------------------------------------------------ the model
    def _model(self, xs: list[float]) -> tuple[Any, ...]:
        """The basis rows at the marbles ``xs`` (m; across the channel as :meth:`_ys`) and the
        scratch of :meth:`_at`."""
        nm = len(xs)
        ys = self._ys(xs) or [0.0] * nm
        s = self._scratch(nm)
        _basis_rows(len(self._vars), len(self.layout.magnets), self._sp, self._isp, xs, ys, nm,
                    s[0], s[1])
        return s

    def _at(self, s: tuple[Any, ...], u: list[float], jac: bool
            ) -> tuple[list[float], list[list[float]]]:
        """Forces (N) per marble along x at state ``u`` on the basis ``s`` (:meth:`_model`)
        and, with ``jac``, dF_i/du_k; the law's ratio root-found at ``u``'s ``|B|``."""
        nv, nf, sp, isp = len(self._vars), self._nf, self._sp, self._isp
        bx, w, g, nm = s[0], s[15][0], s[15][1], len(s[2])
        rho = [1.0] * nm
        if self.law is not None:
            bm = [0.0] * nm
            _features(nv, isp, sp, u, w)
            _field_mag(nf, nm, bx, w, bm)
            rho = [langevin_ratio(b, *sp[_F_CHI0:_F_CHIEFF + 1])[0] for b in bm]
        forces = [0.0] * nm
        jr = [[0.0] * nv for _ in range(nm)]
        _feval(nv, nf, nm, isp, sp, bx, u, rho, jac, forces, jr, w, g)
        return forces, jr

    def _to_command(self, out: list[float]) -> ActuatorCommand:
        """The kernel's command row ``(coil current, magnet angles, small coil currents)``."""
        nmag = len(self.layout.magnets)
        return ActuatorCommand(out[0], tuple(out[1:1 + nmag]), tuple(out[1 + nmag:]))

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
        return np.array(self._at(self._model(xs), self._from_command(command), False)[0])

    def jacobian(self, command: ActuatorCommand, x_m) -> np.ndarray:
        """``dF_i / d u_k`` at ``command`` (N per unit of each state in :meth:`state_names`'
        order: per unit cosine, degree or ampere), shape (n_marbles, n_states)."""
        xs = [float(v) for v in np.asarray(x_m, float).ravel().tolist()]
        return np.array(self._at(self._model(xs), self._from_command(command), True)[1])

    def force_bounds(self, x_m) -> tuple[np.ndarray, np.ndarray]:
        """Least and greatest force (N, one per point of ``x_m``) over the corners of the
        actuators' box (all of them up to 6 states; beyond, each state at either limit with
        the others at home, and all at one limit), each point on its own: what the other
        marbles need is not taken into account (model-based controllers' force range)."""
        import itertools

        xs = [float(v) for v in np.asarray(x_m, float).ravel().tolist()]
        basis = self._model(xs)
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
        fs = [self._at(basis, [float(x) for x in c], False)[0] for c in corners]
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

    def command(self, f_des_n, x_m) -> ArrayResult:
        """Actuator states for the wanted forces ``f_des_n`` (N, one per marble) at the measured
        ``x_m`` (m): warm-started from the last tick's command (module docstring; the tick
        kernel ``_alloc_tick`` with one member, in Python)."""
        f = [float(v) for v in np.asarray(f_des_n, float).ravel().tolist()]
        xs = [float(v) for v in np.asarray(x_m, float).ravel().tolist()]
        nm = len(xs)
        if len(f) != nm:  # the kernel's non-finite answer
            f = [math.nan] * nm
        # wall sides and the law's cache for nm marbles: fresh ones kept unless the tick did
        # not get to them (a non-finite input leaves the state as it was)
        sides = self._sides if len(self._sides) == nm else [0.0] * nm
        cache = self._rho_cache if len(self._rho_cache) == 3 * nm else [-1.0, 1.0, 0.0] * nm
        nv, nmag = len(self._vars), len(self.layout.magnets)
        out_f, out_s = [[0.0] * nm], [[0.0] * nm]
        out_sat, out_i = [[0] * nm], [[0, 0, 0, 0]]
        out_cmd = [[0.0] * (1 + nmag + len(self.layout.coils))]
        _TICK(1, 1, nm, nv, nmag, [self._sp], [self._isp], f, xs, [self._u], [sides], [cache],
              out_f, out_s, out_sat, out_i, out_cmd, self._scratch(nm))
        sat, bits, iters, err = out_i[0]
        if err:
            raise box_qp_error(err, [0.0, 0.0])
        if not bits & _R_NONFINITE:
            self._sides, self._rho_cache = sides, cache
        sat_m = tuple(i for i in range(nm) if out_sat[0][i])
        return ArrayResult(self._to_command(out_cmd[0]), bool(sat), np.array(out_f[0]),
                           _reason_of(sat, bits), tuple(out_s[0]), sat_m, iters)

    def _fit_state(self, nm: int) -> None:
        """The wall sides and the law's cache sized for ``nm`` marbles (fresh when not)."""
        if len(self._sides) != nm:
            self._sides = [0.0] * nm
        if len(self._rho_cache) != 3 * nm:
            self._rho_cache = [-1.0, 1.0, 0.0] * nm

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


def _reason_of(saturated: int, bits: int) -> str:
    """The ``reason`` of the kernel's saturated flag and reason bits (the limits that held the
    saturated member, ``+``-joined in name order; ``unreachable`` when none did)."""
    if not saturated:
        return ""
    if bits & _R_NONFINITE:
        return "nonfinite"
    names = [n for b, n in ((_R_ANGLE, "angle_limit"), (_R_CURRENT, "current_limit"),
                            (_R_SLEW, "slew")) if bits & b]
    return "+".join(names) if names else "unreachable"


class StackedArrayMap:
    """An ensemble's members' :class:`ArrayMap` as one map of the lean loop's tick
    (:class:`sandbox.ensemble._Lockstep`): :meth:`command_batch` is the tick kernel
    ``_alloc_tick`` over all members at once (the one definition of :meth:`ArrayMap.
    command`; numba's compilation of it from :data:`sandbox.jit.THRESHOLD` members on, its
    Python source below), each member with its own layout row, settings and warm start.

    The stack takes each member's state (warm start, wall sides, law's cache) when it is made
    and keeps it from then on (the members' maps are not updated). Members whose layouts
    differ in their number of states, magnets or coils go member by member (each map's own
    :meth:`ArrayMap.command`, the same kernel).

    ``reasons`` is the table of the ``reason`` codes :meth:`command_batch` returns (the
    strings :meth:`ArrayMap.command` gives, in the order first seen; ``""`` is code 0).
    """

    def __init__(self, maps: list[ArrayMap]):
        if not maps:
            raise ValueError("ArrayMap.stack: no maps")
        self.maps = maps
        m0 = maps[0]
        self.n_angles = len(m0.layout.magnets)
        self.reasons: list[str] = [""]
        self._codes: dict[str, int] = {"": 0}
        self._lut = np.full(32, -1, np.int8)  # saturated * 16 + reason bits -> code
        self._lut[:16] = 0
        shape = (m0.n_states, len(m0.layout.magnets), len(m0.layout.coils))
        self.together = all((m.n_states, len(m.layout.magnets), len(m.layout.coils)) == shape
                            for m in maps)
        self._nm = -1

    def code(self, reason: str) -> int:
        """The code of ``reason`` in :attr:`reasons` (a new one appended)."""
        c = self._codes.get(reason)
        if c is None:
            c = self._codes[reason] = len(self.reasons)
            self.reasons.append(reason)
        return c

    def _setup(self, nm: int) -> None:
        """The kernel's rows, state and scratch for ``nm`` marbles a member."""
        ms = self.maps
        n = len(ms)
        for m in ms:
            m._fit_state(nm)
        self._arrays = arrays = path(n) == "numba"
        self._rows: tuple[Any, ...]
        self._state: tuple[Any, ...]
        self._out: tuple[Any, ...]
        nv, nmag = ms[0].n_states, self.n_angles
        ncmd = 1 + nmag + len(ms[0].layout.coils)
        if arrays:
            self._rows = (np.array([m._sp for m in ms]), np.array([m._isp for m in ms]))
            self._state = (np.array([m._u for m in ms]).reshape(n, nv),
                           np.array([m._sides for m in ms]).reshape(n, nm),
                           np.array([m._rho_cache for m in ms]).reshape(n, 3 * nm))
            self._out = (np.zeros((n, nm)), np.zeros((n, nm)), np.zeros((n, nm), int),
                         np.zeros((n, 4), int), np.zeros((n, ncmd)))
        else:
            self._rows = ([m._sp for m in ms], [m._isp for m in ms])
            self._state = ([list(m._u) for m in ms], [list(m._sides) for m in ms],
                           [list(m._rho_cache) for m in ms])
            self._out = ([[0.0] * nm for _ in ms], [[0.0] * nm for _ in ms],
                         [[0] * nm for _ in ms], [[0] * 4 for _ in ms], [[0.0] * ncmd for _ in ms])
        # the widest member's scratch (members may differ in their states' kinds)
        widest = max(ms, key=lambda m: m._nf)
        self._scr = widest._scratch(nm, arrays)
        self._nm = nm

    def command_batch(self, f_des_n, x_m) -> tuple[Any, ...]:
        """:meth:`ArrayMap.command` of every member: ``f_des_n``, ``x_m`` (N nm,) in member
        order (member i's marbles at i nm .. i nm + nm - 1); returns ``(coil current_a (N,),
        magnet angles_deg (N, magnets), saturated (N,), force_n (N nm,), reason (N,))``
        (codes of :attr:`reasons`)."""
        n = len(self.maps)
        f = np.asarray(f_des_n, float).ravel()
        x = np.asarray(x_m, float).ravel()
        nm = x.shape[0] // n
        if not self.together:
            return self._one_by_one(f, x, nm)
        if nm != self._nm:
            self._setup(nm)
        nv = self.maps[0].n_states
        out_f, out_s, out_sat, out_i, out_cmd = self._out
        if self._arrays:
            fk, xk = np.ascontiguousarray(f), np.ascontiguousarray(x)
        else:
            fk, xk = f.tolist(), x.tolist()
        _TICK(n, n, nm, nv, self.n_angles, *self._rows, fk, xk, *self._state, *self._out,
              self._scr)
        info = np.asarray(out_i).reshape(n, 4)
        bad = np.flatnonzero(info[:, 3])
        if bad.size:
            raise box_qp_error(int(info[bad[0], 3]), [0.0, 0.0])
        cmd = np.asarray(out_cmd, float).reshape(n, -1)
        sat = info[:, 0] != 0
        key = info[:, 0] * 16 + info[:, 1]
        reason = self._lut[key]
        if (reason < 0).any():  # a reason not seen yet: codes in the order first seen
            for i in range(n):
                k = int(key[i])
                if self._lut[k] < 0:
                    self._lut[k] = self.code(_reason_of(int(info[i, 0]), int(info[i, 1])))
            reason = self._lut[key]
        return (cmd[:, 0].copy(), cmd[:, 1:1 + self.n_angles].copy(), sat,
                np.asarray(out_f, float).reshape(n * nm), reason)

    def _one_by_one(self, f: Any, x: Any, nm: int) -> tuple[Any, ...]:
        """:meth:`command_batch` member by member (layouts of different shapes)."""
        n = len(self.maps)
        cur = np.empty(n)
        ang = np.empty((n, self.n_angles))
        sat = np.empty(n, bool)
        force = np.empty(n * nm)
        reason = np.empty(n, np.int8)
        fl, xl = f.tolist(), x.tolist()
        for i, m in enumerate(self.maps):
            r = m.command(fl[i * nm:(i + 1) * nm], xl[i * nm:(i + 1) * nm])
            cur[i] = r.command.coil_current_a
            ang[i] = r.command.magnet_angles_deg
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
        r = sphere_radius_m(float(mk.volume_m3))
        gap = 0.5 * float(params.channel.width_m) - r
        # a layout with magnets off the axis presses the marbles to a wall (see _wall_sides)
        off = any(m.position_m[1] != 0.0 or m.position_m[2] != 0.0 for m in layout.magnets)
        kw["wall_y_m"] = gap if (off or layout.coils) and gap > 0.0 else None
    return ArrayMap(layout, float(mk.chi_eff), float(mk.volume_m3), period, **kw)


# ---------------------------------------------------------------------- the tick kernel
# One member's layout and solver settings as a float row and an int row (ArrayMap._spec): the
# scalars, then per state (7 floats, 2 ints), per magnet (5 floats, 1 int), per small coil (5).
_F_PRE, _F_FS, _F_WS, _F_WH, _F_TOL, _F_WALL = 0, 1, 2, 3, 4, 5
_F_HK, _F_HCUR, _F_HANG, _F_CHI0, _F_SAT, _F_DEMAG, _F_CHIEFF = 6, 7, 8, 9, 10, 11, 12
_NF = 13  # then per state: lo, hi, step (rate * period), sign, scale, home, home / scale
_I_WALL, _I_H, _I_HCTRL, _I_LAW, _I_ITER = 0, 1, 2, 3, 4
_NI = 5  # then per state: kind (0 cos, 1 angle, 2 current), index; per magnet: rotating
# the reason's bits (ArrayMap._reason_of): which limit held a saturated member
_R_ANGLE, _R_CURRENT, _R_SLEW, _R_NONFINITE = 1, 2, 4, 8


@scalar
def _clip(v: float, lo: float, hi: float) -> float:
    """``min(max(v, lo), hi)`` as Python's min and max (the first unless the other wins)."""
    if lo > v:
        v = lo
    if hi < v:
        v = hi
    return v


@scalar
def _n_feats(nv: int, isp: Any) -> int:
    """Features of the states: ``(cos, sin)`` per magnet, the current per coil."""
    nf = 0
    for k in range(nv):
        nf += 2 if isp[_NI + 2 * k] < 2 else 1
    return nf


@scalar
def _basis_rows(nv: int, nmag: int, sp: Any, isp: Any, xs: Any, ys: Any, nm: int,
                bx: Any, by: Any) -> None:
    """Per marble at ``(x, y, 0)`` (m) the fixed field (T) and its x- (``bx``) and
    y-derivatives (``by``) (T/m), then per feature its ``(beta, dbeta/dx)`` (``bx``) and
    ``(beta, dbeta/dy)`` (``by``): rows of ``6 + 6 n_features``."""
    om = _NF + 7 * nv
    oc = om + 5 * nmag
    for i in range(nm):
        x = xs[i]
        y = ys[i]
        rx = bx[i]
        ry = by[i]
        for a in range(6):
            rx[a] = 0.0
            ry[a] = 0.0
        if isp[_I_H] != 0 and isp[_I_HCTRL] == 0:
            k = sp[_F_HK] * sp[_F_HCUR]
            if sp[_F_HANG] != 0.0:
                rx[0] += k * math.sin(sp[_F_HANG] * _DEG)
                rx[2] += k * math.cos(sp[_F_HANG] * _DEG)
            else:
                rx[2] += k
        for j in range(nmag):
            if isp[_NI + 2 * nv + j] != 0:
                continue
            o = om + 5 * j
            by_, byx, byy, bz, bzx, bzy = dipole_basis(x, y, 0.0, sp[o], sp[o + 1], sp[o + 2])
            mc = sp[o + 3] * math.cos(sp[o + 4] * _DEG)
            ms = -sp[o + 3] * math.sin(sp[o + 4] * _DEG)
            for a in range(3):
                rx[a] += mc * bz[a] + ms * by_[a]
                rx[3 + a] += mc * bzx[a] + ms * byx[a]
                ry[3 + a] += mc * bzy[a] + ms * byy[a]
        for a in range(3):
            ry[a] = rx[a]
        f = 6
        for k in range(nv):
            kind = isp[_NI + 2 * k]
            idx = isp[_NI + 2 * k + 1]
            if kind < 2:
                o = om + 5 * idx
                by_, byx, byy, bz, bzx, bzy = dipole_basis(x, y, 0.0, sp[o], sp[o + 1],
                                                           sp[o + 2])
                mm = sp[o + 3]
                # features cos (moment +z) and sin (moment -y)
                for a in range(3):
                    rx[f + a] = mm * bz[a]
                    ry[f + a] = mm * bz[a]
                    rx[f + 3 + a] = mm * bzx[a]
                    ry[f + 3 + a] = mm * bzy[a]
                f += 6
                nm_ = -mm
                for a in range(3):
                    rx[f + a] = nm_ * by_[a]
                    ry[f + a] = nm_ * by_[a]
                    rx[f + 3 + a] = nm_ * byx[a]
                    ry[f + 3 + a] = nm_ * byy[a]
                f += 6
            elif idx < 0:
                a_ = sp[_F_HANG] * _DEG
                k0 = sp[_F_HK] * math.sin(a_)
                k2 = sp[_F_HK] * math.cos(a_)
                rx[f] = k0
                ry[f] = k0
                rx[f + 1] = 0.0
                ry[f + 1] = 0.0
                rx[f + 2] = k2
                ry[f + 2] = k2
                for a in range(3, 6):
                    rx[f + a] = 0.0
                    ry[f + a] = 0.0
                f += 6
            else:
                o = oc + 5 * idx
                bb, dd, ee = loop_basis(x, y, 0.0, sp[o], sp[o + 1], sp[o + 2], sp[o + 3],
                                        sp[o + 4])
                for a in range(3):
                    rx[f + a] = bb[a]
                    ry[f + a] = bb[a]
                    rx[f + 3 + a] = dd[a]
                    ry[f + 3 + a] = ee[a]
                f += 6


@scalar
def _features(nv: int, isp: Any, sp: Any, u: Any, w: Any) -> None:
    """Feature values at state ``u`` into ``w``: ``(cos, sin)`` per magnet, the current per
    coil."""
    f = 0
    for k in range(nv):
        kind = isp[_NI + 2 * k]
        x = u[k]
        if kind == 0:
            q = 1.0 - x * x
            if 0.0 > q:
                q = 0.0
            w[f] = x
            w[f + 1] = sp[_NF + 7 * k + 3] * math.sqrt(q)
            f += 2
        elif kind == 1:
            w[f] = math.cos(x * _DEG)
            w[f + 1] = math.sin(x * _DEG)
            f += 2
        else:
            w[f] = x
            f += 1


@scalar
def _field_row(nf: int, row: Any, w: Any) -> tuple[float, float, float]:
    """``B`` (T, three components) of one basis row at the features ``w``: the fixed part
    ``row[0:3]`` plus ``w_q`` times each feature's ``row[6 + 6 q : 9 + 6 q]``, in that order."""
    b0 = row[0]
    b1 = row[1]
    b2 = row[2]
    for q in range(nf):
        wf = w[q]
        o = 6 + 6 * q
        b0 += wf * row[o]
        b1 += wf * row[o + 1]
        b2 += wf * row[o + 2]
    return b0, b1, b2


@scalar
def _field_mag(nf: int, nm: int, bx: Any, w: Any, out: Any) -> None:
    """``|B|`` (T) per marble at the features ``w``."""
    for i in range(nm):
        b0, b1, b2 = _field_row(nf, bx[i], w)
        out[i] = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)


@scalar
def _feval(nv: int, nf: int, nm: int, isp: Any, sp: Any, bas: Any, u: Any, rho: Any,
           jac: bool, forces: Any, jrows: Any, w: Any, g: Any) -> None:
    """Forces (N) per marble along the axis of the basis rows ``bas`` at state ``u`` with the
    law's ratio ``rho`` per marble and, with ``jac``, dF_i/du_k into ``jrows`` (N per state
    unit: per unit cosine, degree or ampere)."""
    _features(nv, isp, sp, u, w)
    pre = sp[_F_PRE]
    for i in range(nm):
        row = bas[i]
        b0, b1, b2 = _field_row(nf, row, w)
        d0 = row[3]
        d1 = row[4]
        d2 = row[5]
        for q in range(nf):  # the field's derivative along the axis, summed as B is
            wf = w[q]
            o = 6 + 6 * q
            d0 += wf * row[o + 3]
            d1 += wf * row[o + 4]
            d2 += wf * row[o + 5]
        k = pre * rho[i]
        forces[i] = k * (b0 * d0 + b1 * d1 + b2 * d2)
        if not jac:
            continue
        for q in range(nf):
            o = 6 + 6 * q
            g[q] = k * (row[o] * d0 + row[o + 1] * d1 + row[o + 2] * d2 + b0 * row[o + 3]
                        + b1 * row[o + 4] + b2 * row[o + 5])
        jr = jrows[i]
        f = 0
        for v in range(nv):
            kind = isp[_NI + 2 * v]
            if kind == 0:  # cosine
                x = u[v]
                one = 1.0 - x * x
                if 0.0 > one:
                    one = 0.0
                s = math.sqrt(one)
                if 1e-6 > s:
                    s = 1e-6
                jr[v] = g[f] - g[f + 1] * sp[_NF + 7 * v + 3] * x / s
                f += 2
            elif kind == 1:  # angle, deg
                jr[v] = (-g[f] * w[f + 1] + g[f + 1] * w[f]) * _DEG
                f += 2
            else:
                jr[v] = g[f]
                f += 1


@scalar
def _tick_box(nv: int, sp: Any, isp: Any, up: Any, lo: Any, hi: Any) -> None:
    """Static limits intersected with what the slew rates reach in one period from ``up``."""
    for k in range(nv):
        o = _NF + 7 * k
        vlo = sp[o]
        vhi = sp[o + 1]
        step = sp[o + 2]
        x = up[k]
        if isp[_NI + 2 * k] == 0:
            th = math.acos(_clip(x, -1.0, 1.0)) * _RAD
            a_lo = th - step
            if 0.0 > a_lo:
                a_lo = 0.0
            a_hi = th + step
            if 180.0 < a_hi:
                a_hi = 180.0
            c_a = math.cos(a_hi * _DEG)
            c_b = math.cos(a_lo * _DEG)
            a = c_a if c_a > vlo else vlo
            b = c_b if c_b < vhi else vhi
        else:
            a = x - step
            a = a if a > vlo else vlo
            b = x + step
            b = b if b < vhi else vhi
        if a > b:  # a start outside the limits: back in at the nearest
            a = _clip(x, vlo, vhi)
            b = a
        lo[k] = a
        hi[k] = b


@scalar
def _cost(nv: int, nm: int, sp: Any, fd: Any, forces: Any, uu: Any, up: Any) -> float:
    """The least squares' objective (module docstring) at ``uu`` with ``forces``."""
    fs = sp[_F_FS]
    ws = sp[_F_WS]
    wh = sp[_F_WH]
    c = 0.0
    for i in range(nm):
        r = (forces[i] - fd[i]) / fs
        c += r * r
    for k in range(nv):
        o = _NF + 7 * k
        d = (uu[k] - up[k]) / sp[o + 4]
        e = uu[k] / sp[o + 4] - sp[o + 6]
        c += ws * d * d + wh * e * e
    return c


@scalar
def _lm(nv: int, nf: int, nm: int, sp: Any, isp: Any, fd: Any, bx: Any, rho: Any, up: Any,
        ustart: Any, max_iter: int, u: Any, forces: Any, lo: Any, hi: Any, s: Any) -> Any:
    """Levenberg-Marquardt from ``ustart`` (clipped into this tick's box ``lo, hi``), the
    answer in ``u`` and its ``forces``; returns ``(iterations, cost, 0)``, or ``(.., .., 3)``
    when the box QP finds ``lo > hi`` (a NaN bound)."""
    (w, g, jac, fn, jn, un, hmat, hl, gv, xk, dlo, dhi, step, r, st, y, z, rhs, low, fr, fx,
     info, idx) = s
    fs = sp[_F_FS]
    ws = sp[_F_WS]
    wh = sp[_F_WH]
    tol5 = 0.05 * sp[_F_TOL]
    _tick_box(nv, sp, isp, up, lo, hi)
    for k in range(nv):
        u[k] = _clip(ustart[k], lo[k], hi[k])
    _feval(nv, nf, nm, isp, sp, bx, u, rho, True, forces, jac, w, g)
    c0 = _cost(nv, nm, sp, fd, forces, u, up)
    lam = -1.0
    iters = 0
    for _ in range(max_iter):
        iters += 1
        # scaled Jacobian and residuals: x_k = u_k / S_k, r_i = (F_i - f_i) / f_s
        for i in range(nm):
            r[i] = (forces[i] - fd[i]) / fs
            ji = jac[i]
            for k in range(nv):
                ji[k] = ji[k] * sp[_NF + 7 * k + 4] / fs
        for a in range(nv):
            gv[a] = 0.0
            for b in range(nv):
                hmat[a][b] = 0.0
        for i in range(nm):
            row = jac[i]
            ri = r[i]
            for a in range(nv):
                ra = row[a]
                if ra == 0.0:
                    continue
                gv[a] -= ra * ri
                ha = hmat[a]
                for b in range(a, nv):
                    ha[b] += ra * row[b]
        for a in range(nv):
            for b in range(a):
                hmat[a][b] = hmat[b][a]
        if lam < 0.0:
            dmax = hmat[0][0]
            for a in range(1, nv):
                if hmat[a][a] > dmax:
                    dmax = hmat[a][a]
            if 1e-12 > dmax:
                dmax = 1e-12
            lam = 1e-12 * dmax
        for k in range(nv):
            o = _NF + 7 * k
            xk[k] = u[k] / sp[o + 4]
            xp = up[k] / sp[o + 4]
            dlo[k] = lo[k] / sp[o + 4] - xk[k]
            dhi[k] = hi[k] / sp[o + 4] - xk[k]
            gv[k] -= ws * (xk[k] - xp) + wh * (xk[k] - sp[o + 6])
        improved = False
        small = False
        while lam < 1e12:
            for a in range(nv):
                for b in range(nv):
                    hl[a][b] = hmat[a][b]
                hl[a][a] += ws + wh + lam
            # most ticks: the unconstrained step stays in the box (one factor, no active-set
            # bookkeeping); else the box QP (detlinalg: _chol_sub, _fsolve and box_qp_core)
            if _chol_sub(hl, idx, nv, low, info) >= 0:
                lam *= 10.0
                continue
            for k in range(nv):
                step[k] = gv[k]
            _fsolve(low, nv, step)
            inside = True
            for k in range(nv):
                if not (dlo[k] <= step[k] and step[k] <= dhi[k]):
                    inside = False
            if not inside:
                for k in range(nv):
                    step[k] = 0.0
                code = box_qp_core(hl, gv, dlo, dhi, step, nv, 10 * nv + 20, hl, False, st,
                                   y, z, rhs, low, fr, fx, info)
                if code == 3:
                    return iters, c0, 3
                if code == 2:
                    lam *= 10.0
                    continue
            for k in range(nv):
                un[k] = _clip(u[k] + step[k] * sp[_NF + 7 * k + 4], lo[k], hi[k])
            _feval(nv, nf, nm, isp, sp, bx, un, rho, True, fn, jn, w, g)
            cn = _cost(nv, nm, sp, fd, fn, un, up)
            if cn < c0:
                improved = True
                # done when every force is met to 1/20 of the saturation tolerance: the
                # secondary objectives go on converging over the next ticks (warm start)
                smax = abs(step[0])
                for k in range(1, nv):
                    if abs(step[k]) > smax:
                        smax = abs(step[k])
                met = True
                for i in range(nm):
                    if not abs(fn[i] - fd[i]) <= tol5 * (abs(fd[i]) + fs):
                        met = False
                small = smax < 1e-8 or c0 - cn < 1e-14 * (1.0 + c0) or met
                for k in range(nv):
                    u[k] = un[k]
                for i in range(nm):
                    forces[i] = fn[i]
                    for k in range(nv):
                        jac[i][k] = jn[i][k]
                c0 = cn
                lam *= 0.1
                if 1e-15 > lam:
                    lam = 1e-15
                break
            lam *= 10.0
        if not improved or small:
            break
    return iters, c0, 0


@scalar
def _short(nm: int, sp: Any, fd: Any, forces: Any, short: Any, satm: Any) -> int:
    """Wanted minus achieved force per marble into ``short``, 1 per saturated marble into
    ``satm`` (beyond the tolerance); returns how many are."""
    tol = sp[_F_TOL]
    fs = sp[_F_FS]
    n = 0
    for i in range(nm):
        d = fd[i] - forces[i]
        short[i] = d
        if abs(d) > tol * (abs(fd[i]) + fs):
            satm[i] = 1
            n += 1
        else:
            satm[i] = 0
    return n


def _alloc_tick(nmem: int, nm: int, nv: int, nmag: int, spec: Any, ispec: Any, f_des: Any,
                x_m: Any, u_st: Any, sides: Any, cache: Any, out_f: Any, out_s: Any,
                out_sat: Any, out_i: Any, out_cmd: Any, s: Any) -> None:
    """The allocator's tick over ``nmem`` members (:meth:`ArrayMap.command`, the one
    definition; :mod:`sandbox.jit`'s kernel pattern: this source is the single run's path and
    the reference, numba's compilation of it the ensemble's).

    Member ``m``'s layout and settings are ``spec[m]``, ``ispec[m]`` (:meth:`ArrayMap._spec`);
    its marbles' wanted forces (N) and positions (m) ``f_des[m nm + i]``, ``x_m[m nm + i]``;
    its state (updated in place): the warm start ``u_st[m]``, the wall sides ``sides[m]`` and
    the law's cache ``cache[m]`` (``|B|``, ratio, slope per marble). Out: forces (N, the
    map's model), shortfalls (N) and saturated flags per marble, ``out_i[m] = (saturated,
    reason bits, iterations, error)``, ``out_cmd[m] = (coil current, magnet angles in deg,
    small coil currents)``."""
    (bx, by, fd, xd, yd, rho, bm, u, u2, f2, lo, hi, mid, satm, short, scr) = s
    w = scr[0]
    g = scr[1]
    for m in range(nmem):
        sp = spec[m]
        isp = ispec[m]
        nf = _n_feats(nv, isp)
        up = u_st[m]
        ok = True
        for i in range(nm):
            fd[i] = f_des[m * nm + i]
            xd[i] = x_m[m * nm + i]
            if not (math.isfinite(fd[i]) and math.isfinite(xd[i])):
                ok = False
        if not ok:
            for i in range(nm):
                out_f[m][i] = math.nan
                out_s[m][i] = math.nan
                out_sat[m][i] = 1
            out_i[m][0] = 1
            out_i[m][1] = _R_NONFINITE
            out_i[m][2] = 0
            out_i[m][3] = 0
            _command_of(nv, nmag, sp, isp, up, out_cmd[m])
            continue
        sd = sides[m]
        for i in range(nm):
            yd[i] = sd[i] * sp[_F_WALL]
        _basis_rows(nv, nmag, sp, isp, xd, yd, nm, bx, by)
        if isp[_I_WALL] != 0:
            # a lateral magnet presses a marble against one wall (micronewtons across, against
            # tenths of one along) and its x force there differs from the axis': the side is
            # the one the lateral force of the warm start pushes it to, kept while that force
            # still presses it there (only the sign matters: the law's ratio is left out)
            for i in range(nm):
                rho[i] = 1.0
            _feval(nv, nf, nm, isp, sp, by, up, rho, False, f2, scr[4], w, g)
            tiny = 1e-3 * sp[_F_FS]
            moved = False
            for i in range(nm):
                v = f2[i]
                new = 1.0 if v > tiny else (-1.0 if v < -tiny else sd[i])
                if new != sd[i]:
                    moved = True
                sd[i] = new
            if moved:
                for i in range(nm):
                    yd[i] = sd[i] * sp[_F_WALL]
                _basis_rows(nv, nmag, sp, isp, xd, yd, nm, bx, by)
        if isp[_I_LAW] != 0:
            # the law's ratio held at the warm start's |B| (it changes by far less than the
            # force's tolerance over one tick); within 1e-3 of the last root-find's |B| the
            # first-order step from it (its error, about (1e-3)^2 of the curvature, < 1e-7)
            _features(nv, isp, sp, up, w)
            _field_mag(nf, nm, bx, w, bm)
            c = cache[m]
            for i in range(nm):
                b_at = c[3 * i]
                if abs(bm[i] - b_at) <= 1e-3 * b_at:
                    rho[i] = c[3 * i + 1] + c[3 * i + 2] * (bm[i] - b_at)
                else:
                    r_at, d_at = langevin_ratio(bm[i], sp[_F_CHI0], sp[_F_SAT], sp[_F_DEMAG],
                                                sp[_F_CHIEFF])
                    c[3 * i] = bm[i]
                    c[3 * i + 1] = r_at
                    c[3 * i + 2] = d_at
                    rho[i] = r_at
        else:
            for i in range(nm):
                rho[i] = 1.0
        max_iter = isp[_I_ITER]
        iters, c1, err = _lm(nv, nf, nm, sp, isp, fd, bx, rho, up, up, max_iter, u, f2, lo, hi,
                             scr)
        if err == 0 and _short(nm, sp, fd, f2, short, satm) > 0:
            # saturated from the warm start: again from the middle of every range (a start
            # at a stationary point, such as an on-axis magnet at 0 deg, cannot move by
            # itself), the better answer kept
            for k in range(nv):
                o = _NF + 7 * k
                mid[k] = _clip(0.5 * (sp[o] + sp[o + 1]), lo[k], hi[k])
            it2, c2, err = _lm(nv, nf, nm, sp, isp, fd, bx, rho, up, mid, 4 * max_iter, u2,
                               out_f[m], lo, hi, scr)
            iters += it2
            if c2 < c1:
                for k in range(nv):
                    u[k] = u2[k]
                for i in range(nm):
                    f2[i] = out_f[m][i]
        out_i[m][3] = err
        if err != 0:
            continue
        for k in range(nv):
            up[k] = u[k]
        of = out_f[m]
        for i in range(nm):
            of[i] = f2[i]
        n_sat = _short(nm, sp, fd, f2, out_s[m], out_sat[m])
        out_i[m][0] = 1 if n_sat > 0 else 0
        out_i[m][2] = iters
        bits = 0
        if n_sat > 0:
            for k in range(nv):
                o = _NF + 7 * k
                tol = 1e-9 * sp[o + 4]
                x = u[k]
                if x <= sp[o] + tol or x >= sp[o + 1] - tol:
                    bits |= _R_CURRENT if isp[_NI + 2 * k] == 2 else _R_ANGLE
                elif x <= lo[k] + tol or x >= hi[k] - tol:
                    bits |= _R_SLEW
        out_i[m][1] = bits
        _command_of(nv, nmag, sp, isp, u, out_cmd[m])


@scalar
def _command_of(nv: int, nmag: int, sp: Any, isp: Any, u: Any, out: Any) -> None:
    """The actuator command of state ``u``: ``(coil current A, magnet angles deg, small coil
    currents A)`` into ``out``."""
    om = _NF + 7 * nv
    out[0] = sp[_F_HCUR] if isp[_I_H] != 0 else 0.0
    for j in range(nmag):
        out[1 + j] = sp[om + 5 * j + 4]
    oc = 1 + nmag
    for k in range(nv):
        kind = isp[_NI + 2 * k]
        idx = isp[_NI + 2 * k + 1]
        if kind == 0:
            out[1 + idx] = sp[_NF + 7 * k + 3] * (math.acos(_clip(u[k], -1.0, 1.0)) * _RAD)
        elif kind == 1:
            out[1 + idx] = u[k]
        elif idx < 0:
            out[0] = u[k]
        else:
            out[oc + idx] = u[k]


_TICK = Kernel(_alloc_tick)
