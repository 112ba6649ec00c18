"""Default parameters: frozen dataclasses with units, ranges and sources.

Every parameter is a field of a frozen dataclass *block*; its metadata holds the unit, the
allowed range, a one-line description and where the default comes from. A whole run is
described by one :class:`Params` tree, addressed with dotted keys (``marble.volume_m3``),
loadable from TOML or JSON, overridable with ``key=value`` strings, and dumped to
``params.json`` so a run can be reproduced bit for bit.

The defaults are chosen together (see ``docs/parameters.md``): with them the paper's
trajectory ``x_d = 3 sin(2 pi t / 50) cm`` is feasible in all three setups within the paper's
actuator ranges, and no magnet captures the marble inside its crossover distance.

Examples
--------
>>> p = default_params()
>>> p.marble.radius_m
0.0015
>>> q = override(p, {"coil.fixed_current_a": "1.2"})
>>> q.coil.fixed_current_a
1.2
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from sandbox.errors import ConfigError, ParameterError, UnknownParameterError, describe_range
from sandbox.physics import MU0 as MU0  # re-exported: older code imports it from here
from sandbox.physics import (
    drag_coefficient_n_s_per_m,
    effective_susceptibility,
    sphere_radius_m,
)


def p(
    default: Any,
    unit: str,
    doc: str,
    source: str,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    choices: tuple[str, ...] | None = None,
) -> Any:
    """A parameter field: default plus metadata (unit, range or choices, doc, source)."""
    meta = dict(
        unit=unit,
        doc=doc,
        source=source,
        lo=lo,
        hi=hi,
        lo_open=lo_open,
        hi_open=hi_open,
        choices=choices,
    )
    return field(default=default, metadata=meta)


class Block:
    """Mixin for parameter blocks: validates every field against its metadata."""

    _prefix = ""

    def __post_init__(self) -> None:
        for f in fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            m = f.metadata
            if not m:
                continue
            name = f"{self._prefix}.{f.name}" if self._prefix else f.name
            if m["choices"] is not None:
                if v not in m["choices"]:
                    raise ParameterError(name, v, "", "one of " + ", ".join(m["choices"]))
                continue
            if isinstance(v, bool):
                continue
            if isinstance(v, (int, float)):
                if not math.isfinite(float(v)):
                    raise ParameterError(name, v, m["unit"], "a finite number")
                lo, hi = m["lo"], m["hi"]
                bad = (lo is not None and (v < lo or (m["lo_open"] and v == lo))) or (
                    hi is not None and (v > hi or (m["hi_open"] and v == hi))
                )
                if bad:
                    rng = describe_range(lo, hi, m["lo_open"], m["hi_open"])
                    raise ParameterError(name, v, m["unit"], rng)


@dataclass(frozen=True)
class FerrofluidMarble(Block):
    """The ferrofluid marble (FM): a ferrofluid droplet coated in hydrophobic powder."""

    _prefix = "marble"
    volume_m3: float = p(
        4.0 / 3.0 * math.pi * 1.5e-3**3,
        "m^3",
        "liquid volume of the marble (14.1 uL, radius 1.5 mm)",
        "physics notes, reference parameter set (R = 1.5 mm)",
        0.0,
        1e-6,
        True,
    )
    density_kg_m3: float = p(
        1200.0,
        "kg/m^3",
        "density of the ferrofluid core",
        "physics notes: EMG 70x datasheets 1100-1290",
        100.0,
        20000.0,
    )
    chi: float = p(
        1.5,
        "1",
        "intrinsic SI volume susceptibility chi0 of the ferrofluid",
        "EMG 707 datasheet 1.51 (physics notes); gives chi_eff = 1.0",
        0.0,
        100.0,
    )
    demagnetisation: bool = p(
        True, "", "use chi_eff = 3 chi / (3 + chi) for a sphere", "physics notes, Eq 3 check"
    )
    magnetisation: str = p(
        "langevin",
        "",
        "Langevin saturation M = Ms L(3 chi0 H_in / Ms) with the sphere's demagnetisation "
        "(H_in = H0 - M/3, solved self-consistently; chi_eff at low field), or linear "
        "M = chi_eff H0",
        "Rosensweig, Ferrohydrodynamics (1985) ch. 2 (Langevin law of a dilute ferrofluid); "
        "sphere factor N = 1/3; physics notes: M/M_linear 0.99 at 2 mT, 0.92 at 5 mT, 0.75 at "
        "10 mT, 0.47 at 20 mT with EMG 707's chi0 and Ms; issue 17 item 4 (on by default, "
        "linear overstates the force 19.5x at 0.21 T near a magnet)",
        choices=("linear", "langevin"),
    )
    saturation_t: float = p(
        0.011,
        "T",
        "saturation magnetisation mu0 Ms (Langevin law)",
        "EMG 707 datasheet 11 mT (physics notes)",
        0.0,
        2.0,
        True,
    )
    beta: float = p(
        1.0,
        "1",
        "friction correction factor of Eq 2",
        "physics notes reference set; measured values vary (Ooi 2016)",
        0.0,
        1e4,
        True,
    )
    viscosity_pa_s: float = p(
        1.0e-3,
        "Pa s",
        "dynamic viscosity mu of Eq 2",
        "water, 1.0 mPa s (physics notes)",
        0.0,
        10.0,
        True,
    )
    contact_angle_deg: float = p(
        150.0,
        "deg",
        "apparent contact angle with the water (capillarity)",
        "physics notes, Cheerios figures (theta = 150 deg)",
        90.0,
        180.0,
    )

    @property
    def radius_m(self) -> float:
        """Radius of the spherical marble in m."""
        return round(sphere_radius_m(self.volume_m3), 15)

    @property
    def mass_kg(self) -> float:
        """Mass in kg."""
        return self.density_kg_m3 * self.volume_m3

    @property
    def chi_eff(self) -> float:
        """Effective susceptibility (demagnetising factor 1/3 when switched on)."""
        return effective_susceptibility(self.chi, self.demagnetisation)

    @property
    def drag_n_s_per_m(self) -> float:
        """Drag coefficient c = 6 pi beta R mu of Eq 2, in N s / m."""
        return drag_coefficient_n_s_per_m(self.beta, self.radius_m, self.viscosity_pa_s)


@dataclass(frozen=True)
class LiquidMarble(Block):
    """A non-magnetic liquid marble (water in PTFE powder) for the carry task."""

    _prefix = "liquid"
    volume_m3: float = p(
        4.0 / 3.0 * math.pi * 1.5e-3**3,
        "m^3",
        "volume (14.1 uL, R = 1.5 mm)",
        "chosen equal to the FM, as in Fig 10a",
        0.0,
        1e-6,
        True,
    )
    density_kg_m3: float = p(998.0, "kg/m^3", "density (water core)", "water", 100.0, 20000.0)
    beta: float = p(1.0, "1", "friction correction factor", "same as the FM", 0.0, 1e4, True)
    viscosity_pa_s: float = p(1.0e-3, "Pa s", "viscosity in Eq 2", "water", 0.0, 10.0, True)
    contact_angle_deg: float = p(
        150.0,
        "deg",
        "apparent contact angle with the water",
        "physics notes (PTFE-coated marble)",
        90.0,
        180.0,
    )


@dataclass(frozen=True)
class Coil(Block):
    """Helmholtz coils: calibration, limits, electrical model, optional finite-loop geometry."""

    _prefix = "coil"
    k_t_per_a: float = p(
        1.817e-3,
        "T/A",
        "calibration B = k I along z in the workspace",
        "paper Eq 13 (1.817 mT/A, R^2 = 0.9771)",
        0.0,
        1.0,
        True,
    )
    max_current_a: float = p(
        2.0,
        "A",
        "current limit of the driver (+-)",
        "chosen: above the paper's -1 .. +1.2 A range",
        0.0,
        50.0,
        True,
    )
    fixed_current_a: float = p(
        1.5, "A", "constant current in Setups 2 and 3", "physics notes reference set", -50.0, 50.0
    )
    resistance_ohm: float = p(
        2.0,
        "ohm",
        "resistance of the coil pair (energy I^2 R)",
        "chosen: about 2 x 200 turns of 1 mm copper at R = 10 cm",
        0.0,
        1e3,
        True,
    )
    inductance_h: float = p(
        0.01,
        "H",
        "inductance; current lags its command with L/R",
        "chosen: L/R = 5 ms, fast against the 33 ms camera period",
        0.0,
        10.0,
    )
    slew_a_per_s: float = p(
        20.0,
        "A/s",
        "slew-rate limit of the current driver",
        "chosen: a typical linear driver; matches the firmware default",
        0.0,
        1e4,
        True,
    )
    model: str = p(
        "uniform",
        "",
        "plant coil model: uniform field k I, or finite loops",
        "uniform is the paper's assumption",
        choices=("uniform", "loops"),
    )
    loop_radius_m: float = p(
        0.50,
        "m",
        "radius of each coil of the pair (loops model; Helmholtz spacing = radius)",
        "chosen large against the workspace (issue 17 item 4): at 1.5 A the coil's own "
        "gradient pulls the marble 0.29 nN at x = 5 cm (0.3 % of the ~100 nN control forces; "
        "236 nN with R = 0.10 m) and B_z falls 0.05 % at the channel ends (43 % with 0.10 m)",
        0.0,
        10.0,
        True,
    )
    turns: int = p(
        1010,
        "1",
        "turns per coil (loops model)",
        "chosen so 0.7155 mu0 N / R = 1.8163 mT/A, coil.k_t_per_a to 0.04 % (physics notes)",
        1,
        100000,
    )


@dataclass(frozen=True)
class Magnets(Block):
    """The permanent magnet(s) in the water plane, beside the channel ends."""

    _prefix = "magnets"
    moment_a_m2: float = p(
        3.25,
        "A m^2",
        "moment of the Setup 1/2 magnet; Setup 3 uses two of half",
        "physics notes: about a 20 x 10 mm N42 cylinder",
        0.0,
        1e3,
        True,
    )
    distance_m: float = p(
        0.10,
        "m",
        "distance of each magnet from the workspace centre",
        "physics notes: 6 cm captured the marble, 10 cm works",
        0.0,
        10.0,
        True,
    )
    housing_half_m: float = p(
        0.01,
        "m",
        "half size of the magnet housing (an obstacle)",
        "chosen: a 20 mm magnet in its mount",
        0.0,
        1.0,
        True,
    )
    servo_rate_deg_s: float = p(
        300.0, "deg/s", "servo slew rate", "chosen: hobby servo 60 deg / 0.2 s", 0.0, 1e5, True
    )
    servo_hold_w: float = p(
        0.05,
        "W",
        "servo power while holding (energy model)",
        "chosen: about 10 mA at 5 V",
        0.0,
        100.0,
    )
    servo_move_j_per_deg: float = p(
        2e-4,
        "J/deg",
        "servo energy per degree turned",
        "chosen: 1 W at 300 deg/s under load, order of magnitude",
        0.0,
        1.0,
    )
    model: str = p(
        "dipole",
        "",
        "plant magnet model: point dipole or finite cylinder (both closed forms)",
        "the paper's Eq 4 and 6 are the dipole; the cylinder: Derby & Olbert, AJP 78 (2010) 229",
        choices=("dipole", "cylinder"),
    )
    diameter_m: float = p(
        0.02,
        "m",
        "cylinder diameter (cylinder model; the moment fixes the polarisation)",
        "physics notes: a 20 x 10 mm N42 cylinder gives about 3.25 A m^2",
        0.0,
        1.0,
        True,
    )
    length_m: float = p(
        0.01,
        "m",
        "cylinder length along the moment (Setup 3's half-moment magnets are half as long)",
        "physics notes",
        0.0,
        1.0,
        True,
    )


@dataclass(frozen=True)
class FieldTable(Block):
    """Tabulated exact fields: the fast path of ``magnets.model = cylinder`` and
    ``coil.model = loops`` (issue 17; :mod:`sandbox.magnetics.fieldtable`)."""

    _prefix = "field_table"
    mode: str = p(
        "tabulated",
        "",
        "finite cylinder / loop fields: interpolated from tables made at set-up (C kernel), "
        "or evaluated directly every step (numpy, the reference)",
        "issue 17: the tables agree with the direct fields to 1e-4 in force over "
        "-5 cm <= x <= 5 cm and 1e-3 up to the housings (tests/magnetics/test_mag_fieldtable.py)",
        choices=("tabulated", "direct"),
    )
    half_length_m: float = p(
        0.09,
        "m",
        "the tables cover -L <= x <= L for this L; at least channel.half_length_m",
        "chosen: the default channel",
        0.0,
        10.0,
        True,
    )
    half_width_m: float = p(
        1.8e-3,
        "m",
        "the tables cover -W <= y <= W for this W; at least channel.width_m / 2",
        "chosen: the default channel",
        0.0,
        1.0,
        True,
    )
    step_rel: float = p(
        0.01,
        "1",
        "magnet table step in ln(rho) and z/rho (a fraction of the distance from the magnet)",
        "chosen: cubic interpolation error about (step)^4, 1e-6 in force at 1.5 mm from a housing",
        1e-4,
        0.1,
    )


@dataclass(frozen=True)
class Channel(Block):
    """The water pool: a straight channel along x, seen from above."""

    _prefix = "channel"
    width_m: float = p(
        3.6e-3,
        "m",
        "channel width (a little over a marble diameter)",
        "chosen: 1.2 x the default marble diameter",
        0.0,
        1.0,
        True,
    )
    half_length_m: float = p(
        0.09,
        "m",
        "channel runs from -L to +L; end walls there",
        "chosen: up to the magnet housings at 10 cm - 1 cm",
        0.0,
        10.0,
        True,
    )
    surface_tension_n_m: float = p(
        0.072, "N/m", "water surface tension", "physics notes", 0.0, 1.0, True
    )
    water_density_kg_m3: float = p(998.0, "kg/m^3", "water density", "physics notes", 100.0, 2e4)


@dataclass(frozen=True)
class Capillary(Block):
    """Capillary attraction (Cheerios law) and attachment of touching marbles."""

    _prefix = "capillary"
    enabled: bool = p(True, "", "capillary attraction between floating marbles", "physics notes")
    scale: float = p(
        1.0,
        "1",
        "multiplier on the Cheerios law",
        "1: the law of Vella and Mahadevan (2005) with each marble's own radius, density and "
        "contact angle, unscaled (9.25 uN at contact for the default pair); no measured "
        "figure for powder-coated marbles is known that would scale it",
        0.0,
        10.0,
    )
    cutoff_m: float = p(
        0.04,
        "m",
        "range beyond which the attraction is dropped",
        "derived (issue 27 item 3): what the cut drops must move no floating marble 0.1 mm in a "
        "run. For the strongest default pair (two FMs) F(4 cm) = 2.9e-12 N (K1(14.7)), which "
        "moves the least-dragged marble (Stokes, beta 1, c = 2.8e-5 N s/m) at most "
        "F T / c = 0.06 mm in 600 s (0.01 mm in the carry's 110 s). Format <= 3: 0.016 (6 Lc), "
        "whose dropped 33 nN moved a marble 1.2 mm/s and set the carry's result "
        "(tests/world/test_world_capillary.py checks the bound for every scenario)",
        0.0,
        1.0,
        True,
    )
    attach: bool = p(True, "", "touching marbles stick until pulled apart", "issue 3")
    # issue 17 item 3: the bond stands for the attraction at contact, so the pull-off is it
    pull_off_model: str = p(
        "contact",
        "",
        "contact: a bond breaks when its tension exceeds the pair's own Cheerios attraction at "
        "contact (R1 + R2), plus pull_off_n; fixed: at pull_off_n alone",
        "contact: two touching floating marbles are held only by their menisci (Vella and "
        "Mahadevan 2005), so a pull above the attraction at contact separates them for good "
        "(the law falls with distance); fixed is the format-1 behaviour",
        choices=("contact", "fixed"),
    )
    pull_off_n: float = p(
        0.0,
        "N",
        "pull-apart force that breaks an attachment (fixed), or adhesion of the powder shells "
        "added to the attraction at contact (contact)",
        "0 in contact mode: no measured adhesion of PTFE-coated marbles beyond their menisci",
        0.0,
        1.0,
    )
    # issue 17 item 3: the bond breaks when its tension does, not 0.2 s later
    bond_filter_s: float = p(
        0.01,
        "s",
        "low-pass time constant of the bond tension compared with the pull-off (0: unfiltered)",
        "numerical: three 3.3 ms steps. It rejects the one-step jerk of taking up the contact "
        "slack (a step pull of 98 % of the pull-off does not break the bond; unfiltered, 90 % "
        "does and the pair snaps back), and the bond breaks within about 10 ms of its tension "
        "crossing the pull-off. Format 1 used the needle's 0.2 s, which broke the carry's "
        "bond 0.07 s late, at 4.8 times the pull-off (here 1.14) and 0.17 instead of 0.09 m/s",
        0.0,
        1.0,
    )


@dataclass(frozen=True)
class Needle(Block):
    """The microneedle for the extract task (a static segment along x, tip towards -x).

    The default is the paper's (section 3.3.3): a pipette pulled (Sutter P-97) from
    borosilicate capillary glass of 1.6 mm outer diameter to a 20-50 um tip, which takes up
    the whole core. Its bore is a cone from ``tip_radius_m`` to the capillary's bore
    ``capillary_id_m / 2`` over ``pull_length_m``, then the capillary's straight bore up to
    ``length_m``; what it holds follows from that geometry (``mode = pipette``).
    """

    _prefix = "needle"
    tip_x_m: float = p(
        0.04,
        "m",
        "x of the needle tip",
        "chosen: the right magnet at 180 deg presses the marble on with 1.34 uN there, above "
        "the penetration threshold; closer to it the approach runs inside its capture range",
        -10.0,
        10.0,
    )
    length_m: float = p(
        0.05,
        "m",
        "length of the needle from its tip (mode pipette: the taper plus the capillary beyond)",
        "half a 10 cm capillary (the standard length of pipette glass, e.g. Sutter's BF150-86-10"
        "): the P-97 pulls one capillary into two pipettes",
        0.0,
        1.0,
        True,
    )
    tip_radius_m: float = p(
        15e-6, "m", "inner radius of the tip", "paper: tip diameter 20-50 um", 0.0, 1e-2, True
    )
    # issue 27 item 1: the pulled pipette's geometry
    pull_length_m: float = p(
        6e-3,
        "m",
        "length of the taper from the tip to the capillary's full bore (mode pipette)",
        "chosen within the few-mm tapers a P-97 gives 20-50 um tips (Sutter's pipette cookbook: "
        "short tapers of about 3-8 mm); the uptake time grows about in proportion to it",
        0.0,
        1.0,
        True,
    )
    capillary_od_m: float = p(
        1.6e-3,
        "m",
        "outer diameter of the capillary the pipette is pulled from (the tip keeps its ratio "
        "to capillary_id_m)",
        "paper, section 3.3.3: capillary glass of 1.6 mm outer diameter",
        0.0,
        0.1,
        True,
    )
    capillary_id_m: float = p(
        0.86e-3,
        "m",
        "inner diameter of the capillary: the bore beyond the taper (mode pipette)",
        "supplier catalogue: Sutter Instrument borosilicate standard wall BF150-86-10, 0.86 mm "
        "ID (1.5 mm OD); the paper's 1.6 mm OD glass is not specified further, and the physics "
        "notes give 0.86-1.2 mm ID for 1.5-1.6 mm OD (the smallest bore: 5.8 uL per cm)",
        0.0,
        0.1,
        True,
    )
    liquid_viscosity_pa_s: float = p(
        5e-3,
        "Pa s",
        "viscosity of the ferrofluid core in the uptake (mode pipette)",
        "Ferrotec EMG 70x datasheets: below 5 mPa s (physics notes); the bound, so the uptake "
        "time is an upper estimate (it scales with the viscosity)",
        0.0,
        10.0,
        True,
    )
    liquid_surface_tension_n_m: float = p(
        0.072,
        "N/m",
        "surface tension of the ferrofluid core: capillary and Laplace pressures of the uptake, "
        "the penetration threshold (mode pipette, penetration_model laplace)",
        "water's 72 mN/m (physics notes): the EMG datasheets give none for the water-based "
        "fluid; a surfactant lowers it, which slows the uptake and lowers the threshold in "
        "proportion",
        0.0,
        1.0,
        True,
    )
    penetration_model: str = p(
        "laplace",
        "",
        "laplace: the tip breaks through when it presses harder than the core's Laplace "
        "pressure 2 gamma / R over its end face pi r_o^2 (r_o = tip_radius_m capillary_od_m / "
        "capillary_id_m); fixed: at penetration_n",
        "laplace, derived: a liquid marble is a drop of effective surface tension about the "
        "liquid's (Aussillous and Quere 2006), so a flat tip indents it once its pressure "
        "exceeds the core's, and the wetting glass then draws the liquid through the shell; "
        "0.24 uN for the defaults. No measured value exists (physics notes); fixed is the "
        "format-1/2 behaviour",
        choices=("laplace", "fixed"),
    )
    penetration_n: float = p(
        1.0e-6,
        "N",
        "contact force that breaks the powder shell (penetration_model fixed)",
        "chosen below the maximum pressing force at the tip; the wetting "
        "bound 2 pi a gamma is 4.5-11 uN (physics notes)",
        0.0,
        1.0,
        True,
    )
    mode: str = p(
        "pipette",
        "",
        "uptake law after penetration: the pulled pipette (tapered-bore Washburn law, cone "
        "then capillary, with the core's Laplace pressure), constant rate, Washburn in the "
        "bore washburn_radius_m, Washburn in a bore tapering from tip_radius_m to "
        "washburn_radius_m over length_m, or Poiseuille flow driven by a pump",
        "pipette: issue 27 (the paper's needle, section 3.3.3); the others issue 3 and physics "
        "notes (issue 17 item 9)",
        choices=("pipette", "constant", "washburn", "tapered", "poiseuille"),
    )
    rate_m3_s: float = p(
        0.5e-9,
        "m^3/s",
        "constant uptake rate (0.5 uL/s, mode constant)",
        "chosen: a 14 uL core in about 30 s",
        0.0,
        1e-3,
        True,
    )
    washburn_radius_m: float = p(
        0.1e-3,
        "m",
        "effective bore radius for the Washburn law (modes washburn, tapered, poiseuille, "
        "constant's capacity)",
        "chosen: the shank, not the 15 um tip (which would take days)",
        0.0,
        1e-2,
        True,
    )
    wetting_angle_deg: float = p(
        20.0, "deg", "contact angle of ferrofluid on glass", "physics notes", 0.0, 89.0
    )
    pump_pressure_pa: float = p(
        1000.0,
        "Pa",
        "pressure difference of the pump (mode poiseuille): Q = pi a^4 dP / (8 mu length)",
        "physics notes (Poiseuille with a pump); 1 kPa an estimate for a syringe pump",
        0.0,
        1e6,
        True,
    )
    finite_capacity: bool = p(
        True,
        "",
        "the needle holds its bore volume (mode pipette: the cone plus the capillary; "
        "tapered: the cone from tip_radius_m to washburn_radius_m; otherwise pi a^2 length, "
        "a = washburn_radius_m); uptake stops when full",
        "on: the paper's pipette holds 26.8 uL (1.2 uL in the taper), the 14.1 uL core fits; "
        "a 2 cm needle of 100 um bore holds 0.63 uL (issue 17 item 9); off is an ideal sink",
    )
    prefill_m3: float = p(
        0.0,
        "m^3",
        "liquid already in the needle before penetration (finite capacity)",
        "an empty needle",
        0.0,
        1e-3,
    )

    @property
    def tip_outer_radius_m(self) -> float:
        """Outer radius of the tip, m: a pulled pipette keeps its capillary's OD/ID ratio."""
        return self.tip_radius_m * self.capillary_od_m / self.capillary_id_m

    def penetration_threshold_n(self, marble_radius_m: float) -> float:
        """The pressing force that breaks the shell of a marble of this radius, N."""
        if self.penetration_model == "fixed":
            return self.penetration_n
        laplace_pa = 2.0 * self.liquid_surface_tension_n_m / marble_radius_m
        return laplace_pa * math.pi * self.tip_outer_radius_m**2


