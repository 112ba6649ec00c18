"""Issue 17 item 9: a straight needle holds pi a^2 L; uptake stops there with an event (the
pulled pipette of the defaults: tests/world/test_world_needle.py)."""

from __future__ import annotations

import math

import pytest

from sandbox.errors import ParameterError
from sandbox.magnetics.model import build_field_model
from sandbox.magnetics.plant_io import ActuatorCommand
from sandbox.world import World
from tests.world._world_helpers import quiet


def _pressed(**kv):
    # the issue-17 needle: 2 cm of 100 um bore, constant rate, breaking at penetration_n
    base = {"needle.finite_capacity": True, "needle.mode": "constant", "needle.length_m": 0.02,
            "needle.penetration_model": "fixed"}
    p = quiet(**{**base, **kv})
    w = World(p, build_field_model(p, 1), initial_command=ActuatorCommand(1.0, (0.0,)))
    i = w.add_ferrofluid_marble(p.needle.tip_x_m - p.marble.radius_m - 0.2e-3)
    w.add_needle()
    w.set_external_force(i, 1.5 * p.needle.penetration_n)
    return p, w


def test_uptake_stops_at_the_bore_volume_with_needle_full() -> None:
    p, w = _pressed()
    cap = math.pi * p.needle.washburn_radius_m**2 * p.needle.length_m
    assert cap == pytest.approx(0.628e-9, rel=1e-3)  # the 0.63 uL
    w.advance_to(6.0)
    kinds = [e.kind for e in w.events]
    assert kinds == ["penetrate", "needle_full"]
    pen, full = w.events
    # constant rate: full after cap / rate, on the step grid
    assert full.t_s - pen.t_s == pytest.approx(cap / p.needle.rate_m3_s, abs=2 * p.sim.dt_s)
    s = w.state()
    assert s["needle_volume_m3"] == cap
    assert s["volume_m3"][0] + s["needle_volume_m3"] == pytest.approx(p.marble.volume_m3, rel=1e-12)
    w.advance_to(8.0)  # no more flow
    assert w.state()["needle_volume_m3"] == cap


def test_a_bore_that_holds_the_core_completes() -> None:
    p, w = _pressed(**{"needle.washburn_radius_m": 0.5e-3, "needle.rate_m3_s": 2e-9})
    w.advance_to(12.0)
    assert [e.kind for e in w.events] == ["penetrate", "extraction_complete"]


def test_full_before_penetration_is_one_line(tmp_path, capsys) -> None:
    from sandbox.cli import main

    with pytest.raises(ParameterError, match=r"needle\.prefill_m3.*m\^3"):
        _pressed(**{"needle.prefill_m3": 1e-9})
    argv = [
        "run",
        "extract",
        "--no-plots",
        "--out",
        str(tmp_path / "x"),
        "--set",
        "needle.finite_capacity=true",
        "--set",
        "needle.prefill_m3=30e-9",  # more than the default pipette's 26.8 uL
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "needle.prefill_m3" in err[0]


def test_tapered_law_without_taper_is_washburn_and_with_it_solves_the_lubrication_ode() -> None:
    from scipy.integrate import quad, solve_ivp

    from sandbox.world.capillary_law import (
        tapered_fill_rate_m2_s,
        tapered_length_m,
        tapered_volume_m3,
        washburn_volume_m3,
    )

    g, th, mu, a0 = 0.072, 20.0, 1e-3, 15e-6
    # k = 0: l^2 = gamma a cos(theta) t / (2 mu), the closed form
    for t in (0.1, 1.0, 10.0):
        l = math.sqrt(tapered_fill_rate_m2_s(0.0, a0, 0.0, g, th, mu) * t)
        assert tapered_volume_m3(l, a0, 0.0) == pytest.approx(
            washburn_volume_m3(t, a0, g, th, mu), rel=1e-12
        )
    # k > 0: dl/dt = Q / (pi a^2), Q = (2 gamma cos / a) / int_0^l 8 mu / (pi a^4) ds (quad)
    k = (100e-6 - a0) / 0.02
    c = math.cos(math.radians(th))

    def dl(t, y):
        l = max(y[0], 1e-12)
        a = a0 + k * l
        r = quad(lambda s: 8 * mu / (math.pi * (a0 + k * s) ** 4), 0.0, l)[0]
        return [2 * g * c / a / r / (math.pi * a * a)]

    l1 = 1e-4  # start off the singular point with the short-time Washburn length
    t1 = l1 * l1 / tapered_fill_rate_m2_s(0.0, a0, k, g, th, mu)
    sol = solve_ivp(dl, (t1, 5.0), [l1], rtol=1e-10, atol=1e-14)
    s, t, dt = 0.0, 0.0, 1 / 300
    while t < 5.0 - 1e-12:  # RK4 in l^2 as the world steps it
        f = lambda s_: tapered_fill_rate_m2_s(math.sqrt(s_), a0, k, g, th, mu)  # noqa: E731
        k1 = f(s)
        k2 = f(s + dt * k1 / 2)
        k3 = f(s + dt * k2 / 2)
        k4 = f(s + dt * k3)
        s += dt * (k1 + 2 * k2 + 2 * k3 + k4) / 6
        t += dt
    assert math.sqrt(s) == pytest.approx(sol.y[0, -1], rel=1e-3)
    v = tapered_volume_m3(math.sqrt(s), a0, k)
    assert tapered_length_m(v, a0, k) == pytest.approx(math.sqrt(s), rel=1e-12)


@pytest.mark.parametrize("mode", ["tapered", "poiseuille"])
def test_needle_laws_conserve_volume_and_fill_the_needle(mode: str) -> None:
    p, w = _pressed(**{"needle.mode": mode})
    w.advance_to(30.0)
    kinds = [e.kind for e in w.events]
    assert kinds == ["penetrate", "needle_full"]
    s = w.state()
    assert s["needle_volume_m3"] == pytest.approx(w.needle_capacity_m3, rel=1e-12)
    assert s["volume_m3"][0] + s["needle_volume_m3"] == pytest.approx(p.marble.volume_m3, rel=1e-12)
    if mode == "poiseuille":
        nd = p.needle
        q = math.pi * nd.washburn_radius_m**4 * nd.pump_pressure_pa / (8e-3 * nd.length_m)
        pen, full = w.events
        assert full.t_s - pen.t_s == pytest.approx(w.needle_capacity_m3 / q, abs=2 * p.sim.dt_s)
