"""The plain-float force (the definition the C kernel mirrors) against the physics: the
co-energy's gradient, the Langevin law's limits, the tables it declines."""

from __future__ import annotations

import numpy as np
import pytest

from sandbox.magnetics.fastfield import fast_kernel_for
from sandbox.magnetics.model import build_field_model
from sandbox.params import default_params, override


def params(**kv):
    """Default parameters with dotted overrides."""
    p = default_params()
    return override(p, kv) if kv else p


@pytest.mark.parametrize("setup", [1, 2, 3])
def test_fast_kernel_is_minus_grad_of_the_linear_coenergy(setup):
    """The plain-float force (the sum over sources, the Jacobian, Eq 3) against a central
    difference of the linear law's co-energy U = -chi_eff V |B|^2 / (2 mu0), B from the field
    model alone: no Jacobian and no force law in the reference."""
    from sandbox.physics import MU0

    p = params(**{"marble.magnetisation": "linear"})
    fm = build_field_model(p, setup)
    fast = fast_kernel_for(fm)
    assert fast is not None
    chi = p.marble.chi_eff
    rng = np.random.default_rng(1)
    for _ in range(4):
        i = rng.uniform(-2, 2)
        ang = rng.uniform(0, 180, fm.n_magnets)
        fm.set_actuators(i, ang)
        fast.set_actuators(i, ang)
        vol = rng.uniform(1e-9, 2e-8)

        def u(q, vol=vol):
            b = fm.field(q[None])[0]
            return -chi * vol * float(b @ b) / (2 * MU0)

        for x in rng.uniform(-0.08, 0.08, 3):
            pt = np.array([x, rng.uniform(-3e-4, 3e-4), 0.0])
            h = 1e-6
            grad = np.array([(u(pt + h * e) - u(pt - h * e)) / (2 * h) for e in np.eye(3)])
            f = np.array(fast.force(*pt, vol))
            np.testing.assert_allclose(f, -grad, rtol=1e-5, atol=1e-6 * np.abs(f).max())


def test_fast_kernel_declines_what_it_cannot_mirror():
    # the direct finite models are the numpy field model's (field_table.mode = direct)
    direct = {"coil.model": "loops", "field_table.mode": "direct"}
    assert fast_kernel_for(build_field_model(params(**direct), 1)) is None
    assert fast_kernel_for(build_field_model(params(**{"coil.model": "loops"}), 1)) is not None


@pytest.mark.parametrize("interactions", [False, True])
def test_fast_kernel_with_marble_interactions(interactions):
    p = params()
    fm = build_field_model(p, 3)
    fast = fast_kernel_for(fm)
    fm.set_actuators(1.5, (10.0, 60.0))
    fast.set_actuators(1.5, (10.0, 60.0))
    pts = np.array([[-0.004, 0.0001, 0.0], [0.0, -0.0002, 0.0], [0.0035, 0.0, 0.0]])
    vol = np.array([1.4e-8, 0.7e-8, 2.0e-8])
    ref = fm.marble_forces(pts, vol, interactions=interactions)
    got = np.array(fast.forces([tuple(q) for q in pts], list(vol), interactions))
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max())
    if interactions:  # at a few mm the induced pair force matters
        plain = fm.marble_forces(pts, vol)
        assert np.abs(ref - plain).max() > 1e-3 * np.abs(plain).max()


def test_world_two_marbles_fast_equals_numpy_path():
    from sandbox.magnetics.plant_io import ActuatorCommand
    from sandbox.world import World

    out = []
    for fast in (True, False):
        p = params(**{"capillary.enabled": False})
        w = World(p, build_field_model(p, 3), fast_field=fast,
                  initial_command=ActuatorCommand(1.5, (20.0, 50.0)))
        w.add_ferrofluid_marble(-0.01)
        w.add_ferrofluid_marble(0.01)
        w.advance_to(5.0)
        out.append(w.state()["x_m"])
    np.testing.assert_allclose(out[0], out[1], rtol=1e-9)
    assert abs(out[0][0] + 0.01) > 1e-4  # they moved


# --- the Langevin law of the fast path (issue 17 item 4; the C kernel repeats it bit for bit) --


