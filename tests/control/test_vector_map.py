"""The vector map's Langevin-aware on-axis inverse against its reference.

``control.map = vector`` used to start from the linear on-axis inverse and correct it on the
vector model by a fixed point (about three field evaluations a tick with the Langevin law);
now it starts from the on-axis inverse with the Langevin law, which for the default nominal
model (point dipoles, uniform coil) *is* the vector model on the axis. The reference
(``refine_vector_ref``) is the old way; iterated to 1e-13 it is the exact inverse.
"""

from __future__ import annotations

import numpy as np
import pytest

from sandbox.magnetics.actuation import (
    LangevinLaw,
    axis_is_exact,
    build_actuation_map,
)
from sandbox.magnetics.inverses import refine_vector_ref
from sandbox.magnetics.model import build_field_model
from sandbox.magnetics.plant_io import ActuatorCommand
from sandbox.params import default_params, override

SETUPS = (1, 2, 3, "two-marbles")


def _map(setup, extra=None):
    p = override(default_params(), {"control.map": "vector", **(extra or {})})
    return p, build_actuation_map(p, setup)


def _cmd(r) -> np.ndarray:
    return np.array(r.command.magnet_angles_deg + (r.command.coil_current_a,))


def _cases(m, setup, rng, n):
    """Positions and desired forces, a third of them beyond the actuators' reach."""
    for _ in range(n):
        if setup == "two-marbles":
            x = rng.uniform(-0.05, 0.05, 2)
            reach = m.force(ActuatorCommand(1.5, tuple(rng.uniform(0, 180, 2))), x)
            yield x, reach * rng.uniform(0.5, 1.3)
        else:
            x = rng.uniform(-0.05, 0.05, 1)
            lo, hi = m.force_bounds(x)
            yield x, rng.uniform(1.2 * lo, 1.2 * hi)


@pytest.mark.parametrize("setup", SETUPS)
def test_langevin_start_is_the_reference_map(setup):
    p, m = _map(setup)
    assert m.vector.law is not None and m.vector.exact  # the default nominal model
    rng = np.random.default_rng(11)
    n_free = n_sat = 0
    for x, f in _cases(m, setup, rng, 60):
        r = m.command(f, x)
        if r.saturated:
            # at the limits: the command the map gave before, to the last bit in 2D (the
            # reference's own path) and the same limit in 1D
            old = refine_vector_ref(m, m.vector_force, f, x)
            assert old.saturated
            np.testing.assert_array_equal(_cmd(r), _cmd(old))
            np.testing.assert_allclose(r.force_n, old.force_n, rtol=1e-10, atol=1e-22)
            n_sat += 1
            continue
        exact = refine_vector_ref(m, m.vector_force, f, x, iters=50, tol=1e-13)
        assert not exact.saturated
        np.testing.assert_allclose(_cmd(r), _cmd(exact), rtol=0, atol=1e-8)  # deg, A
        # the force is the vector model's and the desired one
        np.testing.assert_allclose(r.force_n, m.vector_force(r.command, x), rtol=1e-10)
        np.testing.assert_allclose(r.force_n, f, rtol=1e-10, atol=1e-22)
        n_free += 1
    assert n_free >= 25 and n_sat >= 10


@pytest.mark.parametrize("setup", SETUPS)
def test_the_langevin_axis_closed_form_is_the_vector_model_on_the_axis(setup):
    p, m = _map(setup)
    rng = np.random.default_rng(5)
    checked = 0
    for x, f in _cases(m, setup, rng, 40):
        r = m.solve_langevin(m.vector.law, f, x)
        if r is None:
            continue
        np.testing.assert_allclose(r.force_n, m.vector_force(r.command, x), rtol=1e-10)
        checked += 1
    assert checked >= 20


def test_law_slope_is_the_derivative_of_the_secant_susceptibility():
    p = default_params()
    law = LangevinLaw.of(build_field_model(p, 2).material)
    assert law is not None
    for b in (1e-5, 1e-3, 3e-3, 2e-2, 0.2):
        h = 1e-3 * b
        num = (law.ratio(b + h)[0] - law.ratio(b - h)[0]) / (2 * h)
        assert law.ratio(b)[1] == pytest.approx(num, rel=1e-5)
    # saturation lowers the susceptibility: the ratio falls from 1
    assert law.ratio(1e-9)[0] == pytest.approx(1.0, rel=1e-9)
    assert law.ratio(3e-3)[0] < 0.99 and law.ratio(3e-3)[1] < 0.0


def test_linear_law_has_no_langevin_start():
    p, m = _map(2, {"marble.magnetisation": "linear"})
    assert m.vector.law is None
    r = m.command([5e-8], [0.01])
    assert r.force_n[0] == pytest.approx(5e-8, rel=1e-4)


def test_a_placement_error_is_refined_on_the_vector_model():
    # a tilted magnet: the closed form is only the start, the vector model corrects it
    p, m = _map(3, {"placement.magnet_tilt_deg": 3.0})
    assert not axis_is_exact(build_field_model(p, 3)) and not m.vector.exact
    gaps = []
    for x, f in ((0.01, 5e-8), (-0.02, -3e-8), (0.03, 1e-8)):
        r = m.command([f], [x])
        assert not r.saturated
        got = m.vector_force(r.command, [x])[0]
        assert got == pytest.approx(f, rel=1e-4) and r.force_n[0] == got
        start = m.solve_langevin(m.vector.law, [f], [x])
        assert start is not None
        gaps.append(abs(m.vector_force(start.command, [x])[0] / f - 1.0))
    assert max(gaps) > 1e-4  # the start alone would miss: the refinement did the rest


@pytest.mark.parametrize("scale", [1.5, 3.4, 10.0, 1e3, 1e12])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_setup1_vector_map_saturates_far_beyond_reach(scale, sign):
    """Issue 24: a request a few times what the coil can reach made the Langevin Newton step
    divide by zero (its slope vanishes where the fluid saturates). It must clip to the current
    limit, say so, and report the force the limit gives."""
    p, m = _map(1)
    for xv in (-0.05, -0.02, 0.0, 0.03, 0.05):
        x = np.array([xv])
        lo, hi = m.force_bounds(x)
        f = np.array([sign * scale * max(abs(lo[0]), abs(hi[0]))])
        r = m.command(f, x)
        assert r.saturated and r.reason == "current_limit"
        assert abs(r.command.coil_current_a) == m.max_current_a
        got = float(r.force_n[0])
        assert got == pytest.approx(hi[0] if f[0] > hi[0] else lo[0], rel=1e-9)


def test_setup1_vector_map_inside_reach_is_unchanged_by_the_bracket():
    """Inside the reachable range the inverse still hits the request (no clipping)."""
    p, m = _map(1)
    rng = np.random.default_rng(3)
    for _ in range(50):
        x = rng.uniform(-0.05, 0.05, 1)
        lo, hi = m.force_bounds(x)
        f = rng.uniform(0.95 * lo, 0.95 * hi)
        r = m.command(f, x)
        assert not r.saturated
        assert float(r.force_n[0]) == pytest.approx(float(f[0]), rel=1e-9, abs=1e-18)
