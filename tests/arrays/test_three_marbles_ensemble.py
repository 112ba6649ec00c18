"""``three-marbles`` in the ensemble path (issue 29 item 5, issue 25 item 3): ``--ensemble``
batches it on the lean loop (the allocator too: one kernel over the members, so no note), and
each member's log is the bytes of its run alone."""

from __future__ import annotations

import json

from sandbox.ensemble import batching_note
from sandbox.sweep.batched_executor import EnsembleExecutor
from sandbox.sweep.executors import InProcessExecutor
from sandbox.sweep.sweep import RunTask, execute_run
from sandbox.tasks import get


def _tasks(root):
    # two members with their own seeds and perturbed plants (a robust run's tasks)
    return [RunTask("three-marbles", f"r{i}", i, seed=i, plant={"marble.volume_m3": v},
                    duration_s=1.5, out_dir=str(root / f"r{i}"))
            for i, v in enumerate((5.0e-9, 5.4e-9))]


def test_each_members_log_is_its_run_alone(tmp_path, capsys):
    with EnsembleExecutor(InProcessExecutor(), 2) as ex:
        rows = list(ex.map_unordered(execute_run, _tasks(tmp_path / "ens")))
    err = capsys.readouterr().err
    assert "member by member" not in err and "allocator" not in err  # all batched
    assert all(r["status"] == "ok" for r in rows)
    for t in _tasks(tmp_path / "alone"):
        execute_run(t)
    for i in range(2):
        a = (tmp_path / "ens" / f"r{i}" / "log.csv").read_bytes()
        b = (tmp_path / "alone" / f"r{i}" / "log.csv").read_bytes()
        assert a == b and len(a) > 1000
        ma = json.loads((tmp_path / "ens" / f"r{i}" / "metrics.json").read_text())
        mb = json.loads((tmp_path / "alone" / f"r{i}" / "metrics.json").read_text())
        assert ma["marbles"] == mb["marbles"]
    # the members differ (their seeds and plants): the comparison can fail
    assert ((tmp_path / "ens" / "r0" / "log.csv").read_bytes()
            != (tmp_path / "ens" / "r1" / "log.csv").read_bytes())


def test_nothing_goes_member_by_member():
    mod = get("three-marbles")
    assert batching_note(mod, mod.default_params()) == ""
