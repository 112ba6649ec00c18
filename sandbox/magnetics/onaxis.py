"""The on-axis model the actuation maps invert: its named formulas, written once.

The marble on the channel axis (y = z = 0), every magnet's moment perpendicular to the line to
it: each magnet's own field there is :func:`~sandbox.magnetics.fields.equatorial_field_t`
against its moment, and Eq 3 reduces to :func:`axis_force` (a closed form; the paper's maps
keep only the coil's part of it). The pieces every map shares:

* :data:`R_MIN_M` and :func:`floored_m`: the distances' lower bound (closer to a magnet the
  maps call the geometry singular and compute at this distance);
* :func:`prefactor`: ``3 chi_eff V |m| / (4 pi)`` (the paper's ``3 mu0 chi ...``, corrected);
* :func:`axis_force` (arrays), :func:`axis_force_at` / :func:`axis_force_1` (floats);
* :class:`LangevinLaw`, the nominal marble's ``chi(|B|)`` on the axis, and :func:`newton1`,
  the projected Newton solve of one cosine or current under it;
* :func:`svd2`, a 2x2 matrix's singular values in closed form (no LAPACK on a trajectory);
* :func:`axis_is_exact`: whether this model *is* a field model's force on the axis.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from sandbox.jit import as_vector, scalar
from sandbox.magnetics.fastfield import langevin, langevin_chi
from sandbox.magnetics.fields import equatorial_field_t

#: closer than this (m) to a magnet the maps treat the geometry as singular and floor the
#: distance at it (the fields' own cut-off is :data:`sandbox.magnetics.fields.DIPOLE_R_MIN_M`)
R_MIN_M = 1e-4


def floored_m(d_m: float) -> float:
    """A distance (m) floored at :data:`R_MIN_M`: ``max(d, R_MIN_M)`` (NaN stays NaN).

    The tick kernels write this comparison inline (``R_MIN_M if R_MIN_M > d else d``, the
    same operation): a call per entry would cost their Python loops about 70 ns each.
    """
    return R_MIN_M if R_MIN_M > d_m else d_m


@scalar
def prefactor(chi_eff: Any, volume_m3: Any, moment_a_m2: Any) -> Any:
    """``3 chi_eff V |m| / (4 pi)`` in m^3 * A m^2 (times T / m^4 gives N); floats or arrays."""
    return 3.0 * chi_eff * volume_m3 * moment_a_m2 / (4.0 * math.pi)


def cos_sin(theta_deg: float) -> tuple[float, float]:
    """``(cos t, sin t)`` of an angle in degrees (libm)."""
    t = math.radians(theta_deg)
    return math.cos(t), math.sin(t)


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


def _field(moments: np.ndarray, r: np.ndarray) -> np.ndarray:
    """:func:`equatorial_field_t` of each magnet (last axis) at each distance, on floats."""
    return np.array([[equatorial_field_t(m, v) for m, v in zip(moments.tolist(), row, strict=True)]
                     for row in r.tolist()]).reshape(r.shape)  # fmt: skip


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
    so its field there is ``-B_j m_hat_j`` with ``B_j = mu0 |m_j| / (4 pi r_j^3)``
    (:func:`~sandbox.magnetics.fields.equatorial_field_t`) and Eq 3 reduces to

    ``F = sum_j 3 chi_eff V |m_j| s_j / (4 pi r_j^4) (B_H cos t_j - sum_l B_l cos(t_j - t_l))``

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
    x = as_vector(x_m)[:, None]
    xm = as_vector(magnet_x_m)[None, :]
    mom = as_vector(moments_a_m2)
    th = np.radians(as_vector(angles_deg))
    rs = x - xm
    r = np.maximum(np.abs(rs), R_MIN_M)  # floored_m, elementwise
    sgn = np.where(rs >= 0, 1.0, -1.0)
    cos_jl = _cos(th[:, None] - th[None, :])  # (k, k)
    own = (_field(mom, r)[:, None, :] * cos_jl[None, :, :]).sum(axis=2)
    b_dot = b_h_t * _cos(th)[None, :] - own  # (n, k): m_hat_j . B at the marble
    pref = prefactor(chi_eff, volume_m3, mom[None, :]) * sgn / _pow(r, 4)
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
    (a map's solver evaluates several angles at one position).
    """
    amp, own_b = [], []
    for xj, mj in magnets:
        d = x_m - xj
        r = floored_m(abs(d))
        amp.append(prefactor(chi_eff, volume_m3, mj) * (1.0 if d >= 0 else -1.0) / (r * r * r * r))
        own_b.append(equatorial_field_t(mj, r))

    def force(cs) -> float:
        f = 0.0
        for aj, (cj, sj) in zip(amp, cs, strict=True):
            own = 0.0
            for bl, (cl, sl) in zip(own_b, cs, strict=True):
                own += bl * (cj * cl + sj * sl)
            f += aj * (b_h_t * cj - own)
        return f

    return force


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
        self.chi0, self.sat_t, self.demag_c, self.chi_eff = chi0, sat_t, demag_c, chi_eff

    @classmethod
    def of(cls, material) -> LangevinLaw | None:
        """The law of a :class:`sandbox.magnetics.force.MarbleMaterial` (None: linear)."""
        if material.magnetisation != "langevin":
            return None
        chi0 = float(material.chi)
        demag_c = chi0 if material.demagnetisation else 0.0
        return cls(chi0, float(material.saturation_t), demag_c, float(material.chi_eff))

    def ratio(self, b_t: float) -> tuple[float, float]:
        """``chi(|B|) / chi_eff`` and its derivative in ``|B|`` (1/T) at ``|B| = b_t`` T
        (:func:`langevin_ratio`)."""
        return langevin_ratio(b_t, self.chi0, self.sat_t, self.demag_c, self.chi_eff)


@scalar
def langevin_ratio(b_t: float, chi0: float, sat_t: float, demag_c: float, chi_eff: float
                   ) -> tuple[float, float]:
    """:meth:`LangevinLaw.ratio` of a law of these parameters (a scalar formula: the array
    allocator's tick kernel calls it, :mod:`sandbox.arrays.allocation`)."""
    chi = langevin_chi(b_t, chi0, sat_t, demag_c)
    h = 3.0 * chi0 * b_t / sat_t
    if h < 1e-9:  # the low-field limit: flat
        return chi / chi_eff, 0.0
    # chi = 3 chi0 L(x) / h with x + c L(x) = h: dchi/dh = 3 chi0 (L'(x) x_h / h - L / h^2)
    lx = chi * h / (3.0 * chi0)
    dl = langevin(h - demag_c * lx)[1]
    dchi_dh = 3.0 * chi0 * (dl / (1.0 + demag_c * dl) / h - lx / (h * h))
    return chi / chi_eff, dchi_dh * 3.0 * chi0 / sat_t / chi_eff


def newton1(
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


def svd2(a: float, b: float, c: float, d: float) -> tuple[float, float, float, float]:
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
    >>> svd2(3.0, 0.0, 0.0, 2.0)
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


# a named formula the two-marble map's kernel calls (sandbox.jit.scalar)
svd2 = scalar(svd2)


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
