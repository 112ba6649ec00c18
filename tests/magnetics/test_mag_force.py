"""Force on a marble (Eq 3) against the gradient of its energy, and the Langevin law."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from sandbox.magnetics import (
    MU0,
    FieldModel,
    MarbleMaterial,
    PointDipole,
    UniformCoil,
    build_field_model,
    effective_susceptibility,
    induced_moments,
    langevin_susceptibility,
    marble_force,
)

VOL = 4.0 / 3.0 * math.pi * 1.5e-3**3


def _random_model(rng, n_magnets, material):
    mags = [
        PointDipole(rng.uniform(-0.05, 0.05, 3), rng.uniform(0.1, 4.0), rng.uniform(0, 360))
        for _ in range(n_magnets)
    ]
    coil = UniformCoil(1.817e-3, rng.uniform(-2.0, 2.0))
    return FieldModel(mags, coil, material)


def _points(rng, fm, n):
    out = []
    while len(out) < n:
        p = fm.magnet_positions_m[0] + rng.normal(size=3) * 0.06
        r = np.linalg.norm(fm.magnet_positions_m - p, axis=1)
        if r.min() > 0.01 and r[0] < 0.2:
            out.append(p)
    return np.array(out)


def _fd_grad(energy, p, h):
    g = np.empty(3)
    for b in range(3):
        dp = np.zeros(3)
        dp[b] = h
        g[b] = (energy(p + dp) - energy(p - dp)) / (2 * h)
    return g


# --- 3. Eq 3 is the gradient of the linear energy chi V |B|^2 / (2 mu0) -----------------------


@pytest.mark.parametrize("n_magnets", [1, 2])
def test_linear_force_is_gradient_of_energy(rng, n_magnets):
    material = MarbleMaterial(chi=1.5)
    chi = material.chi_eff
    assert chi == pytest.approx(1.0)
    for _ in range(8):
        fm = _random_model(rng, n_magnets, material)
        pts = _points(rng, fm, 10)
        F = fm.marble_forces(pts, np.full(len(pts), VOL))

        def energy(q, fm=fm):
            b = fm.field(q[None])[0]
            return chi * VOL / (2 * MU0) * float(b @ b)

        for p, f in zip(pts, F, strict=True):
            h = 1e-5 * np.min(np.linalg.norm(fm.magnet_positions_m - p, axis=1))
            g = _fd_grad(energy, p, h)
            assert np.linalg.norm(f - g) < 1e-6 * np.linalg.norm(g)


def test_force_scales_with_volume_and_chi_eff():
    """F is linear in V and in chi_eff = 3 chi / (3 + chi) (not in chi itself)."""
    B, J = np.array([[0, 0, 2e-3]]), np.zeros((1, 3, 3))
    J[0, 2, 0] = J[0, 0, 2] = 0.05
    f1 = marble_force(B, J, np.array([VOL]), MarbleMaterial(chi=1.5))[0, 0]
    assert f1 == pytest.approx(1.0 * VOL / MU0 * 0.05 * 2e-3, rel=1e-12)
    f2 = marble_force(B, J, np.array([2 * VOL]), MarbleMaterial(chi=4.04))[0, 0]
    assert f2 / f1 == pytest.approx(2 * 3 * 4.04 / 7.04, rel=1e-12)
    f3 = marble_force(B, J, np.array([VOL]), MarbleMaterial(chi=4.04, demagnetisation=False))
    assert f3[0, 0] / f1 == pytest.approx(4.04, rel=1e-12)
    assert effective_susceptibility(1e6) < 3.0
    m = induced_moments(B, np.array([VOL]), MarbleMaterial(chi=1.5))
    np.testing.assert_allclose(m, VOL * B / MU0, rtol=1e-12)


def test_langevin_force_is_gradient_of_coenergy(rng):
    """Saturating marble: F = grad of V * integral_0^|B| M(b) db (M from the Langevin law)."""
    material = MarbleMaterial(chi=1.5, magnetisation="langevin", saturation_t=0.011)

    def mag(b):
        return float(material.susceptibility_at(np.array([b]))[0]) * b / MU0

    fm = FieldModel([PointDipole(np.zeros(3), 3.25)], UniformCoil(1.817e-3, 1.0), material)
    pts = np.array([[0.02, 0.0, 0.0], [0.015, 0.01, 0.0], [0.0, 0.0, 0.03], [0.05, 0.02, 0.01]])
    F = fm.marble_forces(pts, np.full(len(pts), VOL))
    for p, f in zip(pts, F, strict=True):
        h = 1e-5 * np.linalg.norm(p)
        g = np.empty(3)
        for b in range(3):
            dp = np.zeros(3)
            dp[b] = h
            bp = np.linalg.norm(fm.field((p + dp)[None])[0])
            bm = np.linalg.norm(fm.field((p - dp)[None])[0])
            g[b] = VOL * quad(mag, bm, bp, epsabs=0, epsrel=1e-12)[0] / (2 * h)
        assert np.linalg.norm(f - g) < 1e-6 * np.linalg.norm(g)
    # near the magnet the saturating marble feels less than the linear one
    lin = FieldModel(
        [PointDipole(np.zeros(3), 3.25)], UniformCoil(1.817e-3, 1.0), MarbleMaterial(chi=1.5)
    )
    f_lin = lin.marble_forces(pts[:1], np.array([VOL]))
    assert 0.1 < np.linalg.norm(F[0]) / np.linalg.norm(f_lin[0]) < 0.95


def test_full_model_force_is_gradient_of_energy_in_every_setup(rng, params):
    chi = params.marble.chi_eff
    for setup in (1, 2, 3):
        fm = build_field_model(params, setup)
        for _ in range(5):
            fm.set_actuators(rng.uniform(-2, 2), list(rng.uniform(0, 180, 2)))
            p = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-1.8e-3, 1.8e-3), 0.0])
            f = fm.marble_forces(p[None], np.array([params.marble.volume_m3]))[0]

            def energy(q, fm=fm):
                b = fm.field(q[None])[0]
                return chi * params.marble.volume_m3 / (2 * MU0) * float(b @ b)

            g = _fd_grad(energy, p, 1e-6)
            assert np.linalg.norm(f - g) < 1e-6 * np.linalg.norm(g)


# --- 8. Langevin -------------------------------------------------------------------------------


@pytest.mark.parametrize("chi0", [0.5, 1.51, 4.04, 12.57])
@pytest.mark.parametrize("demag", [True, False])
def test_langevin_low_field_limit_is_chi_eff(chi0, demag):
    chi = langevin_susceptibility(np.array([1e-7, 1e-6, 1e-5]), chi0, 0.011, demag)
    np.testing.assert_allclose(chi, effective_susceptibility(chi0, demag), rtol=1e-4)
    # zero field: the limit itself, not NaN
    assert langevin_susceptibility(np.array([0.0]), chi0, 0.011, demag)[0] == pytest.approx(
        effective_susceptibility(chi0, demag), rel=1e-12
    )


@pytest.mark.parametrize("chi0", [1.51, 4.04])
def test_langevin_high_field_saturates(chi0):
    ms_t = 0.011
    b = np.array([0.5, 2.0, 10.0])
    chi = langevin_susceptibility(b, chi0, ms_t)
    mu0_m = chi * b  # mu0 M in T
    assert np.all(mu0_m < ms_t)
    for v, tol in zip(mu0_m, (0.02, 5e-3, 1e-3), strict=True):
        assert v == pytest.approx(ms_t, rel=tol)
    # the secant susceptibility goes as mu0 Ms / B
    np.testing.assert_allclose(chi, ms_t / b, rtol=0.02)


def test_langevin_solves_the_self_consistent_equation():
    """Independent root-find of M = Ms L(3 chi0 (H0 - M/3) / Ms) at mid fields."""
    chi0, ms_t = 1.51, 0.011
    ms = ms_t / MU0

    def lang(x):
        return 1 / math.tanh(x) - 1 / x

    for b0 in (2e-3, 5e-3, 1e-2, 2e-2, 5e-2):
        h0 = b0 / MU0
        m = brentq(
            lambda m, h0=h0: m - ms * lang(3 * chi0 * (h0 - m / 3) / ms),
            1e-9,
            ms,
            xtol=1e-12,
            rtol=1e-14,
        )
        chi = langevin_susceptibility(np.array([b0]), chi0, ms_t)[0]
        assert chi == pytest.approx(m / h0, rel=1e-9)
    # physics notes: M/M_linear about 0.75-0.93 at 10 mT, about 0.5 at 20 mT
    ratio = langevin_susceptibility(np.array([1e-2, 2e-2]), chi0, ms_t) / effective_susceptibility(
        chi0
    )
    assert 0.6 < ratio[0] < 0.95
    assert 0.35 < ratio[1] < 0.65


def test_langevin_magnetisation_is_monotone():
    b = np.geomspace(1e-6, 5.0, 400)
    for chi0 in (0.5, 1.51, 12.57):
        chi = langevin_susceptibility(b, chi0, 0.011)
        m = chi * b
        assert np.all(np.diff(m) > 0)  # M grows with B
        # secant chi never grows (the series/closed-form switch of L(x) at x = 1e-4 leaves
        # noise of order 1e-8 relative at the lowest fields)
        assert np.all(np.diff(chi) <= 1e-7 * chi[0])
        assert np.all(chi <= effective_susceptibility(chi0) * (1 + 1e-7))
