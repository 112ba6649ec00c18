"""The ``carry`` and ``extract`` scenarios are their protocols (issue 28): one definition of
the task steps, the same bits as the example protocol files, and the runtime's details that
make it so (the first tick's feed-forward, a timed step's hand-over at its planned end,
``on_schedule``)."""

from __future__ import annotations

import hashlib
import struct
from pathlib import Path

import pytest

from sandbox.cli import main
from sandbox.protocol import Protocol
from sandbox.protocol.runtime import Sequencer, protocol_params, run_protocol
from sandbox.tasks import get
from sandbox.tasks.runner import resolve_params, run_scenario

EX = Path(__file__).resolve().parents[2] / "examples" / "protocols"
FAST_NEEDLE = {"needle.mode": "constant", "needle.rate_m3_s": 2e-9}


def _hash(rows: list[dict]) -> tuple[int, str]:
    """The golden checksum's hash (tests/world/test_golden.py) plus the set-points."""
    cols = sorted(k for k in rows[0] if (k.startswith("x") and k.endswith("_true_m"))
                  or k.startswith("act_") or k.startswith("xd"))
    h = hashlib.sha256()
    for row in rows:
        h.update(struct.pack(f"<{len(cols)}d", *(float(row[c]) for c in cols)))
    return len(rows), h.hexdigest()


@pytest.mark.parametrize(("name", "file", "sets"), [
    ("carry", "carry_fig10.toml", {}),
    ("extract", "extract_fig11.toml", FAST_NEEDLE),
])
def test_the_scenario_and_its_example_protocol_are_the_same_run(tmp_path, name, file, sets):
    """``sandbox run NAME`` and ``sandbox protocol run examples/protocols/FILE`` at seed 0: the
    same truth, actuator and set-point columns tick for tick; the scenario's own figures are
    still there, and its task logic is the protocol's sequencer."""
    module = get(name)
    params = resolve_params(module, sets=[f"{k}={v}" for k, v in sets.items()], seed=0)
    s = run_scenario(module, params, tmp_path / "s", screenshots_s=(), plots=False)
    parsed = Protocol.load(EX / file).check(sets)
    p = run_protocol(parsed, protocol_params(parsed, sets, 0), tmp_path / "p", plots=False)
    assert _hash(s.rows) == _hash(p.rows)
    assert isinstance(module.build(params).supervisor, Sequencer)
    m = s.metrics
    assert m["protocol"]["n_steps"] == len(parsed.steps)
    if name == "carry":
        assert m["attached_at_s"] == p.metrics["attached_at_s"] == pytest.approx(14.42, abs=0.01)
        assert m["stopped_by"] == m["outcome"] == "reattached"
        assert m["dispense_at_s"] == pytest.approx(83.0954, abs=1e-4)
        assert m["protocol"]["steps"][-1]["dispense_at_s"] == m["dispense_at_s"]
    else:
        assert m["stopped_by"] == m["outcome"] == "needle_full"  # the fast needle fills up
        assert m["contact_at_s"] < m["penetration_at_s"] < m["needle_full_at_s"]
        assert m["extracted_fraction"] == p.metrics["extracted_fraction"] > 0.05
        assert "needle_full" in [e.kind for e in s.events]


def test_the_scenarios_put_their_parameters_into_their_protocols():
    carry = get("carry")
    p = resolve_params(carry, sets=["task.move_to_dispense=false", "task.dispense_s=50",
                                    "task.liquid_x_m=0.03"], seed=0)
    parsed = carry.protocol(p).check(params=p)
    assert [s.kind for s in parsed.steps] == ["fetch", "carry", "dispense"]
    assert parsed.steps[1].args["until_s"] == 50.0 and parsed.marble("sample").x_m == 0.03
    assert carry.dispense_time_s(p) == 50.0
    extract = get("extract")
    p = resolve_params(extract, sets=["task.approach_s=12", "needle.tip_x_m=0.03"], seed=0)
    (step,) = extract.protocol(p).check(params=p).steps
    assert step.args["approach_s"] == 12.0 and extract.protocol(p).doc["needles"][0][
        "tip_x_m"] == 0.03


