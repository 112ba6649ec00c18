"""A protocol run's ``plan.json`` (docs/viewer.md's schema), read for the viewer."""

from __future__ import annotations

import json
import shutil

import pytest

from sandbox.view.rundir import RunDir, read_plan

PLAN = {"steps": [{"index": 1, "kind": "hold", "marbles": ["0"], "start_s": 5, "end_s": 10.0},
                  {"index": 0, "kind": "move", "marbles": [0], "start_s": 0.0, "end_s": 5.0}],
        "marbles": {"0": {"t_s": [0, 5.0, 10.0], "x_m": [-0.03, 0.0, 0.0]}}}


def test_no_plan_json_is_no_plan_and_no_complaint(tmp_path):
    assert read_plan(tmp_path) == (None, "")


def test_a_plan_is_read_in_time_order_with_floats(tmp_path):
    (tmp_path / "plan.json").write_text(json.dumps(PLAN))
    plan, why = read_plan(tmp_path)
    assert why == ""
    assert [s["index"] for s in plan["steps"]] == [0, 1]
    assert plan["steps"][0] == {"index": 0, "kind": "move", "marbles": ["0"], "start_s": 0.0,
                                "end_s": 5.0}
    assert isinstance(plan["steps"][1]["start_s"], float)
    assert plan["marbles"] == {"0": {"t_s": [0.0, 5.0, 10.0], "x_m": [-0.03, 0.0, 0.0]}}


@pytest.mark.parametrize("text, says", [
    ("{", "not valid JSON"),
    ('{"stages": []}', "a list 'steps'"),
    ('{"steps": [{"index": 0, "start_s": 1}]}', "steps[0].end_s"),
    ('{"steps": [{"index": 0, "start_s": 2, "end_s": 1}]}', "before start_s"),
    ('{"steps": [{"index": true, "start_s": 0, "end_s": 1}]}', "steps[0].index"),
    ('{"steps": [], "marbles": {"0": {"t_s": [0, 1], "x_m": [0]}}}', "one length"),
    ('{"steps": [{"index": 0, "start_s": NaN, "end_s": 1}]}', "steps[0].start_s"),
])
def test_a_broken_plan_is_one_line_naming_what_is_wrong(tmp_path, text, says):
    (tmp_path / "plan.json").write_text(text)
    plan, why = read_plan(tmp_path)
    assert plan is None and says in why and "\n" not in why and why.startswith("plan.json")


def test_the_replay_series_carry_the_plan_and_the_step_events_their_index(carry_run,
                                                                         tmp_path):
    run = tmp_path / "run"
    shutil.copytree(carry_run, run)
    (run / "plan.json").write_text(json.dumps(PLAN))
    m = json.loads((run / "metrics.json").read_text())
    m["events"] += [{"t": 0.5, "kind": "step_started", "index": 0},
                    {"t": 5.0, "kind": "step_failed", "step": 0, "why": "lost"}]
    (run / "metrics.json").write_text(json.dumps(m))
    rd = RunDir(run)
    assert rd.plan == read_plan(run)[0] and rd.plan_problem == ""
    # the ones added here (the carry, a protocol now, logs its own, labelled "1", "2"...)
    steps = [e for e in rd.events() if e["kind"].startswith("step_") and "step" in e]
    assert [(e["t"], e["kind"], e["step"]) for e in steps] == [
        (0.5, "step_started", 0), (5.0, "step_failed", 0)]
    assert "why=lost" in steps[1]["detail"]
    assert RunDir(carry_run).plan is None
