"""Closed-form fields and field Jacobians, over arrays of points and sources.

Conventions: points are ``(n, 3)`` arrays in m; fields are in T; a Jacobian ``J`` has shape
``(n, 3, 3)`` with ``J[i, a, b] = dB_a / dx_b`` at point ``i`` (in T/m). For the curl- and
divergence-free fields here ``J`` is symmetric and traceless.

The point-dipole formulas are the paper's Eq 6 (field) and Eq 4 (gradient), written for a
general moment vector, evaluated point by point by the plain-float definition the world's
step uses (:func:`sandbox.magnetics.fastfield.dipoles_at`). At the dipole's own position
the field is singular: contributions from points closer than ``DIPOLE_R_MIN_M`` are set to
zero on purpose (as magpylib does), and callers that must not silently accept this (the
force on a marble) check for it and raise.
"""

from __future__ import annotations

import math

import numpy as np

from sandbox.jit import scalar
from sandbox.magnetics.fastfield import dipoles_at
from sandbox.physics import MU0

# distance below which a dipole contributes nothing (its singular point); not the maps'
# onaxis.R_MIN_M (1e-4 m), below which they call the geometry singular
DIPOLE_R_MIN_M = 1e-9


@scalar
def equatorial_field_t(moment_a_m2: float, r_m: float) -> float:
    """The magnet's own field on the channel axis: ``mu0 |m| / (4 pi r^3)`` in T.

    The magnitude of a point dipole's field at distance ``r_m`` (m) in its equatorial plane
    (the marble on the channel axis, every magnet's moment perpendicular to the axis; Eq 8
    prints ``2 pi``, the value on the dipole's own axis). It points against the moment. The
    one definition: the maps' kernels call it (compiled too, :func:`sandbox.jit.scalar`),
    so do their on-axis and Langevin inverses and the docs' figures. ``math.pow(r, 3.0)``, as
    the kernels always had it: the golden runs' bits.

    Examples
    --------
    >>> round(equatorial_field_t(3.25, 0.1) * 1e6, 3)  # uT, 10 cm from the paper's magnet
    325.0
    """
    return MU0 * moment_a_m2 / (4.0 * math.pi * math.pow(r_m, 3.0))


def equatorial_radius_m(moment_a_m2: float, b_t: float) -> float:
    """The distance (m) at which :func:`equatorial_field_t` is ``b_t`` (T): its inverse,
    ``(mu0 |m| / (4 pi B))^(1/3)``.

    Examples
    --------
    >>> round(equatorial_radius_m(3.25, equatorial_field_t(3.25, 0.02)), 12)
    0.02
    """
    return (MU0 * moment_a_m2 / (4.0 * math.pi * b_t)) ** (1.0 / 3.0)


