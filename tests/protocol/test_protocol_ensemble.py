"""``sandbox protocol run FILE --runs N --ensemble K`` (issue 28): a protocol of timed steps on
one FM runs on the ensemble's loop; any other (its steps' sequencer is task logic on every
tick) goes member by member and a line says so; either way the results are those of the run
without ``--ensemble``."""

from __future__ import annotations

import json
from pathlib import Path

from sandbox.cli import main

EX = Path(__file__).resolve().parents[2] / "examples" / "protocols"
FILE = str(EX / "parallel_two_carries.toml")


def test_ensemble_with_live_is_one_line_exit_2(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["protocol", "run", FILE, "--runs", "2", "--ensemble", "2", "--live",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--ensemble" in err and "--live" in err
    assert not out.exists()
    assert main(["protocol", "run", FILE, "--ensemble", "2", "--out", str(out)]) == 2
    assert "need --runs N" in capsys.readouterr().err


def test_ensemble_says_it_runs_member_by_member_and_gives_the_same_results(tmp_path, capsys):
    common = ["protocol", "run", FILE, "--runs", "3", "--uncertain", "beta=20%", "--seed", "4",
              "--quiet"]
    assert main([*common, "--out", str(tmp_path / "a")]) == 0
    assert capsys.readouterr().err.strip() == ""
    assert main([*common, "--ensemble", "8", "--out", str(tmp_path / "b")]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    # two FMs, each with its liquid marble: four marbles, which the lean loop does not stack
    assert len(err) == 1 and err[0].startswith("--ensemble 8: not batched: the ensemble "
                                               "cannot batch this protocol: not one marble")
    assert err[0].endswith("the 3 runs go member by member, as without --ensemble")
    a, b = (json.loads((tmp_path / d / "success.json").read_text()) for d in "ab")
    assert b.pop("executed").endswith(err[0].split(": ", 2)[-1].split("; the 3")[0])
    a.pop("executed")
    assert a == b
    for name in ("runs.csv", "run-0000/log.csv", "run-0002/log.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


TIMED = """name = "timed"
setup = 1

[[marbles]]
id = "fm"
kind = "ferrofluid"
x_m = 0.0

[[steps]]
do = "move"
marble = "fm"
to_m = 0.01
speed_m_s = 0.002
on_schedule = true

[[steps]]
do = "mix"
marble = "fm"
amplitude_m = 0.002
period_s = 6.0
cycles = 1

[[steps]]
do = "hold"
duration_s = 0.5
"""


def test_a_protocol_of_timed_steps_on_one_fm_is_batched_with_the_same_results(tmp_path,
                                                                             capsys):
    """Each member's sequencer in the lean loop's tick: the same success.json and runs.csv
    (mae_mm to the bit)."""
    f = tmp_path / "timed.toml"
    f.write_text(TIMED)
    common = ["protocol", "run", str(f), "--runs", "3", "--uncertain", "beta=20%", "--quiet"]
    assert main([*common, "--out", str(tmp_path / "a")]) == 0
    assert main([*common, "--ensemble", "2", "--out", str(tmp_path / "b")]) == 0
    assert capsys.readouterr().err.strip() == ""  # batched: nothing to say
    a, b = (json.loads((tmp_path / d / "success.json").read_text()) for d in "ab")
    assert b.pop("executed") == ("on the ensemble, 2 members at a time, each member's "
                                 "sequencer called in the tick: 3 on the lean loop")
    a.pop("executed")
    assert a == b and a["success_rate"] == 1.0
    assert (tmp_path / "a" / "runs.csv").read_bytes() == (tmp_path / "b" / "runs.csv").read_bytes()
    m = json.loads((tmp_path / "b" / "run-0002" / "metrics.json").read_text())
    assert m["kernel"] == "lean" and m["protocol"]["status"] == "completed"
    from sandbox.protocol import Protocol
    from sandbox.protocol.runtime import protocol_params
    from sandbox.protocol.success import ensemble_refusal

    parsed = Protocol.load(f).check()
    assert ensemble_refusal(parsed, protocol_params(parsed, {"control.kind": "pid"})) == ""
    assert "previews" in ensemble_refusal(parsed, protocol_params(parsed, {"control.kind": "mpc"}))
    # a move that waits for tol_m ends on a measurement: not a replay, each member's
    # sequencer in the lean loop's tick instead, the same results
    f.write_text(TIMED.replace("on_schedule = true\n", ""))
    assert main([*common, "--out", str(tmp_path / "c")]) == 0
    assert main([*common, "--ensemble", "2", "--out", str(tmp_path / "d")]) == 0
    assert capsys.readouterr().err.strip() == ""
    c, d = (json.loads((tmp_path / x / "success.json").read_text()) for x in "cd")
    assert d.pop("executed") == ("on the ensemble, 2 members at a time, each member's "
                                 "sequencer called in the tick: 3 on the lean loop")
    c.pop("executed")
    assert c == d
    assert (tmp_path / "c" / "runs.csv").read_bytes() == (tmp_path / "d" / "runs.csv").read_bytes()


def test_the_timed_example_runs_alone_and_batched(tmp_path, capsys):
    """``examples/protocols/timed_mix.toml``, the example of a batched protocol: it checks,
    runs completed, and two runs under ``--ensemble`` give the runs.csv of two without."""
    f = str(EX / "timed_mix.toml")
    assert main(["protocol", "check", f, "--out", str(tmp_path / "c")]) == 0
    assert main(["protocol", "run", f, "--quiet", "--out", str(tmp_path / "one")]) == 0
    m = json.loads((tmp_path / "one" / "metrics.json").read_text())
    assert m["status"] == "completed", m["status"]
    common = ["protocol", "run", f, "--runs", "2", "--uncertain", "beta=20%", "--quiet"]
    assert main([*common, "--out", str(tmp_path / "a")]) == 0
    assert main([*common, "--ensemble", "2", "--out", str(tmp_path / "b")]) == 0
    assert (tmp_path / "a" / "runs.csv").read_bytes() == (tmp_path / "b" / "runs.csv").read_bytes()


MACHINE = {"wall_s", "realtime_factor", "kernel"}  # the machine's and the path taken


def _same_runs(tmp_path, argv, n):
    """``argv`` run without and with ``--ensemble 2``: the same success.json but ``executed``
    (returned, the ensemble's), runs.csv, and each run's files: the same names, metrics.json
    the same but the machine's fields, every other file the same bytes."""
    assert main([*argv, "--out", str(tmp_path / "a")]) == 0
    assert main([*argv, "--ensemble", "2", "--out", str(tmp_path / "b")]) == 0
    a, b = (json.loads((tmp_path / d / "success.json").read_text()) for d in "ab")
    executed = b.pop("executed")
    a.pop("executed")
    assert a == b
    assert (tmp_path / "a" / "runs.csv").read_bytes() == (tmp_path / "b" / "runs.csv").read_bytes()
    ms = []
    for i in range(n):
        run = f"run-{i:04d}"
        ma, mb = (json.loads((tmp_path / d / run / "metrics.json").read_text()) for d in "ab")
        assert {k: v for k, v in ma.items() if k not in MACHINE} == {
            k: v for k, v in mb.items() if k not in MACHINE}
        names = sorted(p.name for p in (tmp_path / "a" / run).iterdir())
        assert names == sorted(p.name for p in (tmp_path / "b" / run).iterdir())
        assert {"log.csv", "params.json", "protocol.toml"} <= set(names)
        for name in set(names) - {"metrics.json"}:
            assert ((tmp_path / "a" / run / name).read_bytes()
                    == (tmp_path / "b" / run / name).read_bytes()), name
        ms.append(mb)
    return executed, ms


def _quick_plan(monkeypatch, duration_s):
    """The physical check's plan (seconds of field evaluations a run) out of the way, for
    both runs alike: the planned duration given, no plan.json for the viewer."""
    import sandbox.protocol.runtime as rt

    monkeypatch.setattr(rt, "planned_duration_s", lambda parsed, params: duration_s)
    monkeypatch.setattr(rt, "write_run_plan", lambda parsed, params, out: None)


def test_a_carry_protocol_runs_its_sequencers_on_the_lean_loop(tmp_path, capsys, monkeypatch):
    """carry_fig10 (fetch, carry, hold, dispense: steps ended by events and measurements) on a
    short schedule: each member's sequencer in the lean loop's tick, each run as alone."""
    doc = (EX / "carry_fig10.toml").read_text()
    for a, b in (("x_m = 0.034", "x_m = 0.012"), ("period_s = 80.0", "period_s = 40.0"),
                 ("until_s = 70.0", "until_s = 6.0"), ("settle_s = 20.0", "settle_s = 1.0"),
                 ("speed_m_s = 0.0015707963267948967", "speed_m_s = 0.0031415926535897933")):
        assert a in doc
        doc = doc.replace(a, b)
    f = tmp_path / "carry.toml"
    f.write_text(doc)
    _quick_plan(monkeypatch, 30.0)
    executed, ms = _same_runs(tmp_path, ["protocol", "run", str(f), "--runs", "3",
                                         "--uncertain", "beta=20%", "--quiet"], 3)
    assert capsys.readouterr().err.strip() == ""  # batched: nothing to say
    assert executed == ("on the ensemble, 2 members at a time, each member's sequencer "
                        "called in the tick: 3 on the lean loop")
    for m in ms:
        assert m["kernel"] == "lean" and m["scenario"] == "protocol"
        kinds = {e["kind"] for e in m["events"]}
        assert {"attach", "detach", "step_started", "step_done"} <= kinds
        assert [s["status"] for s in m["protocol"]["steps"]][:4] == ["done"] * 4


def test_a_needle_protocol_runs_its_sequencers_on_the_lean_loop(tmp_path, capsys, monkeypatch):
    """extract_fig11 on a short press: one FM and the needle, each member's sequencer in the
    lean loop's tick (its needle's uptake in C), each run as alone."""
    doc = (EX / "extract_fig11.toml").read_text()
    for a, b in (("tip_x_m = 0.04", "tip_x_m = 0.02"), ("approach_s = 20.0", "approach_s = 3.0")):
        assert a in doc
        doc = doc.replace(a, b)
    f = tmp_path / "extract.toml"
    f.write_text(doc)
    _quick_plan(monkeypatch, 12.0)
    sets = [x for kv in ("needle.mode=constant", "needle.rate_m3_s=5e-9",
                         "needle.finite_capacity=false") for x in ("--set", kv)]
    executed, ms = _same_runs(tmp_path, ["protocol", "run", str(f), "--runs", "3", *sets,
                                         "--uncertain", "beta=20%", "--quiet"], 3)
    assert capsys.readouterr().err.strip() == ""
    assert executed == ("on the ensemble, 2 members at a time, each member's sequencer "
                        "called in the tick: 3 on the lean loop")
    for m in ms:
        assert m["kernel"] == "lean" and m["protocol"]["status"] == "completed"
        st = m["protocol"]["steps"][0]  # the press broke the shell, the needle took the core
        assert st["contact_at_s"] < st["penetration_at_s"] < m["sim_s"] < 12.0
        assert m["extracted_fraction"] > 0.9


def test_a_group_the_ensemble_refuses_runs_one_by_one_and_says_so(tmp_path, capsys,
                                                                  monkeypatch):
    """A group of members the one-member probe let through but the ensemble refuses runs as
    without --ensemble, and ``executed`` counts it."""
    import sandbox.ensemble as ensemble
    from sandbox.errors import ConfigError

    class Picky(ensemble.Ensemble):
        def __init__(self, module, params, *a, **kw):
            if len(params) > 1 and module.NAME == "protocol":
                raise ConfigError("ensemble: refused")
            super().__init__(module, params, *a, **kw)

    monkeypatch.setattr(ensemble, "Ensemble", Picky)
    f = tmp_path / "tol.toml"
    f.write_text(TIMED.replace("on_schedule = true\n", ""))
    common = ["protocol", "run", str(f), "--runs", "3", "--uncertain", "beta=20%", "--quiet"]
    assert main([*common, "--out", str(tmp_path / "a")]) == 0
    assert main([*common, "--ensemble", "2", "--out", str(tmp_path / "b")]) == 0
    a, b = (json.loads((tmp_path / d / "success.json").read_text()) for d in "ab")
    assert b.pop("executed") == (
        "on the ensemble, 2 members at a time, each member's sequencer called in the tick: "
        "1 on the lean loop, 2 member by member (the ensemble refused their group)")
    a.pop("executed")
    assert a == b
    assert (tmp_path / "a" / "runs.csv").read_bytes() == (tmp_path / "b" / "runs.csv").read_bytes()


def test_parallel_blocks_of_three_fms_run_their_sequencers_on_the_lean_loop(tmp_path, capsys,
                                                                           monkeypatch):
    """three_fms_parallel: parallel blocks of three controlled FMs on the three-marbles
    actuator array, each member's sequencer in the lean loop's tick, each run as alone."""
    _quick_plan(monkeypatch, 30.0)
    executed, ms = _same_runs(tmp_path, ["protocol", "run", str(EX / "three_fms_parallel.toml"),
                                         "--runs", "2", "--uncertain", "beta=20%", "--quiet"], 2)
    assert capsys.readouterr().err.strip() == ""
    assert executed == ("on the ensemble, 2 members at a time, each member's sequencer "
                        "called in the tick: 2 on the lean loop")
    for m in ms:
        assert m["kernel"] == "lean" and m["protocol"]["status"] == "completed"
        assert [s["kind"] for s in m["protocol"]["steps"]] == ["parallel", "parallel", "hold"]
