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
from typing import Any

from sandbox.physics import G_M_S2, capillary_length_m

__all__ = [
    "G_M_S2",
    "capillary_length_m",
    "cheerios_force_n",
    "cheerios_prefactor_n",
    "sigma",
    "washburn_volume_m3",
    "capillary_charge_m",
    "tapered_fill_rate_m2_s",
    "tapered_volume_m3",
    "tapered_length_m",
    "poiseuille_rate_m3_s",
    "pipette_radius_m",
    "pipette_volume_m3",
    "pipette_length_m",
    "pipette_resistance_pa_s_m3",
    "pipette_fill_rate_m2_s",
    "wall_meniscus_height_m",
    "wall_energy_j",
    "wall_force_n",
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


def k1(x: Any) -> Any:
    """``scipy.special.k1`` (the modified Bessel function K1), imported on first use: a run
    without capillarity does not load scipy.special (issue 15: start-up)."""
    global _K1
    if _K1 is None:
        from scipy.special import k1 as f

        _K1 = f
    return _K1(x)


_K1: Any = None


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


# ---------------------------------------------------------------- walls (issue 17)
def capillary_charge_m(radius_m: float, sigma_: float, capillary_length: float) -> float:
    """The marble's capillary charge ``Q = R^3 Sigma / Lc^2`` in m (Q > 0: it sinks in)."""
    return radius_m**3 * sigma_ / capillary_length**2


def wall_meniscus_height_m(contact_angle_deg: float, capillary_length: float) -> float:
    """Height of a vertical wall's own meniscus at the wall, m (> 0 rises: hydrophilic).

    ``h0 = Lc sqrt(2 (1 - sin theta))``, signed by ``cos theta`` (e.g. de Gennes, Brochard-
    Wyart and Quere, Capillarity and Wetting Phenomena, 2004, section 1.3); the profile is
    ``h0 exp(-s / Lc)`` (linearised).
    """
    th = math.radians(contact_angle_deg)
    return math.copysign(capillary_length * math.sqrt(2.0 * (1.0 - math.sin(th))), math.cos(th))


def wall_energy_j(
    s_m: float,
    q_m: float,
    h0_m: float,
    surface_tension_n_m: float,
    capillary_length: float,
    image: bool = True,
) -> float:
    """Capillary energy of a marble of charge ``Q`` at distance ``s`` from a vertical wall, J.

    Linear superposition (Kralchevsky and Nagayama 2000; Vella and Mahadevan 2005): the marble
    in the wall's meniscus ``E = 2 pi gamma Q h0 exp(-s / Lc)`` (a sinking marble, Q > 0, is
    pushed down a rising meniscus: away from a hydrophilic wall), and, for a wall that keeps its
    contact angle, the interaction with its mirror image at ``2 s``, half the pair energy:
    ``-pi gamma Q^2 K0(2 s / Lc)`` (always attractive).
    """
    from scipy.special import k0

    e = 2.0 * math.pi * surface_tension_n_m * q_m * h0_m * math.exp(-s_m / capillary_length)
    if image:
        e -= math.pi * surface_tension_n_m * q_m * q_m * float(k0(2.0 * s_m / capillary_length))
    return e


def wall_force_n(
    s_m: float,
    q_m: float,
    h0_m: float,
    surface_tension_n_m: float,
    capillary_length: float,
    image: bool = True,
) -> float:
    """``-dE/ds`` of :func:`wall_energy_j`: force along the wall's normal, N (> 0: away)."""
    lc = capillary_length
    f = 2.0 * math.pi * surface_tension_n_m * q_m * h0_m * math.exp(-s_m / lc) / lc
    if image:
        f -= 2.0 * math.pi * surface_tension_n_m * q_m * q_m * float(k1(2.0 * s_m / lc)) / lc
    return f


# ---------------------------------------------------------------- needle laws (issue 17)
def tapered_volume_m3(l_m: float, tip_radius_m: float, taper: float) -> float:
    """Volume of a conical bore ``a(l) = a0 + k l`` filled to ``l``, m^3 (``k = taper``).

    ``pi l (a^2 + a a0 + a0^2) / 3`` (the frustum; ``pi a0^2 l`` for ``k = 0``).
    """
    a0 = tip_radius_m
    a = a0 + taper * l_m
    return math.pi * l_m * (a * a + a * a0 + a0 * a0) / 3.0


def tapered_length_m(volume_m3: float, tip_radius_m: float, taper: float) -> float:
    """Inverse of :func:`tapered_volume_m3`: the filled length of a volume, m."""
    a0 = tip_radius_m
    if taper == 0.0:
        return volume_m3 / (math.pi * a0 * a0)
    a = (a0**3 + 3.0 * taper * volume_m3 / math.pi) ** (1.0 / 3.0)
    return (a - a0) / taper


def tapered_fill_rate_m2_s(
    l_m: float,
    tip_radius_m: float,
    taper: float,
    surface_tension_n_m: float,
    wetting_angle_deg: float,
    viscosity_pa_s: float,
) -> float:
    """``d(l^2)/dt`` of capillary uptake into a conical bore, m^2/s.

    Lubrication flow in the filled length (resistance ``int 8 mu / (pi a^4) ds``) driven by the
    capillary pressure ``2 gamma cos(theta) / a(l)`` at the meniscus:
    ``d(l^2)/dt = 3 gamma cos(theta) a0^3 / (2 mu (a^2 + a a0 + a0^2))``, finite at ``l = 0``
    and the Washburn law ``gamma a0 cos(theta) / (2 mu)`` for ``k = 0`` (physics notes:
    the uptake slows as the meniscus enters the wider shank).
    """
    a0 = tip_radius_m
    a = a0 + taper * l_m
    c = math.cos(math.radians(wetting_angle_deg))
    return (
        3.0 * surface_tension_n_m * c * a0**3 / (2.0 * viscosity_pa_s * (a * a + a * a0 + a0 * a0))
    )


def poiseuille_rate_m3_s(
    bore_radius_m: float, pressure_pa: float, viscosity_pa_s: float, length_m: float
) -> float:
    """Pump-driven Poiseuille flow ``pi a^4 dP / (8 mu L)`` through the bore, m^3/s."""
    return math.pi * bore_radius_m**4 * pressure_pa / (8.0 * viscosity_pa_s * length_m)


# ---------------------------------------------------------------- the pulled pipette (issue 27)
# A pipette pulled from a capillary of bore radius A: a cone from the tip radius a0 over the
# pull length lp, then the capillary's straight bore. l is the filled length from the tip.
def pipette_radius_m(
    l_m: float, tip_radius_m: float, bore_radius_m: float, pull_m: float
) -> float:
    """Bore radius at ``l_m`` from the tip, m: ``a0 + (A - a0) l / lp`` in the cone, then ``A``."""
    if l_m >= pull_m:
        return bore_radius_m
    return tip_radius_m + (bore_radius_m - tip_radius_m) * (l_m / pull_m)


def pipette_volume_m3(
    l_m: float, tip_radius_m: float, bore_radius_m: float, pull_m: float
) -> float:
    """Volume of the pipette's bore from the tip to ``l_m``, m^3: the cone's frustum
    ``pi l (a^2 + a a0 + a0^2) / 3`` up to ``lp``, then ``pi A^2 (l - lp)``."""
    a0, big = tip_radius_m, bore_radius_m
    lc = min(l_m, pull_m)
    a = pipette_radius_m(lc, a0, big, pull_m)
    v = math.pi * lc * (a * a + a * a0 + a0 * a0) / 3.0
    if l_m > pull_m:
        v += math.pi * big * big * (l_m - pull_m)
    return v


def pipette_length_m(
    volume_m3: float, tip_radius_m: float, bore_radius_m: float, pull_m: float
) -> float:
    """Inverse of :func:`pipette_volume_m3`: the filled length of a volume, m."""
    a0, big = tip_radius_m, bore_radius_m
    cone = pipette_volume_m3(pull_m, a0, big, pull_m)
    if volume_m3 >= cone:
        return pull_m + (volume_m3 - cone) / (math.pi * big * big)
    k = (big - a0) / pull_m
    if k == 0.0:
        return volume_m3 / (math.pi * a0 * a0)
    a = (a0**3 + 3.0 * k * volume_m3 / math.pi) ** (1.0 / 3.0)
    return min((a - a0) / k, pull_m)


def pipette_resistance_pa_s_m3(
    l_m: float, tip_radius_m: float, bore_radius_m: float, pull_m: float, viscosity_pa_s: float
) -> float:
    """Hydraulic resistance of the filled length, Pa s / m^3: ``int_0^l 8 mu / (pi a(s)^4) ds``.

    In the cone (``a = a0 + k s``, ``k = (A - a0) / lp``) the integral is
    ``8 mu (1/a0^3 - 1/a^3) / (3 pi k) = 8 mu l (a^2 + a a0 + a0^2) / (3 pi a0^3 a^3)`` (the
    second form has no ``1/k``); beyond the cone add ``8 mu (l - lp) / (pi A^4)``.
    """
    a0, big, mu = tip_radius_m, bore_radius_m, viscosity_pa_s
    lc = min(l_m, pull_m)
    a = pipette_radius_m(lc, a0, big, pull_m)
    r = 8.0 * mu * lc * (a * a + a * a0 + a0 * a0) / (3.0 * math.pi * a0**3 * a**3)
    if l_m > pull_m:
        r += 8.0 * mu * (l_m - pull_m) / (math.pi * big**4)
    return r


def pipette_fill_rate_m2_s(
    l_m: float,
    tip_radius_m: float,
    bore_radius_m: float,
    pull_m: float,
    surface_tension_n_m: float,
    wetting_angle_deg: float,
    viscosity_pa_s: float,
    drive_pa: float = 0.0,
) -> float:
    """``d(l^2)/dt`` of the tapered-bore Washburn law in the pulled pipette, m^2/s.

    Lucas-Washburn with the pipette's own resistance. The liquid column of length ``l`` is in
    lubrication (Poiseuille) flow, so the flow rate is the pressure over the resistance of the
    filled length, ``Q = dP / R(l)`` (:func:`pipette_resistance_pa_s_m3`: the cone plus the
    cylinder). The pressure is the capillary pressure of the meniscus where it stands,
    ``2 gamma cos(theta) / a(l)``, plus ``drive_pa`` at the tip (the marble's Laplace
    pressure ``2 gamma / R``, or an applied pressure). The meniscus advances at
    ``dl/dt = Q / (pi a(l)^2)``, so ``d(l^2)/dt = 2 l dP / (pi a^2 R)``: finite at ``l = 0``
    (``R ~ 8 mu l / (pi a0^4)`` there, giving ``dP a0^2 / (4 mu)``; for ``dP = 2 gamma cos / a0``
    that is Washburn's ``gamma a0 cos(theta) / (2 mu)``). In the cone this is
    ``3 dP a0^3 a / (4 mu (a^2 + a a0 + a0^2))``; in the straight bore the column's inertia is
    neglected (Reynolds numbers below 1e-2 here).
    """
    a0 = tip_radius_m
    a = pipette_radius_m(l_m, a0, bore_radius_m, pull_m)
    dp = 2.0 * surface_tension_n_m * math.cos(math.radians(wetting_angle_deg)) / a + drive_pa
    if l_m <= pull_m:
        return 3.0 * dp * a0**3 * a / (4.0 * viscosity_pa_s * (a * a + a * a0 + a0 * a0))
    r = pipette_resistance_pa_s_m3(l_m, a0, bore_radius_m, pull_m, viscosity_pa_s)
    return 2.0 * l_m * dp / (math.pi * a * a * r)
