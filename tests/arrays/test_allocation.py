"""Force allocation for N marbles (issue 29 item 2)."""

from __future__ import annotations

import math

import numpy as np

from sandbox.arrays.allocation import ArrayMap, array_map_for
from sandbox.arrays.basis import dipole_basis
from sandbox.arrays.layout import layout_from_dict, layout_from_setup, load_layout
from sandbox.control.plant import ActuationMap
from sandbox.magnetics.actuation import build_actuation_map
from sandbox.magnetics.fields import dipole_field_and_gradient, loop_field, numerical_gradient
from sandbox.magnetics.loops import loop_basis
from sandbox.params import default_params, override


def test_bases_are_the_numpy_fields():
    pt = np.array([[0.013, 0.0007, 0.0]])
    pos = np.array([[-0.02, 0.03, -0.004]])
    by, byx, byy, bz, bzx, bzy = dipole_basis(*pt[0], *pos[0])
    for m, b, dx, dy in (((0, 1.0, 0), by, byx, byy), ((0, 0, 1.0), bz, bzx, bzy)):
        B, J = dipole_field_and_gradient(pt, pos, np.array([m]))
        assert np.allclose(b, B[0], rtol=1e-13, atol=0)
        tol = 1e-12 * np.abs(J).max()
        assert np.allclose(dx, J[0][:, 0], rtol=1e-12, atol=tol)
        assert np.allclose(dy, J[0][:, 1], rtol=1e-12, atol=tol)
    b, dx, dy = loop_basis(0.013, 0.0007, 0.0, 0.01, 0.001, -0.004, 0.003, 150)

    def f(p):
        return loop_field(p - np.array([0.01, 0.001, 0.0]), 0.003, -0.004, 150.0)

    assert np.allclose(b, f(pt)[0], rtol=1e-12, atol=0)
    J = numerical_gradient(f, pt, 3e-8)[0]
    assert np.allclose(dx, J[:, 0], rtol=1e-6)
    assert np.allclose(dy, J[:, 1], rtol=1e-6)


def test_meets_the_protocol_and_setup3_two_marbles_agrees_with_eq16_18():
    # the two-marble map's on-axis model (Eq 16-18 with the magnets' own fields) and the
    # allocator's vector model are the same physics on the axis: same angles where the
    # solution is inside the limits
    p = override(default_params(), {"control.map": "axis"})
    tm = build_actuation_map(p, "two-marbles")
    am = array_map_for(layout_from_setup(p, "two-marbles"), p, period_s=100.0, law=None)
    assert isinstance(am, ActuationMap)
    for x, f in (((0.03, -0.025), (1e-7, -5e-8)), ((0.045, -0.02), (-2e-7, 1e-7))):
        am.reset()
        r, r2 = am.command(np.array(f), np.array(x)), tm.command(np.array(f), np.array(x))
        assert not r.saturated and not r2.saturated and r.saturated_marbles == ()
        assert np.allclose(r.command.magnet_angles_deg, r2.command.magnet_angles_deg, atol=1e-3)
        assert np.allclose(tm.force(r.command, np.array(x)), f, rtol=1e-5, atol=0)
        assert np.allclose(am.force(r2.command, np.array(x)), f, rtol=1e-12, atol=1e-22)


def _three():
    p = default_params()
    return p, array_map_for(load_layout("three-marbles-designed"), p)


def test_three_marbles_within_limits_and_slew_warm_started():
    p, am = _three()
    lay = am.layout
    prev = [m.angle_deg for m in lay.magnets]
    step = max(m.rate_deg_s for m in lay.magnets) / p.camera.fps
    met = 0
    for k in range(60):
        t = k / 30
        x = [-0.05 + 0.01 * math.sin(t / 6), 0.01 * math.sin(t / 5), 0.05 - 0.01 * math.sin(t / 8)]
        f = [6e-8 * math.sin(0.7 * t + j) for j in range(3)]
        r = am.command(f, x)
        ang = r.command.magnet_angles_deg
        limits = [(m.angle_min_deg, m.angle_max_deg) for m in lay.magnets]
        assert all(lo <= a <= hi for (lo, hi), a in zip(limits, ang, strict=True))
        assert max(abs(a - b) for a, b in zip(ang, prev, strict=True)) <= step * (1 + 1e-9)
        prev = list(ang)
        if k >= 15:  # after the start from rest (slew-limited), every tick meets the forces
            assert not r.saturated, (k, r.reason, r.shortfall_n)
            assert np.allclose(am.force(r.command, x), f, rtol=1e-3, atol=1e-10)
            met += 1
    assert met == 45


def test_saturation_report_names_the_marble_and_the_limit():
    p, am = _three()
    x = [-0.05, 0.0, 0.05]
    for _ in range(40):  # settle from rest
        am.command([0.0, 0.0, 0.0], x)
    r = am.command([0.0, 2e-5, 0.0], x)  # 20 uN: far beyond what the magnets give
    assert r.saturated and 1 in r.saturated_marbles
    assert r.shortfall_n[1] > 1e-5
    assert r.reason and r.reason != "unreachable"
    bad = am.command([math.nan, 0.0, 0.0], x)
    assert bad.saturated and bad.reason == "nonfinite"


def test_small_coil_array_allocates_two_marbles():
    coils = [{"position_m": [x, 0.0, -0.004], "radius_m": 0.004, "turns": 400,
              "current_max_a": 1.0} for x in (-0.012, 0.0, 0.012)]
    lay = layout_from_dict({"name": "coils", "coil": coils,
                            "helmholtz": {"current_a": 1.5}})
    am = ArrayMap(lay, 1.0, 1.4e-8, period_s=1.0)
    x = [-0.006, 0.006]
    for _ in range(3):
        r = am.command([2e-8, -1e-8], x)
    assert not r.saturated, r.shortfall_n
    assert len(r.command.coil_currents_a) == 3
    assert all(abs(i) <= 1.0 for i in r.command.coil_currents_a)
    assert np.allclose(am.force(r.command, x), [2e-8, -1e-8], rtol=1e-3)


def test_same_bits_twice():
    p, am = _three()
    _, am2 = _three()
    x = [-0.05, 0.0, 0.05]
    for k in range(5):
        a = am.command([1e-8 * k] * 3, x)
        b = am2.command([1e-8 * k] * 3, x)
        assert a.command == b.command
