"""Every scenario through the same checks (shortened): files, metrics keys, determinism,
params.json round trip."""

import csv
import json

import pytest

from sandbox.cli import main
from sandbox.tasks import SCENARIOS, get
from sandbox.tasks.runner import resolve_params, run_scenario

KEYS = {"mae_mm", "rmse_mm", "max_error_mm", "marbles", "energy_j", "energy_by_actuator_j",
        "actuators", "saturated_fraction", "events", "sim_s", "wall_s", "realtime_factor",
        "interrupted"}
EXTRA = {"carry": {"attached_at_s", "detached_at_s", "nm_mae_mm"},
         "extract": {"contact_at_s", "penetration_at_s", "extracted_fraction", "completed_at_s"}}


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_scenario_runs_and_reproduces(name, tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    assert main(["run", name, "--out", str(a), "--duration", "2", "--seed", "3", "--quiet",
                 "--screenshots", "0,1"]) == 0
    for f in ("log.csv", "metrics.json", "params.json", "position.png", "actuators.png",
              "screenshot_0s.png", "screenshot_1s.png"):
        assert (a / f).is_file(), f
    m = json.loads((a / "metrics.json").read_text())
    assert KEYS | EXTRA.get(name, set()) <= set(m)
    assert m["sim_s"] == pytest.approx(2.0, abs=1e-9)
    mod = get(name)
    # one entry per actuator the setup uses (Setup 1's magnet is fixed)
    n_act = {"setup1": 1, "setup2": 2, "mixing-a": 1, "mixing-b": 1, "identify": 1,
             "three-marbles": 6}.get(name, 3)
    assert len(m["actuators"]) == n_act and "coil_current_a" in m["actuators"]
    with (a / "log.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 61  # 2 s at 30 fps, both ends
    assert {"t_s", "x0_true_m", "x0_meas_m", "xd0_m", "err0_m", "fdes0_n",
            "cmd_coil_current_a", "act_coil_current_a", "saturated", "events"} <= set(rows[0])
    # same seed, same bits
    assert main(["run", name, "--out", str(b), "--duration", "2", "--seed", "3", "--quiet",
                 "--no-plots", "--screenshots", ""]) == 0
    assert (a / "log.csv").read_bytes() == (b / "log.csv").read_bytes()
    # params.json round trip reproduces the run bit for bit
    assert main(["run", name, "--out", str(c), "--config", str(a / "params.json"), "--seed",
                 "3", "--quiet", "--no-plots", "--screenshots", ""]) == 0
    assert (a / "log.csv").read_bytes() == (c / "log.csv").read_bytes()
    p1 = json.loads((a / "params.json").read_text())
    p2 = json.loads((c / "params.json").read_text())
    assert p1 == p2 and p1["scenario"] == mod.NAME


def test_another_seed_gives_another_run(tmp_path):
    mod = get("setup1")
    r1 = run_scenario(mod, resolve_params(mod, seed=1, duration_s=2), tmp_path / "1", plots=False)
    r2 = run_scenario(mod, resolve_params(mod, seed=2, duration_s=2), tmp_path / "2", plots=False)
    assert [r["x0_meas_m"] for r in r1.rows] != [r["x0_meas_m"] for r in r2.rows]


def test_list_prints_every_scenario(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in out] == list(SCENARIOS)
