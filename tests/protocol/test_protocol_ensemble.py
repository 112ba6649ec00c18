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
    assert len(err) == 1 and err[0].startswith("--ensemble 8: not batched: the ensemble "
                                               "refuses a protocol's scenario with task logic: "
                                               "more than one marble")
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
    """Its path is the sequencer's, replayed on the tick grid before the run; the members run
    on the ensemble's lean loop: the same success.json and runs.csv (mae_mm to the bit)."""
    f = tmp_path / "timed.toml"
    f.write_text(TIMED)
    common = ["protocol", "run", str(f), "--runs", "3", "--uncertain", "beta=20%", "--quiet"]
    assert main([*common, "--out", str(tmp_path / "a")]) == 0
    assert main([*common, "--ensemble", "2", "--out", str(tmp_path / "b")]) == 0
    assert capsys.readouterr().err.strip() == ""  # batched: nothing to say
    a, b = (json.loads((tmp_path / d / "success.json").read_text()) for d in "ab")
    assert b.pop("executed") == "on the ensemble's loop, 2 members at a time"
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
    # a move that waits for tol_m ends on a measurement: member by member
    f.write_text(TIMED.replace("on_schedule = true\n", ""))
    assert main([*common, "--ensemble", "2", "--out", str(tmp_path / "c")]) == 0
    assert "step 1 (move) ends on an event or a measurement" in capsys.readouterr().err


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
