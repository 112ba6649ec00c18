"""A batched member's folder when it fails or is interrupted (issue 25): what its run alone
holds at that point, on the lean loop and on the per-tick path.

* A member that fails (a physics error mid-run, its supervisor raising): the rows logged up
  to the failure (the same bytes), ``metrics.json`` the failed run's (status, the error's
  line, the tracking of those rows), its ``results.csv`` row the run alone's.
* Ctrl-C mid-group (a ``KeyboardInterrupt`` raised from a patched tick at a given k, no real
  signal): each running member's partial log and metrics with ``status: interrupted``, a
  member that failed before it its failure, the groups done before untouched; the CLI exits
  130 as a single run does.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import pytest
from failing_forces import fails_for_seed  # tests/ is on sys.path (tests/conftest.py)

import sandbox.ensemble as ensemble
from sandbox.cli import main
from sandbox.sweep.batched_executor import execute_ensemble
from sandbox.sweep.sweep import RunTask, execute_run
from sandbox.tasks import get

MACHINE = ("wall_s", "realtime_factor")  # the machine's: not the run's


FAILS = fails_for_seed(1)  # member seed 1 fails at 0.2 s


def _tasks(scenario: str, out: Path, n: int, duration: float, base=None, plant=None):
    return [RunTask(scenario=scenario, run_id=f"r{i}", index=i, seed=i,
                    values={"control.kp_per_c": -2.0 - 0.1 * i}, base=dict(base or {}),
                    plant=dict(plant or {}), duration_s=duration, out_dir=str(out / f"r{i}"))
            for i in range(n)]


def _alone(task: RunTask, out: Path) -> dict | None:
    """The task run alone (``execute_run``, a sweep without --ensemble) into ``out``; its row,
    or None when it was interrupted (it raises KeyboardInterrupt, as a run alone does)."""
    try:
        return execute_run(dataclasses.replace(task, out_dir=str(out)))
    except KeyboardInterrupt:
        return None


def _metrics(d: Path) -> dict:
    m = json.loads((d / "metrics.json").read_text())
    return {k: v for k, v in m.items() if k not in MACHINE}


def _same_folder(a: Path, b: Path) -> dict:
    """``a`` holds what ``b`` holds (log and params bytes, metrics bar the machine's)."""
    assert (a / "log.csv").read_bytes() == (b / "log.csv").read_bytes()
    assert (a / "params.json").read_bytes() == (b / "params.json").read_bytes()
    ma, mb = _metrics(a), _metrics(b)
    assert json.dumps(ma) == json.dumps(mb)  # the same keys in the same order, bit for bit
    return ma


def _rows(d: Path) -> int:
    return len((d / "log.csv").read_text().splitlines()) - 1


@pytest.fixture
def per_tick(monkeypatch):
    """The per-tick path for every ensemble (a member alone too: run_loop's path)."""
    monkeypatch.setattr(ensemble.Ensemble, "lockstep", lambda self: None)


@pytest.mark.parametrize("path", ["lean", "per_tick"])
def test_a_member_failing_mid_run_leaves_its_run_alone_s_folder(path, tmp_path, request):
    if path == "per_tick":
        request.getfixturevalue("per_tick")
    tasks = _tasks("setup1", tmp_path / "ens", 3, 0.5, base=FAILS)
    rows = execute_ensemble(tasks)
    for t, row in zip(tasks, rows, strict=True):
        d = tmp_path / f"alone-{t.run_id}"
        alone = _alone(t, d)
        m = _same_folder(Path(t.out_dir), d)
        if t.seed == 1:  # failed at 0.2 s: its rows up to there, the failed run's metrics
            assert m["status"] == "failed" and m["ticks"] == _rows(d) == 7
            assert m["error"].startswith("force 'fails' returned a non-finite value at t = 0.2")
            assert m["mae_mm"] > 0 and m["sim_s"] == pytest.approx(6 / 30)
            assert row == alone  # its results.csv row: the error line of the run alone
        else:
            assert m["status"] == "completed" and _rows(d) == 16
            assert (m["kernel"] == "lean") == (path == "lean")  # the path the test is about
            want = {k: v for k, v in alone.items() if k not in MACHINE}
            assert {k: v for k, v in row.items() if k not in MACHINE} == want


class _FailsAt:
    """A sequencer that raises on tick ``k`` (a tick-only supervisor: batched)."""

    tick_only = True

    def __init__(self, sup, k):
        self.sup, self.k = sup, k

    def __call__(self, tick):
        if tick.k == self.k:
            raise RuntimeError("the sequencer failed")
        return self.sup(tick)


SHORT = {  # a second or two of each: the sequencer is well under way at tick 40
    "carry": {"task.liquid_x_m": 0.012, "task.dispense_s": 1.0, "task.settle_s": 0.5},
    "extract": {"task.approach_s": 1.0, "needle.tip_x_m": 0.02, "needle.mode": "constant",
                "needle.rate_m3_s": 5e-9, "needle.finite_capacity": False},
}


@pytest.mark.parametrize("name, path", [("carry", "lean"), ("extract", "per_tick")])
def test_a_member_whose_supervisor_raises_leaves_its_run_alone_s_folder(
        name, path, tmp_path, monkeypatch, request, capsys):
    """The protocol's sequencer raising on tick 40 of one member (its supervisor in the
    lean loop's tick, or run_loop's order on the per-tick path): that member's log up to
    tick 40 and the failed metrics."""
    if path == "per_tick":
        request.getfixturevalue("per_tick")
    module = get(name)
    build = module.build

    def failing_build(params):
        sc = build(params)
        sup = sc.supervisor
        if params.sim.seed != 1:
            return sc

        return dataclasses.replace(sc, supervisor=_FailsAt(sup, 40))

    monkeypatch.setattr(module, "build", failing_build)
    tasks = _tasks(name, tmp_path / "ens", 2, 2.0, base=SHORT[name])
    rows = execute_ensemble(tasks)
    assert "one by one" not in capsys.readouterr().err  # batched
    for t, row in zip(tasks, rows, strict=True):
        d = tmp_path / f"alone-{t.run_id}"
        alone = _alone(t, d)
        m = _same_folder(Path(t.out_dir), d)
        if t.seed == 1:
            assert m["status"] == "failed" and _rows(d) == m["ticks"] == 40
            assert m["error"] == "RuntimeError: the sequencer failed"
            assert row == alone and row["error"] == "RuntimeError: the sequencer failed"
        else:
            assert m["status"] == "completed" and (m["kernel"] == "lean") == (path == "lean")


def _interrupt_tick(monkeypatch, k_stop: int, nth: int = 1):
    """Ctrl-C at the start of the lean loop's tick ``k_stop``, the ``nth`` time it comes."""
    tick = ensemble._Lockstep._tick
    seen = [0]

    def patched(self, k):
        if k == k_stop:
            seen[0] += 1
            if seen[0] == nth:
                raise KeyboardInterrupt
        return tick(self, k)

    monkeypatch.setattr(ensemble._Lockstep, "_tick", patched)
    return seen


class _StopsAt:
    """A trajectory that raises KeyboardInterrupt from ``t_s`` on (both the per-tick
    ensemble and run_loop read it once a tick, after the plant's step and the frame)."""

    def __init__(self, tr, t_s):
        self.tr, self.t_s = tr, t_s

    def __call__(self, t):
        if t >= self.t_s - 1e-9:
            raise KeyboardInterrupt
        return self.tr(t)


@pytest.mark.parametrize("path", ["lean", "per_tick"])
def test_ctrl_c_mid_group_leaves_each_member_s_run_alone_folder(path, tmp_path, monkeypatch,
                                                               request):
    k_stop = 12  # 0.4 s; member 1 failed in its tick 7 (the force at 0.2 s), before the interrupt
    if path == "lean":
        _interrupt_tick(monkeypatch, k_stop)
    else:
        request.getfixturevalue("per_tick")
        module = get("setup1")
        build = module.build

        def stopping(params):
            sc = build(params)
            return dataclasses.replace(
                sc, trajectories=[_StopsAt(tr, k_stop / 30) for tr in sc.trajectories])

        monkeypatch.setattr(module, "build", stopping)
    tasks = _tasks("setup1", tmp_path / "ens", 3, 1.0, base=FAILS)
    with pytest.raises(KeyboardInterrupt):
        execute_ensemble(tasks)
    for t in tasks:
        if path == "lean":
            _interrupt_tick(monkeypatch, k_stop)  # again for the run alone
        d = tmp_path / f"alone-{t.run_id}"
        row = _alone(t, d)
        m = _same_folder(Path(t.out_dir), d)
        if t.seed == 1:
            assert row is not None and m["status"] == "failed" and m["ticks"] == 7
        else:  # the run alone was interrupted too: the rows of the ticks done, its status
            assert row is None and m["status"] == "interrupted" and m["interrupted"] is True
            assert m["stopped_by"] == "interrupted" and m["error"] is None
            assert _rows(d) == k_stop and m["sim_s"] == pytest.approx((k_stop - 1) / 30)


def test_ctrl_c_in_robust_with_ensembles_keeps_the_groups_done_and_exits_130(
        tmp_path, monkeypatch, capsys):
    """``sandbox robust --ensemble 2`` interrupted in its second group: the first group's
    rows and folders as they were, the second's members interrupted, exit 130."""
    seen = _interrupt_tick(monkeypatch, 9, nth=2)
    out = tmp_path / "r"
    rc = main(["robust", "setup1", "--uncertain", "beta=10%", "--runs", "4", "--ensemble", "2",
               "--workers", "1", "--duration", "0.5", "--run-dirs", "--out", str(out),
               "--no-plot", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 130 and seen[0] == 2 and "Traceback" not in err
    assert "sandbox: interrupted" in err
    rows = list(csv.DictReader((out / "results.csv").read_text().splitlines()))
    assert [r["index"] for r in rows] == ["0", "1"] and {r["status"] for r in rows} == {"ok"}
    dirs = sorted((out / "runs").iterdir())
    assert len(dirs) == 4
    for d in dirs:
        m = json.loads((d / "metrics.json").read_text())
        done = d.name in {r["run_id"] for r in rows}
        assert m["status"] == ("completed" if done else "interrupted")
        assert _rows(d) == (16 if done else 9)


@pytest.mark.parametrize("path", ["lean", "per_tick"])
def test_ctrl_c_inside_a_tick_logs_no_row_of_that_tick(path, tmp_path, monkeypatch, request):
    """Ctrl-C in the middle of tick k (the lean loop: after the frame, in the controller's
    step; the per-tick path: after member 0's row of tick k was written, before member
    1's): every member's log and metrics end at tick k - 1, as a run alone interrupted at
    tick k's start (the lean run alone cut there as well)."""
    k_stop = 10
    module = get("setup1")
    build = module.build
    if path == "lean":
        fallbacks = ensemble._fallbacks
        calls = [0]

        def cut(pi):  # once a tick, after the tick's frame and its pos (rows done) were set
            calls[0] += 1
            if calls[0] == k_stop + 1:
                raise KeyboardInterrupt
            return fallbacks(pi)

        monkeypatch.setattr(ensemble, "_fallbacks", cut)
    else:
        request.getfixturevalue("per_tick")
        row = ensemble._MemberLogs.row

        def cut_row(self, i, k, *a):
            if k == k_stop and i == 1:
                raise KeyboardInterrupt
            return row(self, i, k, *a)

        monkeypatch.setattr(ensemble._MemberLogs, "row", cut_row)
    tasks = _tasks("setup1", tmp_path / "ens", 2, 1.0)
    with pytest.raises(KeyboardInterrupt):
        execute_ensemble(tasks)
    assert _rows(Path(tasks[0].out_dir)) == _rows(Path(tasks[1].out_dir)) == k_stop
    for t in tasks:
        if path == "lean":
            calls[0] = 0  # the run alone is cut in its tick k_stop too
        else:
            monkeypatch.setattr(module, "build", lambda p: dataclasses.replace(
                build(p), trajectories=[_StopsAt(tr, k_stop / 30) for tr in build(p).trajectories]))
        d = tmp_path / f"alone-{t.run_id}"
        assert _alone(t, d) is None
        m = _same_folder(Path(t.out_dir), d)
        assert m["status"] == "interrupted" and _rows(d) == k_stop
        monkeypatch.setattr(module, "build", build)


SIGINT_AT_TICK = """
import os, signal, sys
import sandbox.ensemble as ensemble
from sandbox.cli import main

# Ctrl-C's handler, as in a foreground process (a suite started with `cmd &` ignores SIGINT)
signal.signal(signal.SIGINT, signal.default_int_handler)
tick = ensemble._Lockstep._tick
seen = [0]

SIG = getattr(signal, os.environ["FM_TEST_SIGNAL"])

def patched(self, k):  # a real signal to this process at the start of the 2nd group's tick 9
    if k == 9:
        seen[0] += 1
        if seen[0] == 2:
            os.kill(os.getpid(), SIG)
    return tick(self, k)

ensemble._Lockstep._tick = patched
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_real_sigint_mid_group_exits_130_with_the_members_folders(tmp_path, sig):
    """One process and a real SIGINT, or SIGTERM as a scheduler's time limit sends (sent by
    the process to itself at a given tick: no timing): exit 130, the second group's members
    interrupted, the first group's done."""
    import os
    import subprocess
    import sys

    script = tmp_path / "sigint.py"
    script.write_text(SIGINT_AT_TICK)
    out = tmp_path / "r"
    p = subprocess.run(
        [sys.executable, str(script), "robust", "setup1", "--uncertain", "beta=10%", "--runs",
         "4", "--ensemble", "2", "--workers", "1", "--duration", "0.5", "--run-dirs", "--out",
         str(out), "--no-plot", "--quiet"], capture_output=True, text=True, timeout=120,
        env={**os.environ, "FM_TEST_SIGNAL": sig})
    assert p.returncode == 130 and "Traceback" not in p.stderr, p.stderr
    rows = list(csv.DictReader((out / "results.csv").read_text().splitlines()))
    assert len(rows) == 2
    status = sorted(json.loads((d / "metrics.json").read_text())["status"]
                    for d in (out / "runs").iterdir())
    assert status == ["completed", "completed", "interrupted", "interrupted"]
    # the tick the signal landed in (9) recorded whole (TickGuard): rows of ticks 0..9
    assert sorted(_rows(d) for d in (out / "runs").iterdir()) == [10, 10, 16, 16]
