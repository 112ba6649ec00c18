"""The exit status of the commands of many runs (README, "Exit status"): 0 when every run ran
to its end, whatever it found (a lost marble, a failed protocol step: the experiment's
result); 1 when a run raised (an error, not a result), after the other runs, their table and
summary, and one line on stderr; 2 for bad input, before any run.

The failing runs are real: an added force (tests/failing_forces.py) that makes the world
refuse a step of the runs whose seed is 1 (or 0), 0.2 s in. On main, sweep exited 0 unless
every run failed, robust, tune and bench-controllers always 0, and ``protocol run --runs``
aborted at the first run that raised with exit 2 (the status of bad input) and no summary."""

from __future__ import annotations

import csv
import json

from failing_forces import fails_for_seed
from short_protocol import SHORT

from sandbox.cli import main

SHORT_RUN = ["--duration", "0.4", "--workers", "1", "--quiet"]


def _sets(seed: int = 1) -> list[str]:
    return [a for k, v in fails_for_seed(seed).items() for a in ("--set", f"{k}={v}")]


def _line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def _rows(path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_a_sweep_with_a_failed_run_exits_1_after_the_others(tmp_path, capsys):
    out = tmp_path / "s"
    assert main(["sweep", "setup1", "--seeds", "3", "--no-run-dirs", *SHORT_RUN, *_sets(),
                 "--out", str(out)]) == 1
    err = _line(capsys)
    assert "sandbox sweep setup1: 1 of 3 runs failed (the first: run " in err, err
    assert "force 'fails' returned a non-finite value at t = 0.2 s" in err, err
    assert [r["status"] for r in _rows(out / "results.csv")] == ["ok", "failed", "ok"]
    # the same sweep without the force: every run ran to its end
    assert main(["sweep", "setup1", "--seeds", "3", "--no-run-dirs", *SHORT_RUN,
                 "--out", str(tmp_path / "ok")]) == 0
    assert capsys.readouterr().err == ""


def test_robust_counts_a_failed_run_apart_and_exits_1(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["robust", "setup1", "--uncertain", "beta=10%", "--runs", "3", "--no-plot",
                 *SHORT_RUN, *_sets(), "--out", str(out)]) == 1
    assert "sandbox robust: 1 of 3 runs failed (the first: run " in _line(capsys)
    s = _rows(out / "robust_summary.csv")[0]
    assert (s["runs"], s["failed"]) == ("3", "1")


def test_robust_runs_that_lose_the_marble_are_its_result_exit_0(tmp_path, capsys):
    """A coil too weak to hold the marble: every run lost (saturated), none failed."""
    out = tmp_path / "r"
    assert main(["robust", "setup1", "--uncertain", "beta=10%", "--runs", "2", "--no-plot",
                 *SHORT_RUN, "--set", "coil.max_current_a=1e-4", "--out", str(out)]) == 0
    s = _rows(out / "robust_summary.csv")[0]
    assert (s["runs"], s["failed"], s["lost"]) == ("2", "0", "2")
    assert capsys.readouterr().err == ""


def test_tune_exits_1_when_the_defaults_evaluation_failed(tmp_path, capsys):
    """A failed trial is the search's (it scores the penalty); a failed run of the defaults'
    evaluation, the baseline, is not."""
    out = tmp_path / "t"
    assert main(["tune", "setup1", "--budget", "2", "--seeds", "2", *SHORT_RUN, *_sets(0),
                 "--out", str(out)]) == 1
    err = _line(capsys)
    assert "sandbox tune setup1: the before and the after evaluation had 1 and 1 failed " \
        "run(s) of 2" in err, err
    assert json.loads((out / "tune.json").read_text())["before"]["failed"] == 1


def test_bench_controllers_with_a_failed_run_exits_1(tmp_path, capsys, monkeypatch):
    import sandbox.tasks.runner as runner

    run = runner.run_scenario

    def failing(module, params, *a, **kw):  # the world refuses a step of seed 1's run
        if params.sim.seed == 1:
            raise FloatingPointError("the world refused a non-finite force")
        return run(module, params, *a, **kw)

    monkeypatch.setattr(runner, "run_scenario", failing)
    out = tmp_path / "b"
    assert main(["bench-controllers", "--scenarios", "setup1", "--controllers", "pi_ff",
                 "--maps", "paper", "--conditions", "nominal", "--runs", "2", "--no-plot",
                 *SHORT_RUN, "--out", str(out)]) == 1
    assert "sandbox bench-controllers: 1 of 2 runs failed (the first: run setup1 " \
        "pi_ff nominal 1: FloatingPointError: the world refused" in _line(capsys)


def test_protocol_runs_a_failed_step_is_the_rate_a_raised_run_exits_1(tmp_path, capsys):
    """``protocol run --runs``: a step that fails (a tolerance the FM cannot meet) is the
    success rate, exit 0; a run that raises goes on to the others' summary, is counted
    apart (``raised``) and exits 1 (it exited 2 on main, with no summary)."""
    f = tmp_path / "p.toml"
    f.write_text(SHORT.replace("on_schedule = true", "tol_m = 1e-9\ntimeout_s = 0.3"))
    out = tmp_path / "steps"
    assert main(["protocol", "run", str(f), "--runs", "2", "--quiet", "--out", str(out)]) == 0
    s = json.loads((out / "success.json").read_text())
    assert s["success_rate"] == 0.0 and s["raised"] == []
    assert capsys.readouterr().err == ""
    f.write_text(SHORT)
    out = tmp_path / "raised"
    assert main(["protocol", "run", str(f), "--runs", "3", "--quiet", *_sets(),
                 "--out", str(out)]) == 1
    assert "sandbox protocol run short: 1 of 3 runs failed (the first: run 1 (seed 1) " \
        "failed: " in _line(capsys)
    s = json.loads((out / "success.json").read_text())
    assert s["runs"] == 3 and len(s["raised"]) == 1 and s["success_rate"] == 1.0
    assert [r["status"] for r in _rows(out / "runs.csv")] == ["completed", "error", "completed"]
    m = json.loads((out / "run-0001" / "metrics.json").read_text())
    assert m["status"] == "failed" and m["error"]
