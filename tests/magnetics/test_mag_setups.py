"""Sign conventions of Fig 1b / 2b, the crossover distance, and Setup 3's stable point.

All on the full vector model ``build_field_model(default_params(), setup)`` with the marble on
the channel axis (y = z = 0), where the Setup 1/2 magnet sits at x = -0.1 m.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from sandbox.magnetics import MU0, ActuatorCommand, build_actuation_map, build_field_model


def _fx(fm, x, vol):
    x = np.atleast_1d(np.asarray(x, float))
    pts = np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)
    return fm.marble_forces(pts, np.full(len(x), vol))[:, 0]


# --- 4. Setup 1: Fig 1b -----------------------------------------------------------------------


def test_setup1_repels_when_total_field_positive_attracts_otherwise(params, rng):
    fm = build_field_model(params, 1)
    vol, m, k = params.marble.volume_m3, params.magnets.moment_a_m2, params.coil.k_t_per_a
    xm = fm.magnet_positions_m[0, 0]
    assert xm == pytest.approx(-0.1)
    seen = set()
    for _ in range(300):
        i = rng.uniform(-2.0, 2.0)
        side = rng.choice([-1.0, 1.0])  # marble right (+1) or left (-1) of the magnet
        r = rng.uniform(0.02, 0.13)
        fm.set_actuators(i, [0.0])
        f = _fx(fm, xm + side * r, vol)[0]
        b_total = k * i - MU0 * m / (4 * math.pi * r**3)  # B_H + B_PM (B_PM < 0 here)
        if abs(b_total) < 1e-9:
            continue
        repelled = np.sign(f) == side  # pushed away from the magnet
        assert repelled == (b_total > 0), (i, side, r, f)
        # and the size is the corrected Eq 7: 3 chi_eff V |m| (B_H + B_PM) / (4 pi r^4)
        expected = side * 3 * params.marble.chi_eff * vol * m * b_total / (4 * math.pi * r**4)
        assert f == pytest.approx(expected, rel=1e-9)
        seen.add((side, b_total > 0))
    assert len(seen) == 4


def test_setup1_coils_off_always_attracts(params):
    fm = build_field_model(params, 1)
    fm.set_actuators(0.0, [0.0])
    x = np.linspace(-0.09, 0.09, 37)
    assert np.all(_fx(fm, x, params.marble.volume_m3) < 0)  # towards the magnet at -0.1 m
    fm.set_actuators(-1.0, [0.0])
    assert np.all(_fx(fm, x, params.marble.volume_m3) < 0)  # reversed current: still attracts


@pytest.mark.parametrize("current_a", [0.8, 1.0, 1.5, 2.0])
def test_setup1_crossover_distance(params, current_a):
    fm = build_field_model(params, 1)
    fm.set_actuators(current_a, [0.0])
    vol, m = params.marble.volume_m3, params.magnets.moment_a_m2
    b_h = params.coil.k_t_per_a * current_a
    r_star = (MU0 * m / (4 * math.pi * b_h)) ** (1 / 3)
    xm = -params.magnets.distance_m
    x_star = brentq(lambda x: _fx(fm, x, vol)[0], xm + 0.01, xm + 0.2, xtol=1e-14, rtol=1e-14)
    assert x_star - xm == pytest.approx(r_star, rel=1e-6)
    # pulled in inside r*, pushed out beyond: an unstable point (dF/dx > 0)
    assert _fx(fm, x_star - 1e-3, vol)[0] < 0 < _fx(fm, x_star + 1e-3, vol)[0]
    print(f"I = {current_a} A: r* = {r_star * 100:.2f} cm")


def test_default_layout_has_no_capture_in_workspace(params):
    """At the Setup 1 current limit the crossover r* lies outside the workspace |x| <= 3 cm.

    Otherwise no current could push a marble near the magnet's side of the workspace away.
    """
    b_h = params.coil.k_t_per_a * params.coil.max_current_a
    r_star = (MU0 * params.magnets.moment_a_m2 / (4 * math.pi * b_h)) ** (1 / 3)
    assert r_star < params.magnets.distance_m - 0.03


# --- 4. Setup 2: Fig 2b -----------------------------------------------------------------------


def test_setup2_map_regimes_by_angle(params):
    amap = build_actuation_map(params, 2)
    x = np.linspace(-0.03, 0.03, 13)
    for theta in (0.0, 30.0, 60.0, 89.0):
        assert np.all(amap.force(ActuatorCommand(1.5, (theta,)), x) > 0)
    assert np.all(np.abs(amap.force(ActuatorCommand(1.5, (90.0,)), x)) < 1e-22)
    for theta in (91.0, 120.0, 150.0, 180.0):
        assert np.all(amap.force(ActuatorCommand(1.5, (theta,)), x) < 0)
    # cos theta law: F(180) = -F(0), F(60) = F(0) / 2
    f0 = amap.force(ActuatorCommand(1.5, (0.0,)), x)
    np.testing.assert_allclose(amap.force(ActuatorCommand(1.5, (180.0,)), x), -f0, rtol=1e-12)
    np.testing.assert_allclose(amap.force(ActuatorCommand(1.5, (60.0,)), x), f0 / 2, rtol=1e-12)


def test_setup2_full_model_at_90_deg_is_the_magnets_own_attraction(params):
    fm = build_field_model(params, 2)
    vol, m, chi = params.marble.volume_m3, params.magnets.moment_a_m2, params.marble.chi_eff
    x = np.linspace(-0.03, 0.03, 13)
    r = x + params.magnets.distance_m
    own = -3 * chi * vol * MU0 * m**2 / (16 * math.pi**2 * r**7)  # (B_PM . grad) B_PM on axis
    fm.set_actuators(params.coil.fixed_current_a, [90.0])
    f90 = _fx(fm, x, vol)
    assert np.all(f90 < 0)  # slightly attractive, not zero
    np.testing.assert_allclose(f90, own, rtol=1e-9)
    # identical to the coil-off force of the magnet alone, at 90 deg and at 0 deg
    fm.set_actuators(0.0, [90.0])
    np.testing.assert_allclose(_fx(fm, x, vol), f90, rtol=1e-9)
    fm.set_actuators(0.0, [0.0])
    np.testing.assert_allclose(_fx(fm, x, vol), f90, rtol=1e-9)


def test_setup2_full_model_regimes_with_offset(params):
    """Full model: repulsive at small angles, attractive above 90 deg; zero just below 90."""
    fm = build_field_model(params, 2)
    vol = params.marble.volume_m3
    fm.set_actuators(params.coil.fixed_current_a, [0.0])
    x = np.linspace(-0.03, 0.03, 13)
    assert np.all(_fx(fm, x, vol) > 0)
    for theta in (90.0, 120.0, 180.0):
        fm.set_actuators(params.coil.fixed_current_a, [theta])
        assert np.all(_fx(fm, x, vol) < 0)
    # the true zero-force angle is below 90: cos theta0 = mu0 m / (4 pi r^3 B_H)
    b_h = params.coil.k_t_per_a * params.coil.fixed_current_a
    r = 0.1
    theta0 = math.degrees(math.acos(MU0 * params.magnets.moment_a_m2 / (4 * math.pi * r**3 * b_h)))
    fm.set_actuators(params.coil.fixed_current_a, [theta0])
    f_ref = 3 * params.marble.chi_eff * vol * params.magnets.moment_a_m2 * b_h / (4 * math.pi)
    assert abs(_fx(fm, 0.0, vol)[0]) < 1e-9 * f_ref / r**4
    assert 80.0 < theta0 < 90.0


# --- 5. Setup 3: a stable zero-force point ---------------------------------------------------


def test_setup3_stable_point_at_centre(params):
    fm = build_field_model(params, 3)
    fm.set_actuators(params.coil.fixed_current_a, [0.0, 0.0])
    vol, chi = params.marble.volume_m3, params.marble.chi_eff
    x0 = brentq(lambda x: _fx(fm, x, vol)[0], -0.05, 0.05, xtol=1e-15)
    assert abs(x0) < 1e-9  # symmetry
    assert abs(_fx(fm, 0.0, vol)[0]) < 1e-22
    x_left, x_right = np.linspace(-0.05, -1e-3, 10), np.linspace(1e-3, 0.05, 10)
    assert np.all(_fx(fm, x_left, vol) > 0)
    assert np.all(_fx(fm, x_right, vol) < 0)
    h = 1e-5
    stiffness = (_fx(fm, h, vol)[0] - _fx(fm, -h, vol)[0]) / (2 * h)
    assert stiffness < 0
    # analytic: F = 3 chi V Bz m1 (1/r1^4 - 1/r2^4) / (4 pi), so at the centre
    # dF/dx = -24 chi V Bz m1 / (4 pi d^5), with Bz = B_H - 2 mu0 m1 / (4 pi d^3)
    d, m1 = params.magnets.distance_m, params.magnets.moment_a_m2 / 2
    bz = params.coil.k_t_per_a * params.coil.fixed_current_a - 2 * MU0 * m1 / (4 * math.pi * d**3)
    assert stiffness == pytest.approx(-24 * chi * vol * bz * m1 / (4 * math.pi * d**5), rel=1e-5)


def test_setup3_stable_point_moves_away_from_the_turned_magnet(params):
    fm = build_field_model(params, 3)
    vol = params.marble.volume_m3
    positions = []
    grid = np.linspace(-0.06, 0.06, 241)
    for theta2 in (0.0, 20.0, 40.0, 60.0):
        fm.set_actuators(params.coil.fixed_current_a, [0.0, theta2])
        s = np.sign(_fx(fm, grid, vol))
        # + to - crossings are stable points; the - to + ones near the magnets are the
        # unstable crossover distances (capture inside them)
        stable = np.flatnonzero((s[:-1] > 0) & (s[1:] <= 0))
        assert len(stable) == 1, theta2
        j = stable[0]
        x0 = brentq(lambda x: _fx(fm, x, vol)[0], grid[j], grid[j + 1], xtol=1e-14)
        h = 1e-5
        assert _fx(fm, x0 + h, vol)[0] < 0 < _fx(fm, x0 - h, vol)[0]
        positions.append(x0)
    assert np.all(np.diff(positions) > 0)  # weaker right magnet: equilibrium shifts right
