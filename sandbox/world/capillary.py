"""Capillary laws of the floating marbles: Cheerios attraction and Washburn uptake.

Plain functions of SI floats: the formulas as written in the literature. The step's hot loop
(:mod:`sandbox.world.forces.capillary`, with its prefactor resolved once) is checked against
them by the force registry's parity test; the needle's uptake calls :func:`washburn_volume_m3`.

Cheerios law (Vella and Mahadevan, Am. J. Phys. 73 (2005) 817; physics notes), for two floating
spheres of radii ``R1``, ``R2`` whose centres are ``l`` apart::

    F(l) = 2 pi gamma Q1 Q2 K1(l / Lc) / Lc,   Q_i = R_i^3 Sigma_i / Lc^2,
    Sigma_i = (2 D_i - 1)/3 - cos(theta_i)/2 + cos(theta_i)^3/6,  D_i = rho_i / rho_water

For equal marbles this is the notes' ``2 pi gamma R B^(5/2) Sigma^2 K1(l/Lc)`` with
``B = R^2/Lc^2``; positive values attract.

Examples
--------
>>> lc = capillary_length_m(0.072, 998.0)
>>> round(lc * 1e3, 2)
2.71
>>> s = sigma(1.25, 150.0)
>>> f = cheerios_force_n(2 * 1.3365e-3, 1.3365e-3, 1.3365e-3, s, s, 0.072, lc)
>>> round(f * 1e6, 1)   # 10 uL pair at contact: 7.4 uN (physics notes)
7.4
"""

from __future__ import annotations

import math

from scipy.special import k1

from sandbox.physics import G_M_S2, capillary_length_m

__all__ = [
    "G_M_S2",
    "capillary_length_m",
    "cheerios_force_n",
    "cheerios_prefactor_n",
    "sigma",
    "washburn_volume_m3",
]


def sigma(density_ratio: float, contact_angle_deg: float) -> float:
    """Dimensionless buoyancy-wetting factor ``Sigma`` of the Cheerios law."""
    c = math.cos(math.radians(contact_angle_deg))
    return (2.0 * density_ratio - 1.0) / 3.0 - c / 2.0 + c**3 / 6.0


def cheerios_prefactor_n(
    r1_m: float,
    r2_m: float,
    sigma1: float,
    sigma2: float,
    surface_tension_n_m: float,
    capillary_length: float,
) -> float:
    """``2 pi gamma Q1 Q2 / Lc`` in N: the Cheerios force is this times ``K1(l / Lc)``."""
    lc = capillary_length
    return 2.0 * math.pi * surface_tension_n_m * r1_m**3 * r2_m**3 * sigma1 * sigma2 / lc**5


def cheerios_force_n(
    l_m: float,
    r1_m: float,
    r2_m: float,
    sigma1: float,
    sigma2: float,
    surface_tension_n_m: float,
    capillary_length: float,
) -> float:
    """Attraction (N, positive = towards each other) between two floating spheres ``l_m`` apart.

    Parameters
    ----------
    l_m : float
        Centre-to-centre distance in m (> 0).
    r1_m, r2_m : float
        Radii in m.
    sigma1, sigma2 : float
        :func:`sigma` of each marble.
    surface_tension_n_m : float
        Surface tension of the water in N/m.
    capillary_length : float
        Capillary length in m (:func:`capillary_length_m`).
    """
    pre = cheerios_prefactor_n(r1_m, r2_m, sigma1, sigma2, surface_tension_n_m, capillary_length)
    return pre * float(k1(l_m / capillary_length))


def washburn_volume_m3(
    t_s: float,
    bore_radius_m: float,
    surface_tension_n_m: float,
    wetting_angle_deg: float,
    viscosity_pa_s: float,
) -> float:
    """Volume taken up by a capillary of radius ``a`` after ``t_s`` (Washburn law), in m^3.

    ``l^2 = gamma a cos(theta) t / (2 mu)``, volume ``pi a^2 l``.

    Examples
    --------
    >>> v = washburn_volume_m3(1.0, 0.1e-3, 0.072, 20.0, 1e-3)
    >>> round(v * 1e9, 2)   # uL in the first second
    1.83
    """
    if t_s <= 0.0:
        return 0.0
    a = bore_radius_m
    l2 = (
        surface_tension_n_m
        * a
        * math.cos(math.radians(wetting_angle_deg))
        * t_s
        / (2.0 * viscosity_pa_s)
    )
    return math.pi * a * a * math.sqrt(l2)
