"""Parallel blocks of N >= 2 ferrofluid marbles on an actuator array (issue 28 with issue
29's ``three-marbles`` layout): the schema's limits, the check and a run."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from sandbox.cli import main
from sandbox.protocol import Protocol, ProtocolError

EX = Path(__file__).resolve().parents[2] / "examples" / "protocols"
FILE = EX / "three_fms_parallel.toml"


def _doc() -> dict:
    return copy.deepcopy(Protocol.load(FILE).doc)


def _error(doc: dict) -> str:
    with pytest.raises(ProtocolError) as e:
        Protocol.from_dict(doc, "t.toml")
    text = str(e.value)
    assert "\n" not in text and text.startswith("protocol t.toml: ")
    return text


def test_three_fms_in_parallel_are_checked_and_run(tmp_path, capsys):
    """The example: three branches at once on the array's allocation; check ok, run completed
    with each FM on its path (the array's tracking, docs/arrays.md: about 0.3 mm)."""
    assert main(["protocol", "check", str(FILE), "--out", str(tmp_path / "c"),
                 "--no-plots"]) == 0
    plan = json.loads((tmp_path / "c" / "plan.json").read_text())
    assert [r["verdict"] for r in plan["steps"]] == ["ok", "ok", "ok"]
    assert main(["protocol", "run", str(FILE), "--seed", "0", "--out", str(tmp_path / "r"),
                 "--no-plots", "--quiet"]) == 0
    m = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert m["status"] == "completed" and not m["captured"]
    spread, sines, _ = m["protocol"]["steps"]
    assert spread["max_error_mm"] < 2.0 and sines["mae_mm"] < 0.5
    assert len(m["marbles"]) == 3


def test_the_array_check_fails_paths_the_allocation_cannot_give_at_once(tmp_path):
    doc = _doc()
    for s in doc["steps"][0]["steps"]:
        s["speed_m_s"] = 0.05
    doc["steps"][0]["steps"][0]["to_m"] = -0.06
    f = tmp_path / "fast.toml"
    f.write_text(Protocol.from_dict(doc).to_toml())
    assert main(["protocol", "check", str(f), "--out", str(tmp_path / "c"), "--no-plots"]) == 1
    first = json.loads((tmp_path / "c" / "plan.json").read_text())["steps"][0]
    assert first["verdict"] == "fail" and "at once" in first["reason"]


def test_more_branches_than_the_setup_steers_are_one_line_exit_2(tmp_path, capsys):
    """The layout's independent actuator states (five: its servos) bound the FMs, the FMs
    declared bound a parallel block's branches (one branch per FM)."""
    doc = _doc()
    for i, x in enumerate((-0.08, -0.02, 0.08)):
        doc["marbles"].append({"id": f"fm_{i}", "kind": "ferrofluid", "x_m": x})
    assert "layout 'three-marbles' steers at most 5 ferrofluid marbles (its independent " \
           "actuator states), 6 declared" in _error(doc)
    doc = _doc()
    extra = dict(doc["steps"][0]["steps"][0])
    doc["steps"][0]["steps"].append(extra)
    msg = _error(doc)
    assert "step 1 (parallel): steps: 4 branches, at most 3 (layout 'three-marbles' steers 5 " \
           "marbles at once, 3 ferrofluid marbles declared)" in msg
    # without the array: Setup 3 steers two
    doc = _doc()
    del doc["layout"]
    assert "Setup 3 steers two ferrofluid marbles, 3 declared" in _error(doc)
    doc["marbles"].pop()
    doc["steps"][0]["steps"][2]["marble"] = "fm_a"
    assert "steps: 3 branches, at most 2 (Setup 3 steers two marbles at once" in _error(doc)
    for bad, msg in (({"layout": "nine-marbles"}, "layout = 'nine-marbles'"),
                     ({"setup": 1}, "allowed with setup = 3")):
        doc = _doc()
        doc.update(bad)
        assert msg in _error(doc)
    doc = _doc()
    doc["marbles"].append({"id": "lm", "kind": "liquid", "x_m": 0.08})
    doc["steps"].append({"do": "dispense", "marble": "fm_c", "cargo": "lm"})
    assert "not with an actuator array" in _error(doc)
    f = tmp_path / "four.toml"
    f.write_text(Protocol.from_dict(_doc()).to_toml().replace(
        '[[steps]]\ndo = "parallel"\nname = "three sines', '[[steps.steps]]\ndo = "move"\n'
        'marble = "fm_a"\nto_m = -0.045\nspeed_m_s = 0.001\n\n[[steps]]\ndo = "parallel"\n'
        'name = "three sines'))
    out = tmp_path / "r"
    assert main(["protocol", "run", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "4 branches, at most 3" in err and not out.exists()


def test_the_rig_refuses_an_array_protocol_before_the_port():
    from sandbox.errors import ConfigError
    from sandbox.protocol.runtime import rig_module

    with pytest.raises(ConfigError, match="the rig has Setup 3's two magnets"):
        rig_module(str(FILE))
