"""The three-marbles scenario (issue 29 item 4): three FMs, one array, the allocator."""

from __future__ import annotations

import json

import numpy as np

from sandbox.arrays.allocation import ArrayMap
from sandbox.cli import main
from sandbox.tasks import get


def test_three_marbles_track_their_own_sines(tmp_path):
    out = tmp_path / "r"
    assert main(["run", "three-marbles", "--duration", "6", "--seed", "0", "--quiet",
                 "--no-plots", "--screenshots", "", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "completed" and not m["captured"]
    per = [m["marbles"][k]["mae_mm"] for k in ("0", "1", "2")]
    assert max(per) < 1.0, per  # the 60 s default over seeds 0-9: <= 0.43 mm (docs/arrays.md)
    assert set(m["actuators"]) >= {f"magnet{k}_angle_deg" for k in range(1, 6)}


def test_the_world_has_the_layouts_magnets_and_the_map_is_the_allocator():
    mod = get("three-marbles")
    p = mod.default_params()
    lay = mod.layout_of(p)
    world = mod.make_world(p)
    assert np.array_equal(world.magnet_positions_m, [m.position_m for m in lay.magnets])
    assert isinstance(mod.build(p).actuation_map, ArrayMap)


def test_a_bad_layout_file_is_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "b"\n[[magnet]]\nname = "m"\nposition_m = [0.0, 0.0, 0.0]\n'
                   'moment_a_m2 = 1.0\n')
    assert main(["run", "three-marbles", "--set", f"task.layout={bad}", "--duration", "1",
                 "--quiet", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "layout.m.position_m" in err
