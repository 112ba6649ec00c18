"""A scalar fast path of the full vector force, for the world's hot loop.

:meth:`sandbox.magnetics.model.FieldModel.marble_forces` is vectorised numpy: right for many
points, but a call costs ~100 us, which dominates a one-marble step. For the common plant
(point dipoles, the uniform coil ``B = k I z``, the linear law; the induced marble-marble
force of ``sandbox.magnetics.force.dipole_dipole_forces`` included) this module evaluates
exactly the same formulas with plain floats:

``F = (chi_eff V / mu0) J^T B``, ``B = (0, 0, k I) + sum_k mu0/(4 pi r^3)(3 u (m.u) - m)``,
``J_ab = sum_k 3 mu0/(4 pi r^4)[m_a u_b + u_a m_b + (m.u)(delta_ab - 5 u_a u_b)]``,

with the magnet moments ``|m| (0, -sin theta, cos theta)`` of ``sandbox.magnetics``. The
tests check it against ``FieldModel.marble_forces`` to 1e-12. Anything else (finite loops,
Langevin) goes through the field model itself.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from sandbox.errors import ParameterError
from sandbox.physics import MU0


class FastDipoleForce:
    """Plain-float twin of ``FieldModel.marble_forces`` for a uniform coil and linear law."""

    def __init__(self, field_model: Any):
        self.positions = [tuple(float(c) for c in m.position_m) for m in field_model.magnets]
        self.magnitudes = [float(m.moment_a_m2) for m in field_model.magnets]
        self.angles = [float(m.angle_deg) for m in field_model.magnets]
        self.k_t_per_a = float(field_model.coil.k_t_per_a)
        self.chi_eff = float(field_model.material.chi_eff)
        # placement errors (issue 17): magnet tilt, channel angle to the coil axis; the
        # default (both 0) keeps the original arithmetic (and the golden bits)
        tau = math.radians(float(field_model.tilt_deg))
        ca = math.radians(float(field_model.coil.angle_deg))
        self.placed = tau != 0.0 or ca != 0.0
        self.tilt_s, self.tilt_c = math.sin(tau), math.cos(tau)
        self.coil_sx, self.coil_cz = math.sin(ca), math.cos(ca)
        self.bx = 0.0
        self._coil(float(field_model.coil.current_a))
        self._moments()

    def _coil(self, current_a: float) -> None:
        self.bz = self.k_t_per_a * current_a
        if self.placed:  # kernel.c fm_force: the same two products
            b0 = self.bz
            self.bx = b0 * self.coil_sx
            self.bz = b0 * self.coil_cz

    def _moments(self) -> None:
        self.moments = []
        for mag, a in zip(self.magnitudes, self.angles, strict=True):
            t = math.radians(a)
            if self.placed:  # kernel.c fm_pre
                mc = mag * self.tilt_c
                self.moments.append((mag * self.tilt_s, -mc * math.sin(t), mc * math.cos(t)))
            else:
                self.moments.append((0.0, -mag * math.sin(t), mag * math.cos(t)))

    def set_actuators(self, coil_current_a: float, magnet_angles_deg: Sequence[float]) -> None:
        """Same meaning as ``FieldModel.set_actuators``."""
        self._coil(float(coil_current_a))
        for k, a in enumerate(magnet_angles_deg):
            if k < len(self.angles):
                self.angles[k] = float(a)
        self._moments()

    def force(self, x: float, y: float, z: float, volume_m3: float) -> tuple[float, float, float]:
        """Force in N on a marble of ferrofluid volume ``volume_m3`` at ``(x, y, z)`` m."""
        return self.force_and_field(x, y, z, volume_m3)[0]

    def forces(
        self,
        points: Sequence[tuple[float, float, float]],
        volumes_m3: Sequence[float],
        interactions: bool = False,
        cutoff_m: float = math.inf,
    ) -> list[list[float]]:
        """Like ``FieldModel.marble_forces`` (lists of floats), induced pair forces included.

        Only pairs closer than ``cutoff_m`` interact; they are found by a sweep along x, so the
        cost is near-linear in the number of marbles for a short cut-off, and they are summed
        in the order of the plain double loop over ``i < j``.
        """
        fb = [
            self.force_and_field(x, y, z, v)
            for (x, y, z), v in zip(points, volumes_m3, strict=True)
        ]
        out = [list(f) for f, _ in fb]
        n = len(out)
        if not interactions or n < 2:
            return out
        k = self.chi_eff / MU0
        mom = [
            (k * v * b[0], k * v * b[1], k * v * b[2])
            for v, (_, b) in zip(volumes_m3, fb, strict=True)
        ]
        c0 = 3.0 * MU0 / (4.0 * math.pi)
        for i, j in near_pairs([q[0] for q in points], cutoff_m):
            dx = points[j][0] - points[i][0]
            dy = points[j][1] - points[i][1]
            dz = points[j][2] - points[i][2]
            d = math.sqrt(dx * dx + dy * dy + dz * dz)
            if d <= 1e-12 or d >= cutoff_m:
                continue
            ux, uy, uz = dx / d, dy / d, dz / d
            mi, mj = mom[i], mom[j]
            a = mi[0] * ux + mi[1] * uy + mi[2] * uz
            b = mj[0] * ux + mj[1] * uy + mj[2] * uz
            mm = mi[0] * mj[0] + mi[1] * mj[1] + mi[2] * mj[2]
            c = c0 / d**4
            f = [
                c * (a * mj[q] + b * mi[q] + (mm - 5.0 * a * b) * u)
                for q, u in enumerate((ux, uy, uz))
            ]
            for q in range(3):
                out[j][q] += f[q]
                out[i][q] -= f[q]
        return out

    def force_and_field(
        self, x: float, y: float, z: float, volume_m3: float
    ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """Force (N) and total field (T) at a marble."""
        bx, by = self.bx, 0.0
        bz = self.bz
        j00 = j01 = j02 = j11 = j12 = j22 = 0.0
        c0 = MU0 / (4.0 * math.pi)
        for (px, py, pz), (mx, my, mz) in zip(self.positions, self.moments, strict=True):
            dx, dy, dz = x - px, y - py, z - pz
            r = math.sqrt(dx * dx + dy * dy + dz * dz)
            if r < 1e-6:
                raise at_magnet_error()
            inv = 1.0 / r
            ux, uy, uz = dx * inv, dy * inv, dz * inv
            mu = mx * ux + my * uy + mz * uz
            c3 = c0 * inv * inv * inv
            bx += c3 * (3.0 * ux * mu - mx)
            by += c3 * (3.0 * uy * mu - my)
            bz += c3 * (3.0 * uz * mu - mz)
            c4 = 3.0 * c0 * inv * inv * inv * inv
            f5 = 5.0 * mu
            j00 += c4 * (2.0 * mx * ux + mu - f5 * ux * ux)
            j11 += c4 * (2.0 * my * uy + mu - f5 * uy * uy)
            j22 += c4 * (2.0 * mz * uz + mu - f5 * uz * uz)
            j01 += c4 * (mx * uy + ux * my - f5 * ux * uy)
            j02 += c4 * (mx * uz + ux * mz - f5 * ux * uz)
            j12 += c4 * (my * uz + uy * mz - f5 * uy * uz)
        s = self.chi_eff * volume_m3 / MU0
        return (
            (
                s * (bx * j00 + by * j01 + bz * j02),
                s * (bx * j01 + by * j11 + bz * j12),
                s * (bx * j02 + by * j12 + bz * j22),
            ),
            (bx, by, bz),
        )


def at_magnet_error() -> ParameterError:
    """The error for a marble on a magnet's centre, where the dipole field diverges."""
    return ParameterError(
        "marble position", "at a magnet", "m", "at least 1e-06 m from every magnet's centre"
    )


