"""The controllers' actuation maps: each setup's geometry times an inversion model.

Each map turns desired forces along x (N) and measured marble positions (m) into actuator
commands, clips them to the actuator limits and says when it did. A map is two objects
combined by one rule (:class:`GeometryTimesInverse`):

* the setup's **geometry** (:class:`Setup1Geometry`, :class:`Setup2Geometry`,
  :class:`Setup3Geometry`, :class:`TwoMarbleGeometry`): its parameters, what turns, and the
  closed forms of its models (``solve_paper``, ``solve_axis``, ``solve_langevin``,
  ``force_paper``, ``force_axis``; the paper models' tick kernels);
* the **inverse** (:mod:`sandbox.magnetics.inverses`, chosen by ``control.map``): ``paper``,
  ``axis`` or ``vector`` (the nominal vector model, :class:`~sandbox.magnetics.inverses.
  VectorInverse`), which decides which of the geometry's closed forms answer and how the
  vector model refines them.

``Setup1Map`` ... ``TwoMarbleMap`` are the geometries with the fields ``model`` and ``vector``
and the rule's :meth:`~GeometryTimesInverse.command` / :meth:`~GeometryTimesInverse.force`.
The formulas they share are named once in :mod:`sandbox.magnetics.onaxis` (the distances'
floor :data:`R_MIN_M`, the prefactor, the on-axis force, the Langevin law) and
:func:`sandbox.magnetics.fields.equatorial_field_t` (the magnet's own field on the axis).

The paper's models cover only what the paper models (marble on the channel axis, in each
magnet's equatorial plane; Setups 2 and 3 also neglect the magnet's own field, ``B = B_H``),
so the gap to the full vector plant of :mod:`sandbox.magnetics.model` is real and shows in
the results. Corrections to the printed equations (see ``docs/parameters.md``):

* Eq 7/8/10/11/12/16: the printed prefactor ``3 mu0 chi ...`` has units T^2/m; deriving from
  Eq 3 gives ``3 chi_eff V |m| (...) / (4 pi r^4)``: ``mu0`` stands where ``V`` belongs.
* Eq 8: the magnet's own field in its equatorial plane is ``mu0 |m| / (4 pi r^3)`` (printed 2 pi).
* Eq 12: solved again from Eq 11 (the printed form swaps ``r1`` and ``r2``).

``axis`` inverts the full on-axis model, the magnet's own field included (:func:`axis_force`,
a closed form on the channel axis; linear in the turned magnet's cosine when the other one is
held at 0 deg, a 2x2 Newton solve for the two-marble map); ``vector`` inverts the full vector
field model (:class:`sandbox.magnetics.model.FieldModel` of the nominal parameters, so a
cylinder or Langevin nominal model is inverted too). With the Langevin law it starts from the
on-axis inverse with the law's ``chi(|B|)`` (:class:`LangevinLaw`; on the axis ``|B|`` has a
closed form too), which for point dipoles and the uniform coil *is* the vector model on the
axis (:func:`axis_is_exact`: no field evaluation then); otherwise, or for any other nominal
model, a fixed-point iteration on the requested force corrects the start on the vector model.

Sign conventions: forces are along +x; a magnet repels the marble when ``B_H + B_PM > 0``
(Fig 1b). Magnet 1 is on the left (x < 0) and pushes towards +x; magnet 2 is on the right.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from sandbox.jit import Kernel, as_vector, entries, scalar
from sandbox.magnetics.fields import equatorial_field_t
from sandbox.magnetics.inverses import (
    MAP_MODELS,
    AxisInverse,
    PaperInverse,
    VectorInverse,
    check_model,
    inverse_of,
    vector_force_fn,
)
from sandbox.magnetics.onaxis import (
    R_MIN_M,
    LangevinLaw,
    axis_force,
    axis_force_1,
    axis_force_at,
    axis_is_exact,
    cos_sin,
    floored_m,
    newton1,
    prefactor,
    svd2,
)
from sandbox.magnetics.plant_io import ActuationResult, ActuatorCommand

__all__ = [
    "MAP_MODELS", "R_MIN_M", "REASONS", "ActuationMap", "GeometryTimesInverse", "LangevinLaw",
    "Setup1Geometry", "Setup1Map", "Setup2Geometry", "Setup2Map", "Setup3Geometry",
    "Setup3Map", "TwoMarbleGeometry", "TwoMarbleMap", "axis_force", "axis_force_1",
    "axis_force_at", "axis_is_exact", "build_actuation_map",
]

#: :meth:`Setup1Geometry.command_many`'s reason codes
REASONS = ("", "singular", "current_limit", "angle_limit")


@dataclass
class GeometryTimesInverse:
    """The one rule that makes a map of a setup's geometry and an inversion model.

    A map class is its geometry (``Setup1Geometry`` ...: the parameters and the closed forms
    of its models) with two fields more: ``model`` (``control.map``: paper, axis or vector)
    and ``vector`` (the nominal vector model, :class:`~sandbox.magnetics.inverses.
    VectorInverse`, None unless ``model`` is vector). Its :meth:`command` and :meth:`force`
    are the inverse's, applied to the geometry; nothing else chooses by the model.
    """

    model: str = "paper"
    vector: VectorInverse | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        check_model(self.model)

    @classmethod
    def stack(cls, maps: list[Any]) -> Any:
        """One map for an ensemble's members, every parameter an (N,) array (the paper's
        model only: ``command_batch``)."""
        if not maps or any(m.model != "paper" for m in maps):
            raise ValueError(f"{cls.__name__}.stack: the maps must be the paper's (control.map "
                             "paper)")
        return _stacked(cls, maps)

    @property
    def inverse(self) -> PaperInverse | AxisInverse | VectorInverse:
        """The inversion model of ``model`` (:func:`~sandbox.magnetics.inverses.inverse_of`)."""
        return inverse_of(self.model, self.vector)

    def command(self, f_des_n, x_m) -> ActuationResult:
        """Actuator command for the desired forces (N) at the measured positions (m), by
        this map's model, clipped to the actuator limits (see :attr:`inverse`)."""
        geom: Any = self  # a map class is its geometry too
        return inverse_of(self.model, self.vector).command(geom, f_des_n, x_m)

    def force(self, command: ActuatorCommand, x_m) -> np.ndarray:
        """Force along x (N) this map's model predicts for ``command`` at positions ``x_m``."""
        geom: Any = self
        return inverse_of(self.model, self.vector).force(geom, command, geom.positions(x_m))

    def force_bounds(self, x_m) -> tuple[np.ndarray, np.ndarray]:
        """Least and greatest force (N, shape (n,)) over the actuator limits' corners
        (the geometry's ``limit_commands``) at ``x_m``."""
        geom: Any = self
        fs = np.array([self.force(c, x_m) for c in geom.limit_commands()])
        return fs.min(axis=0), fs.max(axis=0)

    # what the maps carried before the inverse was an object of its own
    @property
    def vector_force(self) -> Any:
        """The nominal vector model's ``(command, x) -> F_x``, or None."""
        return None if self.vector is None else self.vector.force_fn


