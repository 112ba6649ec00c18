"""Issue 25 item 3: ``three-marbles`` ensembles on the lean loop (three marbles, five magnets,
the array's allocator one kernel over the members), each member its run alone bit for bit."""

from __future__ import annotations

import json

from lean_pair import lean_and_loop

from sandbox.ensemble import Ensemble, batching_note
from sandbox.params import override
from sandbox.sweep.batched_executor import execute_ensemble
from sandbox.sweep.sweep import RunTask, execute_run
from sandbox.tasks import get
from sandbox.tasks.runner import jsonable, run_scenario

MACHINE = {"wall_s", "realtime_factor", "kernel"}  # the machine and the path taken
MODULE = get("three-marbles")


def _strip(m):
    return {k: v for k, v in jsonable(m).items() if k not in MACHINE}


def test_three_marble_members_are_their_runs_alone_bit_for_bit(tmp_path):
    """4 members, their own seeds, gains and plants; one that saturates (a strong gain): its
    metrics and log bytes are those of its run alone on run_loop's path."""
    base = override(MODULE.default_params(), {"task.duration_s": 1.5})
    n = 4
    ps = [override(base, {"sim.seed": s, "control.kp_per_c": -5.0 - 0.5 * s}) for s in range(n)]
    ps[2] = override(ps[2], {"control.kp_per_c": -60.0})
    qs = [override(p, {"marble.volume_m3": 5.0e-9 * (1 + 0.05 * s)}) for s, p in enumerate(ps)]
    ens = Ensemble(MODULE, ps, qs)
    assert ens.lean_refusal() == ""
    res = ens.run(log_paths=[tmp_path / f"e{i}.csv" for i in range(n)])
    assert [r.metrics["kernel"] for r in res] == ["lean"] * n
    assert res[2].metrics["saturated_fraction"] > res[0].metrics["saturated_fraction"]
    for i in range(n):
        alone = run_scenario(MODULE, ps[i], tmp_path / f"m{i}", plant=MODULE.make_world(qs[i]),
                             plots=False, screenshots_s=(), lean=False)
        assert _strip(res[i].metrics) == _strip(alone.metrics)
        log = (tmp_path / f"m{i}" / "log.csv").read_bytes()
        assert (tmp_path / f"e{i}.csv").read_bytes() == log
    logs = {(tmp_path / f"e{i}.csv").read_bytes() for i in range(n)}
    assert len(logs) == n  # the members differ: the comparison can fail
    # the array map's reasons (not the setups' REASONS) reach the log
    assert "angle_limit" in (tmp_path / "e2.csv").read_text()


def test_a_single_three_marble_run_takes_the_lean_loop_with_the_same_bytes(tmp_path):
    p = override(MODULE.default_params(), {"task.duration_s": 1.0, "sim.seed": 3})
    runs = lean_and_loop(tmp_path, MODULE, p)
    (lean, dl), (loop, dd) = runs[True], runs[False]
    assert lean.metrics["kernel"] == "lean" and loop.metrics["kernel"] != "lean"
    assert _strip(lean.metrics) == _strip(loop.metrics)
    for f in ("log.csv", "params.json"):
        assert (dl / f).read_bytes() == (dd / f).read_bytes()


def test_ensemble_tasks_write_each_runs_files(tmp_path, capsys):
    """``--ensemble``'s executor (robust's tasks: seeds and perturbed plants): each member's
    params.json and log.csv are the bytes of its run alone, metrics.json but for the machine's
    keys."""
    def tasks(root):
        return [RunTask("three-marbles", f"r{i}", i, seed=i, plant={"marble.volume_m3": v},
                        duration_s=1.0, out_dir=str(root / f"r{i}"))
                for i, v in enumerate((5.0e-9, 5.4e-9, 4.7e-9))]

    rows = execute_ensemble(tasks(tmp_path / "ens"))
    assert [r["kernel"] for r in rows] == ["lean"] * 3
    for t in tasks(tmp_path / "alone"):
        execute_run(t)
    for i in range(3):
        a, b = tmp_path / "ens" / f"r{i}", tmp_path / "alone" / f"r{i}"
        for f in ("log.csv", "params.json"):
            assert (a / f).read_bytes() == (b / f).read_bytes()
        ma, mb = (json.loads((d / "metrics.json").read_text()) for d in (a, b))
        assert _strip(ma) == _strip(mb)


def test_what_a_three_marble_ensemble_does_member_by_member_is_said():
    p = MODULE.default_params()
    assert batching_note(MODULE, p) == ""  # all batched: the allocator is one kernel
    # small coils (their field steps in Python): member by member, and why
    note = batching_note(MODULE, override(p, {"task.layout": "three-marbles-coil"}))
    assert note.startswith("three-marbles runs member by member (") and "Python" in note
    assert len(note.splitlines()) == 1
