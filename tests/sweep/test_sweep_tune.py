"""Gain tuning on a tiny budget."""

from __future__ import annotations

import json

import pytest

from sandbox.cli import main
from sandbox.errors import ConfigError
from sandbox.sweep.executors import InProcessExecutor
from sandbox.sweep.tune import parse_bounds, tune


def test_tune_tiny_budget(tmp_path):
    r = tune("setup1", ["kp", "ki"], tmp_path / "t", InProcessExecutor(), budget=5, n_seeds=1,
             duration_s=2.0, bounds={"control.kp_per_c": (-8.0, -0.5)})
    assert r["keys"] == ["control.kp_per_c", "control.ki_per_c"]
    assert r["runs_used"] <= 5 and r["evaluations_used"] >= 2
    lo, hi = r["bounds"]["control.kp_per_c"]
    assert (lo, hi) == pytest.approx((-8.0, -0.5))
    for e in r["evaluations"]:
        for k, v in e["values"].items():
            b = r["bounds"][k]
            assert b[0] - 1e-12 <= v <= b[1] + 1e-12 and v < 0
    assert r["before"]["values"] == {"control.kp_per_c": -2.0, "control.ki_per_c": -1.0}
    assert set(r["before"]) >= {"objective", "mae_mm", "energy_j"}
    assert r["after"]["objective"] <= r["before"]["objective"]
    saved = json.loads((tmp_path / "t" / "tune.json").read_text())
    assert saved["after"] == r["after"]


def test_tune_cli_mae_energy(tmp_path, capsys):
    rc = main(["tune", "setup1", "--params", "kp", "--objective", "mae+energy",
               "--energy-weight", "0.02", "--budget", "3", "--seeds", "1", "--duration", "2",
               "--workers", "1", "--out", str(tmp_path / "t")])
    assert rc == 0
    out = capsys.readouterr().out
    assert "control.kp_per_c -2 ->" in out and "before" in out and "after" in out
    r = json.loads((tmp_path / "t" / "tune.json").read_text())
    b = r["before"]
    assert b["objective"] == pytest.approx(b["mae_mm"] + 0.02 * b["energy_j"])


def test_tune_bad_input():
    with pytest.raises(ConfigError, match="same sign"):
        parse_bounds(["kp=-1:1"])
    with pytest.raises(ConfigError, match="key=lo:hi"):
        parse_bounds(["kp=-1"])
    with pytest.raises(ConfigError, match="too small"):
        tune("setup1", ["kp"], "/nonexistent", InProcessExecutor(), budget=1, n_seeds=2)
    assert main(["tune", "setup1", "--params", "kq", "--out", "/tmp/never"]) == 2
