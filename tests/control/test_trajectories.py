"""Trajectories: values of the paper's formulas and derivatives against finite differences."""

import math

import numpy as np
import pytest

from sandbox.control import trajectories as tr
from sandbox.errors import ConfigError, ParameterError
from sandbox.tasks import mixing_a, mixing_b


def _fig9(task_params, amplitude_m):
    """Fig 9's trajectory from the mixing scenario's own ``task.*`` defaults."""
    t = task_params()
    return tr.moving_centre_sine(t.centre0_m, t.centre1_m, t.move_s, amplitude_m, t.period_s)


ALL = {
    "eq15": tr.Sine(0.03, 50.0),
    "eq19a": tr.eq19()[0],
    "eq19b": tr.eq19()[1],
    "fig9a": _fig9(mixing_a.TaskParams, 0.004),
    "fig9b": _fig9(mixing_b.TaskParams, 0.004),
    "fig10": tr.Sine(0.02, 80.0),
    "ramp": tr.Ramp(0.0, 0.04, 2.0, 12.0),
    "piecewise": tr.Piecewise((0.0, 20.0), (tr.Sine(0.01, 10.0), tr.Constant(0.005))),
}


@pytest.mark.parametrize("name", sorted(ALL))
def test_derivatives_match_finite_differences(name):
    traj = ALL[name]
    h = 1e-5
    for t in np.linspace(0.37, 59.3, 41):
        if any(abs(t - k) < 1e-3 for k in (2.0, 12.0, 20.0, 30.0)):
            continue  # kinks of ramps and segment joins
        x, v, a = traj(t)
        xp, vp, _ = traj(t + h)
        xm, vm, _ = traj(t - h)
        assert v == pytest.approx((xp - xm) / (2 * h), rel=1e-6, abs=1e-10)
        assert a == pytest.approx((vp - vm) / (2 * h), rel=1e-6, abs=1e-9)


def test_paper_values():
    assert ALL["eq15"](12.5)[0] == pytest.approx(0.03)
    assert ALL["eq15"](37.5)[0] == pytest.approx(-0.03)
    x1, x2 = tr.eq19()
    assert x1(0.0)[0] == pytest.approx(0.03)
    assert x1(12.5)[0] == pytest.approx(0.045)
    assert x2(0.0)[0] == pytest.approx(-0.015)  # -2.5 + cos(0) cm
    assert x2(50.0)[0] == pytest.approx(-0.035)
    # Fig 9a: the centre reaches 2 cm at 20 s and holds; Fig 9b: 2 -> -1 cm over 30 s
    a, b = _fig9(mixing_a.TaskParams, 0.0), _fig9(mixing_b.TaskParams, 0.0)
    assert a(10.0)[0] == pytest.approx(0.01) and a(35.0)[0] == pytest.approx(0.02)
    assert b(15.0)[0] == pytest.approx(0.005) and b(45.0)[0] == pytest.approx(-0.01)


def test_steps_and_csv(tmp_path):
    s = tr.Steps((0.0, 5.0), (0.0, 0.01))
    assert s(4.99) == (0.0, 0.0, 0.0) and s(5.0)[0] == 0.01
    t = np.linspace(0, 10, 101)
    p = tmp_path / "traj.csv"
    p.write_text("t_s,x_m\n" + "\n".join(f"{a},{0.01 * math.sin(a)}" for a in t))
    f = tr.FromCSV(p)
    x, v, a = f(3.0)
    assert x == pytest.approx(0.01 * math.sin(3.0), abs=1e-6)
    assert v == pytest.approx(0.01 * math.cos(3.0), abs=1e-5)
    assert a == pytest.approx(-0.01 * math.sin(3.0), abs=2e-4)
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x\n1,2\n")
    with pytest.raises(ConfigError, match="t_s,x_m"):
        tr.FromCSV(bad)


def test_bad_trajectory_parameters():
    with pytest.raises(ParameterError, match="period_s"):
        tr.Sine(0.01, 0.0)
    with pytest.raises(ParameterError, match="t1_s"):
        tr.Ramp(0, 1, 5.0, 5.0)
