"""Layouts as data: the paper's setups bit for bit, files, and bad layouts refused."""

from __future__ import annotations

import numpy as np
import pytest

from sandbox.arrays.layout import (
    ArrayFieldModel,
    check_layout,
    dump_layout,
    layout_from_dict,
    layout_from_setup,
    load_layout,
)
from sandbox.errors import ParameterError
from sandbox.magnetics.fastfield import fast_kernel_for
from sandbox.magnetics.model import build_field_model
from sandbox.params import default_params, override

PTS = np.array([[x, y, 0.0] for x in np.linspace(-0.085, 0.085, 9) for y in (-0.0015, 0.0)])
ANGLES = {1: [(0.0,)], 2: [(0.0,), (37.0,), (151.0,)], 3: [(0.0, 0.0), (20.0, 77.0)]}


def _same_fields(a, b, setup: int) -> None:
    for ang in ANGLES[setup]:
        for fm in (a, b):
            fm.set_actuators(0.7, ang)
        for fa, fb in zip(a.field_and_gradient(PTS), b.field_and_gradient(PTS), strict=True):
            assert np.array_equal(fa, fb)
        fa, fb = fast_kernel_for(a), fast_kernel_for(b)
        assert (fa is None) == (fb is None)
        if fa is not None:
            pts = [tuple(q) for q in PTS.tolist()]
            vol = [1.4e-8] * len(pts)
            assert fa.forces(pts, vol, True) == fb.forces(pts, vol, True)


@pytest.mark.parametrize("setup", [1, 2, 3])
@pytest.mark.parametrize("changes", [
    {},
    {"magnets.model": "cylinder", "coil.model": "loops"},
    {"placement.magnet_offset_x_m": 0.002, "placement.magnet_tilt_deg": 3.0},
])
def test_setups_are_layouts_bit_for_bit(setup, changes):
    p = override(default_params(), changes)
    lay = check_layout(layout_from_setup(p, setup), p)
    _same_fields(lay.field_model(p), build_field_model(p, setup), setup)


@pytest.mark.parametrize("setup", [1, 2, 3])
def test_layout_files_are_the_default_setups(setup):
    p = default_params()
    lay = load_layout(f"setup{setup}")
    assert lay == layout_from_setup(p, setup)
    assert layout_from_dict(__import__("tomllib").loads(dump_layout(lay))) == lay
    _same_fields(lay.field_model(p), build_field_model(p, setup), setup)


def test_two_marbles_file_is_the_two_marble_layout():
    p = default_params()
    assert load_layout("two-marbles") == layout_from_setup(p, "two-marbles")


def test_small_coil_field_is_the_loop_field():
    p = default_params()
    lay = layout_from_dict({
        "name": "one coil",
        "coil": [{"position_m": [0.01, 0.0, -0.004], "radius_m": 0.003, "turns": 200,
                  "current_max_a": 1.0}],
    })
    fm = check_layout(lay, p).field_model(p)
    assert isinstance(fm, ArrayFieldModel)
    fm.set_coil_currents([0.5])
    B, J = fm.field_and_gradient(np.array([[0.01, 0.0, 0.0], [0.02, 0.0, 0.0]]))
    # on the axis of a loop: B_z = mu0 N I a^2 / (2 (a^2 + z^2)^1.5)
    mu0, a, z = 4e-7 * np.pi, 0.003, 0.004
    assert B[0, 2] == pytest.approx(mu0 * 100 * a * a / (2 * (a * a + z * z) ** 1.5), rel=1e-6)
    assert np.allclose(J, J.transpose(0, 2, 1), atol=1e-9 * np.abs(J).max())  # curl-free
    f = fm.marble_forces(np.array([[0.012, 0.0, 0.0]]), np.array([1.4e-8]))
    assert f[0, 0] < 0  # pulled towards the coil's axis (|B| largest there)


def _bad(changes: dict, n=None):
    p = default_params()
    d = {"name": "bad", "helmholtz": {"current_a": 1.5},
         "magnet": [{"name": "m1", "position_m": [-0.1, 0.0, 0.0], "moment_a_m2": 1.0},
                    {"name": "m2", "position_m": [0.1, 0.0, 0.0], "moment_a_m2": 1.0}]}
    for k, v in changes.items():
        d["magnet"][1][k] = v
    with pytest.raises(ParameterError) as e:
        check_layout(layout_from_dict(d), p, n)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def test_bad_layouts_one_line_naming_actuator_and_key():
    assert "layout.m2.position_m" in _bad({"position_m": [0.05, 0.005, 0.0]})  # in the channel
    assert "layout.m2.position_m" in _bad({"position_m": [-0.1, 0.015, 0.0]})  # on m1
    assert "layout.m2.angle_max_deg" in _bad({"angle_max_deg": 400.0})
    assert "layout.m2.moment_a_m2" in _bad({"moment_a_m2": -1.0})
    assert "layout.m2.rate_deg_s" in _bad({"rate_deg_s": 0.0})
    assert "--marbles" in _bad({}, n=3)
    with pytest.raises(ParameterError, match="layout.magnet\\[0\\].colour"):
        layout_from_dict({"magnet": [{"colour": 1}]})


def test_good_layout_passes():
    p = default_params()
    d = {"name": "ok", "helmholtz": {"current_a": 1.5},
         "magnet": [{"name": "m1", "position_m": [-0.1, 0.0, 0.0], "moment_a_m2": 1.0},
                    {"name": "m2", "position_m": [0.0, 0.03, 0.0], "moment_a_m2": 1.0}]}
    assert check_layout(layout_from_dict(d), p, 2).n_states == 2
