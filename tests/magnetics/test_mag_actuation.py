"""The controllers' actuation maps: exact inversion of their own model, saturation, and the gap
to the full vector plant."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sandbox.magnetics import (
    MU0,
    ActuatorCommand,
    Setup3Map,
    build_actuation_map,
    build_field_model,
)
from sandbox.params import override


def _fx(fm, x, vol):
    x = np.atleast_1d(np.asarray(x, float))
    pts = np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)
    return fm.marble_forces(pts, np.full(len(x), vol))


def _finite(res):
    vals = [res.command.coil_current_a, *res.command.magnet_angles_deg, *np.ravel(res.force_n)]
    return all(math.isfinite(v) for v in vals)


# --- 6. round trips inside the limits ---------------------------------------------------------


def test_setup1_map_round_trip(params, rng):
    amap = build_actuation_map(params, 1)
    for _ in range(300):
        x = rng.uniform(-0.03, 0.03)
        i = rng.uniform(-params.coil.max_current_a, params.coil.max_current_a)
        f = amap.force(ActuatorCommand(i, (0.0,)), x)[0]
        res = amap.command(f, x)
        assert not res.saturated and res.reason == ""
        assert res.command.coil_current_a == pytest.approx(i, rel=1e-9, abs=1e-12)
        assert res.command.magnet_angles_deg == ()  # the fixed magnet gets no command
        assert res.force_n[0] == pytest.approx(f, rel=1e-9)
        assert amap.force(res.command, x)[0] == pytest.approx(f, rel=1e-9)


@pytest.mark.parametrize("angle_range", [None, (30.0, 150.0)])
def test_setup2_map_round_trip(params, rng, angle_range):
    amap = build_actuation_map(params, 2, angle_range)
    lo, hi = angle_range or (0.0, 180.0)
    for _ in range(300):
        x = rng.uniform(-0.03, 0.03)
        theta = rng.uniform(lo, hi)
        f = amap.force(ActuatorCommand(1.5, (theta,)), x)[0]
        res = amap.command(f, x)
        assert not res.saturated and res.reason == ""
        assert res.command.coil_current_a == params.coil.fixed_current_a
        assert res.command.magnet_angles_deg[0] == pytest.approx(theta, abs=1e-6)
        assert res.force_n[0] == pytest.approx(
            f, rel=1e-9, abs=1e-15 * abs(amap.force(ActuatorCommand(1.5, (0.0,)), x)[0])
        )


def test_setup3_map_round_trip(params, rng):
    amap = build_actuation_map(params, 3)
    scale = amap.a / params.magnets.distance_m**4
    for _ in range(300):
        x = rng.uniform(-0.03, 0.03)
        t = rng.uniform(0.0, 90.0)
        angles = (0.0, t) if rng.random() < 0.5 else (t, 0.0)
        f = amap.force(ActuatorCommand(1.5, angles), x)[0]
        res = amap.command(f, x)
        assert not res.saturated and res.reason == ""
        assert min(res.command.magnet_angles_deg) == 0.0  # one magnet always at 0 deg
        assert res.force_n[0] == pytest.approx(f, rel=1e-9, abs=1e-12 * scale)
        # repulsion only: the force of each magnet alone points away from it
        assert all(0.0 <= a <= 90.0 for a in res.command.magnet_angles_deg)


def test_two_marble_map_round_trip(params, rng):
    amap = build_actuation_map(params, "two-marbles")
    for _ in range(300):
        x = np.array([rng.uniform(0.015, 0.045), rng.uniform(-0.035, -0.015)])  # Eq 19
        angles = tuple(rng.uniform(0.0, 180.0, 2))
        f = amap.force(ActuatorCommand(1.5, angles), x)
        res = amap.command(f, x)
        assert not res.saturated and res.reason == ""
        scale = np.abs(amap.matrix(x)).max()
        np.testing.assert_allclose(res.force_n, f, rtol=1e-9, atol=1e-12 * scale)
        np.testing.assert_allclose(
            np.cos(np.radians(res.command.magnet_angles_deg)),
            np.cos(np.radians(angles)),
            atol=1e-9,
        )


def test_two_marble_matrix_is_eq17(params):
    amap = build_actuation_map(params, "two-marbles")
    x = np.array([0.03, -0.02])
    d, m = params.magnets.distance_m, params.magnets.moment_a_m2 / 2
    a = 3 * params.marble.chi_eff * params.marble.volume_m3 * m * 1.817e-3 * 1.5 / (4 * math.pi)
    r1, r2 = x + d, d - x
    np.testing.assert_allclose(
        amap.matrix(x),
        a * np.array([[1 / r1[0] ** 4, -1 / r2[0] ** 4], [1 / r1[1] ** 4, -1 / r2[1] ** 4]]),
        rtol=1e-12,
    )


# --- 6. saturation outside the limits ---------------------------------------------------------


def test_setup1_map_saturates_at_the_current_limit(params, rng):
    amap = build_actuation_map(params, 1)
    imax = params.coil.max_current_a
    for _ in range(50):
        x = rng.uniform(-0.03, 0.03)
        f_hi = amap.force(ActuatorCommand(imax, (0.0,)), x)[0]
        f_lo = amap.force(ActuatorCommand(-imax, (0.0,)), x)[0]
        assert f_lo < 0 < f_hi
        res = amap.command(f_hi + abs(f_hi), x)
        assert res.saturated and res.reason == "current_limit"
        assert res.command.coil_current_a == imax
        assert res.force_n[0] == pytest.approx(f_hi, rel=1e-12)  # the most it can push
        res = amap.command(f_lo - abs(f_lo), x)
        assert res.saturated and res.command.coil_current_a == -imax
        assert res.force_n[0] == pytest.approx(f_lo, rel=1e-12)


@pytest.mark.parametrize("angle_range", [None, (30.0, 150.0)])
def test_setup2_map_saturates_at_the_angle_limits(params, angle_range):
    amap = build_actuation_map(params, 2, angle_range)
    lo, hi = angle_range or (0.0, 180.0)
    for x in np.linspace(-0.03, 0.03, 7):
        f_max = amap.force(ActuatorCommand(1.5, (lo,)), x)[0]
        f_min = amap.force(ActuatorCommand(1.5, (hi,)), x)[0]
        res = amap.command(1.01 * abs(f_max) + abs(f_max), x)
        assert res.saturated and res.reason == "angle_limit"
        assert res.command.magnet_angles_deg[0] == pytest.approx(lo, abs=1e-9)
        assert res.force_n[0] == pytest.approx(f_max, rel=1e-12)
        res = amap.command(f_min - 2 * abs(f_min), x)
        assert res.saturated and res.reason == "angle_limit"
        assert res.command.magnet_angles_deg[0] == pytest.approx(hi, abs=1e-9)
        assert res.force_n[0] == pytest.approx(f_min, rel=1e-12)


def test_setup3_map_saturates_at_90_deg(params):
    amap = build_actuation_map(params, 3)
    for x in np.linspace(-0.03, 0.03, 7):
        f_max = amap.force(ActuatorCommand(1.5, (0.0, 90.0)), x)[0]
        f_min = amap.force(ActuatorCommand(1.5, (90.0, 0.0)), x)[0]
        assert f_min < 0 < f_max
        res = amap.command(2 * f_max, x)
        assert res.saturated and res.reason == "angle_limit"
        assert res.command.magnet_angles_deg == pytest.approx((0.0, 90.0))
        assert res.force_n[0] == pytest.approx(f_max, rel=1e-12)
        res = amap.command(2 * f_min, x)
        assert res.saturated and res.command.magnet_angles_deg == pytest.approx((90.0, 0.0))
        assert res.force_n[0] == pytest.approx(f_min, rel=1e-12)


def test_two_marble_map_saturates_and_clips_cosines(params):
    amap = build_actuation_map(params, "two-marbles")
    x = np.array([0.03, -0.025])
    R = amap.matrix(x)
    f = R @ np.array([1.5, 0.3])  # needs cos theta1 = 1.5
    res = amap.command(f, x)
    assert res.saturated and res.reason == "angle_limit"
    assert res.command.magnet_angles_deg[0] == 0.0
    assert math.cos(math.radians(res.command.magnet_angles_deg[1])) == pytest.approx(0.3)
    np.testing.assert_allclose(res.force_n, R @ np.array([1.0, 0.3]), rtol=1e-9)
    assert res.force_n[0] < f[0]  # short of the request, on the same side
    assert np.sign(res.force_n[0]) == np.sign(f[0])


# --- 6. ill-conditioned requests: finite, clipped, flagged ------------------------------------


def test_ill_conditioned_requests_are_finite_and_flagged(params):
    m1 = build_actuation_map(params, 1)
    m2 = build_actuation_map(params, 2)
    m3 = build_actuation_map(params, 3)
    m4 = build_actuation_map(params, "two-marbles")
    d = params.magnets.distance_m
    cases = [
        (m1, 1e-7, [-d], "singular"),  # at the magnet
        (m1, 1e-7, [-d + 1e-6], "singular"),
        (m1, 1.0, [0.0], "current_limit"),  # 1 N: far beyond the coil
        (m2, 1e-7, [-d], "singular"),
        (m2, 1.0, [0.0], "angle_limit"),  # cos theta >> 1
        (m2, -1.0, [0.0], "angle_limit"),  # cos theta << -1
        (m3, 1e-7, [-d], "singular"),
        (m3, -1e-7, [d], "singular"),
        (m3, 1e-7, [-1.5 * d], "singular"),  # outside the magnets
        (m3, 1.0, [0.0], "angle_limit"),
        (m4, [1e-7, -1e-7], [0.02, 0.02], "singular"),  # two marbles at the same x
        (m4, [1e-7, 1e-7], [0.0, 0.0], "singular"),
        (m4, [1e-7, 0.0], [-d, 0.02], "singular"),  # a marble at a magnet
        (m4, [1.0, -1.0], [0.03, -0.02], "angle_limit"),
    ]
    for amap, f, x, reason in cases:
        res = amap.command(f, x)
        assert res.saturated, (type(amap).__name__, f, x)
        assert res.reason == reason, (type(amap).__name__, f, x, res.reason)
        assert _finite(res), (type(amap).__name__, f, x, res)
    # Setup 2 with no coil field: nothing to steer with
    zero = build_actuation_map(override(params, {"coil.fixed_current_a": "0"}), 2)
    res = zero.command(1e-7, [0.0])
    assert res.saturated and res.reason == "singular" and _finite(res)


@pytest.mark.parametrize("which", [1, 2, "two-marbles"])
def test_nan_request_gives_finite_flagged_command(params, which):
    amap = build_actuation_map(params, which)
    x = [0.01, -0.02]
    res = amap.command([math.nan, math.nan], x)
    assert res.saturated and _finite(res)


def test_setup3_nan_request_gives_finite_flagged_command(params):
    res = build_actuation_map(params, 3).command(math.nan, 0.01)
    assert res.saturated and _finite(res)


def test_setup3_map_round_trip_with_negative_coil_field(params):
    amap = build_actuation_map(params, 3)
    neg = Setup3Map(
        amap.chi_eff,
        amap.volume_m3,
        amap.moment_a_m2,
        amap.magnet1_x_m,
        amap.magnet2_x_m,
        -amap.b_h_t,
        -amap.current_a,
    )
    for angles in ((0.0, 45.0), (45.0, 0.0)):
        f = neg.force(ActuatorCommand(neg.current_a, angles), 0.01)[0]
        res = neg.command(f, 0.01)
        assert not res.saturated
        assert res.force_n[0] == pytest.approx(f, rel=1e-9)


# --- 6. simplified maps against the full vector plant -----------------------------------------


def test_setup1_map_equals_full_model_on_axis(params, rng):
    amap = build_actuation_map(params, 1)
    fm = build_field_model(params, 1)
    vol = params.marble.volume_m3
    for _ in range(100):
        x = rng.uniform(-0.03, 0.03)
        i = rng.uniform(-2.0, 2.0)
        fm.set_actuators(i, [0.0])
        f = _fx(fm, x, vol)[0]
        assert f[0] == pytest.approx(amap.force(ActuatorCommand(i, (0.0,)), x)[0], rel=1e-9)
        assert abs(f[1]) + abs(f[2]) < 1e-12 * abs(f[0])


def test_setup2_map_gap_to_full_model_is_the_magnets_own_field(params):
    amap = build_actuation_map(params, 2)
    fm = build_field_model(params, 2)
    vol, m, chi = params.marble.volume_m3, params.magnets.moment_a_m2, params.marble.chi_eff
    x = np.linspace(-0.03, 0.03, 7)
    r = x + params.magnets.distance_m
    own = -3 * chi * vol * MU0 * m**2 / (16 * math.pi**2 * r**7)
    lines = []
    for theta in (0.0, 30.0, 60.0, 90.0, 120.0, 150.0):
        fm.set_actuators(1.5, [theta])
        f_full = _fx(fm, x, vol)[:, 0]
        f_map = amap.force(ActuatorCommand(1.5, (theta,)), x)
        gap = f_full - f_map
        assert np.all(gap < 0)  # the neglected term always attracts
        np.testing.assert_allclose(gap, own, rtol=1e-9)
        ratio = f"{gap[3] / f_map[3]:+.1%} of the map" if abs(theta - 90) > 1 else "map 0"
        lines.append(f"Setup 2 at {theta:3.0f} deg, x = 0: gap {gap[3] * 1e9:.2f} nN ({ratio})")
    # the gap is B_PM / B_H of the repulsive force at 0 deg: 12 % at the centre
    b_pm = MU0 * m / (4 * math.pi * 0.1**3)
    fm.set_actuators(1.5, [0.0])
    f0 = amap.force(ActuatorCommand(1.5, (0.0,)), 0.0)[0]
    assert own[3] / f0 == pytest.approx(-b_pm / (params.coil.k_t_per_a * 1.5), rel=1e-9)
    print("\n".join(lines))


def test_setup3_map_gap_to_full_model(params, rng):
    """Full minus map = the cross terms (m_i . B_PMj) that Eq 11 drops, exactly."""
    amap = build_actuation_map(params, 3)
    fm = build_field_model(params, 3)
    vol, chi = params.marble.volume_m3, params.marble.chi_eff
    mags = fm.magnets
    for _ in range(30):
        x = rng.uniform(-0.03, 0.03)
        angles = (rng.uniform(0, 90), rng.uniform(0, 90))
        fm.set_actuators(1.5, list(angles))
        f_full = _fx(fm, x, vol)[0, 0]
        f_map = amap.force(ActuatorCommand(1.5, angles), x)[0]
        mv = [mg.moment_vector for mg in mags]
        rs = [abs(x - mg.position_m[0]) for mg in mags]
        ux = [np.sign(x - mg.position_m[0]) for mg in mags]
        gap = (
            -3
            * chi
            * vol
            * MU0
            / (16 * math.pi**2)
            * sum(
                ux[i] / rs[i] ** 4 * sum(mv[i] @ mv[j] / rs[j] ** 3 for j in range(2))
                for i in range(2)
            )
        )
        assert f_full - f_map == pytest.approx(gap, rel=1e-7, abs=1e-9 * abs(f_map))


def test_the_magnets_own_field_on_the_axis_is_the_dipole_field_there():
    """The one named formula (fields.equatorial_field_t) against the general dipole field:
    on the channel axis a magnet's moment is perpendicular to the line to the marble."""
    from sandbox.magnetics.fields import (
        dipole_field_and_gradient,
        equatorial_field_t,
        equatorial_radius_m,
    )

    for r in (0.004, 0.03, 0.1):
        B, _ = dipole_field_and_gradient(np.array([[r, 0.0, 0.0]]), np.zeros((1, 3)),
                                         np.array([[0.0, 0.0, 3.25]]))
        assert B[0, 2] == pytest.approx(-equatorial_field_t(3.25, r), rel=1e-12)
        assert abs(B[0, 0]) < 1e-15 and abs(B[0, 1]) < 1e-15
        assert equatorial_radius_m(3.25, equatorial_field_t(3.25, r)) == pytest.approx(r, rel=1e-12)


