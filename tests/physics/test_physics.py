"""The constants and small formulas of sandbox.physics, and that every user shares them."""

from __future__ import annotations

import math

import pytest
import scipy.constants

from sandbox import physics
from sandbox.params import default_params


def test_mu0_is_the_exact_pre_2019_value_and_close_to_codata() -> None:
    assert physics.MU0 == 4e-7 * math.pi
    assert physics.MU0_CODATA == scipy.constants.mu_0
    assert abs(physics.MU0 / physics.MU0_CODATA - 1.0) < 1e-9


def test_one_mu0_everywhere() -> None:
    from sandbox.magnetics import fastfield, fields, force
    from sandbox.world import backend

    for mod in (fields, force, fastfield, backend):
        assert mod.MU0 is physics.MU0


def test_sphere_radius_inverts_volume() -> None:
    r = 1.234e-3
    assert physics.sphere_radius_m(4.0 / 3.0 * math.pi * r**3) == pytest.approx(r, rel=1e-15)


def test_effective_susceptibility_limits() -> None:
    assert physics.effective_susceptibility(0.0) == 0.0
    assert physics.effective_susceptibility(1e9) == pytest.approx(3.0)
    assert physics.effective_susceptibility(2.0, demagnetisation=False) == 2.0
    # small chi: demagnetisation hardly matters, 3 chi / (3 + chi) ~ chi (1 - chi / 3)
    assert physics.effective_susceptibility(1e-3) == pytest.approx(1e-3 * (1 - 1e-3 / 3), rel=1e-6)


def test_drag_is_stokes_for_beta_one() -> None:
    # Stokes: F = 6 pi mu R v on a 1 mm sphere in water at 1 mm/s
    c = physics.drag_coefficient_n_s_per_m(1.0, 1e-3, 1e-3)
    assert c * 1e-3 == pytest.approx(6 * math.pi * 1e-3 * 1e-3 * 1e-3, rel=1e-15)


def test_capillary_length_of_water() -> None:
    assert physics.capillary_length_m(0.072, 998.0) == pytest.approx(2.7e-3, rel=0.01)


def test_params_use_the_formulas() -> None:
    mk = default_params().marble
    assert mk.chi_eff == physics.effective_susceptibility(mk.chi, mk.demagnetisation)
    assert mk.radius_m == round(physics.sphere_radius_m(mk.volume_m3), 15)
    assert mk.drag_n_s_per_m == physics.drag_coefficient_n_s_per_m(
        mk.beta, mk.radius_m, mk.viscosity_pa_s
    )
