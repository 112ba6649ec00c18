"""Issue 17 item 5: actuators as a rig has them (closed forms; C and Python paths agree)."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest

from sandbox.magnetics.model import build_field_model
from sandbox.magnetics.plant_io import ActuatorCommand
from sandbox.world.actuators import Actuators
from sandbox.world.world import World
from tests.world._world_helpers import params, quiet


def _act(n_mag: int = 1, **kv) -> Actuators:
    return Actuators(params(**kv), n_mag, rng=np.random.default_rng(0))


def _settle(a: Actuators, cmd: ActuatorCommand, t_s: float = 2.0, dt: float = 1e-3) -> None:
    a.command(cmd)
    for _ in range(int(round(t_s / dt))):
        a.advance(dt)


def test_dac_rounds_the_current_to_its_lsb() -> None:
    a = _act(**{"actuators.dac_bits": 12})
    lsb = 4.0 / 4096
    for i in (0.0, 1e-4, 0.3333, -1.23456, 1.99999):
        a.command(ActuatorCommand(i, (0.0,)))
        assert a.commanded_current_a == pytest.approx(round(i / lsb) * lsb, abs=1e-15)
    assert not a.per_step  # a command-side effect: the kernel keeps its fast path


def test_backlash_is_a_play_operator_and_deadband_ignores_small_commands() -> None:
    a = _act(**{"actuators.servo_backlash_deg": 2.0})
    outs = []
    for c in (10.0, 20.0, 15.0, 25.0, 24.5):
        _settle(a, ActuatorCommand(0.0, (c,)), 0.2)
        outs.append(a.angles_deg[0])
    assert outs == pytest.approx([10.0, 19.0, 16.0, 24.0, 24.0])
    a = _act(**{"actuators.servo_deadband_deg": 0.9, "actuators.servo_resolution_deg": 0.18})
    _settle(a, ActuatorCommand(0.0, (10.0,)), 0.1)
    _settle(a, ActuatorCommand(0.0, (10.5,)), 0.1)
    assert a.angles_deg[0] == pytest.approx(round(10.0 / 0.18) * 0.18)
    _settle(a, ActuatorCommand(0.0, (11.5,)), 0.1)
    assert a.angles_deg[0] == pytest.approx(round(11.5 / 0.18) * 0.18)


def test_stepper_angles_sit_on_its_microstep_grid() -> None:
    a = _act(
        **{
            "actuators.drive": "stepper",
            "actuators.stepper_steps_per_rev": 200,
            "actuators.stepper_microsteps": 8,
        }
    )
    _settle(a, ActuatorCommand(0.0, (33.3,)), 0.2)
    step = 360.0 / 1600
    assert a.angles_deg[0] == pytest.approx(round(33.3 / step) * step)


@pytest.mark.parametrize("mode", ["current", "voltage"])
def test_coil_heating_settles_at_the_closed_form(mode: str) -> None:
    kv = {
        "actuators.thermal": True,
        "actuators.driver_mode": mode,
        "actuators.thermal_time_constant_s": 0.2,
        "actuators.thermal_resistance_k_per_w": 10.0,
    }
    a = _act(**kv)
    p = params(**kv)
    r20, al, rth, i = p.coil.resistance_ohm, p.actuators.tempco_per_k, 10.0, 1.5
    _settle(a, ActuatorCommand(i, (0.0,)), 4.0)
    if mode == "current":  # theta = I^2 R20 (1 + a theta) Rth
        th = i * i * r20 * rth / (1.0 - al * i * i * r20 * rth)
        assert a.current_a == pytest.approx(i, rel=1e-12)
    else:  # V = I R20: P = V^2 / R, a theta^2 + theta - I^2 R20 Rth = 0
        c = i * i * r20 * rth
        th = (-1.0 + math.sqrt(1.0 + 4.0 * al * c)) / (2.0 * al)
        assert a.current_a == pytest.approx(i / (1.0 + al * th), rel=1e-6)
        assert a.current_a < 0.95 * i  # the current falls as the coil warms
    assert a.coil_temperature_rise_k == pytest.approx(th, rel=1e-5)
    assert a.resistance_ohm == pytest.approx(r20 * (1.0 + al * th), rel=1e-5)


def test_ripple_and_noise_ride_on_the_current() -> None:
    a = _act(**{"actuators.ripple_a": 0.01, "actuators.ripple_hz": 100.0})
    _settle(a, ActuatorCommand(1.0, (0.0,)), 1.0, dt=1e-4)
    seen = []
    for _ in range(100):  # one ripple period at 0.1 ms steps
        a.advance(1e-4)
        seen.append(a.current_a)
    seen = np.array(seen)
    assert seen.mean() == pytest.approx(1.0, abs=1e-9)
    assert np.ptp(seen) == pytest.approx(0.02, rel=2e-3)
    a = _act(**{"actuators.noise_std_a": 0.002})
    _settle(a, ActuatorCommand(1.0, (0.0,)), 1.0)
    seen = []
    for _ in range(20000):
        a.advance(1e-3)
        seen.append(a.current_a - 1.0)
    assert np.std(seen) == pytest.approx(0.002, rel=0.03)
    assert abs(np.corrcoef(seen[1:], seen[:-1])[0, 1]) < 0.03  # white: not integrated by the lag


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_per_step_errors_give_the_same_bits_on_the_kernel_and_in_python() -> None:
    kv = {
        "actuators.noise_std_a": 0.002,
        "actuators.ripple_a": 0.005,
        "actuators.thermal": True,
        "actuators.driver_mode": "voltage",
    }
    out = {}
    for k in ("c", "python"):
        p = quiet(**kv)
        w = World(p, build_field_model(p, 1), kernel=k)
        w.add_ferrofluid_marble(0.01)
        w.apply(ActuatorCommand(0.8, (0.0,)))
        w.advance_to(2.0)
        out[k] = (w.state()["x_m"].copy(), w.actuator_state()["coil_current_a"])
    assert np.array_equal(out["c"][0], out["python"][0])
    assert out["c"][1] == out["python"][1]