def near_pairs(xs: Sequence[float], cutoff: float) -> list[tuple[int, int]]:
    """Index pairs ``(i, j)``, ``i < j``, with ``|xs[j] - xs[i]| < cutoff``, in ``(i, j)`` order.

    A sweep over the sorted coordinates: O(n log n + pairs) instead of all n (n - 1) / 2 pairs.
    The caller still applies its exact distance test (the pairs are a superset).

    >>> near_pairs([0.0, 5.0, 1.0], 2.0)
    [(0, 2)]
    """
    n = len(xs)
    if n < 2:
        return []
    if not cutoff < math.inf:
        return [(i, j) for i in range(n) for j in range(i + 1, n)]
    order = sorted(range(n), key=xs.__getitem__)
    pairs = []
    for a in range(n):
        i = order[a]
        lim = xs[i] + cutoff * (1.0 + 1e-9)  # a superset: rounding never drops a pair
        for b in range(a + 1, n):
            j = order[b]
            if xs[j] >= lim:
                break
            pairs.append((i, j) if i < j else (j, i))
    pairs.sort()
    return pairs


def fast_kernel_for(field_model: Any) -> FastDipoleForce | None:
    """A :class:`FastDipoleForce` if ``field_model`` is a plain ``FieldModel`` it can mirror."""
    try:
        from sandbox.magnetics.model import FieldModel
        from sandbox.magnetics.sources import UniformCoil
    except ImportError:  # pragma: no cover - magnetics always ships with the sandbox
        return None
    if type(field_model) is not FieldModel:
        return None
    if type(field_model.coil) is not UniformCoil:
        return None
    if field_model.material.magnetisation != "linear":
        return None
    if getattr(field_model, "magnet_backend", None) is not None:
        return None
    return FastDipoleForce(field_model)
