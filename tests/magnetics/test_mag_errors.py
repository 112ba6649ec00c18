"""Bad input raises ParameterError with a one-line message naming the parameter and its range."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sandbox.errors import ParameterError, UnknownParameterError
from sandbox.magnetics import (
    FieldModel,
    HelmholtzPair,
    MarbleMaterial,
    PointDipole,
    UniformCoil,
    build_actuation_map,
    build_field_model,
    moment_from_cylinder,
)
from sandbox.params import override


def _raises(fn, *substrings):
    with pytest.raises(ParameterError) as info:
        fn()
    msg = str(info.value)
    assert "\n" not in msg
    for s in substrings:
        assert s in msg, f"{s!r} not in {msg!r}"
    return msg


def test_point_dipole_zero_moment():
    _raises(lambda: PointDipole(np.zeros(3), 0.0), "magnet.moment_a_m2", "> 0", "A m^2")
    _raises(lambda: PointDipole(np.zeros(3), -1.0), "magnet.moment_a_m2", "> 0")


def test_point_dipole_nan_position_and_angle():
    _raises(
        lambda: PointDipole(np.array([0.0, math.nan, 0.0]), 1.0),
        "magnet.position_m[1]",
        "finite",
        " m",
    )
    _raises(lambda: PointDipole(np.zeros(3), 1.0, math.inf), "magnet.angle_deg", "finite")


def test_marble_at_a_magnet_raises():
    fm = FieldModel([PointDipole(np.array([-0.1, 0, 0]), 3.25)], UniformCoil(), MarbleMaterial())
    vol = np.full(2, 1.4e-8)
    _raises(
        lambda: fm.marble_forces(np.array([[0.0, 0, 0], [-0.1, 0, 0]]), vol),
        "marble position",
        "1e-06 m",
    )
    _raises(
        lambda: fm.marble_forces(np.array([[0.0, 0, 0], [math.nan, 0, 0]]), vol),
        "marble position",
        "finite",
    )
    # 1 mm away is fine (finite, large)
    f = fm.marble_forces(np.array([[-0.099, 0, 0]]), vol[:1])
    assert np.all(np.isfinite(f))


def test_negative_chi_and_saturation():
    _raises(lambda: MarbleMaterial(chi=-0.5), "marble.chi", "[0, 100]")
    _raises(lambda: MarbleMaterial(saturation_t=0.0), "marble.saturation_t", "(0, 2]", "T")


def test_unknown_setup(params):
    _raises(lambda: build_field_model(params, 4), "setup", "one of 1, 2, 3")
    _raises(lambda: build_actuation_map(params, "three"), "setup", "two-marbles")


def test_coil_and_cylinder_inputs():
    _raises(lambda: HelmholtzPair(0.0, 10), "coil.loop_radius_m", "> 0", " m")
    _raises(lambda: HelmholtzPair(0.1, 0), "coil.turns", ">= 1")
    _raises(lambda: moment_from_cylinder(3.0, 0.01, 0.01), "remanence_t", "(0, 2]", "T")
    _raises(lambda: moment_from_cylinder(1.3, -0.01, 0.01), "diameter_m", "> 0")


def test_override_unknown_key_lists_near_keys(params):
    with pytest.raises(UnknownParameterError) as info:
        override(params, {"marble.volum_m3": "1e-8"})
    msg = str(info.value)
    assert "\n" not in msg
    assert "marble.volum_m3" in msg and "marble.volume_m3" in msg
    with pytest.raises(UnknownParameterError) as info:
        override(params, {"magnet.moment_a_m2": "1"})
    assert "magnets.moment_a_m2" in str(info.value)


def test_override_negative_volume_names_the_unit(params):
    msg = _raises(
        lambda: override(params, {"marble.volume_m3": "-1e-9"}),
        "marble.volume_m3",
        "m^3",
        "(0, 1e-06]",
    )
    assert msg.count("m^3") >= 1
    _raises(
        lambda: override(params, {"coil.fixed_current_a": "abc"}), "coil.fixed_current_a", "float"
    )
    _raises(
        lambda: override(params, {"marble.magnetisation": "cubic"}),
        "marble.magnetisation",
        "linear",
        "langevin",
    )
