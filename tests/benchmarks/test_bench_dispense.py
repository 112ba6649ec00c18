"""benchmarks/bench_dispense.py: the table of issue 27 item 4's figures, and its bad input."""

from __future__ import annotations

import pytest

from benchmarks import bench_dispense


def test_the_table_has_a_row_per_run_and_counts_the_held_dispenses():
    row = {"preset": "rig", "seed": 3, "n_detach_after_dispense": 1, "lm_reattached": False,
           "lm_end_gap_m": 0.0196, "lm_end_gap_lc": 7.23, "lm_end_speed_m_s": 2.6e-4,
           "lm_end_closing_speed_m_s": 1e-5, "lm_release_speed_m_s": -0.0472,
           "lm_drift_after_release_m": 0.0053, "lm_drift_from_carried_m": 0.0365,
           "lm_coast_drift_m": 0.0074, "dispense_held": True}
    assert set(row) - {"preset", "seed"} == set(bench_dispense.KEYS)
    bad = {**row, "seed": 4, "lm_reattached": True, "dispense_held": False}
    md = bench_dispense.table([row, bad])
    assert "| rig | 3 | 1 | no | 19.6 mm (7.2 Lc) | +0.26 mm/s (+0.01) | -47.2 mm/s | " \
        "5.3 / 36.5 mm (7.4) | **yes** |" in md
    assert "| rig | 4 | 1 | yes |" in md and md.rstrip().endswith("rig: dispense_held 1 of 2")


def test_a_seed_count_below_one_is_refused_in_one_line(capsys):
    with pytest.raises(SystemExit) as e:
        bench_dispense.main(["--seeds", "0"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith("--seeds: a count of seeds, at least 1")