def test_langevin_limits():
    from sandbox.magnetics.fastfield import langevin, langevin_chi
    from sandbox.physics import effective_susceptibility

    # linear limit: chi -> chi_eff as B -> 0; from L(x) = x/3 - x^3/45 and x + c L(x) = h,
    # chi / chi_eff = 1 - x^2 / (15 (1 + c/3)) to leading order
    for chi0, demag in ((1.5, True), (1.5, False), (4.0, True)):
        c = chi0 if demag else 0.0
        ce = effective_susceptibility(chi0, demag)
        assert langevin_chi(0.0, chi0, 0.011, c) == pytest.approx(ce, rel=1e-15)
        b = 1e-5
        h = 3 * chi0 * b / 0.011
        x = h / (1 + c / 3)  # to first order; the cubic term gives the correction
        expect = ce * (1 - x**2 / 15 / (1 + c / 3))
        assert langevin_chi(b, chi0, 0.011, c) == pytest.approx(expect, rel=1e-9)
    # saturation: M -> Ms, mu0 M = chi B -> Ms (1 - 1/x) for large x
    for b in (0.5, 1.0, 2.0):
        chi = langevin_chi(b, 1.5, 0.011, 1.5)
        m_over_ms = chi * b / 0.011
        assert 0.98 < m_over_ms < 1.0
        x = 3 * 1.5 * (b / 0.011 - m_over_ms / 3) / 1.0  # x = 3 chi0 (H0 - M/3) / Ms
        assert m_over_ms == pytest.approx(langevin(x)[0], rel=1e-12)
    # the series and the closed form of L(x) meet at x = 0.1
    lo, hi = langevin(0.1 - 1e-12), langevin(0.1)
    assert lo[0] == pytest.approx(hi[0], rel=1e-12)
    assert lo[1] == pytest.approx(hi[1], rel=1e-9)


def _coenergy_j(b_t: float, vol: float, chi0: float, sat_t: float, demag: bool) -> float:
    """U = -V int_0^B M(b) db, the marble's magnetic co-energy (M from the numpy reference by
    quadrature; in closed form without demagnetisation)."""
    from scipy.integrate import quad

    from sandbox.magnetics.force import langevin_susceptibility
    from sandbox.physics import MU0

    if not demag:  # int_0^B Ms L(a b) db = (Ms / a) ln(sinh(a B) / (a B)), a = 3 chi0 / (mu0 Ms)
        a = 3 * chi0 / sat_t
        ms = sat_t / MU0
        ab = a * b_t
        return -vol * ms / a * (ab - np.log(2 * ab) + np.log1p(-np.exp(-2 * ab)))
    m = lambda b: langevin_susceptibility(np.array([b]), chi0, sat_t, True)[0] * b / MU0  # noqa: E731
    return -vol * quad(m, 0.0, b_t, epsabs=0.0, epsrel=1e-13, limit=200)[0]


@pytest.mark.parametrize("demag", [True, False])
@pytest.mark.parametrize("x", [0.0, -0.05, -0.07, -0.085])
def test_langevin_force_is_minus_grad_of_the_coenergy(demag, x):
    p = params(**{"marble.demagnetisation": demag})
    fm = build_field_model(p, 2)
    fast = fast_kernel_for(fm)
    fm.set_actuators(1.5, [35.0])
    fast.set_actuators(1.5, [35.0])
    vol = p.marble.volume_m3
    pt = np.array([x, 2e-4, 0.0])

    def u(q):
        return _coenergy_j(float(np.linalg.norm(fm.field(q[None])[0])), vol, 1.5, 0.011, demag)

    h = 1e-5
    grad = np.array([(u(pt + h * e) - u(pt - h * e)) / (2 * h) for e in np.eye(3)])
    f = np.array(fast.force(*pt, vol))
    np.testing.assert_allclose(f, -grad, rtol=1e-5, atol=1e-6 * np.abs(f).max())


def test_langevin_force_near_a_magnet_is_far_below_linear():
    """The audit's figure: linear/Langevin 19.5 at x = -8.85 cm (0.21 T) in Setup 2 at 90 deg."""
    out = {}
    for law in ("linear", "langevin"):
        fm = build_field_model(params(**{"marble.magnetisation": law}), 1)
        fast = fast_kernel_for(fm)
        fast.set_actuators(0.0, [0.0])
        out[law] = fast.force(-0.0885, 0.0, 0.0, 1.4137e-8)[0]
        ws = fast.force(0.0, 0.0, 0.0, 1.4137e-8)[0]
        out[law + "0"] = ws
    assert out["linear"] / out["langevin"] > 10
    # and in the workspace the two laws differ by a few per cent only (B about 0.3 mT)
    assert out["linear0"] / out["langevin0"] == pytest.approx(1.0, abs=0.02)