@dataclass(frozen=True)
class Camera(Block):
    """The camera model: what the controller sees."""

    _prefix = "camera"
    fps: float = p(30.0, "1/s", "frame rate (the control rate)", "issue 3 default", 1.0, 10000.0)
    latency_frames: int = p(
        1,
        "1",
        "frames between exposure and the controller seeing it",
        "physics notes reference model",
        0,
        100,
    )
    pixel_size_m: float = p(
        1.0e-4,
        "m",
        "pixel size on the water (positions are quantised)",
        "chosen: 640 px over 64 mm",
        0.0,
        1e-2,
    )
    noise_std_m: float = p(
        0.2e-3, "m", "Gaussian position noise (1 sigma)", "physics notes reference model", 0.0, 1e-2
    )
    # rendered camera (issue 17): the world renders each frame and hardware/'s tracker
    # measures it (noise_std_m and pixel_size_m are then not used)
    model: str = p(
        "ideal",
        "",
        "ideal: truth + Gaussian noise + quantisation; rendered: an image per frame, "
        "measured by the rig's tracker",
        "ideal is the physics notes' reference model",
        choices=("ideal", "rendered"),
    )
    image_width_px: int = p(
        1024, "px", "rendered image width (the whole channel)", "the emulator's 1024 x 128", 16,
        8192,
    )
    image_height_px: int = p(128, "px", "rendered image height", "the emulator's", 16, 8192)
    image_noise_std: float = p(
        3.0, "grey levels", "sensor noise of the rendered image", "the emulator's default",
        0.0, 100.0,
    )
    optics_blur_px: float = p(
        0.8, "px", "optical blur (Gaussian sigma)", "the emulator's default", 0.0, 20.0
    )
    exposure_s: float = p(
        0.0,
        "s",
        "exposure time: a moving marble is smeared over v t_exp (0 = instantaneous)",
        "rig preset 10 ms: a webcam's auto exposure indoors (1/100 s)",
        0.0,
        1.0,
    )
    jitter_std_s: float = p(
        0.0,
        "s",
        "frame-time jitter: each exposure happens at t_k + N(0, jitter) (1 sigma)",
        "rig preset 2 ms: USB webcam frame timing, order of magnitude",
        0.0,
        0.1,
    )
    drop_prob: float = p(
        0.0,
        "1",
        "probability that a frame is dropped (the loop holds its command)",
        "rig preset 1 %: estimate",
        0.0,
        1.0,
        hi_open=True,
    )


