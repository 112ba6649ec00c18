"""A finite current loop's field on Python floats: the twin of
:func:`sandbox.magnetics.fields.loop_field` (numpy and scipy's elliptic integrals) with
``math`` and plain arithmetic only, so the same bits on every CPU. The world's fast field
(:mod:`sandbox.magnetics.fastfield`, an array's small coils) and the array allocator
(:mod:`sandbox.arrays.basis`) use it; ``tests/arrays/test_allocation.py`` checks it against
the numpy form.
"""

from __future__ import annotations

import math

from sandbox.jit import scalar
from sandbox.physics import MU0

Vec3 = tuple[float, float, float]


@scalar
def ellipke(m: float) -> tuple[float, float]:
    """Complete elliptic integrals ``K(m), E(m)`` (parameter ``m = k^2`` in [0, 1)) by the
    arithmetic-geometric mean, on floats."""
    a, b = 1.0, math.sqrt(1.0 - m)
    c2sum = 0.5 * m  # sum of 2^(n-1) c_n^2 from n = 0, c_0^2 = m
    w = 0.5
    for _ in range(40):
        c = 0.5 * (a - b)
        a, b = 0.5 * (a + b), math.sqrt(a * b)
        w *= 2.0
        c2sum += w * c * c
        if abs(c) <= 1e-17 * a:
            break
    k = math.pi / (2.0 * a)
    return k, k * (1.0 - c2sum)


@scalar
def loop_point(x: float, y: float, z: float, cx: float, cy: float, cz: float, a: float,
               ni: float) -> Vec3:
    """Field (T) at ``(x, y, z)`` of a circular loop of radius ``a`` (m) centred at
    ``(cx, cy, cz)``, axis along z, ``ni`` ampere-turns (the elliptic-integral form of
    :func:`~sandbox.magnetics.fields.loop_field`)."""
    px, py, dz = x - cx, y - cy, z - cz
    rho = math.sqrt(px * px + py * py)
    q = (a + rho) * (a + rho) + dz * dz
    m = min(max(4.0 * a * rho / q, 0.0), 1.0 - 1e-15)
    kk, ee = ellipke(m)
    den = (a - rho) * (a - rho) + dz * dz
    c = MU0 * ni / (2.0 * math.pi * math.sqrt(q))
    bz = c * (kk + (a * a - rho * rho - dz * dz) / den * ee)
    if rho < 1e-9 * a:
        return 0.0, 0.0, bz
    brho = c * dz / rho * (-kk + (a * a + rho * rho + dz * dz) / den * ee)
    return brho * px / rho, brho * py / rho, bz


@scalar
def loop_basis(x: float, y: float, z: float, cx: float, cy: float, cz: float, a: float,
               turns: float) -> tuple[Vec3, Vec3, Vec3]:
    """Field per ampere (T/A) and its x- and y-derivatives (central differences, step
    1e-5 a; T/(A m)) of a loop of ``turns`` at ``(x, y, z)``."""
    h = 1e-5 * a
    inv = 1.0 / (2.0 * h)
    b = loop_point(x, y, z, cx, cy, cz, a, turns)
    out = [b]
    for hx, hy in ((h, 0.0), (0.0, h)):
        bp = loop_point(x + hx, y + hy, z, cx, cy, cz, a, turns)
        bm = loop_point(x - hx, y - hy, z, cx, cy, cz, a, turns)
        out.append(((bp[0] - bm[0]) * inv, (bp[1] - bm[1]) * inv, (bp[2] - bm[2]) * inv))
    return out[0], out[1], out[2]