def test_a_task_parameter_the_protocol_cannot_take_is_one_line_exit_2(tmp_path, capsys):
    """The carry at the sine's peak speed, 2 pi 0.08 / 1 = 0.5 m/s, is beyond a step's 0.05."""
    rc = main(["run", "carry", "--set", "task.amplitude_m=0.08", "--set", "task.period_s=1",
               "--out", str(tmp_path / "r"), "--no-plots", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1
    assert "carry scenario" in err and "speed_m_s" in err and "0.05" in err


def _doc(steps, lm_x=0.06):
    return {"setup": 3,
            "marbles": [{"id": "fm", "kind": "ferrofluid", "x_m": 0.0},
                        {"id": "lm", "kind": "liquid", "x_m": lm_x}],
            "steps": steps}


def test_the_first_tick_has_the_first_steps_path_and_a_timed_step_hands_over_on_time(tmp_path):
    """The first tick's set-point velocity is the path's (it was 0 before the step started);
    a move that ends on the clock hands over at its planned end, not at the tick after it."""
    doc = _doc([{"do": "move", "marble": "fm", "shape": "sine", "amplitude_m": 0.002,
                 "period_s": 4.0, "duration_s": 0.65},
                {"do": "hold", "marble": "fm", "duration_s": 0.5}])
    parsed = Protocol.from_dict(doc).check()
    params = protocol_params(parsed, seed=0)
    seq = Sequencer(parsed, params)
    assert seq.trajectories[0](0.0)[1] == pytest.approx(0.002 * 2 * 3.14159265 / 4.0)
    r = run_protocol(parsed, params, tmp_path, plots=False)
    move, hold = r.metrics["protocol"]["steps"]
    t_plan = 0.65  # between the ticks at 19/30 s and 20/30 s
    assert move["t_end_s"] == hold["t_start_s"] == pytest.approx(t_plan, abs=1e-12)
    assert hold["t_end_s"] == pytest.approx(t_plan + 0.5, abs=1e-12)


def test_on_schedule_steps_keep_the_schedule_whatever_the_marbles_do(tmp_path):
    """Out of the attraction's reach: a fetch on schedule hands over at until_s unattached, a
    carry on schedule goes on without its cargo, a dispense on schedule starts; without
    on_schedule the carry fails at once."""
    sine = {"shape": "sine", "amplitude_m": 0.005, "period_s": 8.0, "clock": "protocol"}
    steps = [{"do": "fetch", "marble": "fm", "target": "lm", "until_s": 1.0, **sine,
              "on_schedule": True},
             {"do": "carry", "marble": "fm", "cargo": "lm", "until_s": 2.0, **sine,
              "on_schedule": True},
             {"do": "dispense", "marble": "fm", "cargo": "lm", "settle_s": 0.5,
              "on_schedule": True, "timeout_s": 1.0, "on_failure": "skip"}]
    parsed = Protocol.from_dict(_doc(steps, lm_x=-0.06)).check()
    r = run_protocol(parsed, protocol_params(parsed, seed=0), tmp_path / "a", plots=False)
    fetch, carry, dispense = r.metrics["protocol"]["steps"]
    assert fetch["status"] == carry["status"] == "done" and "attached_at_s" not in fetch
    assert fetch["t_end_s"] == 1.0 and carry["t_end_s"] == 2.0
    assert dispense["dispense_at_s"] == 2.0  # started without the cargo attached
    strict = [steps[0], dict(steps[1], on_schedule=False)]
    parsed = Protocol.from_dict(_doc(strict, lm_x=-0.06)).check()
    r = run_protocol(parsed, protocol_params(parsed, seed=0), tmp_path / "b", plots=False)
    fetch, carry = r.metrics["protocol"]["steps"]
    assert fetch["status"] == "done" and carry["status"] == "failed"
    assert carry["reason"] == "cargo 'lm' is not attached to 'fm'" and carry["t_end_s"] == 1.0
    with pytest.raises(Exception, match="on_schedule = 'yes' is invalid"):
        Protocol.from_dict(_doc([dict(steps[0], on_schedule="yes")]))


def test_the_carrys_old_details_hold_in_its_protocol(tmp_path):
    """Details of the old state machine the protocol keeps: the dispense pulls towards the left
    magnet whatever side the liquid marble is on (``side = "right"``), a release taken from the
    measured gap on the dispense's first tick (the steps' own events on that tick are not the
    plant's), and a dispense the run's duration ends is ``unfinished``, not interrupted."""
    carry = get("carry")
    p = resolve_params(carry, sets=["task.liquid_x_m=-0.03", "task.duration_s=84"], seed=0)
    r = run_scenario(carry, p, tmp_path / "left", screenshots_s=(), plots=False)
    disp = [row for row in r.rows if row["t_s"] >= r.metrics["dispense_at_s"]]
    assert disp and all(row["cmd_magnet1_angle_deg"] == 180.0 for row in disp)
    last = r.metrics["protocol"]["steps"][-1]
    assert last["status"] == "unfinished" and "task.duration_s" in last["reason"]
    p = resolve_params(carry, sets=["task.amplitude_m=0", "task.move_to_dispense=false",
                                    "task.dispense_s=5", "task.settle_s=1"], seed=0)
    r = run_scenario(carry, p, tmp_path / "gap", screenshots_s=(), plots=False)
    assert r.metrics["n_attach"] == 0  # 3.4 cm apart: the gap is open when the dispense starts
    assert r.metrics["protocol"]["steps"][-1]["released_at_s"] == 5.0
    assert r.metrics["stopped_by"] == "dispensed" and r.rows[-1]["t_s"] == pytest.approx(6.0)