def dipole_field_and_gradient(
    points_m: np.ndarray, positions_m: np.ndarray, moments_a_m2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Field and Jacobian of point dipoles, summed over the dipoles.

    Parameters
    ----------
    points_m : numpy.ndarray, shape (n, 3)
        Observation points in m.
    positions_m : numpy.ndarray, shape (k, 3)
        Dipole positions in m.
    moments_a_m2 : numpy.ndarray, shape (k, 3)
        Dipole moment vectors in A m^2.

    Returns
    -------
    B : numpy.ndarray, shape (n, 3)
        Flux density in T: ``mu0/(4 pi r^3) (3 r_hat (m . r_hat) - m)`` (Eq 6).
    J : numpy.ndarray, shape (n, 3, 3)
        ``dB_a/dx_b = 3 mu0/(4 pi r^4) [m_a r_b + r_a m_b + (m . r)(delta_ab - 5 r_a r_b)]``
        with ``r`` the unit vector (Eq 4), in T/m.

    Examples
    --------
    >>> B, J = dipole_field_and_gradient(np.array([[0.1, 0, 0]]), np.zeros((1, 3)),
    ...                                  np.array([[0, 0, 1.0]]))
    >>> round(float(B[0, 2]) * 1e6, 6)  # equatorial plane: -mu0 m / (4 pi r^3), in uT
    -100.0
    """
    pos = np.asarray(positions_m, float).reshape(-1, 3).tolist()
    mom = np.asarray(moments_a_m2, float).reshape(-1, 3).tolist()
    pts = np.asarray(points_m, float).reshape(-1, 3).tolist()
    a = np.array([dipoles_at(x, y, z, pos, mom, r_zero_m=DIPOLE_R_MIN_M) for x, y, z in pts],
                 float).reshape(-1, 9)
    return a[:, :3].copy(), a[:, [3, 4, 5, 4, 6, 7, 5, 7, 8]].reshape(-1, 3, 3)


def bj_rows(B: np.ndarray, J: np.ndarray) -> list[list[float]]:
    """Field (n, 3) in T and Jacobian (n, 3, 3) in T/m as the plain-float rows
    ``(bx, by, bz, j00, j01, j02, j11, j12, j22)`` of :mod:`sandbox.magnetics.fastfield`
    (the upper triangle: ``J`` is symmetric; :func:`dipole_field_and_gradient` the inverse)."""
    B = np.asarray(B, float).reshape(-1, 3)
    J = np.asarray(J, float).reshape(-1, 3, 3)
    return np.column_stack([B, J[:, 0, 0], J[:, 0, 1], J[:, 0, 2], J[:, 1, 1], J[:, 1, 2],
                            J[:, 2, 2]]).tolist()


def loop_field(
    points_m: np.ndarray, radius_m: float, z_m: float, turns_current_a: float
) -> np.ndarray:
    """Exact field of a circular current loop with its axis along z, centred on the z axis.

    Parameters
    ----------
    points_m : numpy.ndarray, shape (n, 3)
        Observation points in m.
    radius_m : float
        Loop radius in m.
    z_m : float
        Height of the loop's plane in m.
    turns_current_a : float
        Ampere-turns N I (positive gives B along +z at the centre).

    Returns
    -------
    numpy.ndarray, shape (n, 3)
        Flux density in T (elliptic-integral form; on the axis the radial part is 0).
    """
    p = np.asarray(points_m, float)
    x, y, z = p[:, 0], p[:, 1], p[:, 2] - z_m
    rho = np.hypot(x, y)
    a = radius_m
    q = (a + rho) ** 2 + z**2
    msq = np.clip(4 * a * rho / q, 0.0, 1 - 1e-15)
    from scipy.special import ellipe, ellipk  # here, not at start-up (issue 15)

    K, E = ellipk(msq), ellipe(msq)
    den = (a - rho) ** 2 + z**2
    c = MU0 * turns_current_a / (2 * np.pi * np.sqrt(q))
    bz = c * (K + (a**2 - rho**2 - z**2) / den * E)
    small = rho < 1e-9 * a
    with np.errstate(divide="ignore", invalid="ignore"):
        brho = np.where(small, 0.0, c * z / rho * (-K + (a**2 + rho**2 + z**2) / den * E))
        cosp = np.where(small, 0.0, x / rho)
        sinp = np.where(small, 0.0, y / rho)
    return np.stack([brho * cosp, brho * sinp, bz], axis=1)


def numerical_gradient(field, points_m: np.ndarray, h_m: float = 1e-6) -> np.ndarray:
    """Central-difference Jacobian ``J[i, a, b] = dB_a/dx_b`` of ``field(points) -> (n, 3)``.

    Used for sources without a closed-form gradient (finite loops) and in tests.
    """
    p = np.asarray(points_m, float)
    J = np.empty((p.shape[0], 3, 3))
    for b in range(3):
        dp = np.zeros(3)
        dp[b] = h_m
        J[:, :, b] = (field(p + dp) - field(p - dp)) / (2 * h_m)
    return J
