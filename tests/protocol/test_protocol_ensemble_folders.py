"""``sandbox protocol run FILE --runs N --ensemble K``: each batched member's folder holds the
files of its run alone (``sandbox protocol run FILE --seed S --no-plots``), byte for byte, but
for the machine's fields of ``metrics.json``, whose ``kernel`` names the path the member took
(issue 25 item 3). Bad input: one line, exit 2, no traceback. A run that raises is not bad
input: the other runs go on, the summary counts it apart (success.json's ``raised``, its row
in runs.csv), its folder is its run alone's, and the command exits 1 after one line."""

from __future__ import annotations

import json

import pytest
from short_protocol import SHORT  # tests/ is on sys.path (tests/conftest.py)

from sandbox.cli import main

MACHINE = {"wall_s", "realtime_factor", "kernel"}  # the machine's and the path taken


def _files(d):
    return sorted(p.name for p in d.iterdir() if p.name != ".lock")


def test_a_batched_members_folder_is_its_run_alone(tmp_path):
    f = tmp_path / "short.toml"
    f.write_text(SHORT)
    # no --uncertain: run i is the protocol at seed 3 + i, exactly what a run alone runs
    assert main(["protocol", "run", str(f), "--runs", "2", "--ensemble", "2", "--seed", "3",
                 "--quiet", "--out", str(tmp_path / "batched")]) == 0
    for i in range(2):
        alone = tmp_path / f"alone-{i}"
        assert main(["protocol", "run", str(f), "--seed", str(3 + i), "--no-plots", "--quiet",
                     "--out", str(alone)]) == 0
        member = tmp_path / "batched" / f"run-{i:04d}"
        assert _files(member) == _files(alone) == [
            "log.csv", "metrics.json", "params.json", "plan.json", "protocol.toml"]
        for name in ("log.csv", "params.json", "plan.json", "protocol.toml"):
            assert (member / name).read_bytes() == (alone / name).read_bytes(), name
        mb, ma = (json.loads((d / "metrics.json").read_text()) for d in (member, alone))
        assert {k: v for k, v in mb.items() if k not in MACHINE} == {
            k: v for k, v in ma.items() if k not in MACHINE}
        # the path each took: the ensemble's lean loop; alone, the per-tick loop
        assert mb["kernel"] == "lean" and ma["kernel"] in ("c", "python")
        assert [e["kind"] for e in mb["events"]][:2] == ["step_started", "step_done"]
    executed = json.loads((tmp_path / "batched" / "success.json").read_text())["executed"]
    assert executed == ("on the ensemble, 2 members at a time, each member's sequencer called "
                        "in the tick: 2 on the lean loop")
    # the folder's own params.json: the runs' nominal tree (seed 3), not the empty claim
    top = json.loads((tmp_path / "batched" / "params.json").read_text())
    assert top["scenario"] == "protocol" and top["seed"] == 3


def _one_line(capsys):
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


@pytest.mark.parametrize("extra, doc, said", [
    (["--ensemble", "0"], SHORT, "--ensemble: 0 is outside [1, 100000]"),
    (["--ensemble", "2", "--live"], SHORT, "--live"),
    (["--ensemble", "2", "--workers", "2"], SHORT, "--workers 2 with --ensemble 2"),
    (["--ensemble", "2"], SHORT.replace("to_m = 0.004", 'to_m = "abc"'), "to_m = 'abc'"),
    (["--ensemble", "2", "--uncertain", "beta=a:b"], SHORT, "mean:std must be numbers"),
    (["--ensemble", "2", "--uncertain", "beta=uniform(-2,-1)"], SHORT,
     "support [-2, -1] lies wholly outside the allowed range (0, 10000] of marble.beta"),
])
def test_refused_before_the_folder(tmp_path, capsys, extra, doc, said):
    f = tmp_path / "p.toml"
    f.write_text(doc)
    out = tmp_path / "out"
    assert main(["protocol", "run", str(f), "--runs", "2", *extra, "--quiet",
                 "--out", str(out)]) == 2
    assert said in _one_line(capsys)
    assert not out.exists()


def test_a_plant_that_cannot_be_built_is_one_line(tmp_path, capsys):
    """A beta inside its range but so small that the drag underflows: a world that fails to
    build; one line naming the run, exit 1 (a range wholly outside is refused before the
    folder, exit 2); no rates of runs that ran (none did)."""
    f = tmp_path / "p.toml"
    f.write_text(SHORT)
    out = tmp_path / "out"
    assert main(["protocol", "run", str(f), "--runs", "2", "--ensemble", "2", "--quiet",
                 "--uncertain", "beta=uniform(1e-322,2e-322)", "--out", str(out)]) == 1
    err = _one_line(capsys)
    assert "2 of 2 runs failed (the first: run 0 (seed 0, marble.beta=1.63e-322) failed: " \
        "marble.beta = 1.63e-322 is" in err, err
    s = json.loads((out / "success.json").read_text())
    assert s["runs"] == 2 and len(s["raised"]) == 2 and s["success_rate"] is None
    rows = (out / "runs.csv").read_text().splitlines()
    assert rows[0] == "run,seed,marble.beta,status,error" and len(rows) == 3
    assert rows[2].startswith('1,1,1.24e-322,error,"run 1 (seed 1, marble.beta=1.24e-322) failed')


