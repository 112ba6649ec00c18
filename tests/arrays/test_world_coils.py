"""An array's small coils in the world (issue 29): each coil's current a state of the world's
actuators (clipped, slewing), its field the layout's finite-loop model."""

from __future__ import annotations

import numpy as np
import pytest

from sandbox.arrays.layout import check_layout, layout_from_dict
from sandbox.errors import ParameterError
from sandbox.magnetics.plant_io import ActuatorCommand
from sandbox.params import default_params
from sandbox.world import World


def _world():
    p = default_params()
    lay = check_layout(layout_from_dict({
        "name": "c", "helmholtz": {"current_a": 1.5},
        "coil": [{"name": "c1", "position_m": [0.006, 0.0, -0.004], "radius_m": 0.004,
                  "turns": 400, "current_max_a": 1.0, "slew_a_per_s": 20.0}]}), p, 1)
    w = World(p, field_model=lay.field_model(p), rotating_magnets=(),
              initial_command=ActuatorCommand(1.5, ()))
    w.add_ferrofluid_marble(0.0)
    return p, lay, w


def test_the_worlds_force_is_the_loop_models_at_the_coils_actual_current():
    p, lay, w = _world()
    w.apply(ActuatorCommand(1.5, (), (0.02,)))
    ref = lay.field_model(p)  # the same layout's model, set by hand
    ref.set_actuators(1.5, ())
    for _ in range(3):  # 1 ms each: the current slews 0.02 A per ms
        s = w.bodies.marbles[0].s
        pos = np.array([[s.x, s.y, 0.0]])
        i_now = w.actuator_state()["coil1_current_a"]
        w.step(0.001)
        ref.set_coil_currents([i_now])  # the force is taken at the step's start values
        want = ref.marble_forces(pos, [s.magvol])[0, 0]
        got = w.forces()["magnetic"][0, 0]
        assert got == pytest.approx(want, rel=2e-3, abs=1e-12)
    assert w.actuator_state()["coil1_current_a"] == pytest.approx(0.02)
    # and the coil matters: at 0 A the marble at x = 0 feels no force along x
    assert abs(got) > 1e-7


def test_small_coil_currents_are_clipped_and_slew():
    _, _, w = _world()
    w.apply(ActuatorCommand(1.5, (), (5.0,)))
    assert w.actuators.commanded()["coil1_current_a"] == 1.0  # current_max_a
    w.step(0.01)
    assert w.actuator_state()["coil1_current_a"] == pytest.approx(0.2)  # 20 A/s
    with pytest.raises(ParameterError, match="coil_currents_a"):
        w.apply(ActuatorCommand(1.5, (), (0.1, 0.2)))


def test_a_layout_with_a_small_coil_runs_as_the_three_marble_scenario(tmp_path):
    from pathlib import Path

    from sandbox.arrays.layout import load_layout
    from sandbox.cli import main

    text = Path(load_layout("three-marbles-designed").source).read_text()
    f = tmp_path / "coil.toml"
    f.write_text(text + '\n[[coil]]\nname = "c1"\nposition_m = [0.0, 0.0, -0.006]\n'
                 'radius_m = 0.004\nturns = 50\ncurrent_max_a = 0.2\n')
    out = tmp_path / "r"
    assert main(["run", "three-marbles", "--set", f"task.layout={f}", "--duration", "0.4",
                 "--quiet", "--no-plots", "--screenshots", "", "--out", str(out)]) == 0
    head = (out / "log.csv").read_text().splitlines()[0].split(",")
    assert "act_coil1_current_a" in head and "cmd_coil1_current_a" in head
