"""Drag, inertia and the full magnetic force against closed forms and solve_ivp."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from _world_helpers import quiet
from scipy.integrate import solve_ivp

from sandbox.magnetics.model import build_field_model
from sandbox.magnetics.plant_io import ActuatorCommand
from sandbox.physics import MU0
from sandbox.world import World
from sandbox.world.world import COLLISION_SLOP_M


def _run(w, t_end, every=0.1):
    ts, xs, vs = [], [], []
    n = int(round(t_end / every))
    for k in range(1, n + 1):
        w.advance_to(k * every)
        s = w.state()
        ts.append(w.t_s)
        xs.append(s["x_m"][0])
        vs.append(s["vx_m_s"][0])
    return np.array(ts), np.array(xs), np.array(vs)


def test_drag_alone_is_exponential_decay():
    p = quiet()
    w = World(p)
    v0 = 5e-3
    w.add_ferrofluid_marble(-0.01, vx_m_s=v0)
    k = p.marble.drag_n_s_per_m / p.marble.mass_kg
    t, x, v = _run(w, 3.0)
    np.testing.assert_allclose(v, v0 * np.exp(-k * t), rtol=1e-9)
    np.testing.assert_allclose(x + 0.01, v0 / k * (1 - np.exp(-k * t)), rtol=1e-9)


def test_constant_force_terminal_speed_and_time_constant():
    p = quiet()
    w = World(p)
    f = 1e-7
    i = w.add_ferrofluid_marble(-0.05)
    w.set_external_force(i, f)
    c, m = p.marble.drag_n_s_per_m, p.marble.mass_kg
    tau = m / c
    t, x, v = _run(w, 4.0, every=tau / 10)
    np.testing.assert_allclose(v, f / c * (1 - np.exp(-t / tau)), rtol=1e-9)
    np.testing.assert_allclose(x + 0.05, f / c * (t - tau * (1 - np.exp(-t / tau))), rtol=1e-9)
    # read off the figures: v(tau) = (1 - 1/e) F/c, v(end) -> F/c
    assert v[9] == pytest.approx((1 - math.exp(-1)) * f / c, rel=1e-9)
    assert v[-1] == pytest.approx(f / c, rel=2e-3)


def _free_marble_reference(law: str) -> tuple[float, Any]:
    """The independent solve of the free marble in Setup 1's field (x0, the dense solution):
    one per law, shared by the kernel's and the Python path's test (the Langevin one's
    bisection on every right-hand side is the slow part)."""
    from sandbox.magnetics.force import langevin_susceptibility

    p = quiet(**{"marble.magnetisation": law})
    x0 = -0.03
    mk = p.marble
    V, m, c, chi = mk.volume_m3, mk.mass_kg, mk.drag_n_s_per_m, mk.chi_eff
    mom, xm, bh = 3.25, -0.1, 1.817e-3 * 1.0

    def force(x):  # equatorial plane of a z-dipole plus a uniform z field (physics notes)
        r = x - xm
        bpm = -MU0 * mom / (4 * math.pi * r**3)
        k = chi
        if law == "langevin":  # the numpy reference's secant susceptibility (bisection)
            k = langevin_susceptibility(np.array([bh + bpm]), mk.chi, mk.saturation_t)[0]
        return 3 * k * V * mom * (bh + bpm) / (4 * math.pi * r**4)

    sol = solve_ivp(lambda t, s: [s[1], (force(s[0]) - c * s[1]) / m], (0, 10), [x0, 0.0],
                    rtol=1e-10, atol=1e-14, dense_output=True)
    return x0, sol


@pytest.mark.parametrize("law, paths", [("langevin", (True, False)), ("linear", (True,))])
def test_setup1_free_marble_matches_solve_ivp(law, paths):
    """The free marble in Setup 1's field against an independent solve, on the kernel's
    fast field (True) and the Python path's (False); one reference per law, solved once."""
    p = quiet(**{"marble.magnetisation": law})
    fm = build_field_model(p, 1)
    x0, sol = _free_marble_reference(law)
    for fast in paths:
        w = World(p, fm, initial_command=ActuatorCommand(1.0, (0.0,)), fast_field=fast)
        w.add_ferrofluid_marble(x0)
        t, x, _ = _run(w, 10.0, every=0.5)
        xr = sol.sol(t)[0]
        assert xr[-1] - x0 > 0.02  # it really moved (repelled, r > r*)
        np.testing.assert_allclose(x - x0, xr - x0, rtol=1e-3, err_msg=f"fast_field={fast}")
        assert np.all(w.state()["y_m"] == 0.0)


