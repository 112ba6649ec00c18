"""The controllers' actuation maps: the paper's simplified models, dimensionally corrected.

Each map turns desired forces along x (N) and measured marble positions (m) into actuator
commands, clips them to the actuator limits and says when it did. They model only what the
paper models (marble on the channel axis, in each magnet's equatorial plane; Setups 2 and 3
also neglect the magnet's own field, ``B = B_H``), so the gap to the full vector plant of
:mod:`sandbox.magnetics.model` is real and shows in the results.

Corrections to the printed equations (see ``docs/parameters.md``):

* Eq 7/8/10/11/12/16: the printed prefactor ``3 mu0 chi ...`` has units T^2/m; deriving from
  Eq 3 gives ``3 chi_eff V |m| (...) / (4 pi r^4)``: ``mu0`` stands where ``V`` belongs.
* Eq 8: the magnet's own field in its equatorial plane is ``mu0 |m| / (4 pi r^3)`` (printed 2 pi).
* Eq 12: solved again from Eq 11 (the printed form swaps ``r1`` and ``r2``).

Model-aware option (``control.map``, issue 16): ``paper`` is the above; ``axis`` inverts the
full on-axis model, the magnet's own field included (:func:`axis_force`, a closed form on the
channel axis; linear in the turned magnet's cosine when the other one is held at 0 deg, a
2x2 Newton solve for the two-marble map); ``vector`` inverts the full vector field model
(:class:`sandbox.magnetics.model.FieldModel` of the nominal parameters, so a cylinder or
Langevin nominal model is inverted too). With the Langevin law it starts from the on-axis
inverse with the law's ``chi(|B|)`` (:class:`LangevinLaw`; on the axis ``|B|`` has a closed
form too), which for point dipoles and the uniform coil *is* the vector model on the axis
(:func:`axis_is_exact`: no field evaluation then); otherwise, or for any other nominal model,
a fixed-point iteration on the requested force corrects the start on the vector model.

Sign conventions: forces are along +x; a magnet repels the marble when ``B_H + B_PM > 0``
(Fig 1b). Magnet 1 is on the left (x < 0) and pushes towards +x; magnet 2 is on the right.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sandbox.jit import Kernel, as_vector, entries
from sandbox.magnetics.commands import ActuationResult, ActuatorCommand
from sandbox.physics import MU0

R_MIN_M = 1e-4  # closer than this to a magnet the maps treat the geometry as singular


def _prefactor(chi_eff: float, volume_m3: float, moment_a_m2: float) -> float:
    """``3 chi_eff V |m| / (4 pi)`` in m^3 * A m^2 (times T / m^4 gives N)."""
    return 3.0 * chi_eff * volume_m3 * moment_a_m2 / (4.0 * math.pi)


_as1 = as_vector  # the one float-vector helper (sandbox.jit)


def _pow(a, n: int) -> np.ndarray:
    """``a ** n`` elementwise on Python floats (libm's ``pow``, as Python's ``**``), not
    numpy's ``power``, whose AVX-512 kernel gives other last bits than its AVX2 one: the
    maps' forces are on the trajectory's path (MPC's bounds, the Kalman filter's input)."""
    arr = np.asarray(a, float)
    return np.array([v**n for v in arr.ravel().tolist()]).reshape(arr.shape)


def _cos(a) -> np.ndarray:
    """``cos`` elementwise on Python floats (libm), for the reason of :func:`_pow`."""
    arr = np.asarray(a, float)
    return np.array([math.cos(v) for v in arr.ravel().tolist()]).reshape(arr.shape)


MAP_MODELS = ("paper", "axis", "vector")

#: :meth:`Setup1Map.command_many`'s reason codes
REASONS = ("", "singular", "current_limit", "angle_limit")


def axis_force(
    x_m,
    magnet_x_m,
    moments_a_m2,
    angles_deg,
    b_h_t: float,
    chi_eff: float,
    volume_m3: float,
) -> np.ndarray:
    """Force along x (N) on marbles on the channel axis: the full dipole model, closed form.

    On the axis (y = z = 0) every magnet's moment is perpendicular to the line to the marble,
    so its field there is ``-mu0 m_j / (4 pi r_j^3)`` and Eq 3 reduces to

    ``F = sum_j 3 chi_eff V |m_j| s_j / (4 pi r_j^4) (B_H cos t_j
    - mu0 / (4 pi) sum_l |m_l| cos(t_j - t_l) / r_l^3)``

    with ``s_j = sign(x - x_j)`` and ``r_j = |x - x_j|``. The ``l = j`` term is the magnet's
    own field (always attracting), ``l != j`` the other magnet's; the paper's maps keep only
    ``B_H cos t_j``.

    Parameters
    ----------
    x_m : array_like, shape (n,)
        Marble positions in m.
    magnet_x_m, moments_a_m2, angles_deg : array_like, shape (k,)
        Each magnet's x (m), moment (A m^2) and angle about x (deg, 0 = +z).
    b_h_t : float
        The coil field B_H in T.
    chi_eff, volume_m3 : float
        The marble's effective susceptibility and volume (m^3).

    Returns
    -------
    numpy.ndarray, shape (n,)
    """
    x = _as1(x_m)[:, None]
    xm = _as1(magnet_x_m)[None, :]
    mom = _as1(moments_a_m2)
    th = np.radians(_as1(angles_deg))
    rs = x - xm
    r = np.maximum(np.abs(rs), R_MIN_M)
    sgn = np.where(rs >= 0, 1.0, -1.0)
    k = MU0 / (4 * math.pi)
    cos_jl = _cos(th[:, None] - th[None, :])  # (k, k)
    own = k * (mom[None, None, :] * cos_jl[None, :, :] / _pow(r, 3)[:, None, :]).sum(axis=2)
    b_dot = b_h_t * _cos(th)[None, :] - own  # (n, k): m_hat_j . B at the marble
    pref = 3.0 * chi_eff * volume_m3 * mom[None, :] / (4 * math.pi) * sgn / _pow(r, 4)
    return (pref * b_dot).sum(axis=1)


def axis_force_1(x_m: float, magnets, b_h_t: float, chi_eff: float, volume_m3: float) -> float:
    """:func:`axis_force` at one position, on floats: the maps' fast path (parity-tested).

    ``magnets`` is a sequence of ``(x_j in m, |m_j| in A m^2, cos t_j, sin t_j)``.
    """
    at = axis_force_at(x_m, [(xj, mj) for xj, mj, _, _ in magnets], b_h_t, chi_eff, volume_m3)
    return at([(cj, sj) for _, _, cj, sj in magnets])


def axis_force_at(
    x_m: float, magnets, b_h_t: float, chi_eff: float, volume_m3: float
) -> Callable[[Any], float]:
    """:func:`axis_force_1` at a fixed position as a function of the magnets' angles.

    ``magnets`` is a sequence of ``(x_j in m, |m_j| in A m^2)``; the returned function takes
    ``[(cos t_j, sin t_j), ...]`` and gives the force in N. The geometry is computed once
    (a map's solver evaluates several angles at one position), the arithmetic is
    :func:`axis_force_1`'s, operation for operation.
    """
    k = MU0 / (4 * math.pi)
    pre = 3.0 * chi_eff * volume_m3 / (4 * math.pi)
    amp, own_w = [], []
    for xj, mj in magnets:
        d = x_m - xj
        r = max(abs(d), R_MIN_M)
        amp.append(pre * mj * (1.0 if d >= 0 else -1.0) / (r * r * r * r))
        own_w.append((mj, r * r * r))

    def force(cs) -> float:
        f = 0.0
        for aj, (cj, sj) in zip(amp, cs, strict=True):
            own = 0.0
            for (ml, rl3), (cl, sl) in zip(own_w, cs, strict=True):
                own += ml * (cj * cl + sj * sl) / rl3
            f += aj * (b_h_t * cj - k * own)
        return f

    return force


def _cs(theta_deg: float) -> tuple[float, float]:
    t = math.radians(theta_deg)
    return math.cos(t), math.sin(t)


def _vector_force_fn(field_model, volume_m3: float):
    """``(command, x) -> F_x`` on the axis from the full vector model (nominal parameters).

    When the world has a plain-float twin of ``FieldModel.marble_forces`` for the nominal
    model (:func:`sandbox.magnetics.fastfield.fast_kernel_for`, parity-tested against it) it
    evaluates the same formulas at a fraction of the cost: the map runs it up to five times
    a tick. It is the one import from the world layer here, made lazily; any other model
    goes through ``marble_forces`` itself.
    """
    from sandbox.magnetics.fastfield import fast_kernel_for

    fast = fast_kernel_for(field_model)
    n_mag = field_model.n_magnets

    def angles_of(command: ActuatorCommand) -> list[float]:
        angles = list(command.magnet_angles_deg) + [0.0] * (n_mag - len(command.magnet_angles_deg))
        return angles[:n_mag]

    if fast is not None:

        def fx_fast(command: ActuatorCommand, x_m) -> np.ndarray:
            fast.set_actuators(command.coil_current_a, angles_of(command))
            return np.array([fast.force(v, 0.0, 0.0, volume_m3)[0] for v in _as1(x_m).tolist()])

        return fx_fast

    def fx(command: ActuatorCommand, x_m) -> np.ndarray:
        x = _as1(x_m)
        field_model.set_actuators(command.coil_current_a, angles_of(command))
        pts = np.zeros((len(x), 3))
        pts[:, 0] = x
        return field_model.marble_forces(pts, np.full(len(x), volume_m3))[:, 0]

    return fx


class LangevinLaw:
    """The nominal marble's Langevin law: ``chi(|B|) / chi_eff`` and its slope, for the
    vector map's on-axis inverse.

    ``chi(|B|)`` is :func:`sandbox.magnetics.fastfield.langevin_chi` (the vector model's own
    secant susceptibility, with the same parameters), so the Langevin-aware on-axis force
    ``chi(|B|) / chi_eff * axis_force`` is the point-dipole vector model on the axis, not an
    approximation of it. The slope is only a Newton step's (its error slows the solve, it
    does not move the answer).

    Parameters
    ----------
    chi0 : float
        Initial susceptibility of the fluid.
    sat_t : float
        Saturation magnetisation ``mu0 Ms`` in T.
    demag_c : float
        ``3 chi0 N`` (``chi0`` with the sphere's demagnetisation, 0 without).
    chi_eff : float
        The low-field effective susceptibility the maps' closed forms use.
    """

    def __init__(self, chi0: float, sat_t: float, demag_c: float, chi_eff: float):
        from sandbox.magnetics.fastfield import langevin, langevin_chi

        self.chi0, self.sat_t, self.demag_c, self.chi_eff = chi0, sat_t, demag_c, chi_eff
        self._l, self._chi = langevin, langevin_chi

    @classmethod
    def of(cls, material) -> LangevinLaw | None:
        """The law of a :class:`sandbox.magnetics.force.MarbleMaterial` (None: linear)."""
        if material.magnetisation != "langevin":
            return None
        chi0 = float(material.chi)
        demag_c = chi0 if material.demagnetisation else 0.0
        return cls(chi0, float(material.saturation_t), demag_c, float(material.chi_eff))

    def ratio(self, b_t: float) -> tuple[float, float]:
        """``chi(|B|) / chi_eff`` and its derivative in ``|B|`` (1/T) at ``|B| = b_t`` T."""
        chi = self._chi(b_t, self.chi0, self.sat_t, self.demag_c)
        h = 3.0 * self.chi0 * b_t / self.sat_t
        if h < 1e-9:  # the low-field limit: flat
            return chi / self.chi_eff, 0.0
        # chi = 3 chi0 L(x) / h with x + c L(x) = h: dchi/dh = 3 chi0 (L'(x) x_h / h - L / h^2)
        lx = chi * h / (3.0 * self.chi0)
        dl = self._l(h - self.demag_c * lx)[1]
        dchi_dh = 3.0 * self.chi0 * (dl / (1.0 + self.demag_c * dl) / h - lx / (h * h))
        return chi / self.chi_eff, dchi_dh * 3.0 * self.chi0 / self.sat_t / self.chi_eff


def _start(map_, f_des_n, x_m) -> ActuationResult:
    """The vector map's inverse for one refinement step: the Langevin-aware on-axis inverse
    when the nominal law is Langevin and it has an answer, else the on-axis one."""
    res = map_._command_langevin(f_des_n, x_m) if map_.law is not None else None
    return map_._command_axis(f_des_n, x_m) if res is None else res


def _refine_vector(
    map_,
    f_des: np.ndarray,
    x: np.ndarray,
    first: ActuationResult,
    iters=4,
    tol: float = 1e-4,
    solve: Callable | None = None,
):
    """Fixed-point correction of the requested force so the vector model gives ``f_des``.

    Stops when every force is within ``tol`` (relative) of ``f_des`` or the command
    saturates. ``solve`` is the map's inverse that each step re-solves with (default
    :func:`_start`). It runs only for nominal models the on-axis closed form does not
    match exactly (:func:`axis_is_exact`), usually one evaluation from the Langevin-aware
    start; :func:`_refine_vector_ref`, the linear on-axis start, is the reference
    (``tests/control/test_vector_map.py``).
    """
    fx = map_.vector_force
    res = first
    req = f_des.copy()
    got = None
    if solve is None:
        solve = lambda f, xx: _start(map_, f, xx)  # noqa: E731
    for _ in range(iters):
        try:
            got = fx(res.command, x)
        except Exception:  # at a magnet: keep the on-axis answer
            return res
        err = f_des - got
        if res.saturated or all(
            abs(e) <= tol * max(abs(fd), 1e-9)
            for e, fd in zip(err.tolist(), f_des.tolist(), strict=True)
        ):
            break
        req = req + err
        res = solve(req, x)
        got = None
    # the force of the final command (already evaluated when the loop stopped on it)
    force = fx(res.command, x) if got is None else got
    return ActuationResult(res.command, res.saturated, force, res.reason)


def _refine_vector_ref(map_, f_des_n, x_m, iters=4, tol: float = 1e-4) -> ActuationResult:
    """The vector map the first way: the fixed point on the vector model from the linear
    on-axis inverse (with the defaults, what the map did before the Langevin-aware start, bit
    for bit); the reference of that start, and the map's answer where the start has none."""
    n = 2 if isinstance(map_, TwoMarbleMap) else 1
    f, x = _as1(f_des_n)[:n], _as1(x_m)[:n]
    return _refine_vector(map_, f, x, map_._command_axis(f, x), iters, tol, map_._command_axis)


