"""Model-aware actuation maps (control.map = axis | vector) against the full vector plant."""

import numpy as np
import pytest

from sandbox.magnetics.actuation import axis_force, build_actuation_map
from sandbox.magnetics.model import build_field_model
from sandbox.magnetics.plant_io import ActuatorCommand
from sandbox.params import default_params as _default_params
from sandbox.params import override


def default_params():
    """The defaults with the linear law: the model-aware maps are linear in chi_eff (Eq 3), so
    their inverse is exact only against a linear plant."""
    return override(_default_params(), {"marble.magnetisation": "linear"})


def _true(p, setup, cmd, xs):
    fm = build_field_model(p, 3 if setup == "two-marbles" else setup)
    fm.set_actuators(cmd.coil_current_a, list(cmd.magnet_angles_deg) or [0.0])
    pts = np.zeros((len(xs), 3))
    pts[:, 0] = xs
    return fm.marble_forces(pts, np.full(len(xs), p.marble.volume_m3))[:, 0]


@pytest.mark.parametrize("setup", [1, 2, 3])
def test_axis_closed_form_is_the_vector_model_on_the_axis(setup):
    p = default_params()
    rng = np.random.default_rng(4)
    fm = build_field_model(p, setup)
    xm = fm.magnet_positions_m[:, 0]
    mom = [m.moment_a_m2 for m in fm.magnets]
    xs = rng.uniform(-0.07, 0.07, 7)
    for _ in range(5):
        ang = rng.uniform(0, 180, len(xm))
        cur = rng.uniform(-2, 2)
        cmd = ActuatorCommand(cur, tuple(ang))
        got = axis_force(xs, xm, mom, ang, p.coil.k_t_per_a * cur, p.marble.chi_eff,
                         p.marble.volume_m3)
        np.testing.assert_allclose(got, _true(p, setup, cmd, xs), rtol=1e-9, atol=1e-18)


def test_the_issue_example_setup3_at_4p7_cm():
    p = default_params()
    cmd = ActuatorCommand(1.5, (0.0, 70.0))
    paper = build_actuation_map(p, 3).force(cmd, [0.047])[0]
    axis = build_actuation_map(override(p, {"control.map": "axis"}), 3).force(cmd, [0.047])[0]
    assert paper == pytest.approx(-616e-9, rel=2e-3)  # the paper's map: away from magnet 2
    assert axis == pytest.approx(150e-9, rel=2e-3)  # the truth: towards it
    assert axis == pytest.approx(_true(p, 3, cmd, [0.047])[0], rel=1e-9)


@pytest.mark.parametrize("model", ["axis", "vector"])
@pytest.mark.parametrize("setup", [1, 2, 3])
def test_inverse_gives_the_desired_true_force(model, setup):
    p = override(default_params(), {"control.map": model})
    m = build_actuation_map(p, setup)
    n_ok = 0
    for x in (-0.03, -0.01, 0.0, 0.02, 0.04):
        lo, hi = m.force_bounds([x])
        for f in np.linspace(lo[0], hi[0], 5)[1:-1]:
            r = m.command([f], [x])
            assert not r.saturated
            assert _true(p, setup, r.command, [x])[0] == pytest.approx(f, rel=1e-6, abs=1e-13)
            n_ok += 1
        # beyond the range: saturated, and the force is the bound
        r = m.command([hi[0] * 1.5 + 1e-7], [x])
        assert r.saturated and r.force_n[0] == pytest.approx(hi[0], rel=1e-6)
    assert n_ok == 15


def test_paper_map_misses_the_true_force_in_setup2():
    p = default_params()
    m = build_actuation_map(p, 2)
    r = m.command([-2e-7], [-0.03])
    # Eq 10 neglects the magnet's own attraction (hundreds of nN at 7 cm from it)
    assert abs(_true(p, 2, r.command, [-0.03])[0] - (-2e-7)) > 1e-7


@pytest.mark.parametrize("model", ["axis", "vector"])
def test_two_marble_inverse_is_exact_on_the_axis(model):
    p = override(default_params(), {"control.map": model})
    m = build_actuation_map(p, "two-marbles")
    x = np.array([0.03, -0.025])
    for f in ([1e-8, -2e-8], [-3e-8, 1e-8], [0.0, 0.0]):
        r = m.command(f, x)
        assert not r.saturated
        np.testing.assert_allclose(_true(p, "two-marbles", r.command, x), f, atol=1e-13)
        np.testing.assert_allclose(r.force_n, f, atol=1e-13)


def test_force_bounds_contain_every_reachable_force():
    p = override(default_params(), {"control.map": "axis"})
    rng = np.random.default_rng(1)
    for setup in (1, 2, 3):
        m = build_actuation_map(p, setup)
        xs = np.linspace(-0.05, 0.05, 11)
        lo, hi = m.force_bounds(xs)
        for _ in range(20):
            if setup == 1:
                cmd = ActuatorCommand(rng.uniform(-2, 2), ())
            else:
                cmd = ActuatorCommand(1.5, tuple(rng.uniform(m.angle_min_deg, m.angle_max_deg,
                                                             1 if setup == 2 else 2)))
            f = m.force(cmd, xs)
            assert np.all(f >= lo - 1e-15) and np.all(f <= hi + 1e-15)


def test_unknown_map_model_is_a_parameter_error():
    from sandbox.errors import ParameterError

    with pytest.raises(ParameterError, match="control.map"):
        override(default_params(), {"control.map": "exact"})


def test_scalar_fast_path_matches_the_vectorised_reference():
    from sandbox.magnetics.actuation import axis_force_1

    rng = np.random.default_rng(7)
    for _ in range(50):
        k = int(rng.integers(1, 3))
        xm = rng.uniform(-0.1, 0.1, k)
        mom = rng.uniform(0.5, 3.0, k)
        ang = rng.uniform(0, 180, k)
        x = float(rng.uniform(-0.08, 0.08))
        b = float(rng.uniform(-3e-3, 3e-3))
        mags = [(a, m, np.cos(np.radians(t)), np.sin(np.radians(t)))
                for a, m, t in zip(xm, mom, ang, strict=True)]
        ref = axis_force([x], xm, mom, ang, b, 1.0, 1.4e-8)[0]
        assert axis_force_1(x, mags, b, 1.0, 1.4e-8) == pytest.approx(ref, rel=1e-12, abs=1e-20)