@dataclass
class Setup1Geometry:
    """Setup 1's geometry (Eq 8 with Eq 13): one magnet fixed at 0 deg, the coil current turns.

    ``F = 3 chi_eff V |m| (B_H - mu0 |m| / (4 pi r^3)) / (4 pi r^4)`` with ``r = |x - x_m|``,
    pushing away from the magnet when positive; ``I = B_H / k``. Eq 8 keeps the magnet's own
    field: the paper's model is the on-axis one here (``solve_paper`` is None).
    """

    # floats for one run; (N,) arrays for an ensemble's members (:meth:`Setup1Map.stack`)
    chi_eff: Any
    volume_m3: Any
    moment_a_m2: Any
    magnet_x_m: Any
    k_t_per_a: Any
    max_current_a: Any

    n_marbles: ClassVar[int] = 1
    solve_paper: ClassVar[None] = None

    def positions(self, x_m) -> Any:
        """The marble positions a force is asked at (all of them)."""
        return x_m

    def limit_commands(self) -> tuple[ActuatorCommand, ...]:
        """The commands at the actuator limits (the current's)."""
        return (ActuatorCommand(-self.max_current_a, ()), ActuatorCommand(self.max_current_a, ()))

    def force_axis(self, command: ActuatorCommand, x_m) -> np.ndarray:
        """Eq 8's force (N) for ``command`` at positions ``x_m`` (the on-axis model)."""
        x = as_vector(x_m)
        return self.force_many(np.broadcast_to(float(command.coil_current_a), x.shape), x)

    force_paper = force_axis

    def _per(self, n: int) -> tuple[np.ndarray, ...]:
        """The kernels' parameters as (n,) arrays: magnet x, prefactor, moment, k, I_max."""
        return _per_cached(self, n, lambda: (
            self.magnet_x_m, prefactor(self.chi_eff, self.volume_m3, self.moment_a_m2),
            self.moment_a_m2, self.k_t_per_a, self.max_current_a))

    def force_many(self, current_a, x_m) -> np.ndarray:
        """Eq 8's force (N, shape (N,)) for coil currents ``current_a`` (A) at positions
        ``x_m`` (m), entry by entry (an ensemble's members: the parameters may be (N,))."""
        x = as_vector(x_m)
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
        x = as_vector(x_m)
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

    def solve_axis(self, f_des_n, x_m) -> ActuationResult:
        """Coil current for the desired force (first marble), clipped to +-max_current_a."""
        cur, sat, force, reason = self.command_many(as_vector(f_des_n)[:1], as_vector(x_m)[:1])
        # the magnet is fixed at 0 deg: no angle command
        return ActuationResult(ActuatorCommand(float(cur[0]), ()), bool(sat[0]), force,
                               REASONS[int(reason[0])])

    def solve_langevin(self, law: LangevinLaw, f_des_n, x_m) -> ActuationResult | None:
        """The on-axis inverse with the Langevin law (:class:`LangevinLaw`): on the axis the
        field is ``B = k I - mu0 |m| / (4 pi r^3)`` along z and ``F = s a B rho(|B|) / r^4``,
        so Newton's method on ``B rho(|B|)`` (increasing) gives B, then I."""
        f = float(as_vector(f_des_n)[0])
        d = float(as_vector(x_m)[0]) - self.magnet_x_m
        singular = abs(d) < R_MIN_M
        r = floored_m(abs(d))
        sign = 1.0 if d >= 0 else -1.0
        r4 = r * r * r * r
        a = prefactor(self.chi_eff, self.volume_m3, self.moment_a_m2)
        b_pm = equatorial_field_t(self.moment_a_m2, r)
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