@dataclass(frozen=True)
class Control(Block):
    """PI + feed-forward controller of Eq 14 (gains in units of the drag coefficient c)."""

    _prefix = "control"
    kp_per_c: float = p(
        -2.0,
        "1/s",
        "kp = kp_per_c * c (N/m); negative: e = x - x_d",
        "physics notes reference set kp = -2c",
        -1e4,
        0.0,
    )
    ki_per_c: float = p(
        -1.0,
        "1/s^2",
        "ki = ki_per_c * c (N/(m s)); negative",
        "physics notes reference set ki = -c",
        -1e4,
        0.0,
    )
    feedforward: bool = p(True, "", "add C xd' + m xd'' (Eq 14)", "paper Eq 14")
    anti_windup: bool = p(True, "", "freeze the integral while the actuator saturates", "issue 4")
    anti_windup_rounding: bool = p(
        False,
        "",
        "let the anti-windup see every desired-achieved difference, rounding and unsaturated "
        "ticks too (runs written before 85776bb did; replays only)",
        "85776bb",
    )
    integral_limit_n: float = p(
        1e-6,
        "N",
        "clamp on |ki * integral|",
        "chosen: ~the largest force of the layout",
        0.0,
        1.0,
        True,
    )
    # --- controllers beyond PI + FF (issue 16; sandbox/control/, docs/controllers.md) ---
    kind: str = p(
        "pi_ff",
        "",
        "controller: pi_ff, pid, lqi, smc, mpc, or a user class as package.module:Class",
        "paper Eq 14 (pi_ff); issue 16",
    )
    map: str = p(
        "paper",
        "",
        "actuation map: the paper's simplified model, the full on-axis model (the magnet's own "
        "field included, closed form), or the full vector model solved numerically",
        "paper Eq 8-18; issue 16",
        choices=("paper", "axis", "vector"),
    )
    kd_per_c: float = p(
        -1.0,
        "1",
        "pid: kd = kd_per_c * c (N s/m) on the estimated velocity error; negative",
        "chosen: about critical damping with kp = -6c (tuned, docs/controllers.md)",
        -1e4,
        0.0,
    )
    lqi_x_max_m: float = p(
        1e-3,
        "m",
        "lqi: position error that costs as much as lqi_f_max_n of force (Bryson's rule)",
        "chosen: tuned on setup2, two-marbles and mixing-a (docs/controllers.md)",
        0.0,
        1.0,
        True,
    )
    lqi_v_max_m_s: float = p(
        5e-3,
        "m/s",
        "lqi: velocity error scale (Bryson's rule)",
        "chosen: about the peak speed of Eq 15",
        0.0,
        10.0,
        True,
    )
    lqi_int_max_m_s: float = p(
        2e-3,
        "m s",
        "lqi: scale of the integrated position error (Bryson's rule)",
        "chosen",
        0.0,
        10.0,
        True,
    )
    lqi_f_max_n: float = p(
        1e-7,
        "N",
        "lqi: feedback force scale (Bryson's rule)",
        "chosen: about the control forces of Eq 15",
        0.0,
        1.0,
        True,
    )
    smc_lambda_per_s: float = p(
        2.0,
        "1/s",
        "smc: slope of the sliding surface s = de/dt + lambda e",
        "chosen (tuned, docs/controllers.md)",
        0.0,
        1e3,
        True,
    )
    smc_gain_n: float = p(
        2e-7,
        "N",
        "smc: switching gain K of -K sat(s / phi)",
        "chosen: a few times the unmodelled force of Setup 2",
        0.0,
        1.0,
        True,
    )
    smc_boundary_m_s: float = p(
        1e-3,
        "m/s",
        "smc: boundary layer phi (linear inside, no chattering)",
        "chosen: a few times the velocity noise of the estimate",
        0.0,
        10.0,
        True,
    )
    mpc_horizon_steps: int = p(
        15,
        "1",
        "mpc: prediction horizon in control ticks (two marbles: at most 25, longer does not "
        "solve within a tick)",
        "chosen: 0.5 s at 30 fps, about the closed-loop time constant",
        1,
        60,
    )
    mpc_x_scale_m: float = p(
        5e-4,
        "m",
        "mpc: position error scale of the cost",
        "chosen (tuned, docs/controllers.md)",
        0.0,
        1.0,
        True,
    )
    mpc_f_scale_n: float = p(
        3e-7,
        "N",
        "mpc: scale of the force's departure from the feed-forward in the cost",
        "chosen",
        0.0,
        1.0,
        True,
    )
    mpc_df_scale_n: float = p(
        3e-8,
        "N",
        "mpc: scale of the force change per tick in the cost",
        "chosen",
        0.0,
        1.0,
        True,
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        from sandbox.control.controller import check_kind

        check_kind(self.kind)


@dataclass(frozen=True)
class Observer(Block):
    """State observer in front of the controller (issue 16, ``sandbox/control/observer.py``)."""

    _prefix = "observer"
    kind: str = p(
        "auto",
        "",
        "none: the raw (latent, noisy) camera position; kalman: a Kalman filter on the marble "
        "model with latency compensation (noise from camera.noise_std_m and pixel_size_m); "
        "auto: kalman for pid/lqi/smc/mpc, none for pi_ff and user classes",
        "issue 16",
        choices=("auto", "none", "kalman"),
    )
    force_std_n: float = p(
        3e-8,
        "N",
        "kalman: unmodelled force, white, standard deviation per tick",
        "chosen: about the ripple and map errors (tuned, docs/controllers.md)",
        0.0,
        1e-3,
    )
    bias: bool = p(
        True, "", "kalman: estimate a slowly varying force bias (the maps' model error)", "issue 16"
    )
    bias_rate_n_sqrt_s: float = p(
        5e-8,
        "N/s^0.5",
        "kalman: random-walk rate of the force bias",
        "chosen (tuned, docs/controllers.md)",
        0.0,
        1e-3,
    )
    velocity_filter_s: float = p(
        0.1,
        "s",
        "none: time constant of the low-pass on the finite-difference velocity (state feedback)",
        "chosen: three frames",
        0.0,
        10.0,
    )


@dataclass(frozen=True)
class Disturbance(Block):
    """Seeded random force (surface ripples), low-pass filtered white noise."""

    _prefix = "disturbance"
    force_std_n: float = p(
        0.0, "N", "standard deviation of the ripple force per axis", "off by default", 0.0, 1e-3
    )
    correlation_s: float = p(
        0.5, "s", "correlation time of the ripple force", "chosen", 0.0, 100.0, True
    )


@dataclass(frozen=True)
class Sim(Block):
    """Simulation settings."""

    _prefix = "sim"
    dt_s: float = p(
        1.0 / 300.0, "s", "physics time step", "chosen: 10 steps a camera frame", 0.0, 0.05, True
    )
    seed: int = p(0, "1", "seed of the run's one random generator", "", 0, 2**63 - 1)
    marble_interaction: bool = p(
        True, "", "induced dipole-dipole force between FMs", "physics notes"
    )
    interaction_cutoff_m: float = p(
        0.2,
        "m",
        "range beyond which the induced dipole-dipole force between FMs is dropped",
        "chosen: longer than the default channel, so no pair is cut there; the force falls as "
        "d^-4 and is < 5e-4 of the magnet's force at 2 A beyond 4 cm (0.04 keeps the cost "
        "near-linear in the number of FMs along a long channel)",
        0.0,
        10.0,
        True,
    )


# ---------------------------------------------------------------- rig-like plant (issue 17)
# Each effect a real pool and rig add: off (or idealised) by default, switched on together by
# the ``rig`` preset (sandbox/presets/rig.toml). Sources are in each field's metadata.


@dataclass(frozen=True)
class DragLaw(Block):
    """Which drag law multiplies the paper's ``6 pi beta R mu`` (Eq 2)."""

    _prefix = "drag"
    law: str = p(
        "stokes",
        "",
        "drag law in the marble's Reynolds number Re = rho_w |v| 2R / mu: stokes (Eq 2), "
        "oseen c (1 + 3 Re / 16), or schiller_naumann c (1 + 0.15 Re^0.687); beta multiplies all",
        "Oseen 1910 (Re < 1); Schiller and Naumann 1933 (Clift, Grace and Weber 1978, "
        "Table 5.2, Re < 800); the paper uses Stokes",
        choices=("stokes", "oseen", "schiller_naumann"),
    )


@dataclass(frozen=True)
class Walls(Block):
    """Capillary forces between a floating marble and the channel walls (menisci)."""

    _prefix = "walls"
    enabled: bool = p(False, "", "marble-wall capillary force (menisci)", "off: idealised walls")
    contact_angle_deg: float = p(
        70.0,
        "deg",
        "contact angle of water on the wall (sets the wall's own meniscus height)",
        "PMMA 68-75 deg (e.g. Ma et al., Langmuir 23 (2007) 2153); 90 deg = no wall meniscus",
        0.0,
        180.0,
    )
    image: bool = p(
        True,
        "",
        "add the marble's mirror image (the wall keeps its contact angle: same-sign image)",
        "Kralchevsky and Nagayama, Adv. Colloid Interface Sci. 85 (2000) 145, image method",
    )
    scale: float = p(
        1.0,
        "1",
        "multiplier on the wall law (1 = the literature law, unscaled)",
        "the law as published; no measured figure for this channel",
        0.0,
        10.0,
    )
    cutoff_m: float = p(
        0.046,
        "m",
        "wall distance beyond which the force is dropped",
        "derived (issue 27 item 4, as capillary.cutoff_m for item 3): the meniscus push it "
        "drops, 2.5 pN on the FM at 46 mm, moves the least-dragged marble at most 0.08 mm in "
        "the 900 s extract run; the format-3 11 mm dropped 0.99 uN (35 mm/s) and set the rig "
        "preset's carry result",
        0.0,
        1.0,
        True,
    )


@dataclass(frozen=True)
class SurfaceFlow(Block):
    """Surface ripple as a correlated flow field of the water, felt by every marble where it is."""

    _prefix = "flow"
    speed_std_m_s: float = p(
        0.0,
        "m/s",
        "standard deviation of the surface velocity per axis (0 = still water)",
        "off by default; rig preset 0.2 mm/s: an estimate of residual surface drift in an "
        "open dish (no measured figure for this pool)",
        0.0,
        0.1,
    )
    correlation_length_m: float = p(
        0.02,
        "m",
        "spatial correlation length (Gaussian covariance)",
        "chosen: a few capillary lengths, shorter than the channel",
        0.0,
        1.0,
        True,
    )
    correlation_s: float = p(
        2.0, "s", "correlation time of the flow (OU modes)", "chosen", 0.0, 1000.0, True
    )
    modes: int = p(
        32,
        "1",
        "random Fourier modes per axis (covariance exact in the mean over the modes)",
        "chosen: 32 modes give the Gaussian covariance within a few percent",
        1,
        4096,
    )


@dataclass(frozen=True)
class ActuatorErrors(Block):
    """Actuators as a rig has them: quantisation, deadband, backlash, ripple, noise, heating."""

    _prefix = "actuators"
    drive: str = p(
        "servo",
        "",
        "what turns a magnet: a hobby servo, or a stepper motor (angles on its step grid)",
        "rig notes: hobby servo",
        choices=("servo", "stepper"),
    )
    servo_resolution_deg: float = p(
        0.0,
        "deg",
        "servo angle resolution (commands rounded to it; 0 = ideal)",
        "rig preset 0.18 deg: 1 us of a 1000 us pulse span over 180 deg",
        0.0,
        45.0,
    )
    servo_deadband_deg: float = p(
        0.0,
        "deg",
        "servo deadband: a new command within it of the current target is ignored",
        "rig preset 0.9 deg: 5 us deadband of a standard analogue servo (datasheet, e.g. "
        "Hitec HS-422) over 1000 us per 180 deg",
        0.0,
        45.0,
    )
    servo_backlash_deg: float = p(
        0.0,
        "deg",
        "gear backlash: the magnet lags the servo by half of it after a reversal",
        "rig preset 1 deg: plastic-gear hobby servo, order of magnitude",
        0.0,
        45.0,
    )
    stepper_steps_per_rev: int = p(
        200, "1", "full steps per revolution (stepper drive)", "1.8 deg hybrid stepper", 1, 100000
    )
    stepper_microsteps: int = p(
        16, "1", "microsteps per full step (stepper drive)", "A4988/DRV8825 up to 16/32", 1, 256
    )
    dac_bits: int = p(
        0,
        "1",
        "coil driver DAC resolution over +-coil.max_current_a (0 = ideal)",
        "rig preset 12 bit: a common microcontroller DAC / PWM resolution",
        0,
        32,
    )
    ripple_a: float = p(
        0.0,
        "A",
        "amplitude of the coil current ripple (sinusoid at ripple_hz)",
        "rig preset 5 mA: a linear driver fed from a rectified supply, order of magnitude",
        0.0,
        10.0,
    )
    ripple_hz: float = p(
        100.0, "Hz", "ripple frequency", "twice 50 Hz mains (full-wave rectified)", 0.0, 1e6, True
    )
    noise_std_a: float = p(
        0.0,
        "A",
        "white noise on the coil current per physics step (1 sigma)",
        "rig preset 2 mA, order of magnitude of a driver's current noise",
        0.0,
        10.0,
    )
    thermal: bool = p(
        False, "", "coil resistance rises with its temperature (I^2 R heating)", "off: ideal"
    )
    tempco_per_k: float = p(
        0.00393,
        "1/K",
        "temperature coefficient of the winding's resistance",
        "copper at 20 C (CRC Handbook)",
        0.0,
        0.1,
    )
    thermal_resistance_k_per_w: float = p(
        2.0,
        "K/W",
        "coil-to-ambient thermal resistance (steady rise = P R_th)",
        "chosen: an open-air coil pair of a few hundred grams",
        0.0,
        1e4,
        True,
    )
    thermal_time_constant_s: float = p(
        600.0,
        "s",
        "thermal time constant of the coil",
        "chosen: minutes for a coil of a few hundred grams of copper",
        0.0,
        1e7,
        True,
    )
    driver_mode: str = p(
        "current",
        "",
        "current-mode driver (the current follows the command) or voltage-mode "
        "(V = I_cmd R_20, the current falls as R rises)",
        "both are common lab drivers",
        choices=("current", "voltage"),
    )


@dataclass(frozen=True)
class Placement(Block):
    """Placement errors of the rig: where the magnets and the channel really are."""

    _prefix = "placement"
    magnet_offset_x_m: float = p(
        0.0, "m", "every magnet's offset along x from its nominal place", "rig preset 1 mm "
        "(hand placement against a ruler)", -0.05, 0.05,
    )
    magnet_offset_y_m: float = p(
        0.0, "m", "every magnet's offset along y", "rig preset 1 mm", -0.05, 0.05
    )
    magnet_tilt_deg: float = p(
        0.0,
        "deg",
        "tilt of every magnet's moment out of the water plane",
        "rig preset 2 deg (a mount printed or cut by hand)",
        -45.0,
        45.0,
    )
    channel_angle_deg: float = p(
        0.0,
        "deg",
        "angle between the channel's normal and the coil axis (the coil field tilts in x-z)",
        "rig preset 1 deg (a dish levelled by eye)",
        -45.0,
        45.0,
    )


BLOCKS: dict[str, type] = {
    "marble": FerrofluidMarble,
    "liquid": LiquidMarble,
    "coil": Coil,
    "magnets": Magnets,
    "field_table": FieldTable,
    "channel": Channel,
    "capillary": Capillary,
    "needle": Needle,
    "camera": Camera,
    "control": Control,
    "observer": Observer,
    "disturbance": Disturbance,
    "sim": Sim,
    # rig-like plant (issue 17)
    "drag": DragLaw,
    "walls": Walls,
    "flow": SurfaceFlow,
    "actuators": ActuatorErrors,
    "placement": Placement,
}


@dataclass(frozen=True)
class Params:
    """Every parameter of a run. ``task`` is the scenario's own block (or None)."""

    marble: FerrofluidMarble = field(default_factory=FerrofluidMarble)
    liquid: LiquidMarble = field(default_factory=LiquidMarble)
    coil: Coil = field(default_factory=Coil)
    magnets: Magnets = field(default_factory=Magnets)
    field_table: FieldTable = field(default_factory=FieldTable)  # issue 17 item 4
    channel: Channel = field(default_factory=Channel)
    capillary: Capillary = field(default_factory=Capillary)
    needle: Needle = field(default_factory=Needle)
    camera: Camera = field(default_factory=Camera)
    control: Control = field(default_factory=Control)
    observer: Observer = field(default_factory=Observer)
    disturbance: Disturbance = field(default_factory=Disturbance)
    sim: Sim = field(default_factory=Sim)
    # rig-like plant (issue 17)
    drag: DragLaw = field(default_factory=DragLaw)
    walls: Walls = field(default_factory=Walls)
    flow: SurfaceFlow = field(default_factory=SurfaceFlow)
    actuators: ActuatorErrors = field(default_factory=ActuatorErrors)
    placement: Placement = field(default_factory=Placement)
    task: Any = None
    # forces chosen in the config (``[forces.NAME] impl = "pkg.mod:Class"`` and the force's own
    # parameters); validated and filled by sandbox.world.forces (which knows each declaration)
    forces: dict[str, dict[str, Any]] = field(default_factory=dict)


def default_params(task: Any = None) -> Params:
    """The default parameter tree, with an optional scenario block."""
    return Params(task=task)


def _blocks(params: Params) -> dict[str, Any]:
    out = {name: getattr(params, name) for name in BLOCKS}
    if params.task is not None:
        out["task"] = params.task
    return out


def valid_keys(params: Params) -> list[str]:
    """All dotted keys that :func:`override` accepts."""
    return [f"{b}.{f.name}" for b, blk in _blocks(params).items() for f in fields(blk)]


def describe(params: Params) -> list[dict[str, Any]]:
    """One dict per parameter: key, value, unit, allowed range, doc, source."""
    rows = []
    for b, blk in _blocks(params).items():
        for f in fields(blk):
            m: Mapping[str, Any] = f.metadata or {}
            allowed = ""
            if m.get("choices"):
                allowed = "one of " + ", ".join(m["choices"])
            elif f.type in ("float", "int") or isinstance(getattr(blk, f.name), (int, float)):
                if not isinstance(getattr(blk, f.name), bool):
                    allowed = describe_range(
                        m.get("lo"), m.get("hi"), m.get("lo_open", False), m.get("hi_open", False)
                    )
            rows.append(
                dict(
                    key=f"{b}.{f.name}",
                    value=getattr(blk, f.name),
                    unit=m.get("unit", ""),
                    allowed=allowed,
                    doc=m.get("doc", ""),
                    source=m.get("source", ""),
                )
            )
    return rows


def _coerce(key: str, raw: Any, current: Any, unit: str) -> Any:
    """Turn a TOML/JSON value or a ``--set`` string into the type of the current value."""
    try:
        if isinstance(current, bool):
            if isinstance(raw, bool):
                return raw
            s = str(raw).strip().lower()
            if s in ("1", "true", "yes", "on"):
                return True
            if s in ("0", "false", "no", "off"):
                return False
            raise ValueError
        if isinstance(current, int):
            f = float(raw)
            if not f.is_integer():
                raise ValueError
            return int(f)
        if isinstance(current, float):
            if isinstance(raw, bool):
                raise ValueError
            return float(raw)
        if isinstance(current, str):
            return str(raw)
        if isinstance(current, tuple):
            if isinstance(raw, str):
                raw = [x for x in raw.replace(";", ",").split(",") if x.strip()]
            return tuple(float(x) for x in raw)
    except (TypeError, ValueError):
        kind = type(current).__name__
        raise ParameterError(key, raw, unit, f"a value of type {kind}") from None
    return raw


def override(params: Params, values: dict[str, Any]) -> Params:
    """Return a copy of ``params`` with dotted keys replaced (values are type-coerced).

    Raises
    ------
    ParameterError
        For an unknown key (the message lists the valid keys near it) or a value out of range.
    """
    blocks = _blocks(params)
    changes: dict[str, dict[str, Any]] = {}
    keys = valid_keys(params)
    table = {k: dict(v) for k, v in params.forces.items()}
    for key, raw in values.items():
        if key.startswith("forces."):  # forces.NAME.KEY: checked by sandbox.world.forces
            _, name, fkey = key.split(".", 2) if key.count(".") >= 2 else (key, "", "")
            if not name or not fkey:
                raise UnknownParameterError(key, ["forces.NAME.impl", "forces.NAME.KEY"])
            table.setdefault(name, {})[fkey] = raw
            continue
        bname, _, fname = key.partition(".")
        blk = blocks.get(bname)
        fdefs = {f.name: f for f in fields(blk)} if blk is not None else {}
        if fname not in fdefs:
            near = difflib.get_close_matches(key, keys, n=4, cutoff=0.5)
            raise UnknownParameterError(key, near)
        meta: Mapping[str, Any] = fdefs[fname].metadata or {}
        unit = meta.get("unit", "")
        changes.setdefault(bname, {})[fname] = _coerce(key, raw, getattr(blk, fname), unit)
    new = {}
    for bname, ch in changes.items():
        new[bname] = dataclasses.replace(blocks[bname], **ch)
    if table != params.forces:
        new["forces"] = table
    return dataclasses.replace(params, **new)


def to_dict(params: Params) -> dict[str, dict[str, Any]]:
    """Nested plain dict (JSON-safe) of every resolved parameter."""
    out = {}
    for b, blk in _blocks(params).items():
        out[b] = {
            f.name: (list(v) if isinstance(v := getattr(blk, f.name), tuple) else v)
            for f in fields(blk)
        }
    if params.forces:  # only when some are chosen: other runs' params.json stay as they were
        out["forces"] = {n: dict(v) for n, v in params.forces.items()}
    return out


def params_document(params: Params, scenario: str) -> dict[str, Any]:
    """The ``params.json`` a run writes: format, scenario, seed and every resolved parameter.

    ``sandbox run NAME --config DIR/params.json`` reads it back through :func:`load_file`.
    """
    from sandbox import __version__
    from sandbox.params_history import PARAMS_SCHEMA

    return {
        "format": PARAMS_FORMAT,
        # which keys this writer had, exactly (sandbox.params_history.ADDED up to ``schema``)
        "written_by": {"package": __version__, "schema": PARAMS_SCHEMA},
        "scenario": scenario,
        "seed": params.sim.seed,
        "params": to_dict(params),
    }


def flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}``."""
    out: dict[str, Any] = {}
    for k, v in tree.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.update(flatten(v, key))
        else:
            out[key] = v
    return out


#: Format of the ``params.json`` a run writes (its top-level ``format`` key; absent means 1).
#: A file also says which parameters its writer had (``written_by.schema``); a key it lacks
#: takes the value it had then, from :mod:`sandbox.params_history` (a parameter added to the
#: tree needs a row there: ``tests/world/test_legacy_params.py`` says which).
PARAMS_FORMAT = 3


def _legacy_fill(flat: dict[str, Any], meta: Mapping[str, Any]) -> None:
    """Fill the keys a ``params.json`` lacks with the values its writer's version had.

    ``meta`` is the file's top level without ``params`` (``format``, ``written_by``,
    ``scenario``). See :func:`sandbox.params_history.record`.
    """
    from sandbox.params_history import PARAMS_SCHEMA, record

    fmt = meta.get("format", 1)
    try:
        version = int(fmt)
    except (TypeError, ValueError):
        raise ConfigError(
            f"params.json format {fmt!r}: expected an integer 1..{PARAMS_FORMAT}"
        ) from None
    if not 1 <= version <= PARAMS_FORMAT:
        raise ConfigError(f"params.json format {version}: this version reads 1..{PARAMS_FORMAT}")
    schema = None
    if "written_by" in meta:
        wb = meta["written_by"]
        schema = wb.get("schema") if isinstance(wb, dict) else None
        if isinstance(schema, bool) or not isinstance(schema, int) or not (
            0 <= schema <= PARAMS_SCHEMA
        ):
            raise ConfigError(
                f"params.json written_by.schema {schema!r}: this version reads an integer "
                f"0..{PARAMS_SCHEMA} (a newer version wrote it?)"
            )
    scenario = meta.get("scenario")
    for key, value in record(version, scenario if isinstance(scenario, str) else None,
                             schema, flat).items():
        flat.setdefault(key, list(value) if isinstance(value, list) else value)


def load_file(path: str | Path) -> dict[str, Any]:
    """Read a TOML or JSON config into flat dotted keys.

    A ``params.json`` written by a run is accepted as it is (keys ``scenario``, ``seed`` and
    ``format`` at the top level, if present, are returned too under ``__scenario`` etc.). Keys
    the file lacks take the values its writer's version had (:mod:`sandbox.params_history`), so
    an old run replays as it did.
    """
    from sandbox.errors import parse_tree, read_text_file

    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in ("toml", "json"):
        raise ConfigError(f"config {path}: unknown format (use .toml or .json)")
    # a regular file of bounded size (no FIFO, no /dev/zero), bounded nesting and digits
    text = read_text_file(path, "config")
    data = parse_tree(text, fmt, f"config {path}")
    if not isinstance(data, dict):
        raise ConfigError(f"config {path}: top level must be a table of parameter blocks")
    if "params" in data and isinstance(data["params"], dict):
        meta = {k: v for k, v in data.items() if k != "params"}
        flat = flatten(data["params"])
        _legacy_fill(flat, meta)
        flat.update({f"__{k}": v for k, v in meta.items() if not isinstance(v, dict)})
        return flat
    return flatten(data)


def parse_set(expr: str) -> tuple[str, str]:
    """Split a ``key=value`` string; ConfigError if there is no ``=``."""
    key, sep, value = expr.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set {expr!r}: expected key=value, e.g. marble.beta=2")
    return key.strip(), value.strip()
