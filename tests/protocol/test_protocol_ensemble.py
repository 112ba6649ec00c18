"""``sandbox protocol run FILE --runs N --ensemble K`` (issue 28): the ensemble's batched loop
refuses a protocol's scenario (its steps' sequencer is task logic on every tick), so the runs
go member by member, a line says so, and the results are those of the run without it."""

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
                                               "refuses a protocol's scenario: task logic")
    assert err[0].endswith("the 3 runs go member by member, as without --ensemble")
    a, b = (json.loads((tmp_path / d / "success.json").read_text()) for d in "ab")
    assert b.pop("executed").endswith(err[0].split(": ", 2)[-1].split("; the 3")[0])
    a.pop("executed")
    assert a == b
    for name in ("runs.csv", "run-0000/log.csv", "run-0002/log.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