@dataclass
class Setup1Map(GeometryTimesInverse, Setup1Geometry):
    """Setup 1's map: its geometry (:class:`Setup1Geometry`) times an inverse (``model``).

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

    @classmethod
    def stack(cls, maps: list[Setup1Map]) -> Setup1Map:
        """One map for an ensemble's members (one marble each), every parameter an (N,) array
        in member order, for :meth:`command_many`. Only the on-axis model (``paper`` /
        ``axis``: the same inverse here) stacks."""
        if not maps or any(m.model == "vector" and m.vector is not None for m in maps):
            raise ValueError("Setup1Map.stack: the maps must be on-axis (control.map paper/axis)")
        return _stacked(cls, maps, model="axis")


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
        b_h = sign * f[i] * math.pow(r, 4.0) / a[i] + equatorial_field_t(mom[i], r)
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
        b = k[i] * cur[i] - equatorial_field_t(mom[i], r)
        out[i] = sign * a[i] * b / math.pow(r, 4.0)


_SETUP1_COMMAND = Kernel(_setup1_command)
_SETUP1_FORCE = Kernel(_setup1_force)

class _AngleBox:
    """What the geometries of turning magnets share: the angle range ``[angle_min_deg,
    angle_max_deg]`` (deg) of each magnet at the fixed ``current_a`` (A)."""

    angle_min_deg: Any
    angle_max_deg: Any
    current_a: Any

    def cos_range(self) -> tuple[float, float]:
        """``(cos angle_max, cos angle_min)``: the cosines' range."""
        return _cos_range(self.angle_min_deg, self.angle_max_deg)

    def limit_commands(self) -> tuple[ActuatorCommand, ...]:
        """The commands at the corners of the angle box (two magnets; Setup 2 has its own)."""
        return _corners(self.current_a, self.angle_min_deg, self.angle_max_deg)


