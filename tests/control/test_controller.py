"""The PI + feed-forward controller of Eq 14: signs, integral, feed-forward, anti-windup."""

import numpy as np
import pytest

from sandbox.control.controller import PIFeedForward, gains_from_params
from sandbox.errors import ParameterError
from sandbox.params import default_params


def test_sign_convention_pushes_towards_the_setpoint():
    c = PIFeedForward(-2.0, -1.0, 0.0, 0.0)
    assert c.update(0.0, [0.01], [0.0], [0.0], [0.0])[0] < 0  # right of x_d: push left
    c.reset()
    assert c.update(0.0, [-0.01], [0.0], [0.0], [0.0])[0] > 0


def test_integral_is_the_time_integral_of_the_error():
    c = PIFeedForward(0.0, -3.0, 0.0, 0.0)
    ts = np.linspace(0, 2.0, 201)
    for t in ts:
        f = c.update(t, [0.5 * t], [0.0], [0.0], [0.0])
    # int_0^2 0.5 t dt = 1; the controller sums the error of each tick times dt (right
    # Riemann sum), 1.005 for dt = 0.01
    assert f[0] == pytest.approx(-3.0 * 1.005, rel=1e-9)


def test_feedforward_is_c_v_plus_m_a():
    c = PIFeedForward(-1.0, -1.0, 2.0, 3.0)
    assert c.update(0.0, [0.0], [0.0], [0.5], [0.25])[0] == pytest.approx(2.0 * 0.5 + 3.0 * 0.25)
    c2 = PIFeedForward(-1.0, -1.0, 2.0, 3.0, feedforward=False)
    assert c2.update(0.0, [0.0], [0.0], [0.5], [0.25])[0] == 0.0


def test_anti_windup_freezes_the_integral_while_saturated():
    on = PIFeedForward(0.0, -1.0, 0.0, 0.0, anti_windup=True)
    off = PIFeedForward(0.0, -1.0, 0.0, 0.0, anti_windup=False)
    for c in (on, off):
        for k in range(100):
            f = c.update(0.1 * k, [-1.0], [0.0], [0.0], [0.0])  # wants +force
            c.saturation(f, np.minimum(f, 0.5))  # the actuator gives at most 0.5
    assert off.integral[0] == pytest.approx(-9.9)
    # it integrates until the request passes the limit, then stops
    assert -1.0 <= on.integral[0] < 0.0


def test_array_controller_and_bad_gains():
    c = gains_from_params(default_params(), n=2)
    f = c.update(0.0, [0.01, -0.01], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0])
    assert f.shape == (2,) and f[0] < 0 < f[1]
    with pytest.raises(ParameterError, match="control.kp"):
        PIFeedForward(+1.0, -1.0, 0.0, 0.0)
    with pytest.raises(ParameterError, match="t_s"):
        c.update(-1.0, [0, 0], [0, 0], [0, 0], [0, 0])
