"""``sandbox array map``: where a layout can steer N marbles (issue 29 item 3)."""

from __future__ import annotations

import json

import numpy as np

from sandbox.arrays.allocation import array_map_for
from sandbox.arrays.layout import layout_from_setup, load_layout
from sandbox.arrays.mapping import Analyser, pair_map
from sandbox.cli import main
from sandbox.params import default_params


def test_independent_force_is_what_the_allocator_reaches():
    p = default_params()
    lay = layout_from_setup(p, "two-marbles")
    pt = Analyser(lay, p, 2).point([-0.02, 0.025])
    assert pt.reason == "" and min(pt.fmax_n) > 1e-8
    am = array_map_for(lay, p, period_s=1e3, max_iter=40)
    for i in range(2):
        for sign in (1.0, -1.0):
            f = [0.0, 0.0]
            f[i] = 0.8 * sign * pt.fmax_n[i]
            am.reset()
            am.command([0.0, 0.0], [-0.02, 0.025])
            assert not am.command(f, [-0.02, 0.025]).saturated
    # well beyond it (3x) marble 0 alone cannot be pushed
    am.reset()
    am.command([0.0, 0.0], [-0.02, 0.025])
    assert am.command([3.0 * pt.fmax_n[0], 0.0], [-0.02, 0.025]).saturated


def test_pair_map_reasons():
    p = default_params()
    pm = pair_map(layout_from_setup(p, "two-marbles"), p, 12)
    assert all(pm.reason[i, i] == "contact" for i in range(12))
    assert pm.reason[0, 5] == "capture"  # marble 2 at the channel's end, by magnet 1
    ok = pm.reason == ""
    assert ok.any() and np.all(pm.fmax_n[ok] > 0)
    assert np.array_equal(pm.fmax_n[..., 0], pm.fmax_n[..., 1].T)  # alike marbles: mirror


def test_cli_map_pair_and_table(tmp_path, capsys):
    assert main(["array", "map", "two-marbles-file-missing", "--marbles", "2"]) == 2
    assert main(["array", "map", "setup3", "--marbles", "3"]) == 2
    assert "layout.setup3" not in capsys.readouterr().err  # the count, not an actuator key
    out = tmp_path / "m2"
    assert main(["array", "map", "setup3", "--marbles", "2", "--grid", "6",
                 "--out", str(out)]) == 0
    assert (out / "map.png").stat().st_size > 0
    assert len((out / "map.csv").read_text().splitlines()) == 1 + 36
    out3 = tmp_path / "m3"
    assert main(["array", "map", "three-marbles-designed", "--marbles", "3", "--samples", "6",
                 "--out", str(out3)]) == 0
    assert "configurations" in json.loads((out3 / "summary.json").read_text())
    assert main(["array", "check", str(_bad(tmp_path)), "--marbles", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "layout.side1.position_m" in err


def _bad(tmp_path):
    from pathlib import Path

    text = Path(load_layout("three-marbles-designed").source).read_text()
    bad = text.replace("position_m = [-0.0175, -0.035, 0.0]",
                       "position_m = [-0.0175, -0.01, 0.0]")
    path = tmp_path / "bad.toml"
    path.write_text(bad)
    return path
