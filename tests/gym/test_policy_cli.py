"""``sandbox run NAME --policy module:attr``: the policy is the controller; bad specs and bad
actions are one-line errors (exit status 2). Needs no Gymnasium."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sandbox.cli import main
from sandbox.control.policy import StateEncoder, load_policy
from sandbox.errors import ConfigError

POLICIES = Path(__file__).resolve().parent / "_policies.py"


def run(tmp_path, *extra, out="out"):
    return main(["run", "setup1", "--duration", "2", "--quiet", "--no-plots",
                 "--out", str(tmp_path / out), *extra])


def test_a_policy_drives_the_run_and_changes_the_trajectory(tmp_path):
    assert run(tmp_path, "--policy", f"{POLICIES}:track", "--seed", "4") == 0
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    log = (tmp_path / "out" / "log.csv").read_text()
    assert np.isfinite(m["mae_mm"]) and m["mae_mm"] < 10.0
    assert (m["policy"], m["policy_action"]) == (f"{POLICIES}:track", "force")
    assert run(tmp_path, "--seed", "4", out="pi") == 0  # the scenario's own PI controller
    assert (tmp_path / "pi" / "log.csv").read_text() != log


def test_an_sb3_style_predict_runs_in_actuators_mode(tmp_path):
    spec = f"{POLICIES}:predict_like_sb3"
    assert run(tmp_path, "--policy", spec, "--policy-action", "actuators") == 0
    rows = (tmp_path / "out" / "log.csv").read_text().splitlines()
    head = rows[0].split(",")
    i = head.index("cmd_coil_current_a")
    currents = {float(r.split(",")[i]) for r in rows[1:]}
    assert len(currents) > 3 and max(abs(c) for c in currents) <= 2.0


@pytest.mark.parametrize(
    "spec,match",
    [
        ("nosuch_module_xyz:f", "cannot import nosuch_module_xyz"),
        (f"{POLICIES}:missing", "has no attribute 'missing'"),
        (f"{POLICIES}:not_callable", "not callable"),
        ("no_colon", "expected module:attr"),
        ("nofile.py:f", "not found"),
    ],
)
def test_a_bad_policy_spec_is_one_line_and_exit_2(tmp_path, capsys, spec, match):
    assert run(tmp_path, "--policy", spec) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and len(err.splitlines()) == 1
    with pytest.raises(ConfigError, match=match):
        load_policy(spec)


def test_a_nan_action_stops_the_run_before_the_command(tmp_path, capsys):
    assert run(tmp_path, "--policy", f"{POLICIES}:nan_action") == 2
    assert "policy action" in capsys.readouterr().err
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["ticks"] == 0 and "policy action" in m["error"]  # no tick was logged


def test_the_state_encoder_scales_are_the_documented_si_values():
    enc = StateEncoder(1, 1, length_scale_m=0.09, duration_s=10.0)
    obs = enc.encode(2.5, [0.009], [0.004], [0.018], [0.009], [0.5])
    si = obs.astype(float) * enc.scale
    assert enc.names() == ["x0_m", "err0_m", "xd0_m", "vd0_m_s", "ad0_m_s2", "action0", "t_frac"]
    assert np.allclose(si, [0.009, 0.005, 0.004, 0.018, 0.009, 0.5, 2.5], rtol=1e-6)
    far = enc.encode(0.0, [0.5], [0.0], [0.0], [0.0], [0.0])
    assert far.max() == 10.0  # clipped to the box


def test_actuators_mode_sends_the_decoded_command_on_setup3(tmp_path):
    spec = f"{POLICIES}:actuators3"
    assert main(["run", "setup3", "--duration", "1", "--quiet", "--no-plots", "--out",
                 str(tmp_path / "out"), "--policy", spec, "--policy-action", "actuators"]) == 0
    import csv

    with open(tmp_path / "out" / "log.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 31
    for r in rows:
        assert float(r["cmd_coil_current_a"]) == 1.0  # 0.5 of the 2 A limit
        assert (float(r["cmd_magnet1_angle_deg"]), float(r["cmd_magnet2_angle_deg"])) == (0.0, 45.0)