def test_a_member_that_fails_in_the_ensemble_keeps_the_others(tmp_path, capsys, monkeypatch):
    """Member 1 of a group ends with an error: member 0's folder is complete and its run is
    the summary's (the rates of the runs that ran); the line names run 1; exit 1."""
    import sandbox.ensemble as ensemble

    run = ensemble.Ensemble.run

    def failing(self, *a, **kw):
        res = run(self, *a, **kw)
        res[1] = ensemble.MemberResult(error="ValueError: boom")
        return res

    monkeypatch.setattr(ensemble.Ensemble, "run", failing)
    f = tmp_path / "p.toml"
    f.write_text(SHORT)
    out = tmp_path / "out"
    assert main(["protocol", "run", str(f), "--runs", "2", "--ensemble", "2", "--quiet",
                 "--out", str(out)]) == 1
    err = _one_line(capsys)
    assert "1 of 2 runs failed (the first: run 1 (seed 1) failed: ValueError: boom)" in err
    m = json.loads((out / "run-0000" / "metrics.json").read_text())
    assert m["status"] == "completed"
    assert sorted(p.name for p in (out / "run-0000").iterdir()) == [
        "log.csv", "metrics.json", "params.json", "plan.json", "protocol.toml"]
    s = json.loads((out / "success.json").read_text())
    assert s["raised"] == ["run 1 (seed 1) failed: ValueError: boom"]
    assert s["success_rate"] == 1.0 and s["executed"].endswith("2 on the lean loop")
    assert "1 of the 2 runs raised" in (out / "success.md").read_text()


def _same_as_alone(member, alone):
    for name in ("log.csv", "params.json", "plan.json", "protocol.toml"):
        assert (member / name).read_bytes() == (alone / name).read_bytes(), name
    mb, ma = (json.loads((d / "metrics.json").read_text()) for d in (member, alone))
    drop = MACHINE | {"kernel"}
    assert json.dumps({k: v for k, v in mb.items() if k not in drop}) == json.dumps(
        {k: v for k, v in ma.items() if k not in drop})
    return mb


def test_a_member_whose_sequencer_raises_leaves_its_run_alone_s_folder(tmp_path, capsys,
                                                                      monkeypatch):
    """The sequencer raising on its first working call from tick 20 on (not a quiet one:
    the lean loop skips those; batched, in the lean loop's tick): the member's log up to that
    tick, the failed run's metrics with its steps record, as its run alone's."""
    from sandbox.protocol.runtime import Sequencer

    call = Sequencer.__call__

    def failing(self, tick):
        if tick.k >= 20 and not (tick.t_s < self.quiet_until_s and not tick.events):
            raise RuntimeError("the sequencer failed")
        return call(self, tick)

    monkeypatch.setattr(Sequencer, "__call__", failing)
    f = tmp_path / "p.toml"
    f.write_text(SHORT)
    out = tmp_path / "out"
    assert main(["protocol", "run", str(f), "--runs", "2", "--ensemble", "2", "--seed", "3",
                 "--quiet", "--out", str(out)]) == 1
    assert "run 0 (seed 3) failed: RuntimeError: the sequencer failed" in _one_line(capsys)
    alone = tmp_path / "alone"
    assert main(["protocol", "run", str(f), "--seed", "3", "--no-plots", "--quiet", "--out",
                 str(alone)]) == 1  # a failed run: one line (test_protocol_run_failures.py)
    m = _same_as_alone(out / "run-0000", alone)
    assert m["status"] == "failed" and m["ticks"] >= 20 and m["protocol"]["status"] == "failed"


def test_ctrl_c_mid_group_leaves_each_member_s_run_alone_folder(tmp_path, monkeypatch):
    """Ctrl-C at tick 12 (batched: the lean loop's tick; alone, run_loop's: the sequencer's
    call of that tick): each member's log to tick 11 and metrics ``interrupted`` with the
    protocol's record, as its run alone's; exit 130."""
    import sandbox.ensemble as ensemble
    from sandbox.protocol.runtime import Sequencer

    tick = ensemble._Lockstep._tick

    def stop_tick(self, k):
        if k == 12:
            raise KeyboardInterrupt
        return tick(self, k)

    monkeypatch.setattr(ensemble._Lockstep, "_tick", stop_tick)
    f = tmp_path / "p.toml"
    f.write_text(SHORT)
    out = tmp_path / "out"
    assert main(["protocol", "run", str(f), "--runs", "2", "--ensemble", "2", "--seed", "3",
                 "--quiet", "--out", str(out)]) == 130
    call = Sequencer.__call__

    def stop_call(self, t):
        if t.k == 12:
            raise KeyboardInterrupt
        return call(self, t)

    monkeypatch.setattr(Sequencer, "__call__", stop_call)
    for i in range(2):
        alone = tmp_path / f"alone-{i}"
        assert main(["protocol", "run", str(f), "--seed", str(3 + i), "--no-plots", "--quiet",
                     "--out", str(alone)]) == 130
        m = _same_as_alone(out / f"run-{i:04d}", alone)
        assert m["status"] == "interrupted" and m["protocol"]["status"] == "interrupted"
        assert len((alone / "log.csv").read_text().splitlines()) == 1 + 12
