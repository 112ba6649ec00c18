"""Coil lag and slew, servo rate, energy."""

from __future__ import annotations

import numpy as np
import pytest
from _world_helpers import params

from sandbox.magnetics.model import build_field_model
from sandbox.magnetics.plant_io import ActuatorCommand
from sandbox.world import Actuators, World


def test_first_order_lag_time_constant():
    p = params(**{"coil.slew_a_per_s": 1e4})
    a = Actuators(p, 0)
    tau = p.coil.inductance_h / p.coil.resistance_ohm
    a.command(ActuatorCommand(0.1))
    dt = 1e-4
    out = []
    for _ in range(200):
        a.advance(dt)
        out.append(a.current_a)
    t = dt * np.arange(1, 201)
    np.testing.assert_allclose(out, 0.1 * (1 - np.exp(-t / tau)), rtol=1e-9)
    assert tau == pytest.approx(5e-3)


def test_slew_limit():
    p = params()
    a = Actuators(p, 0)
    a.command(ActuatorCommand(1.0))
    dt = 1e-3
    out = []
    for _ in range(30):
        a.advance(dt)
        out.append(a.current_a)
    slew = p.coil.slew_a_per_s
    np.testing.assert_allclose(out[:20], slew * dt * np.arange(1, 21), rtol=1e-9)
    assert np.max(np.diff(out)) <= slew * dt * (1 + 1e-12)
    assert a.commanded_current_a == 1.0


def test_command_clipped_to_driver_limit():
    p = params()
    a = Actuators(p, 0)
    a.command(ActuatorCommand(10.0))
    assert a.commanded_current_a == p.coil.max_current_a


def test_servo_rate_limit():
    p = params()
    a = Actuators(p, 2)
    a.command(ActuatorCommand(0.0, (90.0, -30.0)))
    rate = p.magnets.servo_rate_deg_s
    dt = 0.01
    for k in range(1, 40):
        a.advance(dt)
        assert a.angles_deg[0] == pytest.approx(min(rate * dt * k, 90.0), abs=1e-9)
        assert a.angles_deg[1] == pytest.approx(max(-rate * dt * k, -30.0), abs=1e-9)
    assert a.commanded_angles_deg == (90.0, -30.0)


def test_energy_constant_current_and_servos():
    p = params()
    w = World(p, build_field_model(p, 3), initial_command=ActuatorCommand(1.0, (0.0, 0.0)),
              rotating_magnets=(True, False))
    w.apply(ActuatorCommand(1.0, (90.0, 90.0)))
    w.advance_to(10.0)
    e = w.energy_j()
    R = p.coil.resistance_ohm
    assert e["coil"] == pytest.approx(1.0**2 * R * 10.0, rel=1e-9)
    mg = p.magnets
    assert e["magnet1"] == pytest.approx(mg.servo_hold_w * 10.0 + mg.servo_move_j_per_deg * 90,
                                         rel=1e-9)
    assert e["magnet2"] == 0.0  # fixed magnet: no servo
    assert e["total"] == pytest.approx(e["coil"] + e["magnet1"])
    assert w.actuator_state() == {"coil_current_a": 1.0, "magnet1_angle_deg": 90.0,
                                  "magnet2_angle_deg": 90.0}


@pytest.mark.parametrize("kernel", ["c", "python"])
def test_world_forces_use_the_actual_actuator_values(kernel):
    """The magnetic force of a step is the field model's at the start-of-step actuator values
    (lagging the command) and the mid-step position, on both step paths."""
    p = params()
    fm = build_field_model(p, 2)
    w = World(p, fm, kernel=kernel)
    w.add_ferrofluid_marble(0.01)
    w.apply(ActuatorCommand(1.0, (60.0,)))
    ref = build_field_model(p, 2)
    dt = w.dt_s
    seen = []
    for _ in range(5):
        st, act = w.state(), w.actuator_state()
        w.step()
        ref.set_actuators(act["coil_current_a"], (act["magnet1_angle_deg"],))
        pt = [[st["x_m"][0] + st["vx_m_s"][0] * dt / 2, st["y_m"][0] + st["vy_m_s"][0] * dt / 2, 0]]
        f = ref.marble_forces(np.array(pt), np.array([p.marble.volume_m3]))[0, :2]
        np.testing.assert_allclose(w.forces()["magnetic"][0], f, rtol=1e-11, atol=0.0)
        seen.append(act["coil_current_a"])
    assert seen[0] == 0.0 and 0.0 < seen[-1] < 1.0  # the lag is really there