def _newton1(
    law: LangevinLaw,
    f: float,
    c: float,
    c_lo: float,
    c_hi: float,
    flin: Callable[[float], tuple[float, float]],
    b2: Callable[[float], tuple[float, float]],
    iters: int = 12,
) -> tuple[tuple[float, bool], float] | None:
    """Projected Newton for ``rho(|B(c)|) F_lin(c) = f`` in one cosine ``c`` on
    ``[c_lo, c_hi]``, from ``c`` (the linear solution).

    ``flin(c)`` gives the linear law's on-axis force (N) and its slope, ``b2(c)`` ``|B|^2``
    (T^2) at the marble and its slope. Returns ``((c, clipped), force in N at c)``: the root
    to 1e-12 of the force, or the limit Newton's step pushes past; None if neither is
    reached (a flat or non-finite slope, no convergence).
    """
    cc = min(max(c, c_lo), c_hi)
    for _ in range(iters):
        fl, dfl = flin(cc)
        q, dq = b2(cc)
        b = math.sqrt(q) if q > 0.0 else 0.0
        rho, drho = law.ratio(b)
        force = rho * fl
        e = f - force
        if not abs(e) > max(1e-12 * max(abs(f), abs(force)), 1e-24):
            return (cc, False), force
        df = rho * dfl + (fl * drho * dq / (2.0 * b) if b > 0.0 else 0.0)
        if df == 0.0 or not math.isfinite(df):
            return None
        want = cc + e / df
        n = min(max(want, c_lo), c_hi)
        if n == cc:  # at a limit and pushed past it
            return (cc, True), force
        cc = n
    return None


def axis_is_exact(field_model) -> bool:
    """Whether the on-axis closed form, with the model's magnetisation law, *is*
    ``field_model``'s force on the channel axis: point dipoles on the axis (y = z = 0), the
    uniform coil along z, no placement error (magnet tilt, channel angle). Then on the axis
    every moment is perpendicular to the line to the marble and ``F = chi(|B|) V / mu0 J^T B``
    reduces to :func:`axis_force` times ``chi(|B|) / chi_eff``, exactly (checked against the
    plain-float vector model in ``tests/control/test_vector_map.py``)."""
    from sandbox.magnetics.model import FieldModel
    from sandbox.magnetics.sources import UniformCoil

    if type(field_model) is not FieldModel or field_model.magnet_backend is not None:
        return False
    coil = field_model.coil
    if type(coil) is not UniformCoil or float(coil.angle_deg) != 0.0:
        return False
    if float(field_model.tilt_deg) != 0.0:
        return False
    return all(float(m.position_m[1]) == 0.0 and float(m.position_m[2]) == 0.0
               for m in field_model.magnets)  # fmt: skip


def _by_model(map_: Any, f_des_n: Any, x_m: Any, n: int, paper: Any = None) -> ActuationResult:
    """A map's command by its ``model``: ``paper`` (its simplified inverse, where it has one of
    its own), ``axis`` (the full on-axis model) or ``vector`` (the on-axis model with the
    nominal magnetisation law, refined on the vector model unless that is exact; where it
    has no answer, the reference :func:`_refine_vector_ref`) for the first ``n`` marbles."""
    if map_.model == "paper" and paper is not None:
        return paper(f_des_n, x_m)
    if map_.model == "vector" and map_.vector_force is not None:
        first = map_._command_langevin(f_des_n, x_m) if map_.law is not None else None
        if first is None or first.reason == "singular":
            return _refine_vector_ref(map_, f_des_n, x_m)
        if map_.axis_exact:  # the closed form is the vector model here: nothing to refine
            return first
        return _refine_vector(map_, _as1(f_des_n)[:n], _as1(x_m)[:n], first)
    return map_._command_axis(f_des_n, x_m)


def _check_model(model: str) -> None:
    if model not in MAP_MODELS:
        from sandbox.errors import ParameterError

        raise ParameterError("control.map", model, "", "one of " + ", ".join(MAP_MODELS))


