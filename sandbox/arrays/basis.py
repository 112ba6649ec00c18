"""Per-actuator field bases at the marbles, on Python floats (the allocator's model).

The force on a marble along the channel is ``F_x = (chi V / mu0) sum_a B_a dB_a/dx``
(Eq 3 with the curl-free Jacobian's symmetry). Every actuator's field is linear in a few
*features* of its state: a magnet of moment ``M (0, -sin theta, cos theta)`` in
``(cos theta, sin theta)``, a coil in its current. So per marble and tick the allocator
needs, for each feature, the field ``beta`` (T) and its x-derivative ``delta`` (T/m) at the
marble: :func:`dipole_basis` and :func:`sandbox.magnetics.loops.loop_basis` give them with
``math`` and plain arithmetic only (no numpy ufunc, no BLAS: the same bits on every CPU).
They are twins of
:func:`sandbox.magnetics.fields.dipole_field_and_gradient` and
:func:`~sandbox.magnetics.fields.loop_field`, checked against them in
``tests/arrays/test_allocation.py``.
"""

from __future__ import annotations

import math

from sandbox.jit import scalar
from sandbox.physics import MU0

Vec3 = tuple[float, float, float]
_K = MU0 / (4.0 * math.pi)


@scalar
def dipole_basis(x: float, y: float, z: float, px: float, py: float, pz: float
                 ) -> tuple[Vec3, Vec3, Vec3, Vec3, Vec3, Vec3]:
    """Field and its x- and y-derivatives at ``(x, y, z)`` (m) of unit dipoles at
    ``(px, py, pz)`` (m) along +y and +z: ``(B_y, dB_y/dx, dB_y/dy, B_z, dB_z/dx, dB_z/dy)``,
    each a 3-vector in T (per A m^2) or T/m (per A m^2).

    ``B = mu0/(4 pi r^3) (3 u (m . u) - m)``; ``dB_a/dx_b = 3 mu0/(4 pi r^4) [m_a u_b + u_a m_b
    + (m . u)(delta_ab - 5 u_a u_b)]`` (Eq 4, 6). Returns zeros closer than 1e-9 m.
    """
    dx, dy, dz = x - px, y - py, z - pz
    r2 = dx * dx + dy * dy + dz * dz
    if r2 < 1e-18:
        zero = (0.0, 0.0, 0.0)
        return zero, zero, zero, zero, zero, zero
    r = math.sqrt(r2)
    ux, uy, uz = dx / r, dy / r, dz / r
    c3 = _K / (r2 * r)
    c4 = 3.0 * _K / (r2 * r2)
    # 5 u_a u_b, the products the derivatives share
    xx, xy, xz = 5.0 * ux * ux, 5.0 * ux * uy, 5.0 * ux * uz
    yy, yz = 5.0 * uy * uy, 5.0 * uy * uz
    # m = e_y (m . u = uy)
    by = (c3 * 3.0 * ux * uy, c3 * (3.0 * uy * uy - 1.0), c3 * 3.0 * uz * uy)
    g = c4 * uy
    dby_dx = (g * (1.0 - xx), c4 * ux - g * xy, -g * xz)
    dby_dy = (c4 * ux - g * xy, 2.0 * c4 * uy + g * (1.0 - yy), c4 * uz - g * yz)
    # m = e_z (m . u = uz)
    bz = (c3 * 3.0 * ux * uz, c3 * 3.0 * uy * uz, c3 * (3.0 * uz * uz - 1.0))
    g = c4 * uz
    dbz_dx = (g * (1.0 - xx), -g * xy, c4 * ux - g * xz)
    dbz_dy = (-g * xy, g * (1.0 - yy), c4 * uy - g * yz)
    return by, dby_dx, dby_dy, bz, dbz_dx, dbz_dy