@dataclass
class Setup2Geometry(_AngleBox):
    """Setup 2's geometry (Eq 10): one magnet that turns, the coil at a fixed current.

    The paper's model (``B = B_H`` at the marble): ``cos theta = F 4 pi r^4 / (3 chi_eff V |m|
    B_H)``; on the axis the magnet's own field adds a term, and the force stays linear in
    ``cos theta``. The angle is clipped to ``[angle_min_deg, angle_max_deg]``.
    """

    chi_eff: float
    volume_m3: float
    moment_a_m2: float
    magnet_x_m: float
    b_h_t: float
    current_a: float
    angle_min_deg: float = 0.0
    angle_max_deg: float = 180.0

    n_marbles: ClassVar[int] = 1

    def positions(self, x_m) -> Any:
        """The marble positions a force is asked at (all of them)."""
        return x_m

    def limit_commands(self) -> tuple[ActuatorCommand, ...]:
        """The commands at the actuator limits (the angle range's ends)."""
        return (ActuatorCommand(self.current_a, (self.angle_min_deg,)),
                ActuatorCommand(self.current_a, (self.angle_max_deg,)))

    def force_paper(self, command: ActuatorCommand, x_m) -> np.ndarray:
        """Eq 10's force (N) for ``command`` at positions ``x_m``."""
        x = as_vector(x_m)
        n = x.shape[0]
        xm, a, bh, _, _ = self._per(n)
        out = np.empty(n)
        ang = np.full((n, 1), float(command.magnet_angles_deg[0]))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            _SETUP2_FORCE(n, ang, x, xm, a, bh, out)
        return out

    def force_axis(self, command: ActuatorCommand, x_m) -> np.ndarray:
        """The on-axis model's force (N), the magnet's own field included."""
        return axis_force(x_m, [self.magnet_x_m], [self.moment_a_m2],
                          command.magnet_angles_deg[:1], self.b_h_t, self.chi_eff,
                          self.volume_m3)  # fmt: skip

    def _axis_line(self, f_des_n, x_m):
        """On the axis the force is linear in cos(theta), ``F = F(90 deg) + cos * slope``:
        the desired force, the position's distance to the magnet, ``F(90 deg)``, the slope
        and the on-axis force of the magnet's (cos, sin)."""
        f = float(as_vector(f_des_n)[0])
        xf = float(as_vector(x_m)[0])
        at = axis_force_at(xf, ((self.magnet_x_m, self.moment_a_m2),), self.b_h_t,
                           self.chi_eff, self.volume_m3)  # fmt: skip
        f90 = at(((0.0, 1.0),))
        return f, xf - self.magnet_x_m, f90, at(((1.0, 0.0),)) - f90, at

    def solve_axis(self, f_des_n, x_m) -> ActuationResult:
        """Magnet angle (deg) for the desired force on the first marble, on the axis model."""
        f, rs, f90, slope, at = self._axis_line(f_des_n, x_m)
        singular = abs(rs) < R_MIN_M or slope == 0.0
        c = (f - f90) / slope if slope else 0.0
        c_lo, c_hi = self.cos_range()
        cc = min(max(c, c_lo), c_hi) if math.isfinite(c) else 0.0
        cmd = ActuatorCommand(self.current_a, (math.degrees(math.acos(cc)),))
        sat = singular or cc != c
        reason = "singular" if singular else ("angle_limit" if cc != c else "")
        force = np.array([at(((cc, math.sqrt(max(1.0 - cc * cc, 0.0))),))])
        return ActuationResult(cmd, sat, force, reason)

    def solve_langevin(self, law: LangevinLaw, f_des_n, x_m) -> ActuationResult | None:
        """:meth:`solve_axis` with the Langevin law (:class:`LangevinLaw`): on the axis
        ``F = rho(|B|) (F(90 deg) + c slope)`` with ``|B|^2 = B_H^2 - 2 B_H b_m c + b_m^2``,
        ``b_m = mu0 |m| / (4 pi r^3)``; projected Newton in ``c`` from the linear solution."""
        f, rs, f90, slope, _ = self._axis_line(f_des_n, x_m)
        singular = abs(rs) < R_MIN_M or slope == 0.0
        bm = equatorial_field_t(self.moment_a_m2, floored_m(abs(rs)))
        bh = self.b_h_t
        c_lo, c_hi = self.cos_range()
        c = (f - f90) / slope if slope else 0.0
        if not math.isfinite(c):
            c = 0.0
        sol = newton1(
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

    def solve_paper(self, f_des_n, x_m) -> ActuationResult:
        """Eq 10 inverted for the first marble (its kernel, :meth:`command_batch`)."""
        return _paper_result(self, f_des_n, x_m)

    def _per(self, n: int) -> tuple[np.ndarray, ...]:
        """The kernels' parameters as (n,) arrays: magnet x, prefactor, B_H, the cosine range."""
        return _per_cached(self, n, lambda: (
            self.magnet_x_m, prefactor(self.chi_eff, self.volume_m3, self.moment_a_m2),
            self.b_h_t, _cos_deg(self.angle_max_deg), _cos_deg(self.angle_min_deg)))

    def command_batch(self, f_des_n, x_m) -> tuple[Any, ...]:
        """Eq 10 inverted for N members: ``(current_a (N,), angles_deg (N, 1), saturated,
        force_n, reason)`` (reason codes of :data:`REASONS`)."""
        return _angle_batch(self, 1, _SETUP2_COMMAND, _SETUP2_FORCE, f_des_n, x_m)


@dataclass
class Setup2Map(GeometryTimesInverse, Setup2Geometry):
    """Setup 2's map: its geometry (:class:`Setup2Geometry`) times an inverse (``model``)."""


def _cos_range(lo_deg: float, hi_deg: float) -> tuple[float, float]:
    """``(cos hi, cos lo)`` of an angle range in degrees: its cosines' range."""
    return math.cos(math.radians(hi_deg)), math.cos(math.radians(lo_deg))


def _corners(current_a: float, lo: float, hi: float) -> tuple[ActuatorCommand, ...]:
    """Two magnets' commands at the corners of the angle box ``[lo, hi]^2`` (deg)."""
    return tuple(ActuatorCommand(current_a, a) for a in ((lo, hi), (hi, lo), (lo, lo), (hi, hi)))


def _cos_deg(deg) -> Any:
    """``cos(radians(deg))`` of a float or each entry of an array (libm's cos)."""
    if isinstance(deg, np.ndarray):
        return np.array([math.cos(math.radians(v)) for v in deg.tolist()])
    return math.cos(math.radians(deg))


_FIELDS: dict[type, tuple[str, ...]] = {}  # a map class's parameter fields (_per_cached's key)


def _per_cached(m: Any, n: int, vals_of: Any) -> tuple[np.ndarray, ...]:
    """``vals_of()`` (the kernels' parameters) as (n,) arrays, cached on the map for the last
    n and the map's fields (floats by value, arrays by identity: a stacked map's are made
    once, so its derived parameters, a prefactor or a cosine range, are not made every tick)."""
    names = _FIELDS.get(type(m))
    if names is None:
        names = _FIELDS[type(m)] = tuple(f.name for f in dataclasses.fields(m)
                                         if f.name not in ("model", "vector"))
    key = tuple(getattr(m, k) for k in names)
    c = m.__dict__.get("_per_cache")
    if c is not None and c[0] == n and all(
        a is b or (type(a) is float and a == b) for a, b in zip(c[1], key, strict=True)
    ):
        return c[2]
    per = tuple(entries(v, n) for v in vals_of())
    m.__dict__["_per_cache"] = (n, key, per)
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
    x = as_vector(x_m)
    n = x.shape[0]
    per = m._per(n)
    ang, out = np.empty((n, n_ang)), np.empty(n)
    sat, reason = np.empty(n, bool), np.empty(n, np.int8)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        command(n, entries(as_vector(f_des_n), n), x, *per, ang, sat, reason)
        force(n, ang, x, *per[:3], out)
    return entries(m.current_a, n), ang, sat, out, reason


def _paper_result(m: Any, f_des_n, x_m) -> ActuationResult:
    """``command_batch`` of one run (the first marble) as an :class:`ActuationResult`."""
    cur, ang, sat, force, reason = m.command_batch(as_vector(f_des_n)[:1], as_vector(x_m)[:1])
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
class Setup3Geometry(_AngleBox):
    """Setup 3's geometry (Eq 11, 12): two magnets, one held at ``angle_min_deg``, the other
    turned, the coil at a fixed current.

    The paper's model: ``F = A (cos t1 / r1^4 - cos t2 / r2^4)``, ``A = 3 chi_eff V |m| B_H /
    (4 pi)``, with ``r1 = x - x1`` (magnet 1, left) and ``r2 = x2 - x`` (magnet 2, right).
    With both at 0 deg the force is ``F0 = A (1/r1^4 - 1/r2^4)``; for ``F >= F0`` magnet 1
    stays at 0 deg and ``cos t2 = (1/r1^4 - F/A) r2^4``, else magnet 2 stays at 0 deg and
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

    n_marbles: ClassVar[int] = 1

    @property
    def a(self) -> float:
        """``A`` of Eq 11 in N m^4."""
        return prefactor(self.chi_eff, self.volume_m3, self.moment_a_m2) * self.b_h_t

    def positions(self, x_m) -> Any:
        """The marble positions a force is asked at (all of them)."""
        return x_m

    def force_paper(self, command: ActuatorCommand, x_m) -> np.ndarray:
        """Eq 11's force (N) for ``command`` at positions ``x_m``."""
        x = as_vector(x_m)
        n = x.shape[0]
        out = np.empty(n)
        ang = np.empty((n, 2))
        ang[:] = [float(t) for t in command.magnet_angles_deg[:2]]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            _SETUP3_FORCE(n, ang, x, *self._per(n)[:3], out)
        return out

    def force_axis(self, command: ActuatorCommand, x_m) -> np.ndarray:
        """The on-axis model's force (N), both magnets' own fields included."""
        return axis_force(x_m, [self.magnet1_x_m, self.magnet2_x_m], [self.moment_a_m2] * 2,
                          command.magnet_angles_deg[:2], self.b_h_t, self.chi_eff,
                          self.volume_m3)  # fmt: skip

    def _axis_problem(self, f_des_n, x_m):
        """What both on-axis inverses start from: the desired force (N), the position (m),
        its distances to the two magnets (m), the angle box and its cosines, the held
        magnet's (cos, sin) and the full on-axis force of a pair of (cos, sin)."""
        f = float(as_vector(f_des_n)[0])
        xf = float(as_vector(x_m)[0])
        d1, d2 = xf - self.magnet1_x_m, self.magnet2_x_m - xf
        lo, hi = self.angle_min_deg, self.angle_max_deg
        c_lo, c_hi = self.cos_range()
        mom = self.moment_a_m2
        at = axis_force_at(xf, ((self.magnet1_x_m, mom), (self.magnet2_x_m, mom)), self.b_h_t,
                           self.chi_eff, self.volume_m3)  # fmt: skip
        return f, d1, d2, lo, hi, c_lo, c_hi, cos_sin(lo), at

    def solve_axis(self, f_des_n, x_m) -> ActuationResult:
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

    def solve_langevin(self, law: LangevinLaw, f_des_n, x_m) -> ActuationResult | None:
        """:meth:`solve_axis` with the Langevin law (:class:`LangevinLaw`): the same choice
        of the held magnet (on the Langevin force), then projected Newton for the turned
        magnet's cosine on ``rho(|B|) F_axis``, from the linear solution."""
        f, d1, d2, lo, hi, c_lo, c_hi, held, at = self._axis_problem(f_des_n, x_m)
        singular = d1 < R_MIN_M or d2 < R_MIN_M
        mom = self.moment_a_m2
        bms = (equatorial_field_t(mom, floored_m(abs(d1))),
               equatorial_field_t(mom, floored_m(abs(d2))))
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

        sol = newton1(law, f, c, c_lo, c_hi, flin, lambda v: b2_of(free, v))
        if sol is None:
            return None
        (cc, clipped), force = sol
        ang = [lo, lo]
        ang[free] = math.degrees(math.acos(cc))
        cmd = ActuatorCommand(self.current_a, (ang[0], ang[1]))
        reason = "singular" if singular else ("angle_limit" if clipped else "")
        return ActuationResult(cmd, singular or clipped, np.array([force]), reason)

    def solve_paper(self, f_des_n, x_m) -> ActuationResult:
        """Eq 11-12 inverted for the first marble (its kernel, :meth:`command_batch`)."""
        return _paper_result(self, f_des_n, x_m)

    def _per(self, n: int) -> tuple[np.ndarray, ...]:
        """The kernels' parameters as (n,) arrays: the magnets' x, ``A``, the cosine range."""
        return _per_cached(self, n, lambda: (
            self.magnet1_x_m, self.magnet2_x_m, self.a, _cos_deg(self.angle_max_deg),
            _cos_deg(self.angle_min_deg)))

    def command_batch(self, f_des_n, x_m) -> tuple[Any, ...]:
        """Eq 11-12 inverted for N members: ``(current_a (N,), angles_deg (N, 2), saturated,
        force_n, reason)`` (reason codes of :data:`REASONS`)."""
        return _angle_batch(self, 2, _SETUP3_COMMAND, _SETUP3_FORCE, f_des_n, x_m)


@dataclass
class Setup3Map(GeometryTimesInverse, Setup3Geometry):
    """Setup 3's map: its geometry (:class:`Setup3Geometry`) times an inverse (``model``)."""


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
class TwoMarbleGeometry(_AngleBox):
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

    n_marbles: ClassVar[int] = 2

    def positions(self, x_m) -> Any:
        """The marble positions a force is asked at: the first two."""
        return as_vector(x_m)[:2]

    def force_paper(self, command: ActuatorCommand, x_m) -> np.ndarray:
        """Eq 16's forces (2,) in N: ``R C``."""
        c = [math.cos(math.radians(float(t))) for t in command.magnet_angles_deg[:2]]
        return np.array([r0 * c[0] + r1 * c[1] for r0, r1 in self._rows(as_vector(x_m)[:2])])

    def force_axis(self, command: ActuatorCommand, x_m) -> np.ndarray:
        """The on-axis model's forces (2,) in N, the magnets' own fields included."""
        c = [math.cos(math.radians(float(t))) for t in command.magnet_angles_deg[:2]]
        return self._axis(c, x_m)

    def _axis(self, cosines, x_m) -> np.ndarray:
        c1, c2 = (min(max(float(c), -1.0), 1.0) for c in cosines[:2])
        mags = (
            (self.magnet1_x_m, self.moment_a_m2, c1, math.sqrt(1.0 - c1 * c1)),
            (self.magnet2_x_m, self.moment_a_m2, c2, math.sqrt(1.0 - c2 * c2)),
        )
        return np.array(
            [
                axis_force_1(float(x), mags, self.b_h_t, self.chi_eff, self.volume_m3)
                for x in as_vector(x_m)[:2]
            ]
        )

    def _axis_terms(self, x: np.ndarray):
        """On the axis ``F = R C + f_self + w cos(t1 - t2)`` (Eq 16 plus the magnets' fields).

        ``R`` (Eq 17, lists) and ``f_self`` (each magnet's own field, always attracting) and
        ``w`` (the other magnet's field) depend only on the positions; ``cos(t1 - t2) = c1 c2
        + s1 s2`` with ``s = sqrt(1 - c^2)`` (angles in [0, 180] deg).
        """
        mom = self.moment_a_m2
        pre = prefactor(self.chi_eff, self.volume_m3, mom)
        rr, fs, ws = [], [], []
        for xi in x.tolist():
            d1, d2 = xi - self.magnet1_x_m, xi - self.magnet2_x_m
            r1, r2 = floored_m(abs(d1)), floored_m(abs(d2))
            p1 = pre * (1.0 if d1 >= 0 else -1.0) / r1**4
            p2 = pre * (1.0 if d2 >= 0 else -1.0) / r2**4
            b1, b2 = equatorial_field_t(mom, r1), equatorial_field_t(mom, r2)
            rr.append((self.b_h_t * p1, self.b_h_t * p2))
            fs.append(-(p1 * b1 + p2 * b2))
            ws.append(-(p1 * b2 + p2 * b1))
        return rr, fs, ws

    @staticmethod
    def _gamma(c1: float, c2: float, floor: float = 1e-9) -> tuple[float, float, float]:
        """``cos(t1 - t2)`` and its derivatives in c1, c2 (sines floored at ``floor`` in the
        derivatives: they are singular at 0 and 180 deg)."""
        s1 = math.sqrt(max(1.0 - c1 * c1, 0.0))
        s2 = math.sqrt(max(1.0 - c2 * c2, 0.0))
        f1, f2 = max(s1, floor), max(s2, floor)
        return c1 * c2 + s1 * s2, c2 - s2 * c1 / f1, c1 - s1 * c2 / f2

    def axis_force_matrix(self, x_m, cosines=None) -> tuple[np.ndarray, np.ndarray]:
        """The on-axis model linearised at ``cosines`` (default: both magnets at 90 deg):
        ``F ~ f0 + R C``, the offset (2,) in N and R (2, 2) in N per cosine."""
        c1, c2 = (0.0, 0.0) if cosines is None else (float(cosines[0]), float(cosines[1]))
        rr, fs, ws = self._axis_terms(as_vector(x_m)[:2])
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

    def _at_a_magnet(self, x: np.ndarray) -> bool:
        """Whether a marble is closer than ``R_MIN_M`` to a magnet (or beyond it)."""
        return any(v - self.magnet1_x_m < R_MIN_M or self.magnet2_x_m - v < R_MIN_M
                   for v in x.tolist())  # fmt: skip

    def _rows(self, x) -> list[tuple[float, float]]:
        """The rows of R (Eq 17) on floats: ``A / r1^4`` and ``-A / r2^4`` per marble, with
        the distances to the magnets floored at ``R_MIN_M``."""
        a = prefactor(self.chi_eff, self.volume_m3, self.moment_a_m2) * self.b_h_t
        return [_two_marble_row(xi, self.magnet1_x_m, self.magnet2_x_m, a)
                for xi in as_vector(x).tolist()]

    def matrix(self, x_m) -> np.ndarray:
        """The 2x2 matrix R of Eq 17 (N per unit cosine) at marble positions ``x_m`` (2,)."""
        return np.array(self._rows(as_vector(x_m)[:2]), dtype=float).reshape(-1, 2)

    def _axis_start(self, f1: float, f2: float, x: np.ndarray, rr, fs, ws):
        """Eq 18 with the magnets' own attraction moved to the right-hand side, and the other
        magnet's field with ``cos(t1 - t2) = 1`` (the angles are close): the clipped cosines,
        or None for near-singular geometry or a marble at a magnet (the paper's way then)."""
        (ra, rb), (rc, rd) = rr
        c_lo, c_hi = self.cos_range()
        det0 = ra * rd - rb * rc
        frob2 = ra * ra + rb * rb + rc * rc + rd * rd
        near = self._at_a_magnet(x)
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
        c_lo, c_hi = self.cos_range()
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

    def solve_axis(self, f_des_n, x_m) -> ActuationResult:
        """Projected Newton on the on-axis model in the cosines, from Eq 18 with the magnets'
        own fields on the right-hand side (the paper's answer where that has none)."""
        f = as_vector(f_des_n)[:2]
        x = as_vector(x_m)[:2]
        rr, fs, ws = self._axis_terms(x)
        (ra, rb), (rc, rd) = rr
        f1, f2 = float(f[0]), float(f[1])
        cs = self._axis_start(f1, f2, x, rr, fs, ws)
        if cs is None:
            return self.solve_paper(f, x)
        c1, c2 = cs
        c1, c2, clipped = self._axis_newton(f1, f2, rr, fs, ws, c1, c2)
        theta = (math.degrees(math.acos(c1)), math.degrees(math.acos(c2)))
        cmd = ActuatorCommand(self.current_a, theta)
        g = self._gamma(c1, c2)[0]
        force = np.array(
            [ra * c1 + rb * c2 + fs[0] + ws[0] * g, rc * c1 + rd * c2 + fs[1] + ws[1] * g]
        )
        return ActuationResult(cmd, clipped, force, "angle_limit" if clipped else "")

    def solve_langevin(self, law: LangevinLaw, f_des_n, x_m) -> ActuationResult | None:
        """:meth:`solve_axis` with the Langevin law (:class:`LangevinLaw`): Newton on
        ``F_i = rho(|B_i|) F_axis,i`` in both cosines, from the linear solution; None where
        that has no interior answer (a cosine at its limit, singular geometry, no
        convergence): with two cosines the clipped answer depends on the path, so the vector
        map then keeps the reference's (:func:`~sandbox.magnetics.inverses.refine_vector_ref`)."""
        f = as_vector(f_des_n)[:2]
        x = as_vector(x_m)[:2]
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
        c_lo, c_hi = self.cos_range()
        mom, bh = self.moment_a_m2, self.b_h_t
        xa, xb = x.tolist()
        ra_, rb_ = (floored_m(abs(v - self.magnet1_x_m)) for v in (xa, xb))
        sa_, sb_ = (floored_m(abs(v - self.magnet2_x_m)) for v in (xa, xb))
        # mu0 |m| / (4 pi r^3) of magnet 1 and 2 at marbles a and b
        b1a, b1b = equatorial_field_t(mom, ra_), equatorial_field_t(mom, rb_)
        b2a, b2b = equatorial_field_t(mom, sa_), equatorial_field_t(mom, sb_)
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

    def solve_paper(self, f_des_n, x_m) -> ActuationResult:
        """Eq 18 for two marbles, ``C = R^-1 F_des``, on Python floats (its kernel,
        :meth:`command_batch`, for one member).

        The 2x2 system is solved in closed form (Cramer's rule; its conditioning from the
        closed-form singular values of R, :func:`~sandbox.magnetics.onaxis.svd2`), not by
        LAPACK, whose kernels give different last bits on different CPUs. Where R is near
        singular (cond_2 R above ``max_condition``, both marbles at the same x) the truncated
        least-squares answer is used (what ``lstsq`` with ``rcond = 1 / max_condition``
        gives) and the result is flagged ``singular``, as it is for a marble closer than
        ``R_MIN_M`` to a magnet.
        """
        f = as_vector(f_des_n)[:2]
        x = as_vector(x_m)[:2]
        cur, ang, sat, force, reason = self.command_batch(f, x)
        cmd = ActuatorCommand(float(cur[0]), (float(ang[0, 0]), float(ang[0, 1])))
        return ActuationResult(cmd, bool(sat[0]), force, REASONS[int(reason[0])])

    def _per(self, n: int) -> tuple[np.ndarray, ...]:
        """The kernel's parameters as (n,) arrays: the magnets' x, the marble's chi_eff and
        volume, the magnets' moment, B_H, the largest condition number, the cosine range."""
        return _per_cached(self, n, lambda: (
            self.magnet1_x_m, self.magnet2_x_m, self.chi_eff, self.volume_m3,
            self.moment_a_m2, self.b_h_t, self.max_condition, _cos_deg(self.angle_max_deg),
            _cos_deg(self.angle_min_deg)))

    def command_batch(self, f_des_n, x_m) -> tuple[Any, ...]:
        """Eq 18 for N members of two marbles each: ``f_des_n``, ``x_m`` (2 N,) in member
        order (member i's marbles at 2 i, 2 i + 1); returns ``(current_a (N,), angles_deg
        (N, 2), saturated (N,), force_n (2 N,), reason (N,))`` (codes of :data:`REASONS`)."""
        x = as_vector(x_m)
        n = x.shape[0] // 2
        per = self._per(n)
        ang, out = np.empty((n, 2)), np.empty(2 * n)
        sat, reason = np.empty(n, bool), np.empty(n, np.int8)
        f = as_vector(f_des_n)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            _TWO_MARBLE_COMMAND(n, f if f.shape[0] == 2 * n else entries(f, 2 * n), x, *per,
                                ang, out, sat, reason)
        return entries(self.current_a, n), ang, sat, out, reason


@scalar
def _two_marble_row(xm: float, x1: float, x2: float, ai: float) -> tuple[float, float]:
    """R's row (Eq 17) of a marble at ``xm`` (m) between the magnets at ``x1`` and ``x2``:
    ``A B_H / r1^4`` and ``-A B_H / r2^4`` (``ai`` = A B_H), the distances floored at
    ``R_MIN_M``."""
    d = xm - x1
    r1 = R_MIN_M if R_MIN_M > d else d
    d = x2 - xm
    r2 = R_MIN_M if R_MIN_M > d else d
    q1, q2 = r1 * r1, r2 * r2
    return (1.0 / (q1 * q1)) * ai, (-1.0 / (q2 * q2)) * ai


def _two_marble_command(f, x, x1, x2, chi, vol, mom, bh, max_cond, c_lo, c_hi, ang, force, sat,
                        reason):
    """Eq 18 for every member (the one definition; see :mod:`sandbox.jit`): member i's
    marbles at entries 2 i, 2 i + 1 of ``f`` and ``x``. R's rows (Eq 17) are ``A B_H / r1^4``
    and ``-A B_H / r2^4`` with the distances floored at ``R_MIN_M``; C is R's inverse times F
    (the truncated least-squares answer where cond_2 R exceeds ``max_cond``), clipped to the
    cosine range; the force is R times the cosines of the commanded angles."""
    for i in range(x1.shape[0]):
        xa, xb = x[2 * i], x[2 * i + 1]
        f0, f1 = f[2 * i], f[2 * i + 1]
        ai = prefactor(chi[i], vol[i], mom[i]) * bh[i]
        r00, r01 = _two_marble_row(xa, x1[i], x2[i], ai)
        r10, r11 = _two_marble_row(xb, x1[i], x2[i], ai)
        singular = (xa - x1[i] < R_MIN_M or x2[i] - xa < R_MIN_M
                    or xb - x1[i] < R_MIN_M or x2[i] - xb < R_MIN_M)
        c0 = 0.0
        c1 = 0.0
        if not (math.isfinite(r00) and math.isfinite(r01) and math.isfinite(r10)
                and math.isfinite(r11)):
            singular = True
        else:
            s_max, s_min, v0, v1 = svd2(r00, r01, r10, r11)
            if s_min * max_cond[i] < s_max or s_max == 0.0:
                singular = True
                if s_max > 0.0:  # rank 1: c = v1 (u1 . f) / s1 with u1 = R v1 / s1
                    k = ((r00 * v0 + r01 * v1) * f0 + (r10 * v0 + r11 * v1) * f1) / (
                        s_max * s_max)
                    c0, c1 = k * v0, k * v1
            else:
                det = r00 * r11 - r01 * r10
                c0, c1 = (r11 * f0 - r01 * f1) / det, (r00 * f1 - r10 * f0) / det
        # a non-finite request (or answer) commands 90 deg and is flagged, as clipped
        finite = math.isfinite(c0) and math.isfinite(c1)
        if not finite:
            c0 = c0 if math.isfinite(c0) else 0.0
            c1 = c1 if math.isfinite(c1) else 0.0
        lo, hi = c_lo[i], c_hi[i]
        cc0 = lo if lo > c0 else c0
        cc0 = hi if hi < cc0 else cc0
        cc1 = lo if lo > c1 else c1
        cc1 = hi if hi < cc1 else cc1
        clipped = cc0 != c0 or cc1 != c1 or not finite
        t0 = math.acos(cc0) * _TO_DEG
        t1 = math.acos(cc1) * _TO_DEG
        ang[i, 0] = t0
        ang[i, 1] = t1
        k0, k1 = math.cos(t0 * _TO_RAD), math.cos(t1 * _TO_RAD)
        force[2 * i] = r00 * k0 + r01 * k1
        force[2 * i + 1] = r10 * k0 + r11 * k1
        sat[i] = singular or clipped
        reason[i] = 1 if singular else (3 if clipped else 0)


_TWO_MARBLE_COMMAND = Kernel(_two_marble_command)


@dataclass
class TwoMarbleMap(GeometryTimesInverse, TwoMarbleGeometry):
    """The two-marble map: its geometry (:class:`TwoMarbleGeometry`) times an inverse."""

    def force_matrix(self, x_m, cosines=None) -> tuple[np.ndarray, np.ndarray]:
        """``F ~ f0 + R C`` at ``x_m``: the offset (2,) in N and R (2, 2) in N per cosine.

        The paper's model is linear (``f0 = 0``, Eq 17); the on-axis and vector models use the
        on-axis model linearised at ``cosines`` (:meth:`axis_force_matrix`).
        """
        geom: Any = self  # the map is its geometry too
        return self.inverse.force_matrix(geom, x_m, cosines)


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
    vector = None
    if model == "vector" and setup in (1, 2, 3, "two-marbles"):
        from sandbox.magnetics.model import build_field_model

        fm = build_field_model(params, 3 if setup == "two-marbles" else int(setup))
        vector = VectorInverse(vector_force_fn(fm, vol), LangevinLaw.of(fm.material),
                               axis_is_exact(fm))
    if setup == 1:
        (mag,) = magnet_layout(params, 1)
        return Setup1Map(chi, vol, mag.moment_a_m2, float(mag.position_m[0]), c.k_t_per_a,
                         c.max_current_a, model, vector)
    if setup == 2:
        (mag,) = magnet_layout(params, 2)
        lo, hi = angle_range_deg or (0.0, 180.0)
        return Setup2Map(chi, vol, mag.moment_a_m2, float(mag.position_m[0]), b_h,
                         c.fixed_current_a, lo, hi, model, vector)
    two_magnets = {3: (Setup3Map, (0.0, 90.0)), "two-marbles": (TwoMarbleMap, (0.0, 180.0))}
    if setup in two_magnets:
        cls, default_range = two_magnets[setup]
        lo, hi = angle_range_deg or default_range
        m1, m2 = magnet_layout(params, 3)
        x1, x2 = float(m1.position_m[0]), float(m2.position_m[0])
        amap = cls(chi, vol, m1.moment_a_m2, x1, x2, b_h, c.fixed_current_a, lo, hi)
        amap.model, amap.vector = model, vector
        check_model(model)
        return amap
    from sandbox.errors import ParameterError

    raise ParameterError("setup", setup, "", "one of 1, 2, 3, two-marbles")
