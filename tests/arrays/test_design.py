"""``sandbox array design`` on a case with a known optimum (issue 29 item 4, in part)."""

from __future__ import annotations

import numpy as np

from sandbox.arrays.design import _apply, allocator_margin_n, design
from sandbox.arrays.layout import layout_from_dict
from sandbox.params import default_params


def _one_magnet():
    # one weak magnet beside the channel, 3 cm off the axis: its own field (0.03 mT at the
    # marble) is negligible against the coil's 2.7 mT, so the force is the linear term
    # chi V / mu0 B_H dB_z/dx cos(theta) ~ (x - x_k) / r^5, largest at |x - x_k| = d / 2
    return layout_from_dict({
        "name": "one", "helmholtz": {"current_a": 1.5},
        "magnet": [{"name": "m", "position_m": [0.005, 0.03, 0.0], "moment_a_m2": 0.01,
                    "housing_half_m": 0.005, "diameter_m": 0.005, "length_m": 0.002}]})


def test_finds_the_known_optimum_of_one_marble_and_one_magnet():
    p = default_params()
    lay = _one_magnet()
    r = design(lay, p, [[0.0]], ["m"], (0.001, 0.06), grid=21, refine=4)
    # d / 2 = 15 mm; the wall the marble is pressed to moves it by 0.15 mm, the small
    # quadratic terms by about as much
    assert abs(r.positions_m["m"] - 0.015) < 1e-3, r.positions_m
    assert r.margin_after_n > 1.8 * r.margin_before_n  # from x_k = 5 mm
    fine = max(allocator_margin_n(_apply(lay, {"m.x_m": x}), p, [[0.0]])
               for x in np.linspace(0.012, 0.018, 13))
    assert r.margin_after_n >= fine * (1 - 1e-3)


def test_cli_design_writes_a_layout_that_loads(tmp_path):
    from sandbox.arrays.layout import load_layout
    from sandbox.cli import main

    out = tmp_path / "d.toml"
    assert main(["array", "design", "setup3", "--marbles", "2", "--move", "magnet1",
                 "--x-range-m", "-0.12", "-0.1", "--hold=-0.01,0.01", "--grid", "3",
                 "--refine", "0", "--out", str(out)]) == 0
    lay = load_layout(out)
    assert -0.12 <= lay.magnets[0].position_m[0] <= -0.1
    assert main(["array", "design", "setup3", "--marbles", "2", "--move", "nope",
                 "--x-range-m", "-0.12", "-0.1", "--hold", "0,0.01", "--out", str(out)]) == 2
