"""``sandbox array design``: counts within a budget, lateral offsets and moments, each on a case
whose optimum is known (issue 29 item 4)."""

from __future__ import annotations

import pytest

from sandbox.arrays.design import allocator_margin_n, design
from sandbox.arrays.layout import layout_from_dict
from sandbox.errors import ParameterError
from sandbox.params import default_params


def _weak(xs, y=0.03):
    # weak magnets beside the channel (0.01 A m^2: their own field is small against the coil's
    # 2.7 mT), so each one's force on the marble at x = 0 is the linear term
    # chi V / mu0 B_H dB_z/dx cos(theta) ~ (x - x_k) / r^5 and their forces add
    return layout_from_dict({"name": "weak", "helmholtz": {"current_a": 1.5},
                             "magnet": [{"name": f"m{i}", "position_m": [x, y, 0.0],
                                         "moment_a_m2": 0.01, "housing_half_m": 0.005,
                                         "diameter_m": 0.005, "length_m": 0.002}
                                        for i, x in enumerate(xs)]})


def test_the_count_is_the_fewest_that_reach_the_probe():
    p = default_params()
    one = allocator_margin_n(_weak([0.015]), p, [[0.0]], probe_n=1e-5)  # the best of one: ~30 nN
    probe = 1.5 * one  # one magnet cannot reach it, two (about twice as much) can
    r = design(_weak([0.015]), p, [[0.0]], [], (-0.06, 0.06), grid=13, refine=2, kind="m0",
               budget=3, probe_n=probe)
    assert r.counts[0] == -1.0  # no actuator: the marble cannot be addressed
    assert r.counts[1] == pytest.approx(one, rel=2e-2)
    assert r.counts[2] == pytest.approx(probe, rel=1e-3)
    assert r.counts[3] == pytest.approx(probe, rel=1e-3)
    assert r.count == 2 and len(r.layout.magnets) == 2  # a third adds nothing: not bought


def test_the_lateral_offset_goes_to_the_nearest_allowed_and_the_moment_to_the_largest():
    p = default_params()
    # the linear force at the best x (|x - x_k| = d / 2) falls as d^-4: the nearest lateral
    # offset allowed wins, with x at half of it; the force is proportional to the moment
    r = design(_weak([0.03], y=0.04), p, [[0.0]], ["m0"], (0.001, 0.06), grid=13, refine=3,
               y_range_m=(0.02, 0.05), moments_a_m2=(0.005, 0.01), probe_n=1e-5)
    v = r.values
    assert v["m0.y_m"] == pytest.approx(0.02, abs=1e-9)
    assert v["m0.x_m"] == pytest.approx(0.01, abs=1.5e-3)
    assert v["m0.moment_a_m2"] == 0.01


def test_bad_design_input_is_one_parameter_error():
    p = default_params()
    with pytest.raises(ParameterError, match="--budget"):
        design(_weak([0.015]), p, [[0.0]], [], (-0.06, 0.06), kind="m0", budget=None)
    with pytest.raises(ParameterError, match="--kind"):
        design(_weak([0.015]), p, [[0.0]], [], (-0.06, 0.06), kind="nope", budget=2)
    with pytest.raises(ParameterError, match="--moments-a-m2"):
        design(_weak([0.015]), p, [[0.0]], ["m0"], (-0.06, 0.06), moments_a_m2=(-1.0,))


def test_cli_design_writes_the_layout_its_map_and_the_closed_loop(tmp_path, capsys):
    import csv

    from sandbox.arrays.layout import load_layout
    from sandbox.cli import main

    out = tmp_path / "d.toml"
    assert main(["array", "design", "three-marbles-designed", "--marbles", "3", "--move", "side3",
                 "--x-range-m", "-0.005", "0.005", "--scenario", "three-marbles",
                 "--samples", "3", "--grid", "3", "--refine", "0", "--seeds", "1",
                 "--map-samples", "5", "--out", str(out)]) == 0
    lay = load_layout(out)
    assert -0.005 <= lay.magnets[4].position_m[0] <= 0.005
    folder = tmp_path / "d-design"
    assert (folder / "table.csv").exists() and (folder / "seed0" / "log.csv").exists()
    rows = list(csv.DictReader((folder / "tracking.csv").read_text().splitlines()))
    assert len(rows) == 1 and rows[0]["captured"] == "False"
    assert max(float(rows[0][f"mae{i}_mm"]) for i in range(3)) < 1.0
    # a scenario that takes no layout cannot be run with it: refused before the search
    capsys.readouterr()
    assert main(["array", "design", "setup3", "--marbles", "2", "--move", "magnet1",
                 "--x-range-m", "-0.12", "-0.1", "--scenario", "two-marbles",
                 "--out", str(tmp_path / "e.toml")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--scenario" in err