@dataclass
class Setup1Map:
    """Setup 1 (Eq 8 with Eq 13): coil current from the desired force, magnet fixed at 0 deg.

    ``F = 3 chi_eff V |m| (B_H - mu0 |m| / (4 pi r^3)) / (4 pi r^4)`` with ``r = |x - x_m|``,
    pushing away from the magnet when positive; ``I = B_H / k``.

    Examples
    --------
    >>> m = Setup1Map(chi_eff=1.0, volume_m3=1.4137e-8, moment_a_m2=3.25, magnet_x_m=-0.1,
    ...               k_t_per_a=1.817e-3, max_current_a=2.0)
    >>> r = m.command([1e-7], [0.0])
    >>> round(r.command.coil_current_a, 4), r.saturated
    (0.6806, False)
    >>> round(float(m.force(r.command, [0.0])[0]) * 1e7, 9)  # its own model gives it back
    1.0
    """

    # floats for one run; (N,) arrays for an ensemble's members (:meth:`stack`)
    chi_eff: Any
    volume_m3: Any
    moment_a_m2: Any
    magnet_x_m: Any
    k_t_per_a: Any
    max_current_a: Any
    model: str = "paper"
    vector_force: Callable | None = field(default=None, repr=False, compare=False)
    law: LangevinLaw | None = field(default=None, repr=False, compare=False)
    axis_exact: bool = field(default=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_model(self.model)

    def force(self, command: ActuatorCommand, x_m) -> np.ndarray:
        """Force along x (N) this map's model predicts for ``command`` at positions ``x_m``."""
        if self.model == "vector" and self.vector_force is not None:
            return self.vector_force(command, x_m)
        x = _as1(x_m)
        return self.force_many(np.broadcast_to(float(command.coil_current_a), x.shape), x)

    def force_bounds(self, x_m) -> tuple[np.ndarray, np.ndarray]:
        """Least and greatest force (N, shape (n,)) the current limit allows at ``x_m``."""
        a = self.force(ActuatorCommand(-self.max_current_a, ()), x_m)
        b = self.force(ActuatorCommand(self.max_current_a, ()), x_m)
        return np.minimum(a, b), np.maximum(a, b)

    def command(self, f_des_n, x_m) -> ActuationResult:
        """Coil current for the desired force (first marble), clipped to +-max_current_a.

        Eq 8 is already the full on-axis model (Setup 1 keeps the magnet's own field), so
        ``axis`` is ``paper`` here; ``vector`` refines it on the full vector model.
        """
        return _by_model(self, f_des_n, x_m, 1)

    @classmethod
    def stack(cls, maps: list[Setup1Map]) -> Setup1Map:
        """One map for an ensemble's members (one marble each), every parameter an (N,) array
        in member order, for :meth:`command_many`. Only the on-axis model (``paper`` /
        ``axis``: the same inverse here) stacks."""
        if not maps or any(m.model == "vector" and m.vector_force is not None for m in maps):
            raise ValueError("Setup1Map.stack: the maps must be on-axis (control.map paper/axis)")
        return _stacked(cls, maps, model="axis")

    def _per(self, n: int) -> tuple[np.ndarray, ...]:
        """The kernels' parameters as (n,) arrays: magnet x, prefactor, moment, k, I_max."""
        return _per_cached(self, n, (
            self.magnet_x_m, _prefactor(self.chi_eff, self.volume_m3, self.moment_a_m2),
            self.moment_a_m2, self.k_t_per_a, self.max_current_a))

    def force_many(self, current_a, x_m) -> np.ndarray:
        """Eq 8's force (N, shape (N,)) for coil currents ``current_a`` (A) at positions
        ``x_m`` (m), entry by entry (an ensemble's members: the parameters may be (N,))."""
        x = _as1(x_m)
        n = x.shape[0]
        xm, a, mom, k, _ = self._per(n)
        out = np.empty(n)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            _SETUP1_FORCE(n, entries(current_a, n), x, xm, a, mom, k, out)
        return out

    def command_many(self, f_des_n, x_m) -> tuple[np.ndarray, ...]:
        """The on-axis inverse for N members at once (or one run: N = 1).

        Parameters
        ----------
        f_des_n, x_m : numpy.ndarray, shape (N,)
            Each member's desired force (N) and measured position (m); the map's parameters
            are floats or (N,) arrays (:meth:`stack`).

        Returns
        -------
        current_a : numpy.ndarray, shape (N,)
            The clipped coil currents, A.
        saturated : numpy.ndarray of bool, shape (N,)
        force_n : numpy.ndarray, shape (N,)
            The force the clipped current gives by this model, N.
        reason : numpy.ndarray of int8, shape (N,)
            0 none, 1 singular (at the magnet, or no finite current), 2 current limit
            (:data:`REASONS`).
        """
        x = _as1(x_m)
        n = x.shape[0]
        xm, a, mom, k, imax = self._per(n)
        cur, force = np.empty(n), np.empty(n)
        sat, reason = np.empty(n, bool), np.empty(n, np.int8)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            _SETUP1_COMMAND(n, entries(f_des_n, n), x, xm, a, mom, k, imax, cur, sat, reason)
            _SETUP1_FORCE(n, cur, x, xm, a, mom, k, force)
        return cur, sat, force, reason

    def command_batch(self, f_des_n, x_m) -> tuple[Any, ...]:
        """:meth:`command_many` in the form the maps share: ``(current_a, angles_deg (None:
        no angle command), saturated, force_n, reason)``."""
        cur, sat, force, reason = self.command_many(f_des_n, x_m)
        return cur, None, sat, force, reason

    def _command_axis(self, f_des_n, x_m) -> ActuationResult:
        cur, sat, force, reason = self.command_many(_as1(f_des_n)[:1], _as1(x_m)[:1])
        # the magnet is fixed at 0 deg: no angle command
        return ActuationResult(ActuatorCommand(float(cur[0]), ()), bool(sat[0]), force,
                               REASONS[int(reason[0])])

    def _command_langevin(self, f_des_n, x_m) -> ActuationResult | None:
        """The on-axis inverse with the Langevin law (:class:`LangevinLaw`): on the axis the
        field is ``B = k I - mu0 |m| / (4 pi r^3)`` along z and ``F = s a B rho(|B|) / r^4``,
        so Newton's method on ``B rho(|B|)`` (increasing) gives B, then I."""
        law = self.law
        assert law is not None
        f = float(_as1(f_des_n)[0])
        d = float(_as1(x_m)[0]) - self.magnet_x_m
        singular = abs(d) < R_MIN_M
        r = max(abs(d), R_MIN_M)
        sign = 1.0 if d >= 0 else -1.0
        r4 = r * r * r * r
        a = _prefactor(self.chi_eff, self.volume_m3, self.moment_a_m2)
        b_pm = MU0 * self.moment_a_m2 / (4 * math.pi * r * r * r)
        target = sign * f * r4 / a  # = B rho(|B|)
        # B rho(|B|) is increasing but bounded (the fluid saturates): beyond what the current
        # limit reaches, Newton's slope vanishes (issue 24: a division by zero). The reachable
        # field is [-k I_max - b_pm, k I_max - b_pm]; a target outside it is the limit.
        k_i = self.k_t_per_a * self.max_current_a
        b_lo, b_hi = -k_i - b_pm, k_i - b_pm
        if not math.isfinite(target):
            i, singular = 0.0, True
        elif target >= b_hi * law.ratio(abs(b_hi))[0]:
            i = math.inf
        elif target <= b_lo * law.ratio(abs(b_lo))[0]:
            i = -math.inf
        else:
            b = target
            lo, hi = b_lo, b_hi  # the root's bracket, narrowed as the iterates fall inside
            for _ in range(100):
                rho, drho = law.ratio(abs(b))
                e = target - b * rho
                if not abs(e) > max(1e-13 * abs(target), 1e-30):
                    break
                if lo <= b <= hi:
                    lo, hi = (b, hi) if e > 0 else (lo, b)
                slope = rho + abs(b) * drho
                nb = b + e / slope if slope > 0.0 else math.nan
                # a flat or wild step: bisect the bracket instead
                b = nb if lo <= nb <= hi else 0.5 * (lo + hi)
            else:
                return None
            i = (b + b_pm) / self.k_t_per_a
            if not math.isfinite(i):
                i, singular = 0.0, True
        clipped = min(max(i, -self.max_current_a), self.max_current_a)
        if clipped != i or singular:
            b = self.k_t_per_a * clipped - b_pm
            rho = law.ratio(abs(b))[0]
        cmd = ActuatorCommand(clipped, ())
        sat = bool(singular or clipped != i)
        reason = "singular" if singular else ("current_limit" if clipped != i else "")
        return ActuationResult(cmd, sat, np.array([sign * a * b * rho / r4]), reason)



def _setup1_command(f, x, xm, a, mom, k, imax, cur, sat, reason):
    """Setup 1's on-axis inverse (Eq 8 with Eq 13) for every entry (the one definition; see
    :mod:`sandbox.jit`): ``B_H = s F r^4 / a + mu0 |m| / (4 pi r^3)``, ``I = B_H / k``
    clipped to +-imax; reason 1 singular, 2 current limit."""
    for i in range(x.shape[0]):
        rs = x[i] - xm[i]
        d = abs(rs)
        r = R_MIN_M if R_MIN_M > d else d
        sign = 1.0 if rs >= 0 else -1.0
        singular = d < R_MIN_M
        b_h = sign * f[i] * math.pow(r, 4.0) / a[i] + MU0 * mom[i] / (
            4 * math.pi * math.pow(r, 3.0))
        c = b_h / k[i]
        if not math.isfinite(c):
            c, singular = 0.0, True
        lim = imax[i]
        cl = -lim if -lim > c else c
        cl = lim if lim < cl else cl
        cur[i] = cl
        sat[i] = singular or cl != c
        reason[i] = 1 if singular else (2 if cl != c else 0)


def _setup1_force(cur, x, xm, a, mom, k, out):
    """Eq 8's force for every entry: ``F = s a (k I - mu0 |m| / (4 pi r^3)) / r^4``."""
    for i in range(x.shape[0]):
        rs = x[i] - xm[i]
        d = abs(rs)
        r = R_MIN_M if R_MIN_M > d else d
        sign = 1.0 if rs >= 0 else -1.0
        b = k[i] * cur[i] - MU0 * mom[i] / (4 * math.pi * math.pow(r, 3.0))
        out[i] = sign * a[i] * b / math.pow(r, 4.0)


_SETUP1_COMMAND = Kernel(_setup1_command)
_SETUP1_FORCE = Kernel(_setup1_force)

@dataclass
class Setup2Map:
    """Setup 2 (Eq 10): magnet angle from the desired force at a fixed coil current.

    ``cos theta = F 4 pi r^4 / (3 chi_eff V |m| B_H)`` in the paper's approximation ``B = B_H``;
    the angle is clipped to ``[angle_min_deg, angle_max_deg]``.
    """

    chi_eff: float
    volume_m3: float
    moment_a_m2: float
    magnet_x_m: float
    b_h_t: float
    current_a: float
    angle_min_deg: float = 0.0
    angle_max_deg: float = 180.0
    model: str = "paper"
    vector_force: Callable | None = field(default=None, repr=False, compare=False)
    law: LangevinLaw | None = field(default=None, repr=False, compare=False)
    axis_exact: bool = field(default=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_model(self.model)

    def force(self, command: ActuatorCommand, x_m) -> np.ndarray:
        """Force along x (N) predicted by this map's model (Eq 10, on-axis or vector)."""
        if self.model == "vector" and self.vector_force is not None:
            return self.vector_force(command, x_m)
        if self.model != "paper":
            return axis_force(
                x_m,
                [self.magnet_x_m],
                [self.moment_a_m2],
                command.magnet_angles_deg[:1],
                self.b_h_t,
                self.chi_eff,
                self.volume_m3,
            )
        x = _as1(x_m)
        n = x.shape[0]
        xm, a, bh, _, _ = self._per(n)
        out = np.empty(n)
        ang = np.full((n, 1), float(command.magnet_angles_deg[0]))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            _SETUP2_FORCE(n, ang, x, xm, a, bh, out)
        return out

    def force_bounds(self, x_m) -> tuple[np.ndarray, np.ndarray]:
        """Least and greatest force (N, shape (n,)) the angle range allows at ``x_m``."""
        a = self.force(ActuatorCommand(self.current_a, (self.angle_min_deg,)), x_m)
        b = self.force(ActuatorCommand(self.current_a, (self.angle_max_deg,)), x_m)
        return np.minimum(a, b), np.maximum(a, b)

    def command(self, f_des_n, x_m) -> ActuationResult:
        """Magnet angle (deg) for the desired force on the first marble."""
        return _by_model(self, f_des_n, x_m, 1, paper=self._command_paper)

    def _command_axis(self, f_des_n, x_m) -> ActuationResult:
        """On the axis the force is linear in cos(theta): ``F = F(90 deg) + cos * slope``."""
        f = float(_as1(f_des_n)[0])
        x = _as1(x_m)[:1]
        rs = float(x[0] - self.magnet_x_m)
        at = axis_force_at(
            float(x[0]),
            ((self.magnet_x_m, self.moment_a_m2),),
            self.b_h_t,
            self.chi_eff,
            self.volume_m3,
        )
        f90 = at(((0.0, 1.0),))
        slope = at(((1.0, 0.0),)) - f90
        singular = abs(rs) < R_MIN_M or slope == 0.0
        c = (f - f90) / slope if slope else 0.0
        c_lo = math.cos(math.radians(self.angle_max_deg))
        c_hi = math.cos(math.radians(self.angle_min_deg))
        cc = min(max(c, c_lo), c_hi) if math.isfinite(c) else 0.0
        cmd = ActuatorCommand(self.current_a, (math.degrees(math.acos(cc)),))
        sat = singular or cc != c
        reason = "singular" if singular else ("angle_limit" if cc != c else "")
        force = np.array([at(((cc, math.sqrt(max(1.0 - cc * cc, 0.0))),))])
        return ActuationResult(cmd, sat, force, reason)

    def _command_langevin(self, f_des_n, x_m) -> ActuationResult | None:
        """:meth:`_command_axis` with the Langevin law (:class:`LangevinLaw`): on the axis
        ``F = rho(|B|) (F(90 deg) + c slope)`` with ``|B|^2 = B_H^2 - 2 B_H b_m c + b_m^2``,
        ``b_m = mu0 |m| / (4 pi r^3)``; projected Newton in ``c`` from the linear solution."""
        law = self.law
        assert law is not None
        f = float(_as1(f_des_n)[0])
        xf = float(_as1(x_m)[0])
        rs = xf - self.magnet_x_m
        at = axis_force_at(
            xf, ((self.magnet_x_m, self.moment_a_m2),), self.b_h_t, self.chi_eff, self.volume_m3
        )
        f90 = at(((0.0, 1.0),))
        slope = at(((1.0, 0.0),)) - f90
        singular = abs(rs) < R_MIN_M or slope == 0.0
        r = max(abs(rs), R_MIN_M)
        bm = MU0 * self.moment_a_m2 / (4 * math.pi * r * r * r)
        bh = self.b_h_t
        c_lo = math.cos(math.radians(self.angle_max_deg))
        c_hi = math.cos(math.radians(self.angle_min_deg))
        c = (f - f90) / slope if slope else 0.0
        if not math.isfinite(c):
            c = 0.0
        sol = _newton1(
            law, f, c, c_lo, c_hi, lambda v: (f90 + v * slope, slope),
            lambda v: (bh * bh - 2.0 * bh * bm * v + bm * bm, -2.0 * bh * bm),
        )  # fmt: skip
        if sol is None:
            return None
        (cc, clipped), force = sol
        cmd = ActuatorCommand(self.current_a, (math.degrees(math.acos(cc)),))
        sat = singular or clipped
        reason = "singular" if singular else ("angle_limit" if clipped else "")
        return ActuationResult(cmd, sat, np.array([force]), reason)

    def _per(self, n: int) -> tuple[np.ndarray, ...]:
        """The kernels' parameters as (n,) arrays: magnet x, prefactor, B_H, the cosine range."""
        return _per_cached(self, n, (
            self.magnet_x_m, _prefactor(self.chi_eff, self.volume_m3, self.moment_a_m2),
            self.b_h_t, _cos_deg(self.angle_max_deg), _cos_deg(self.angle_min_deg)))

    @classmethod
    def stack(cls, maps: list[Setup2Map]) -> Setup2Map:
        """One map for an ensemble's members, every parameter an (N,) array (the paper's
        model only: :meth:`command_batch`)."""
        if not maps or any(m.model != "paper" for m in maps):
            raise ValueError("Setup2Map.stack: the maps must be the paper's (control.map paper)")
        return _stacked(cls, maps)

    def command_batch(self, f_des_n, x_m) -> tuple[Any, ...]:
        """Eq 10 inverted for N members: ``(current_a (N,), angles_deg (N, 1), saturated,
        force_n, reason)`` (reason codes of :data:`REASONS`)."""
        return _angle_batch(self, 1, _SETUP2_COMMAND, _SETUP2_FORCE, f_des_n, x_m)

    def _command_paper(self, f_des_n, x_m) -> ActuationResult:
        return _paper_result(self, f_des_n, x_m)


def _cos_deg(deg) -> Any:
    """``cos(radians(deg))`` of a float or each entry of an array (libm's cos)."""
    if isinstance(deg, np.ndarray):
        return np.array([math.cos(math.radians(v)) for v in deg.tolist()])
    return math.cos(math.radians(deg))


def _per_cached(m: Any, n: int, vals: tuple[Any, ...]) -> tuple[np.ndarray, ...]:
    """``vals`` as (n,) arrays, cached on the map for the last n and values (floats by value,
    arrays by identity)."""
    c = m.__dict__.get("_per_cache")
    if c is not None and c[0] == n and all(
        a is b or (type(a) is float and a == b) for a, b in zip(c[1], vals, strict=True)
    ):
        return c[2]
    per = tuple(entries(v, n) for v in vals)
    m.__dict__["_per_cache"] = (n, vals, per)
    return per


def _stacked(cls: Any, maps: list[Any], **kw: Any) -> Any:
    """One map of class ``cls`` for an ensemble's members: each of its parameters (the
    dataclass fields before ``model``) an (N,) array in member order."""
    names = []
    for f in dataclasses.fields(cls):
        if f.name == "model":
            break
        names.append(f.name)
    per: list[Any] = [np.array([float(getattr(m, k)) for m in maps]) for k in names]
    return cls(*per, **kw)


def _angle_batch(m: Any, n_ang: int, command: Kernel, force: Kernel, f_des_n,
                 x_m) -> tuple[Any, ...]:
    """A turned-magnet map's ``command_batch`` (Setups 2 and 3): its command kernel on
    ``m._per(n)``, then its force kernel on the angles (the first three parameters)."""
    x = _as1(x_m)
    n = x.shape[0]
    per = m._per(n)
    ang, out = np.empty((n, n_ang)), np.empty(n)
    sat, reason = np.empty(n, bool), np.empty(n, np.int8)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        command(n, entries(_as1(f_des_n), n), x, *per, ang, sat, reason)
        force(n, ang, x, *per[:3], out)
    return entries(m.current_a, n), ang, sat, out, reason


def _paper_result(m: Any, f_des_n, x_m) -> ActuationResult:
    """``command_batch`` of one run (the first marble) as an :class:`ActuationResult`."""
    cur, ang, sat, force, reason = m.command_batch(_as1(f_des_n)[:1], _as1(x_m)[:1])
    cmd = ActuatorCommand(float(cur[0]), tuple(float(v) for v in ang[0]))
    return ActuationResult(cmd, bool(sat[0]), force, REASONS[int(reason[0])])


# degrees <-> radians as math.degrees / math.radians compute them (x * (180 / pi)), written
# out so that numba's compilation does the same single multiplication
_TO_DEG = 180.0 / math.pi
_TO_RAD = math.pi / 180.0


def _setup2_command(f, x, xm, a, bh, c_lo, c_hi, ang, sat, reason):
    """Setup 2's paper inverse (Eq 10) for every entry (the one definition; see
    :mod:`sandbox.jit`): ``cos t = s F r^4 / (a B_H)`` clipped to the angle range."""
    for i in range(x.shape[0]):
        rs = x[i] - xm[i]
        d = abs(rs)
        singular = d < R_MIN_M or bh[i] == 0.0
        r = R_MIN_M if R_MIN_M > d else d
        c = (1.0 if rs >= 0 else -1.0) * f[i] * math.pow(r, 4.0) / (a[i] * bh[i]) \
            if bh[i] != 0.0 else 0.0
        if math.isfinite(c):
            cc = c_lo[i] if c_lo[i] > c else c
            cc = c_hi[i] if c_hi[i] < cc else cc
        else:
            cc = 0.0
        ang[i, 0] = math.acos(cc) * _TO_DEG
        sat[i] = singular or cc != c
        reason[i] = 1 if singular else (3 if cc != c else 0)


def _setup2_force(ang, x, xm, a, bh, out):
    """Eq 10's force for every entry: ``F = s a B_H cos t / r^4`` (``ang``: (N, 1) deg)."""
    for i in range(x.shape[0]):
        rs = x[i] - xm[i]
        d = abs(rs)
        r = R_MIN_M if R_MIN_M > d else d
        ct = math.cos(ang[i, 0] * _TO_RAD)
        out[i] = (1.0 if rs >= 0 else -1.0) * a[i] * bh[i] * ct / math.pow(r, 4.0)


_SETUP2_COMMAND = Kernel(_setup2_command)
_SETUP2_FORCE = Kernel(_setup2_force)


def _turned(at, held: tuple[float, float], free: int):
    """The on-axis force ``at`` as a function of the turned magnet's cosine, the other held
    at ``held`` (cos, sin); ``free`` is the turned magnet's index."""

    def g(c: float) -> float:
        c = min(max(c, -1.0), 1.0)
        cs = [held, held]
        cs[free] = (c, math.sqrt(max(1.0 - c * c, 0.0)))
        return at(cs)

    return g


@dataclass
class Setup3Map:
    """Setup 3 (Eq 11, 12): two magnets, one held at 0 deg, the other turned.

    ``F = A (cos t1 / r1^4 - cos t2 / r2^4)``, ``A = 3 chi_eff V |m| B_H / (4 pi)``, with
    ``r1 = x - x1`` (magnet 1, left) and ``r2 = x2 - x`` (magnet 2, right). With both at 0 deg
    the force is ``F0 = A (1/r1^4 - 1/r2^4)``; for ``F >= F0`` magnet 1 stays at 0 deg and
    ``cos t2 = (1/r1^4 - F/A) r2^4``, else magnet 2 stays at 0 deg and
    ``cos t1 = (F/A + 1/r2^4) r1^4`` (for a marble at the centre, F0 = 0 and this is the
    paper's choice by the sign of F). Angles clipped to ``[angle_min_deg, angle_max_deg]``
    (default 0..90: repulsion only, the paper's design).
    """

    chi_eff: float
    volume_m3: float
    moment_a_m2: float  # each magnet
    magnet1_x_m: float
    magnet2_x_m: float
    b_h_t: float
    current_a: float
    angle_min_deg: float = 0.0
    angle_max_deg: float = 90.0
    model: str = "paper"
    vector_force: Callable | None = field(default=None, repr=False, compare=False)
    law: LangevinLaw | None = field(default=None, repr=False, compare=False)
    axis_exact: bool = field(default=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_model(self.model)

    @property
    def a(self) -> float:
        """``A`` of Eq 11 in N m^4."""
        return _prefactor(self.chi_eff, self.volume_m3, self.moment_a_m2) * self.b_h_t

    def force(self, command: ActuatorCommand, x_m) -> np.ndarray:
        """Force along x (N) predicted by Eq 11."""
        if self.model == "vector" and self.vector_force is not None:
            return self.vector_force(command, x_m)
        if self.model != "paper":
            return self._axis(command.magnet_angles_deg[:2], x_m)
        x = _as1(x_m)
        n = x.shape[0]
        out = np.empty(n)
        ang = np.empty((n, 2))
        ang[:] = [float(t) for t in command.magnet_angles_deg[:2]]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            _SETUP3_FORCE(n, ang, x, *self._per(n)[:3], out)
        return out

    def _axis(self, angles_deg, x_m) -> np.ndarray:
        return axis_force(
            x_m,
            [self.magnet1_x_m, self.magnet2_x_m],
            [self.moment_a_m2] * 2,
            angles_deg,
            self.b_h_t,
            self.chi_eff,
            self.volume_m3,
        )

    def force_bounds(self, x_m) -> tuple[np.ndarray, np.ndarray]:
        """Least and greatest force (N, shape (n,)) over the corners of the angle box."""
        lo, hi = self.angle_min_deg, self.angle_max_deg
        fs = np.array(
            [
                self.force(ActuatorCommand(self.current_a, a), x_m)
                for a in ((lo, hi), (hi, lo), (lo, lo), (hi, hi))
            ]
        )
        return fs.min(axis=0), fs.max(axis=0)

    def _axis_problem(self, f_des_n, x_m):
        """What both on-axis inverses start from: the desired force (N), the position (m),
        its distances to the two magnets (m), the angle box and its cosines, the held
        magnet's (cos, sin) and the full on-axis force of a pair of (cos, sin)."""
        f = float(_as1(f_des_n)[0])
        xf = float(_as1(x_m)[0])
        d1, d2 = xf - self.magnet1_x_m, self.magnet2_x_m - xf
        lo, hi = self.angle_min_deg, self.angle_max_deg
        c_lo, c_hi = math.cos(math.radians(hi)), math.cos(math.radians(lo))
        mom = self.moment_a_m2
        at = axis_force_at(
            xf,
            ((self.magnet1_x_m, mom), (self.magnet2_x_m, mom)),
            self.b_h_t,
            self.chi_eff,
            self.volume_m3,
        )
        return f, d1, d2, lo, hi, c_lo, c_hi, _cs(lo), at

    def _command_axis(self, f_des_n, x_m) -> ActuationResult:
        """Eq 12's choice (hold the magnet that pushes the desired way at angle_min), then
        solve the full on-axis model for the other magnet's cosine."""
        f, d1, d2, lo, hi, c_lo, c_hi, held, at = self._axis_problem(f_des_n, x_m)
        singular = d1 < R_MIN_M or d2 < R_MIN_M
        f0 = at((held, held))
        free = 1 if f >= f0 else 0  # index of the magnet that turns

        g = _turned(at, held, free)

        fa, fb = g(c_lo), g(c_hi)
        c = c_lo + (f - fa) * (c_hi - c_lo) / (fb - fa) if fb != fa else c_hi
        if lo != 0.0 and math.isfinite(c):  # not exactly linear then: two secant steps
            for _ in range(2):
                cc = min(max(c, c_lo), c_hi)
                gc = g(cc)
                c2 = cc + 1e-3 * (c_hi - c_lo)
                dg = (g(c2) - gc) / (c2 - cc)
                if dg == 0:
                    break
                c = cc + (f - gc) / dg
        if not math.isfinite(c):
            c, singular = c_hi, True
        cc = min(max(c, c_lo), c_hi)
        clipped = cc != c
        ang = [lo, lo]
        ang[free] = math.degrees(math.acos(cc))
        cmd = ActuatorCommand(self.current_a, (ang[0], ang[1]))
        reason = "singular" if singular else ("angle_limit" if clipped else "")
        return ActuationResult(cmd, singular or clipped, np.array([g(cc)]), reason)

    def _command_langevin(self, f_des_n, x_m) -> ActuationResult | None:
        """:meth:`_command_axis` with the Langevin law (:class:`LangevinLaw`): the same choice
        of the held magnet (on the Langevin force), then projected Newton for the turned
        magnet's cosine on ``rho(|B|) F_axis``, from the linear solution."""
        law = self.law
        assert law is not None
        f, d1, d2, lo, hi, c_lo, c_hi, held, at = self._axis_problem(f_des_n, x_m)
        singular = d1 < R_MIN_M or d2 < R_MIN_M
        mom = self.moment_a_m2
        k = MU0 / (4 * math.pi)
        r1, r2 = max(abs(d1), R_MIN_M), max(abs(d2), R_MIN_M)
        bms = (k * mom / (r1 * r1 * r1), k * mom / (r2 * r2 * r2))
        bh = self.b_h_t

        def b2_of(free: int, c: float) -> tuple[float, float]:
            s = math.sqrt(max(1.0 - c * c, 0.0))
            bf, bo = bms[free], bms[1 - free]
            by = bo * held[1] + bf * s
            bz = bh - bo * held[0] - bf * c
            return by * by + bz * bz, -2.0 * bf * (by * c / max(s, 1e-6) + bz)

        q0 = b2_of(1, held[0])[0]
        f0 = law.ratio(math.sqrt(q0))[0] * at((held, held))
        free = 1 if f >= f0 else 0  # index of the magnet that turns

        g = _turned(at, held, free)

        fa, fb = g(c_lo), g(c_hi)
        chord = (fb - fa) / (c_hi - c_lo) if c_hi != c_lo else 0.0
        c = c_lo + (f - fa) / chord if chord else c_hi
        if not math.isfinite(c):
            c, singular = c_hi, True

        def flin(c: float) -> tuple[float, float]:
            if lo == 0.0:  # linear in the turned magnet's cosine
                return g(c), chord
            h = 1e-6
            return g(c), (g(c + h) - g(c - h)) / (2 * h)

        sol = _newton1(law, f, c, c_lo, c_hi, flin, lambda v: b2_of(free, v))
        if sol is None:
            return None
        (cc, clipped), force = sol
        ang = [lo, lo]
        ang[free] = math.degrees(math.acos(cc))
        cmd = ActuatorCommand(self.current_a, (ang[0], ang[1]))
        reason = "singular" if singular else ("angle_limit" if clipped else "")
        return ActuationResult(cmd, singular or clipped, np.array([force]), reason)

    def command(self, f_des_n, x_m) -> ActuationResult:
        """Angles (deg) of both magnets for the desired force on the first marble."""
        return _by_model(self, f_des_n, x_m, 1, paper=self._command_paper)

    def _per(self, n: int) -> tuple[np.ndarray, ...]:
        """The kernels' parameters as (n,) arrays: the magnets' x, ``A``, the cosine range."""
        return _per_cached(self, n, (
            self.magnet1_x_m, self.magnet2_x_m, self.a, _cos_deg(self.angle_max_deg),
            _cos_deg(self.angle_min_deg)))

    @classmethod
    def stack(cls, maps: list[Setup3Map]) -> Setup3Map:
        """One map for an ensemble's members, every parameter an (N,) array (the paper's
        model only: :meth:`command_batch`)."""
        if not maps or any(m.model != "paper" for m in maps):
            raise ValueError("Setup3Map.stack: the maps must be the paper's (control.map paper)")
        return _stacked(cls, maps)

    def command_batch(self, f_des_n, x_m) -> tuple[Any, ...]:
        """Eq 11-12 inverted for N members: ``(current_a (N,), angles_deg (N, 2), saturated,
        force_n, reason)`` (reason codes of :data:`REASONS`)."""
        return _angle_batch(self, 2, _SETUP3_COMMAND, _SETUP3_FORCE, f_des_n, x_m)

    def _command_paper(self, f_des_n, x_m) -> ActuationResult:
        return _paper_result(self, f_des_n, x_m)


def _setup3_command(f, x, x1, x2, a, c_lo, c_hi, ang, sat, reason):
    """Setup 3's paper inverse (Eq 11, 12) for every entry (the one definition; see
    :mod:`sandbox.jit`): one magnet held at the range's largest cosine, the other's cosine
    solved and clipped."""
    for i in range(x.shape[0]):
        d1, d2 = x[i] - x1[i], x2[i] - x[i]
        singular = d1 < R_MIN_M or d2 < R_MIN_M
        r1 = R_MIN_M if R_MIN_M > d1 else d1
        r2 = R_MIN_M if R_MIN_M > d2 else d2
        ai, lo, hi = a[i], c_lo[i], c_hi[i]
        if ai == 0.0:
            c1 = c2 = c_req = hi
            singular = True
        elif f[i] / ai >= 1 / math.pow(r1, 4.0) - 1 / math.pow(r2, 4.0):
            c1 = hi
            c_req = (c1 / math.pow(r1, 4.0) - f[i] / ai) * math.pow(r2, 4.0)
            c2 = lo if lo > c_req else c_req
            c2 = hi if hi < c2 else c2
        else:
            c2 = hi
            c_req = (f[i] / ai + c2 / math.pow(r2, 4.0)) * math.pow(r1, 4.0)
            c1 = lo if lo > c_req else c_req
            c1 = hi if hi < c1 else c1
        if not math.isfinite(c_req):
            c1 = c2 = hi
        clipped = not (lo <= c_req <= hi)
        ang[i, 0] = math.acos(c1) * _TO_DEG
        ang[i, 1] = math.acos(c2) * _TO_DEG
        sat[i] = singular or clipped
        reason[i] = 1 if singular else (3 if clipped else 0)


def _setup3_force(ang, x, x1, x2, a, out):
    """Eq 11's force for every entry: ``F = A (cos t1 / r1^4 - cos t2 / r2^4)``."""
    for i in range(x.shape[0]):
        d1, d2 = x[i] - x1[i], x2[i] - x[i]
        r1 = R_MIN_M if R_MIN_M > d1 else d1
        r2 = R_MIN_M if R_MIN_M > d2 else d2
        c1 = math.cos(ang[i, 0] * _TO_RAD)
        c2 = math.cos(ang[i, 1] * _TO_RAD)
        out[i] = a[i] * (c1 / math.pow(r1, 4.0) - c2 / math.pow(r2, 4.0))


_SETUP3_COMMAND = Kernel(_setup3_command)
_SETUP3_FORCE = Kernel(_setup3_force)


@dataclass
class TwoMarbleMap:
    """Two marbles, two magnets (Eq 16-18): ``F = R C``, ``C = R^-1 F_des``, ``C = cos theta``.

    ``R[i, j] = A s_j / r_ij^4`` with ``s = (+1, -1)`` (magnet 1 left pushes +x, magnet 2 right
    pushes -x). ``C`` is clipped to ``[cos angle_max, cos angle_min]`` (default [-1, 1], both
    attraction and repulsion); when R is near singular (both marbles at the same x) the
    least-squares solution is used and the result is flagged.
    """

    chi_eff: float
    volume_m3: float
    moment_a_m2: float
    magnet1_x_m: float
    magnet2_x_m: float
    b_h_t: float
    current_a: float
    angle_min_deg: float = 0.0
    angle_max_deg: float = 180.0
    max_condition: float = 1e6
    model: str = "paper"
    vector_force: Callable | None = field(default=None, repr=False, compare=False)
    law: LangevinLaw | None = field(default=None, repr=False, compare=False)
    axis_exact: bool = field(default=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_model(self.model)

    def _axis(self, cosines, x_m) -> np.ndarray:
        c1, c2 = (min(max(float(c), -1.0), 1.0) for c in cosines[:2])
        mags = (
            (self.magnet1_x_m, self.moment_a_m2, c1, math.sqrt(1.0 - c1 * c1)),
            (self.magnet2_x_m, self.moment_a_m2, c2, math.sqrt(1.0 - c2 * c2)),
        )
        return np.array(
            [
                axis_force_1(float(x), mags, self.b_h_t, self.chi_eff, self.volume_m3)
                for x in _as1(x_m)[:2]
            ]
        )

    def _axis_terms(self, x: np.ndarray):
        """On the axis ``F = R C + f_self + w cos(t1 - t2)`` (Eq 16 plus the magnets' fields).

        ``R`` (Eq 17, lists) and ``f_self`` (each magnet's own field, always attracting) and
        ``w`` (the other magnet's field) depend only on the positions; ``cos(t1 - t2) = c1 c2
        + s1 s2`` with ``s = sqrt(1 - c^2)`` (angles in [0, 180] deg).
        """
        k = MU0 / (4 * math.pi)
        mom = self.moment_a_m2
        pre = 3.0 * self.chi_eff * self.volume_m3 * mom / (4 * math.pi)
        rr, fs, ws = [], [], []
        for xi in x.tolist():
            d1, d2 = xi - self.magnet1_x_m, xi - self.magnet2_x_m
            r1, r2 = max(abs(d1), R_MIN_M), max(abs(d2), R_MIN_M)
            p1 = pre * (1.0 if d1 >= 0 else -1.0) / r1**4
            p2 = pre * (1.0 if d2 >= 0 else -1.0) / r2**4
            rr.append((self.b_h_t * p1, self.b_h_t * p2))
            fs.append(-k * mom * (p1 / r1**3 + p2 / r2**3))
            ws.append(-k * mom * (p1 / r2**3 + p2 / r1**3))
        return rr, fs, ws

    @staticmethod
    def _gamma(c1: float, c2: float, floor: float = 1e-9) -> tuple[float, float, float]:
        """``cos(t1 - t2)`` and its derivatives in c1, c2 (sines floored at ``floor`` in the
        derivatives: they are singular at 0 and 180 deg)."""
        s1 = math.sqrt(max(1.0 - c1 * c1, 0.0))
        s2 = math.sqrt(max(1.0 - c2 * c2, 0.0))
        f1, f2 = max(s1, floor), max(s2, floor)
        return c1 * c2 + s1 * s2, c2 - s2 * c1 / f1, c1 - s1 * c2 / f2

    def force_matrix(self, x_m, cosines=None) -> tuple[np.ndarray, np.ndarray]:
        """``F ~ f0 + R C`` at ``x_m``: the offset (2,) in N and R (2, 2) in N per cosine.

        The paper's model is linear (``f0 = 0``, Eq 17); the on-axis model is linearised at
        ``cosines`` (default: both magnets at 90 deg).
        """
        if self.model == "paper":
            return np.zeros(2), self.matrix(x_m)
        c1, c2 = (0.0, 0.0) if cosines is None else (float(cosines[0]), float(cosines[1]))
        rr, fs, ws = self._axis_terms(_as1(x_m)[:2])
        # a plan over many ticks wants the slope over a range, not the tangent at the
        # singular ends: sines floored at 0.2 in the derivatives
        g, g1, g2 = self._gamma(c1, c2, 0.2)
        jac = np.array([[r[0] + w * g1, r[1] + w * g2] for r, w in zip(rr, ws, strict=True)])
        f_at = np.array(
            [r[0] * c1 + r[1] * c2 + f + w * g for r, f, w in zip(rr, fs, ws, strict=True)]
        )
        off = [
            fa - (j0 * c1 + j1 * c2)
            for fa, (j0, j1) in zip(f_at.tolist(), jac.tolist(), strict=True)
        ]
        return np.array(off), jac

    def _rows(self, x) -> list[tuple[float, float]]:
        """The rows of R (Eq 17) on floats: ``A / r1^4`` and ``-A / r2^4`` per marble, with
        the distances to the magnets floored at ``R_MIN_M``."""
        a = _prefactor(self.chi_eff, self.volume_m3, self.moment_a_m2) * self.b_h_t
        rows = []
        for xi in _as1(x).tolist():
            r1 = max(xi - self.magnet1_x_m, R_MIN_M)
            r2 = max(self.magnet2_x_m - xi, R_MIN_M)
            q1, q2 = r1 * r1, r2 * r2
            rows.append(((1.0 / (q1 * q1)) * a, (-1.0 / (q2 * q2)) * a))
        return rows

    def matrix(self, x_m) -> np.ndarray:
        """The 2x2 matrix R of Eq 17 (N per unit cosine) at marble positions ``x_m`` (2,)."""
        return np.array(self._rows(_as1(x_m)[:2]), dtype=float).reshape(-1, 2)

    def force(self, command: ActuatorCommand, x_m) -> np.ndarray:
        """Forces (2,) in N predicted by this map's model (Eq 16, on-axis or vector)."""
        c = [math.cos(math.radians(float(t))) for t in command.magnet_angles_deg[:2]]
        if self.model == "vector" and self.vector_force is not None:
            return self.vector_force(command, _as1(x_m)[:2])
        if self.model != "paper":
            return self._axis(c, x_m)
        return np.array([r0 * c[0] + r1 * c[1] for r0, r1 in self._rows(_as1(x_m)[:2])])

    def command(self, f_des_n, x_m) -> ActuationResult:
        """Angles of both magnets for the desired forces on both marbles."""
        return _by_model(self, f_des_n, x_m, 2, paper=self._command_paper)

    def _axis_start(self, f1: float, f2: float, x: np.ndarray, rr, fs, ws):
        """Eq 18 with the magnets' own attraction moved to the right-hand side, and the other
        magnet's field with ``cos(t1 - t2) = 1`` (the angles are close): the clipped cosines,
        or None for near-singular geometry or a marble at a magnet (the paper's way then)."""
        (ra, rb), (rc, rd) = rr
        c_lo = math.cos(math.radians(self.angle_max_deg))
        c_hi = math.cos(math.radians(self.angle_min_deg))
        det0 = ra * rd - rb * rc
        frob2 = ra * ra + rb * rb + rc * rc + rd * rd
        near = any(
            v - self.magnet1_x_m < R_MIN_M or self.magnet2_x_m - v < R_MIN_M for v in x.tolist()
        )
        if near or not (abs(det0) > 0 and frob2 < 0.5 * self.max_condition * abs(det0)):
            return None
        b1, b2 = f1 - fs[0] - ws[0], f2 - fs[1] - ws[1]
        c1 = min(max((rd * b1 - rb * b2) / det0, c_lo), c_hi)
        c2 = min(max((ra * b2 - rc * b1) / det0, c_lo), c_hi)
        return c1, c2

    def _axis_newton(self, f1: float, f2: float, rr, fs, ws, c1: float, c2: float):
        """Projected Newton on the on-axis model (linear law) in the cosines from ``c1, c2``:
        ``(c1, c2, clipped)``."""
        (ra, rb), (rc, rd) = rr
        c_lo = math.cos(math.radians(self.angle_max_deg))
        c_hi = math.cos(math.radians(self.angle_min_deg))
        want1, want2 = c1, c2
        for _ in range(12):
            g, g1, g2 = self._gamma(c1, c2)
            e1 = f1 - (ra * c1 + rb * c2 + fs[0] + ws[0] * g)
            e2 = f2 - (rc * c1 + rd * c2 + fs[1] + ws[1] * g)
            j11, j12 = ra + ws[0] * g1, rb + ws[0] * g2
            j21, j22 = rc + ws[1] * g1, rd + ws[1] * g2
            det = j11 * j22 - j12 * j21
            if det == 0.0 or not math.isfinite(det):
                break
            d1 = (j22 * e1 - j12 * e2) / det
            d2 = (j11 * e2 - j21 * e1) / det
            want1, want2 = c1 + d1, c2 + d2
            n1, n2 = min(max(want1, c_lo), c_hi), min(max(want2, c_lo), c_hi)
            done = abs(n1 - c1) < 1e-12 and abs(n2 - c2) < 1e-12
            c1, c2 = n1, n2
            if done:
                break
        return c1, c2, abs(want1 - c1) > 1e-9 or abs(want2 - c2) > 1e-9

    def _command_axis(self, f_des_n, x_m, start: ActuationResult | None = None):
        """Projected Newton on the on-axis model in the cosines, from the paper's solution."""
        f = _as1(f_des_n)[:2]
        x = _as1(x_m)[:2]
        rr, fs, ws = self._axis_terms(x)
        (ra, rb), (rc, rd) = rr
        f1, f2 = float(f[0]), float(f[1])
        if start is None:
            cs = self._axis_start(f1, f2, x, rr, fs, ws)
            if cs is None:
                return self._command_paper(f, x)
            c1, c2 = cs
        else:
            if start.reason == "singular":
                return start
            c1, c2 = (math.cos(math.radians(t)) for t in start.command.magnet_angles_deg[:2])
        c1, c2, clipped = self._axis_newton(f1, f2, rr, fs, ws, c1, c2)
        theta = (math.degrees(math.acos(c1)), math.degrees(math.acos(c2)))
        cmd = ActuatorCommand(self.current_a, theta)
        g = self._gamma(c1, c2)[0]
        force = np.array(
            [ra * c1 + rb * c2 + fs[0] + ws[0] * g, rc * c1 + rd * c2 + fs[1] + ws[1] * g]
        )
        return ActuationResult(cmd, clipped, force, "angle_limit" if clipped else "")

    def _command_langevin(self, f_des_n, x_m) -> ActuationResult | None:
        """:meth:`_command_axis` with the Langevin law (:class:`LangevinLaw`): Newton on
        ``F_i = rho(|B_i|) F_axis,i`` in both cosines, from the linear solution; None where
        that has no interior answer (a cosine at its limit, singular geometry, no
        convergence): with two cosines the clipped answer depends on the path, so the vector
        map then keeps the reference's (:func:`_refine_vector_ref`)."""
        law = self.law
        assert law is not None
        f = _as1(f_des_n)[:2]
        x = _as1(x_m)[:2]
        if len(x) != 2 or len(f) != 2:
            return None
        f1, f2 = float(f[0]), float(f[1])
        rr, fs, ws = self._axis_terms(x)
        cs = self._axis_start(f1, f2, x, rr, fs, ws)
        if cs is None:
            return None
        c1, c2, clipped = self._axis_newton(f1, f2, rr, fs, ws, cs[0], cs[1])
        if clipped:
            return None
        c_lo = math.cos(math.radians(self.angle_max_deg))
        c_hi = math.cos(math.radians(self.angle_min_deg))
        k = MU0 / (4 * math.pi)
        mom, bh = self.moment_a_m2, self.b_h_t
        xa, xb = x.tolist()
        ra_, rb_ = (max(abs(v - self.magnet1_x_m), R_MIN_M) for v in (xa, xb))
        sa_, sb_ = (max(abs(v - self.magnet2_x_m), R_MIN_M) for v in (xa, xb))
        # mu0 |m| / (4 pi r^3) of magnet 1 and 2 at marbles a and b
        b1a, b1b = k * mom / (ra_ * ra_ * ra_), k * mom / (rb_ * rb_ * rb_)
        b2a, b2b = k * mom / (sa_ * sa_ * sa_), k * mom / (sb_ * sb_ * sb_)
        (p1a, p2a), (p1b, p2b) = rr
        fsa, fsb = fs
        wa, wb = ws
        ratio = law.ratio
        for _ in range(8):
            g, g1, g2 = self._gamma(c1, c2)
            s1 = math.sqrt(max(1.0 - c1 * c1, 0.0))
            s2 = math.sqrt(max(1.0 - c2 * c2, 0.0))
            fla = p1a * c1 + p2a * c2 + fsa + wa * g
            flb = p1b * c1 + p2b * c2 + fsb + wb * g
            bya, bza = b1a * s1 + b2a * s2, bh - b1a * c1 - b2a * c2
            byb, bzb = b1b * s1 + b2b * s2, bh - b1b * c1 - b2b * c2
            ba = math.sqrt(bya * bya + bza * bza)
            bb = math.sqrt(byb * byb + bzb * bzb)
            rho_a, d_a = ratio(ba)
            rho_b, d_b = ratio(bb)
            fa, fb = rho_a * fla, rho_b * flb
            e1, e2 = f1 - fa, f2 - fb
            tol = max(1e-12 * max(abs(f1), abs(f2), abs(fa), abs(fb)), 1e-24)
            if not (abs(e1) > tol or abs(e2) > tol):
                break
            # d rho / d c_j = rho' (B . dB/dc_j) / |B|, dB/dc_j = b_j (ds_j/dc_j, -1)
            q1, q2 = -c1 / max(s1, 1e-6), -c2 / max(s2, 1e-6)
            wa_ = fla * d_a / ba if ba > 0.0 else 0.0
            wb_ = flb * d_b / bb if bb > 0.0 else 0.0
            j11 = rho_a * (p1a + wa * g1) + wa_ * b1a * (bya * q1 - bza)
            j12 = rho_a * (p2a + wa * g2) + wa_ * b2a * (bya * q2 - bza)
            j21 = rho_b * (p1b + wb * g1) + wb_ * b1b * (byb * q1 - bzb)
            j22 = rho_b * (p2b + wb * g2) + wb_ * b2b * (byb * q2 - bzb)
            det = j11 * j22 - j12 * j21
            if det == 0.0 or not math.isfinite(det):
                return None
            c1 += (j22 * e1 - j12 * e2) / det
            c2 += (j11 * e2 - j21 * e1) / det
            if not (c_lo <= c1 <= c_hi and c_lo <= c2 <= c_hi):
                return None  # the answer is at a limit: the reference's
        else:
            return None
        cmd = ActuatorCommand(self.current_a, (math.degrees(math.acos(c1)),
                                               math.degrees(math.acos(c2))))  # fmt: skip
        return ActuationResult(cmd, False, np.array([fa, fb]), "")

    def _command_paper(self, f_des_n, x_m) -> ActuationResult:
        """Eq 18 for two marbles, ``C = R^-1 F_des``, on Python floats.

        The 2x2 system is solved in closed form (Cramer's rule; its conditioning from the
        closed-form singular values of R, :func:`_svd2`), not by LAPACK, whose kernels give
        different last bits on different CPUs. Where R is near singular (cond_2 R above
        ``max_condition``, both marbles at the same x) the truncated least-squares answer is
        used (what ``lstsq`` with ``rcond = 1 / max_condition`` gives) and the result is
        flagged ``singular``, as it is for a marble closer than ``R_MIN_M`` to a magnet.
        """
        f = _as1(f_des_n)[:2]
        x = _as1(x_m)[:2]
        f0, f1 = float(f[0]), float(f[1])
        (r00, r01), (r10, r11) = self._rows(x)
        singular = any(
            v - self.magnet1_x_m < R_MIN_M or self.magnet2_x_m - v < R_MIN_M for v in x.tolist()
        )
        c0 = c1 = 0.0
        if not all(math.isfinite(v) for v in (r00, r01, r10, r11)):
            singular = True
        else:
            s_max, s_min, v0, v1 = _svd2(r00, r01, r10, r11)
            if s_min * self.max_condition < s_max or s_max == 0.0:
                singular = True
                if s_max > 0.0:  # rank 1: c = v1 (u1 . f) / s1 with u1 = R v1 / s1
                    k = ((r00 * v0 + r01 * v1) * f0 + (r10 * v0 + r11 * v1) * f1) / (s_max * s_max)
                    c0, c1 = k * v0, k * v1
            else:
                det = r00 * r11 - r01 * r10
                c0, c1 = (r11 * f0 - r01 * f1) / det, (r00 * f1 - r10 * f0) / det
        # a non-finite request (or answer) commands 90 deg and is flagged, as clipped
        finite = math.isfinite(c0) and math.isfinite(c1)
        c0, c1 = (c0, c1) if finite else (c0 if math.isfinite(c0) else 0.0,
                                          c1 if math.isfinite(c1) else 0.0)  # fmt: skip
        c_lo = math.cos(math.radians(self.angle_max_deg))
        c_hi = math.cos(math.radians(self.angle_min_deg))
        cc0, cc1 = min(max(c0, c_lo), c_hi), min(max(c1, c_lo), c_hi)
        clipped = cc0 != c0 or cc1 != c1 or not finite
        theta = (math.degrees(math.acos(cc0)), math.degrees(math.acos(cc1)))
        cmd = ActuatorCommand(self.current_a, theta)
        k0, k1 = math.cos(math.radians(theta[0])), math.cos(math.radians(theta[1]))
        force = np.array([r00 * k0 + r01 * k1, r10 * k0 + r11 * k1])
        reason = "singular" if singular else ("angle_limit" if clipped else "")
        return ActuationResult(cmd, singular or clipped, force, reason)


def _svd2(a: float, b: float, c: float, d: float) -> tuple[float, float, float, float]:
    """Singular values of ``[[a, b], [c, d]]`` and the unit right singular vector of the
    larger, in closed form on floats (no LAPACK: the same bits on every CPU).

    ``s_max^2, s_min^2`` are the eigenvalues of ``M = R^T R``: with ``F = |R|_F^2`` and
    ``D = |det R|``, ``s_max^2 = (F + sqrt(F^2 - 4 D^2)) / 2`` and ``s_min = D / s_max``
    (cancellation-free).

    Returns
    -------
    tuple of float
        ``(s_max, s_min, v0, v1)``: the singular values (in R's units) and the unit vector.

    Examples
    --------
    >>> _svd2(3.0, 0.0, 0.0, 2.0)
    (3.0, 2.0, 1.0, 0.0)
    """
    m00, m01, m11 = a * a + c * c, a * b + c * d, b * b + d * d
    frob2 = m00 + m11
    det = abs(a * d - b * c)
    disc = math.sqrt(max((m00 - m11) * (m00 - m11) + 4.0 * m01 * m01, 0.0))
    s_max = math.sqrt(0.5 * (frob2 + disc))
    s_min = det / s_max if s_max > 0.0 else 0.0
    lam = s_max * s_max
    # (m01, lam - m00) and (lam - m11, m01) are both eigenvectors of lam: take the longer
    p0, p1 = m01, lam - m00
    q0, q1 = lam - m11, m01
    if p0 * p0 + p1 * p1 < q0 * q0 + q1 * q1:
        p0, p1 = q0, q1
    n = math.sqrt(p0 * p0 + p1 * p1)
    if n == 0.0:  # M is a multiple of the identity: every direction is singular
        return s_max, s_min, 1.0, 0.0
    return s_max, s_min, p0 / n, p1 / n


ActuationMap = Setup1Map | Setup2Map | Setup3Map | TwoMarbleMap


def build_actuation_map(
    params, setup: int | str, angle_range_deg: tuple[float, float] | None = None
):
    """The controller-side map for ``setup`` in 1, 2, 3 or ``"two-marbles"``.

    The map uses the *nominal* marble (``params.marble``) and layout, as a real controller
    would; ``angle_range_deg`` overrides the setup's default angle limits.
    """
    from sandbox.magnetics.model import magnet_layout

    mk, c = params.marble, params.coil
    chi, vol = mk.chi_eff, mk.volume_m3
    b_h = c.k_t_per_a * c.fixed_current_a
    model = params.control.map
    vf = None
    law = None
    exact = False
    if model == "vector" and setup in (1, 2, 3, "two-marbles"):
        from sandbox.magnetics.model import build_field_model

        fm = build_field_model(params, 3 if setup == "two-marbles" else int(setup))
        vf = _vector_force_fn(fm, vol)
        law = LangevinLaw.of(fm.material)
        exact = axis_is_exact(fm)
    if setup == 1:
        (mag,) = magnet_layout(params, 1)
        return Setup1Map(
            chi,
            vol,
            mag.moment_a_m2,
            float(mag.position_m[0]),
            c.k_t_per_a,
            c.max_current_a,
            model,
            vf,
            law,
            exact,
        )
    if setup == 2:
        (mag,) = magnet_layout(params, 2)
        lo, hi = angle_range_deg or (0.0, 180.0)
        return Setup2Map(
            chi,
            vol,
            mag.moment_a_m2,
            float(mag.position_m[0]),
            b_h,
            c.fixed_current_a,
            lo,
            hi,
            model,
            vf,
            law,
            exact,
        )
    two_magnets = {3: (Setup3Map, (0.0, 90.0)), "two-marbles": (TwoMarbleMap, (0.0, 180.0))}
    if setup in two_magnets:
        cls, default_range = two_magnets[setup]
        lo, hi = angle_range_deg or default_range
        m1, m2 = magnet_layout(params, 3)
        x1, x2 = float(m1.position_m[0]), float(m2.position_m[0])
        amap = cls(chi, vol, m1.moment_a_m2, x1, x2, b_h, c.fixed_current_a, lo, hi)
        amap.model, amap.vector_force, amap.law, amap.axis_exact = model, vf, law, exact
        return amap
    from sandbox.errors import ParameterError

    raise ParameterError("setup", setup, "", "one of 1, 2, 3, two-marbles")
