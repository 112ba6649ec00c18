"""The control tick's fast paths against their references (issue 16, per-tick cost).

The paper maps and the state-feedback laws run on Python floats where numpy's per-call
overhead dominated; they must give the same bits as the array forms they replace (the
two-marble map's default trajectory depends on them). The vector map's plain-float field
must agree with ``FieldModel.marble_forces``.
"""

from __future__ import annotations

import numpy as np
import pytest

from sandbox.control.observer import Estimate
from sandbox.control.statefb import LQI, PID, SlidingMode
from sandbox.magnetics.actuation import build_actuation_map
from sandbox.magnetics.inverses import vector_force_fn
from sandbox.magnetics.model import build_field_model
from sandbox.magnetics.plant_io import ActuatorCommand
from sandbox.params import default_params, override


def _bits(a) -> list[str]:
    return [float(v).hex() for v in np.asarray(a, float).reshape(-1)]


def _same(r1, r2) -> None:
    assert r1.saturated == r2.saturated and r1.reason == r2.reason
    assert r1.command.coil_current_a == r2.command.coil_current_a
    assert _bits(r1.command.magnet_angles_deg) == _bits(r2.command.magnet_angles_deg)
    assert _bits(r1.force_n) == _bits(r2.force_n)


def test_two_marble_paper_map_is_an_independent_lapack_solve():
    """Eq 18's closed-form 2x2 inverse (no LAPACK on the trajectory's path) against numpy's
    LAPACK solve, and its truncated least squares against ``lstsq`` where R is near
    singular: the angles agree to 1e-9 deg, the flags exactly."""
    amap = build_actuation_map(default_params(), "two-marbles")
    x1, x2 = amap.magnet1_x_m, amap.magnet2_x_m
    rng = np.random.default_rng(16)
    n_clipped = n_singular = 0
    for _ in range(3000):
        x = rng.uniform(x1 + 0.004, x2 - 0.004, 2)
        if rng.random() < 0.05:  # both marbles at (nearly) the same x: near-singular R
            x[1] = x[0] + rng.normal() * 1e-9
        at_magnet = rng.random() < 0.03
        if at_magnet:
            x[rng.integers(2)] = x1 + 1e-5
        f = rng.normal(size=2) * 10 ** rng.uniform(-9, -5)
        res = amap.solve_paper(f, x)
        R = amap.matrix(x)
        ill = np.linalg.cond(R) > amap.max_condition
        c = np.linalg.lstsq(R, f, rcond=1.0 / amap.max_condition)[0] if ill else (
            np.linalg.solve(R, f))
        cc = np.clip(c, -1.0, 1.0)
        want = np.degrees(np.arccos(cc))
        np.testing.assert_allclose(res.command.magnet_angles_deg, want, rtol=0, atol=1e-9)
        singular = ill or at_magnet
        assert res.reason == ("singular" if singular else (
            "angle_limit" if np.any(cc != c) else ""))
        np.testing.assert_allclose(res.force_n, R @ np.cos(np.radians(want)), rtol=1e-9,
                                   atol=1e-18)
        n_clipped += res.reason == "angle_limit"
        n_singular += res.reason == "singular"
    assert n_clipped > 100 and n_singular > 50  # both branches were exercised


@pytest.mark.parametrize("setup", [2, 3])
def test_single_marble_paper_maps_achieved_force_is_the_array_model(setup):
    amap = build_actuation_map(default_params(), setup)
    rng = np.random.default_rng(setup)
    sat = 0
    for _ in range(2000):
        x = rng.uniform(-0.06, 0.06)
        f = rng.normal() * 10 ** rng.uniform(-9, -6)
        res = amap.command([f], [x])
        # the map's force() is the numpy form of the same model (the reference)
        assert _bits(res.force_n) == _bits(amap.force(res.command, np.array([x])))
        sat += res.saturated
    assert sat > 100


def _est(x, v, d):
    class Fixed:
        def reset(self):
            pass

        def update(self, t_s, x_m):
            return Estimate(np.array(x), np.array(v), np.array(d))

        def input(self, f):
            pass

    return Fixed()


@pytest.mark.parametrize("kind", ["pid", "lqi", "smc"])
def test_state_feedback_laws_are_their_closed_forms_bit_for_bit(kind):
    m, c = 2.0e-5, 1.1e-4
    rng = np.random.default_rng(7)
    for _ in range(300):
        x = rng.normal(size=2) * 1e-3
        v = rng.normal(size=2) * 1e-3
        d = rng.normal(size=2) * 1e-8
        obs = _est(x, v, d)
        if kind == "pid":
            ctl = PID(-6 * c, -c, -c, obs, m, c, integral_limit_n=2e-7)
        elif kind == "lqi":
            ctl = LQI(np.array([1e-5, 2e-4, 5e-5]), obs, m, c)
        else:
            ctl = SlidingMode(2.0, 2e-7, 1e-3, obs, m, c)
        xd, vd, ad = rng.normal(size=(3, 2)) * 1e-3
        f0 = ctl.update(0.0, x, xd, vd, ad)
        ctl.saturation(f0, f0 * 0.5, True)  # anti-windup active on the next step
        f = ctl.update(0.5, x, xd, vd, ad)
        e, de = x - xd, v - vd
        # each law's closed form (statefb's docstrings), on arrays
        if kind == "pid":
            fb = ctl.kp * e + ctl.ki * ctl.integral + ctl.kd * de
        elif kind == "lqi":
            fb = -(ctl.k_int * ctl.integral + ctl.k_pos * e + ctl.k_vel * de)
        else:
            s = de + ctl.lam * e
            fb = (ctl.c - ctl.m * ctl.lam) * de - ctl.gain * np.clip(s / ctl.phi, -1.0, 1.0)
        want = fb + c * vd + m * ad - d
        assert _bits(f) == _bits(want)


@pytest.mark.parametrize("setup", [2, 3])
def test_vector_map_plain_float_field_matches_the_field_model(setup):
    p = override(default_params(), {"control.map": "vector"})
    fm = build_field_model(p, setup)
    vol = p.marble.volume_m3
    fast = vector_force_fn(fm, vol)
    assert fast.__name__ == "fx_fast"  # the default nominal model has the plain-float twin
    ref_fm = build_field_model(p, setup)
    rng = np.random.default_rng(3)
    for _ in range(200):
        x = rng.uniform(-0.05, 0.05, 1)
        cmd = ActuatorCommand(rng.uniform(-1, 1), tuple(rng.uniform(0, 180, setup - 1)))
        ref_fm.set_actuators(cmd.coil_current_a, list(cmd.magnet_angles_deg))
        pts = np.zeros((1, 3))
        pts[0, 0] = x[0]
        want = ref_fm.marble_forces(pts, np.array([vol]))[:, 0]
        got = fast(cmd, x)
        assert got == pytest.approx(want, rel=1e-10, abs=1e-22)
