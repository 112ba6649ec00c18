"""Issue 17 items 1, 2, 7: drag law, wall menisci, surface flow (physics checks that can fail)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from sandbox.physics import drag_correction, reynolds_number
from sandbox.world.capillary import (
    capillary_charge_m,
    capillary_length_m,
    cheerios_force_n,
    sigma,
    wall_force_n,
    wall_meniscus_height_m,
)
from sandbox.world.flow import FlowField
from sandbox.world.world import World
from tests.world._world_helpers import quiet

F_N = 1e-7  # a constant push: terminal speed of a few mm/s, Re of several


@pytest.mark.parametrize("law", ["stokes", "oseen", "schiller_naumann"])
def test_terminal_speed_solves_the_nonlinear_drag_balance(law: str) -> None:
    p = quiet(**{"drag.law": law})
    w = World(p)
    i = w.add_ferrofluid_marble(-0.06)
    w.set_external_force(i, F_N, 0.0)
    w.advance_to(10.0)  # 16 relaxation times m / c of Stokes
    v = float(w.state()["vx_m_s"][0])
    mk, rho = p.marble, p.channel.water_density_kg_m3
    r = mk.radius_m

    def balance(u: float) -> float:  # independent: F = 6 pi beta R mu f(Re(u)) u
        return (
            mk.drag_n_s_per_m
            * drag_correction(law, reynolds_number(u, r, mk.viscosity_pa_s, rho))
            * u
            - F_N
        )

    u_star = brentq(balance, 1e-9, 1.0, xtol=1e-15)
    assert v == pytest.approx(u_star, rel=2e-4)
    if law == "stokes":
        assert w.log_columns() == {}
    else:
        re = w.log_columns()["re0"]
        assert re == pytest.approx(rho * u_star * 2 * r / mk.viscosity_pa_s, rel=1e-3)
        assert re > 3.0
        assert u_star < F_N / mk.drag_n_s_per_m  # inertial drag slows it


def test_drag_factors_closed_forms() -> None:
    assert drag_correction("oseen", 16.0) == 4.0
    assert drag_correction("schiller_naumann", 1.0) == pytest.approx(1.15)
    assert drag_correction("stokes", 27.0) == 1.0


def test_wall_image_at_90_deg_is_the_pair_law_at_twice_the_distance() -> None:
    lc = capillary_length_m(0.072, 998.0)
    r, sg = 1.5e-3, sigma(1.2 / 0.998, 150.0)
    q = capillary_charge_m(r, sg, lc)
    h0 = wall_meniscus_height_m(90.0, lc)
    assert abs(h0) < 1e-12
    for s in (1.6e-3, 3e-3, 6e-3):
        pair = cheerios_force_n(2 * s, r, r, sg, sg, 0.072, lc)
        assert wall_force_n(s, q, h0, 0.072, lc) == pytest.approx(-pair, rel=1e-12)


def _settle(angle: float, y0: float) -> float:
    w = World(quiet(**{"walls.enabled": True, "walls.contact_angle_deg": angle}))
    w.add_ferrofluid_marble(0.0, y0)
    w.advance_to(10.0)  # an underdamped sway across (about 5 Hz), e^-8 of it left
    return float(w.state()["y_m"][0])


def test_wall_menisci_centre_a_heavy_marble_in_a_hydrophilic_channel() -> None:
    # FM sinks in (Q > 0): a rising (70 deg) meniscus pushes it down to the centre line;
    # a hydrophobic wall (120 deg, depressed meniscus) pulls it to the wall it is nearer.
    hw = quiet().channel.width_m / 2 - 1.5e-3
    assert abs(_settle(70.0, 0.2e-3)) < 1e-6
    assert _settle(120.0, 0.1e-3) == pytest.approx(hw, abs=5e-5)
    # and without walls nothing moves it across
    w = World(quiet())
    w.add_ferrofluid_marble(0.0, 0.2e-3)
    w.advance_to(1.0)
    assert float(w.state()["y_m"][0]) == 0.2e-3


def _wall_cut_drift_bound_m(p) -> float:
    """Upper bound (m) on how far the meniscus force the wall cut-off drops moves a marble:
    the larger of the FM's and the liquid marble's wall force at ``walls.cutoff_m`` over the
    least drag (Stokes, ``beta`` 1), at terminal speed for 600 s (or the run, if longer)."""
    mk, lq, ch, wl = p.marble, p.liquid, p.channel, p.walls
    lc = capillary_length_m(ch.surface_tension_n_m, ch.water_density_kg_m3)
    h0 = wall_meniscus_height_m(wl.contact_angle_deg, lc)
    r_l = (3 * lq.volume_m3 / (4 * math.pi)) ** (1 / 3)
    rho = ch.water_density_kg_m3
    qs = (capillary_charge_m(mk.radius_m, sigma(mk.density_kg_m3 / rho, mk.contact_angle_deg), lc),
          capillary_charge_m(r_l, sigma(lq.density_kg_m3 / rho, lq.contact_angle_deg), lc))
    f = max(abs(wl.scale * wall_force_n(wl.cutoff_m, q, h0, ch.surface_tension_n_m, lc,
                                        wl.image)) for q in qs)
    c = min(mk.drag_n_s_per_m, 6 * math.pi * lq.beta * r_l * lq.viscosity_pa_s)
    t = p.task.duration_s + getattr(p.task, "settle_s", 0.0) if p.task is not None else 600.0
    return f / c * max(t, 600.0)


@pytest.mark.parametrize("name", ["setup1", "carry", "extract"])
def test_the_wall_cut_off_drops_nothing_that_moves_a_marble_a_tenth_of_a_mm(name) -> None:
    """Issue 27 item 4 (as item 3 for the pair law): with the rig preset's walls, the meniscus
    push beyond ``walls.cutoff_m`` (46 mm) moves no marble 0.1 mm over the run. The format-3
    cut-off, 11 mm, dropped 0.99 uN from the FM (35 mm/s), and parked the carry's liquid marble
    on the jump, 11.0 mm from the end wall."""
    from sandbox.params import override
    from sandbox.tasks import get
    from sandbox.tasks.runner import resolve_params

    p = resolve_params(get(name), seed=0, preset="rig")
    assert p.walls.enabled
    assert _wall_cut_drift_bound_m(p) < 1e-4
    assert _wall_cut_drift_bound_m(override(p, {"walls.cutoff_m": 0.011})) > 1.0


def test_flow_field_covariance_is_the_exact_mode_sum() -> None:
    rng = np.random.default_rng(3)
    f = FlowField(1e-3, 0.01, 0.05, 16, rng)
    dt, n = 0.05, 40000  # samples one correlation time apart: ~n / 2 effective
    pts_x, pts_y = np.array([0.0, 0.0, 0.006, 0.03]), np.zeros(4)
    u = np.empty((n, 4, 2))
    for k in range(n):
        f.advance(dt, rng)
        u[k] = f.velocity_m_s(pts_x, pts_y)
    assert np.array_equal(u[:, 0], u[:, 1])  # one field: marbles at one place feel the same
    for j, dx in ((0, 0.0), (2, 0.006), (3, 0.03)):
        got = (u[:, 0] * u[:, j]).mean(axis=0)
        want = f.covariance_m2_s2(dx, 0.0)
        assert got == pytest.approx(want, abs=0.03 * 1e-6), dx
    assert f.covariance_m2_s2(0.0, 0.0) == pytest.approx([1e-6, 1e-6])
    # lag-one autocorrelation is exp(-dt / tau)
    r1 = (u[1:, 0, 0] * u[:-1, 0, 0]).mean() / (u[:, 0, 0] ** 2).mean()
    assert r1 == pytest.approx(math.exp(-1.0), abs=0.02)


def test_flow_moves_a_free_marble_with_the_water_and_restores_bit_for_bit() -> None:
    p = quiet(**{"flow.speed_std_m_s": 1e-3, "flow.correlation_s": 500.0})
    w = World(p)
    w.add_ferrofluid_marble(0.0)
    w.advance_to(0.5)
    snap = w.snapshot()
    w.advance_to(1.5)
    a = w.state()["x_m"].copy()
    w.restore(snap)
    w.advance_to(1.5)
    assert np.array_equal(w.state()["x_m"], a)
    # a marble in a near-frozen flow moves at the water's speed (m / c = 0.6 s << tau)
    fl = w.force_state.flow
    assert fl is not None
    u = fl.velocity_m_s(w.state()["x_m"], w.state()["y_m"])[0, 0]
    assert float(w.state()["vx_m_s"][0]) == pytest.approx(u, rel=0.05)
