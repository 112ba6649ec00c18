"""Needle penetration and extraction."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _world_helpers import quiet
from seeded_runs import ON_ONE_WORKER, seeded_run  # tests/ is on sys.path (tests/conftest.py)

from sandbox.magnetics.model import build_field_model
from sandbox.magnetics.plant_io import ActuatorCommand
from sandbox.world import World, washburn_volume_m3


def _pressed(factor, **kv):
    # an ideal sink (no capacity) and the constant law unless asked: these check the uptake
    # laws themselves; the capacity is tests/rig/test_needle_capacity.py's
    p = quiet(**{"needle.finite_capacity": False, "needle.mode": "constant", **kv})
    w = World(p, build_field_model(p, 1), initial_command=ActuatorCommand(1.0, (0.0,)))
    x0 = p.needle.tip_x_m - p.marble.radius_m - 0.2e-3
    i = w.add_ferrofluid_marble(x0)
    w.add_needle()
    w.set_external_force(i, p.needle.penetration_threshold_n(p.marble.radius_m) * factor)
    return p, w, i


@pytest.mark.parametrize("model", ["laplace", "fixed"])
def test_penetrates_only_above_threshold(model):
    # a 30 um tip: a threshold of 0.94 uN (laplace), well above the magnet's own push here
    kv = {"needle.penetration_model": model, "needle.tip_radius_m": 30e-6}
    p, w, i = _pressed(0.9, **kv)
    w.advance_to(5.0)
    assert w.events == []
    f = w.state()["needle_force_n"][0]
    thr = p.needle.penetration_threshold_n(p.marble.radius_m)
    assert f == pytest.approx(0.9 * thr, rel=0.08)  # pressing force seen
    p, w, i = _pressed(1.1, **kv)
    w.advance_to(5.0)
    assert [e.kind for e in w.events] == ["penetrate"]
    assert w.events[0].data["id"] == i


def test_laplace_threshold_is_the_cores_pressure_over_the_tips_end_face():
    p = quiet()
    nd = p.needle
    assert nd.penetration_model == "laplace"
    r_o = nd.tip_radius_m * 1.6e-3 / 0.86e-3  # the pulled tip keeps the capillary's OD/ID
    want = 2 * 0.072 / 1.5e-3 * math.pi * r_o**2  # 2 gamma / R over pi r_o^2
    assert nd.penetration_threshold_n(1.5e-3) == pytest.approx(want, rel=1e-12)
    assert want == pytest.approx(0.235e-6, rel=0.01)  # below the ~1.3 uN push at the tip


def test_constant_uptake_conserves_volume_and_force_falls():
    p, w, i = _pressed(1.5)
    v0 = p.marble.volume_m3
    while not w.events:
        w.step()
    t_pen = w.t_s
    vols, fmag = [], []
    while w.t_s < t_pen + 40.0:
        w.advance_to(w.t_s + 1.0)
        s = w.state()
        total = s["volume_m3"][0] + s["needle_volume_m3"]
        assert abs(total - v0) <= 1e-9 * v0
        vols.append(s["volume_m3"][0])
        fmag.append(w.forces()["magnetic"][0, 0])
    kinds = [e.kind for e in w.events]
    assert kinds == ["penetrate", "extraction_complete"]
    done = w.events[1]
    assert done.data["volume_m3"] < 0.01 * v0
    expected_t = 0.99 * v0 / p.needle.rate_m3_s
    assert done.t_s - t_pen == pytest.approx(expected_t, abs=2 * p.sim.dt_s)
    vols, fmag = np.array(vols), np.array(fmag)
    k = vols > 0.02 * v0
    assert np.all(np.diff(fmag[k]) < 0)  # the magnetic force falls with the volume
    ratio = fmag[k] / vols[k]
    assert np.ptp(ratio) / ratio.mean() < 0.03  # ... in proportion to it
    s = w.state()
    assert s["radius_m"][0] == pytest.approx((3 * s["volume_m3"][0] / (4 * np.pi)) ** (1 / 3))
    assert s["mass_kg"][0] == pytest.approx(p.marble.density_kg_m3 * s["volume_m3"][0])


def test_washburn_uptake_follows_the_law():
    p, w, i = _pressed(1.5, **{"needle.mode": "washburn"})
    while not w.events:
        w.step()
    t_pen = w.t_s
    nd = p.needle
    for dt in (1.0, 4.0, 9.0):
        w.advance_to(t_pen + dt)
        ref = washburn_volume_m3(dt, nd.washburn_radius_m, p.channel.surface_tension_n_m,
                                 nd.wetting_angle_deg, p.marble.viscosity_pa_s)
        assert w.state()["needle_volume_m3"] == pytest.approx(ref, rel=1e-9)


def test_washburn_figures_of_the_physics_notes():
    """physics notes: theta = 20 deg, 1 mPa s: a 10 um tip takes about 6 nL in the first
    second, 25 um about 57 nL; the audit: a 15 um tip about 16 nL/s."""
    for a, nl in ((10e-6, 6.0), (25e-6, 57.0), (15e-6, 16.0)):
        v = washburn_volume_m3(1.0, a, 0.072, 20.0, 1e-3)
        assert v * 1e12 == pytest.approx(nl, rel=0.05)


# ---------------------------------------------------------------- the paper's pulled pipette
def _pipette(**kv):
    p = quiet(**kv)
    w = World(p, build_field_model(p, 1), initial_command=ActuatorCommand(1.0, (0.0,)))
    i = w.add_ferrofluid_marble(p.needle.tip_x_m - p.marble.radius_m - 0.2e-3)
    w.add_needle()
    w.set_external_force(i, 3.0 * p.needle.penetration_threshold_n(p.marble.radius_m))
    return p, w


def _cone_cylinder_m3(length, a0, big, lp):
    # the frustum of the taper plus the straight capillary, written out
    return math.pi * lp * (big * big + big * a0 + a0 * a0) / 3 + math.pi * big * big * (length - lp)


def test_pipette_capacity_is_the_cone_plus_the_cylinder():
    p, w = _pipette()
    nd = p.needle
    assert nd.mode == "pipette"
    want = _cone_cylinder_m3(nd.length_m, nd.tip_radius_m, nd.capillary_id_m / 2, nd.pull_length_m)
    assert w.needle_capacity_m3 == pytest.approx(want, rel=1e-12)
    assert want == pytest.approx(26.76e-9, rel=1e-3)  # 1.20 uL of taper, 5.81 uL per cm beyond
    assert want > p.marble.volume_m3  # the 14.1 uL core fits
    p, w = _pipette(**{"needle.length_m": 0.004})  # shorter than the taper: a cut cone
    a = nd.tip_radius_m + (nd.capillary_id_m / 2 - nd.tip_radius_m) * 0.004 / nd.pull_length_m
    cut = math.pi * 0.004 * (a * a + a * nd.tip_radius_m + nd.tip_radius_m**2) / 3
    assert w.needle_capacity_m3 == pytest.approx(cut, rel=1e-12)


def _washburn_ivp(p, t_end, t_eval):
    """Independent solve of the tapered-bore Washburn ODE: dl/dt = dP / (pi a^2 R(l)), the
    resistance by quadrature, dP the meniscus' capillary pressure plus the marble's Laplace
    pressure (its radius from the volume left)."""
    from scipy.integrate import quad, solve_ivp

    nd = p.needle
    a0, big, lp = nd.tip_radius_m, nd.capillary_id_m / 2, nd.pull_length_m
    g, mu = nd.liquid_surface_tension_n_m, nd.liquid_viscosity_pa_s
    c = math.cos(math.radians(nd.wetting_angle_deg))
    v_m = p.marble.volume_m3

    def a(l):
        return a0 + (big - a0) * l / lp if l < lp else big

    def vol(l):
        return quad(lambda s: math.pi * a(s) ** 2, 0.0, l, points=[lp] if l > lp else None)[0]

    def res(l):
        f = lambda s: 8 * mu / (math.pi * a(s) ** 4)  # noqa: E731
        return quad(f, 0.0, l, points=[lp] if l > lp else None, limit=200)[0]

    def rhs(t, y):
        l = y[0]
        r_m = (3 * (v_m - vol(l)) / (4 * math.pi)) ** (1 / 3)
        dp = 2 * g * c / a(l) + 2 * g / r_m
        return [dp / (math.pi * a(l) ** 2 * res(l))]

    l1 = 1e-7  # off the singular start: the short-time law l^2 = dP0 a0^2 t / (4 mu)
    dp0 = 2 * g * c / a0 + 2 * g / p.marble.radius_m
    t1 = l1 * l1 * 4 * mu / (dp0 * a0 * a0)
    sol = solve_ivp(rhs, (t1, t_end), [l1], t_eval=t_eval, rtol=1e-9, atol=1e-13, method="LSODA")
    return [vol(l) for l in sol.y[0]]


def test_pipette_uptake_follows_the_tapered_washburn_ode():
    p, w = _pipette(**{"needle.finite_capacity": False})
    while not w.events:
        w.step()
    t_pen = w.t_s
    times = (1.0, 30.0, 200.0)
    want = _washburn_ivp(p, times[-1], times)
    for t, v in zip(times, want, strict=True):
        w.advance_to(t_pen + t)
        assert w.state()["needle_volume_m3"] == pytest.approx(v, rel=1e-3), t
    s = w.state()
    assert s["volume_m3"][0] + s["needle_volume_m3"] == pytest.approx(p.marble.volume_m3, rel=1e-12)


def test_a_pipette_too_small_for_the_core_stops_full():
    p, w = _pipette(**{"needle.length_m": 0.01})  # 1.2 uL taper + 4 mm of bore: 3.5 uL
    cap = w.needle_capacity_m3
    assert cap == pytest.approx(3.53e-9, rel=2e-3)
    w.advance_to(400.0)
    assert [e.kind for e in w.events] == ["penetrate", "needle_full"]
    assert w.state()["needle_volume_m3"] == pytest.approx(cap, rel=1e-12)


@ON_ONE_WORKER  # the session's seeded run (tests/seeded_runs.py), made once
def test_default_extract_takes_up_the_whole_core():
    m = seeded_run("extract", 0).metrics
    assert m["outcome"] == "extraction_complete"
    assert m["stopped_by"] == "extraction_complete"
    assert m["extracted_fraction"] >= 0.99
    assert m["volume_conservation_rel_error"] < 1e-12
