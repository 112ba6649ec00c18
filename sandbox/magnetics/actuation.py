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

Sign conventions: forces are along +x; a magnet repels the marble when ``B_H + B_PM > 0``
(Fig 1b). Magnet 1 is on the left (x < 0) and pushes towards +x; magnet 2 is on the right.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sandbox.magnetics.commands import ActuationResult, ActuatorCommand
from sandbox.physics import MU0

R_MIN_M = 1e-4  # closer than this to a magnet the maps treat the geometry as singular


def _prefactor(chi_eff: float, volume_m3: float, moment_a_m2: float) -> float:
    """``3 chi_eff V |m| / (4 pi)`` in m^3 * A m^2 (times T / m^4 gives N)."""
    return 3.0 * chi_eff * volume_m3 * moment_a_m2 / (4.0 * math.pi)


def _as1(a) -> np.ndarray:
    return np.atleast_1d(np.asarray(a, float))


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

    chi_eff: float
    volume_m3: float
    moment_a_m2: float
    magnet_x_m: float
    k_t_per_a: float
    max_current_a: float

    def _geom(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        rs = x - self.magnet_x_m
        singular = bool(np.any(np.abs(rs) < R_MIN_M))
        r = np.maximum(np.abs(rs), R_MIN_M)
        sign = np.where(rs >= 0, 1.0, -1.0)
        return r, sign, singular

    def force(self, command: ActuatorCommand, x_m) -> np.ndarray:
        """Force along x (N) this map's model predicts for ``command`` at positions ``x_m``."""
        r, sign, _ = self._geom(_as1(x_m))
        return self._force(command, r, sign)

    def _force(self, command: ActuatorCommand, r: np.ndarray, sign: np.ndarray) -> np.ndarray:
        b_pm = MU0 * self.moment_a_m2 / (4 * math.pi * r**3)
        b = self.k_t_per_a * command.coil_current_a - b_pm
        return sign * _prefactor(self.chi_eff, self.volume_m3, self.moment_a_m2) * b / r**4

    def command(self, f_des_n, x_m) -> ActuationResult:
        """Coil current for the desired force (first marble), clipped to +-max_current_a."""
        f = float(_as1(f_des_n)[0])
        x = _as1(x_m)[:1]
        r, sign, singular = self._geom(x)
        a = _prefactor(self.chi_eff, self.volume_m3, self.moment_a_m2)
        b_h = sign[0] * f * r[0] ** 4 / a + MU0 * self.moment_a_m2 / (4 * math.pi * r[0] ** 3)
        i = float(b_h / self.k_t_per_a)
        if not math.isfinite(i):
            i, singular = 0.0, True
        clipped = min(max(i, -self.max_current_a), self.max_current_a)
        cmd = ActuatorCommand(clipped, ())  # the magnet is fixed at 0 deg: no angle command
        sat = bool(singular or clipped != i)
        reason = "singular" if singular else ("current_limit" if clipped != i else "")
        return ActuationResult(cmd, sat, self._force(cmd, r, sign), reason)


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

    def force(self, command: ActuatorCommand, x_m) -> np.ndarray:
        """Force along x (N) predicted by Eq 10's model."""
        x = _as1(x_m)
        rs = x - self.magnet_x_m
        r = np.maximum(np.abs(rs), R_MIN_M)
        c = math.cos(math.radians(command.magnet_angles_deg[0]))
        a = _prefactor(self.chi_eff, self.volume_m3, self.moment_a_m2)
        return np.where(rs >= 0, 1.0, -1.0) * a * self.b_h_t * c / r**4

    def command(self, f_des_n, x_m) -> ActuationResult:
        """Magnet angle (deg) for the desired force on the first marble."""
        f = float(_as1(f_des_n)[0])
        x = _as1(x_m)[:1]
        rs = float(x[0] - self.magnet_x_m)
        singular = abs(rs) < R_MIN_M or self.b_h_t == 0.0
        r = max(abs(rs), R_MIN_M)
        a = _prefactor(self.chi_eff, self.volume_m3, self.moment_a_m2)
        c = (1.0 if rs >= 0 else -1.0) * f * r**4 / (a * self.b_h_t) if self.b_h_t else 0.0
        c_lo = math.cos(math.radians(self.angle_max_deg))
        c_hi = math.cos(math.radians(self.angle_min_deg))
        cc = min(max(c, c_lo), c_hi) if math.isfinite(c) else 0.0
        theta = math.degrees(math.acos(cc))
        cmd = ActuatorCommand(self.current_a, (theta,))
        sat = singular or cc != c
        reason = "singular" if singular else ("angle_limit" if cc != c else "")
        return ActuationResult(cmd, sat, self.force(cmd, x), reason)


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

    def _r(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        r1 = x - self.magnet1_x_m
        r2 = self.magnet2_x_m - x
        singular = bool(np.any(r1 < R_MIN_M) or np.any(r2 < R_MIN_M))
        return np.maximum(r1, R_MIN_M), np.maximum(r2, R_MIN_M), singular

    @property
    def a(self) -> float:
        """``A`` of Eq 11 in N m^4."""
        return _prefactor(self.chi_eff, self.volume_m3, self.moment_a_m2) * self.b_h_t

    def force(self, command: ActuatorCommand, x_m) -> np.ndarray:
        """Force along x (N) predicted by Eq 11."""
        r1, r2, _ = self._r(_as1(x_m))
        return self._force(command, r1, r2)

    def _force(self, command: ActuatorCommand, r1, r2) -> np.ndarray:
        c1, c2 = (math.cos(math.radians(t)) for t in command.magnet_angles_deg[:2])
        return self.a * (c1 / r1**4 - c2 / r2**4)

    def command(self, f_des_n, x_m) -> ActuationResult:
        """Angles (deg) of both magnets for the desired force on the first marble."""
        f = float(_as1(f_des_n)[0])
        x = _as1(x_m)[:1]
        r1a, r2a, singular = self._r(x)
        r1, r2 = float(r1a[0]), float(r2a[0])
        a = self.a
        c_lo = math.cos(math.radians(self.angle_max_deg))
        c_hi = math.cos(math.radians(self.angle_min_deg))
        if a == 0.0:
            c1 = c2 = c_hi
            singular = True
            c_req = c_hi
        elif f / a >= 1 / r1**4 - 1 / r2**4:
            c1 = c_hi
            c_req = (c1 / r1**4 - f / a) * r2**4
            c2 = min(max(c_req, c_lo), c_hi)
        else:
            c2 = c_hi
            c_req = (f / a + c2 / r2**4) * r1**4
            c1 = min(max(c_req, c_lo), c_hi)
        if not math.isfinite(c_req):
            c1 = c2 = c_hi
        clipped = not (c_lo <= c_req <= c_hi)
        cmd = ActuatorCommand(
            self.current_a, (math.degrees(math.acos(c1)), math.degrees(math.acos(c2)))
        )
        sat = singular or clipped
        reason = "singular" if singular else ("angle_limit" if clipped else "")
        return ActuationResult(cmd, sat, self._force(cmd, r1a, r2a), reason)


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

    def matrix(self, x_m) -> np.ndarray:
        """The 2x2 matrix R of Eq 17 (N per unit cosine) at marble positions ``x_m`` (2,)."""
        x = _as1(x_m)[:2]
        r1 = np.maximum(x - self.magnet1_x_m, R_MIN_M)
        r2 = np.maximum(self.magnet2_x_m - x, R_MIN_M)
        a = _prefactor(self.chi_eff, self.volume_m3, self.moment_a_m2) * self.b_h_t
        m = np.empty((len(x), 2))
        m[:, 0] = 1.0 / r1**4
        m[:, 1] = -1.0 / r2**4
        m *= a
        return m

    def force(self, command: ActuatorCommand, x_m) -> np.ndarray:
        """Forces (2,) in N predicted by Eq 16."""
        c = np.cos(np.radians(np.asarray(command.magnet_angles_deg[:2], float)))
        return self.matrix(x_m) @ c

    def command(self, f_des_n, x_m) -> ActuationResult:
        """Angles of both magnets for the desired forces on both marbles."""
        f = _as1(f_des_n)[:2]
        x = _as1(x_m)[:2]
        singular = any(
            v - self.magnet1_x_m < R_MIN_M or self.magnet2_x_m - v < R_MIN_M for v in x.tolist()
        )
        R = self.matrix(x)
        (r00, r01), (r10, r11) = R.tolist()
        # cond_2(R) = s1 / s2 <= (s1^2 + s2^2) / (s1 s2) = |R|_F^2 / |det R|: when that bound is
        # well below the limit (the usual case) the SVD of np.linalg.cond is not needed.
        frob2 = r00 * r00 + r01 * r01 + r10 * r10 + r11 * r11
        det = abs(r00 * r11 - r01 * r10)
        if math.isfinite(frob2) and det > 0.0 and frob2 < 0.5 * self.max_condition * det:
            cond = 1.0
        else:
            cond = np.linalg.cond(R) if np.all(np.isfinite(R)) else np.inf
        if not np.isfinite(cond) or cond > self.max_condition:
            singular = True
            c = (
                np.linalg.lstsq(R, f, rcond=1.0 / self.max_condition)[0]
                if np.all(np.isfinite(R))
                else np.zeros(2)
            )
        else:
            c = np.linalg.solve(R, f)
        c_lo = math.cos(math.radians(self.angle_max_deg))
        c_hi = math.cos(math.radians(self.angle_min_deg))
        c_fin = c if np.isfinite(c).all() else np.nan_to_num(c, nan=0.0)
        cc = np.minimum(np.maximum(c_fin, c_lo), c_hi)
        clipped = bool(np.any(cc != c))
        theta = tuple(float(t) for t in np.degrees(np.arccos(cc)))
        cmd = ActuatorCommand(self.current_a, theta)
        reason = "singular" if singular else ("angle_limit" if clipped else "")
        force = R @ np.cos(np.radians(np.asarray(cmd.magnet_angles_deg[:2], float)))
        return ActuationResult(cmd, singular or clipped, force, reason)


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
    if setup == 1:
        (mag,) = magnet_layout(params, 1)
        return Setup1Map(
            chi, vol, mag.moment_a_m2, float(mag.position_m[0]), c.k_t_per_a, c.max_current_a
        )
    if setup == 2:
        (mag,) = magnet_layout(params, 2)
        lo, hi = angle_range_deg or (0.0, 180.0)
        return Setup2Map(
            chi, vol, mag.moment_a_m2, float(mag.position_m[0]), b_h, c.fixed_current_a, lo, hi
        )
    two_magnets = {3: (Setup3Map, (0.0, 90.0)), "two-marbles": (TwoMarbleMap, (0.0, 180.0))}
    if setup in two_magnets:
        cls, default_range = two_magnets[setup]
        lo, hi = angle_range_deg or default_range
        m1, m2 = magnet_layout(params, 3)
        x1, x2 = float(m1.position_m[0]), float(m2.position_m[0])
        return cls(chi, vol, m1.moment_a_m2, x1, x2, b_h, c.fixed_current_a, lo, hi)
    from sandbox.errors import ParameterError

    raise ParameterError("setup", setup, "", "one of 1, 2, 3, two-marbles")