def test_walls_hold_y():
    p = quiet()
    w = World(p)
    i = w.add_ferrofluid_marble(0.0, 0.0)
    w.set_external_force(i, 2e-7, 3e-7)
    r = p.marble.radius_m
    hw = p.channel.width_m / 2
    ys = []
    for k in range(1, 101):
        w.advance_to(0.05 * k)
        ys.append(w.state()["y_m"][0])
    ys = np.array(ys)
    assert np.all(np.abs(ys) + r <= hw + COLLISION_SLOP_M * 1.5)
    assert ys[-1] + r > hw - 1e-5  # pressed against the wall
    w.set_external_force(i, 0.0, -3e-7)
    w.advance_to(10.0)
    y = w.state()["y_m"][0]
    assert -hw - COLLISION_SLOP_M * 1.5 <= y - r < -hw + 1e-5


def test_end_wall_stops_the_marble():
    p = quiet()
    w = World(p)
    i = w.add_ferrofluid_marble(0.07)
    w.set_external_force(i, 3e-7)
    w.advance_to(20.0)
    s = w.state()
    edge = p.channel.half_length_m - p.marble.radius_m
    assert edge - 1e-5 < s["x_m"][0] <= edge + 1.5 * COLLISION_SLOP_M
    assert abs(s["vx_m_s"][0]) < 1e-6
    assert not w.events  # no magnet there: no capture


def test_magnet_captures_marble_with_coil_off():
    p = quiet()
    w = World(p, build_field_model(p, 1), initial_command=ActuatorCommand(0.0, (0.0,)))
    w.add_ferrofluid_marble(-0.05)  # inside r*: attracted
    w.advance_to(20.0)
    kinds = [e.kind for e in w.events]
    assert kinds == ["captured"]
    assert w.events[0].data["id"] == 0
    assert w.state()["x_m"][0] < -0.09 + p.marble.radius_m + 1e-4


def test_determinism_same_seed_bit_identical():
    def run(seed):
        p = quiet(**{"disturbance.force_std_n": 5e-8, "camera.noise_std_m": 2e-4,
                     "camera.pixel_size_m": 1e-4, "capillary.enabled": True})
        w = World(p, build_field_model(p, 3), seed=seed,
                  initial_command=ActuatorCommand(1.5, (0.0, 30.0)))
        w.add_ferrofluid_marble(-0.01)
        w.add_liquid_marble(0.004)
        xs, ms = [], []
        for k in range(1, 91):
            w.advance_to(k / 30)
            xs.append(np.r_[w.state()["x_m"], w.state()["y_m"], w.state()["vx_m_s"]])
            ms.append(w.measure().x_m)
        return np.array(xs), np.array(ms)

    a, am = run(7)
    b, bm = run(7)
    c, _ = run(8)
    assert np.array_equal(a, b)
    assert np.array_equal(am, bm)
    assert not np.array_equal(a, c)


def test_snapshot_restore_reproduces_trajectory():
    p = quiet(**{"disturbance.force_std_n": 5e-8, "camera.noise_std_m": 1e-4})
    w = World(p, build_field_model(p, 1), initial_command=ActuatorCommand(1.0, (0.0,)))
    w.add_ferrofluid_marble(0.0)
    w.advance_to(1.0)
    snap = w.snapshot()
    w.advance_to(3.0)
    first = (w.state()["x_m"].copy(), w.measure().x_m.copy(), w.energy_j()["total"])
    w.add_liquid_marble(-0.03)
    w.restore(snap)
    assert w.t_s == 1.0 and w.marble_ids == [0]
    w.advance_to(3.0)
    second = (w.state()["x_m"], w.measure().x_m, w.energy_j()["total"])
    assert np.array_equal(first[0], second[0])
    assert np.array_equal(first[1], second[1])
    assert first[2] == second[2]


def test_forces_breakdown_and_plant_protocol():
    from sandbox.control.plant import Plant

    p = quiet()
    w = World(p, build_field_model(p, 1), initial_command=ActuatorCommand(1.0, (0.0,)))
    w.add_ferrofluid_marble(0.0)
    w.add_liquid_marble(0.02)
    assert isinstance(w, Plant)
    w.advance_to(0.5)
    f = w.forces()
    assert set(f) == {"magnetic", "capillary", "disturbance", "external", "drag"}
    assert f["magnetic"].shape == (2, 2)
    assert f["magnetic"][0, 0] > 0 and f["magnetic"][1, 0] == 0.0  # liquid marble: none
    assert f["drag"][0, 0] < 0  # opposes the motion
    st = w.actuator_state()
    assert st == {"coil_current_a": 1.0, "magnet1_angle_deg": 0.0}