def test_setup1_without_current_is_the_magnets_own_attraction(params):
    """Eq 8 at I = 0: only the magnet's own field, pulling the marble towards the magnet."""
    from sandbox.magnetics.fields import equatorial_field_t
    from sandbox.magnetics.onaxis import prefactor

    m = build_actuation_map(params, 1)
    for x in (-0.08, -0.03, 0.02):
        r = x - m.magnet_x_m
        got = float(m.force(ActuatorCommand(0.0, ()), [x])[0])
        want = -prefactor(m.chi_eff, m.volume_m3, m.moment_a_m2) * equatorial_field_t(
            m.moment_a_m2, r) / r**4
        assert got == pytest.approx(want, rel=1e-12) and got < 0.0


@pytest.mark.parametrize("setup", [1, 2, 3, "two-marbles"])
@pytest.mark.parametrize("model", ["paper", "axis", "vector"])
def test_every_map_is_its_geometry_times_its_inverse(params, setup, model):
    """The one rule: a map's command and force are its inverse's applied to its geometry, and
    changing the model changes only the inverse (the geometry's fields stay)."""
    import dataclasses

    from sandbox.magnetics.inverses import AXIS, PAPER, VectorInverse, inverse_of

    m = build_actuation_map(override(params, {"control.map": model}), setup)
    inv = m.inverse
    assert inv is inverse_of(model, m.vector)
    assert isinstance(inv, VectorInverse) == (model == "vector")
    two = setup == "two-marbles"
    f = np.array([3e-8, -2e-8]) if two else np.array([3e-8])
    x = np.array([-0.01, 0.012]) if two else np.array([0.004])
    res = m.command(f, x)
    again = inv.command(m, f, x)
    assert res.command == again.command and res.reason == again.reason
    np.testing.assert_array_equal(m.force(res.command, x), inv.force(m, res.command, x))
    for other, want in (("paper", PAPER), ("axis", AXIS)):
        o = dataclasses.replace(m, model=other)
        assert o.inverse is want
        assert o.command(f, x).command == want.command(m, f, x).command
        for name in ("chi_eff", "volume_m3", "moment_a_m2"):
            assert getattr(o, name) == getattr(m, name)
