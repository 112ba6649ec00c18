"""Issue 25 item 3: ``two-marbles`` ensembles on the lean loop, each member its run alone."""

from __future__ import annotations

import csv

import pytest
from touching_marbles import touching

from sandbox.ensemble import Ensemble, batching_note
from sandbox.params import override
from sandbox.tasks import get
from sandbox.tasks.runner import jsonable, run_scenario

MACHINE = {"wall_s", "realtime_factor", "kernel"}  # the machine and the path taken
MODULE = get("two-marbles")


def _alone(module, p, q, tmp_path, i):
    """Member ``i`` run alone on run_loop's path: its metrics and log bytes."""
    res = run_scenario(module, p, tmp_path / f"m{i}", plant=module.make_world(q), plots=False,
                       screenshots_s=(), lean=False)
    got = {k: v for k, v in jsonable(res.metrics).items() if k not in MACHINE}
    return got, (tmp_path / f"m{i}" / "log.csv").read_bytes()


def _check(module, ps, qs, res, tmp_path, members):
    for i in members:
        assert not res[i].error
        metrics, log = _alone(module, ps[i], qs[i], tmp_path, i)
        assert {k: v for k, v in jsonable(res[i].metrics).items() if k not in MACHINE} == metrics
        assert (tmp_path / f"e{i}.csv").read_bytes() == log


def test_two_marble_members_are_their_runs_alone_bit_for_bit(tmp_path):
    """12 members (numba's ticks when installed): their own gains, plants and seeds; some
    saturating (a weak bias field), one captured at a magnet moved in."""
    base = override(MODULE.default_params(), {"task.duration_s": 5.0})
    n = 12
    ps = [override(base, {"sim.seed": s, "control.kp_per_c": -5.0 - 0.3 * s}) for s in range(n)]
    for s in (3, 4):  # the map asks for more than |cos| <= 1 gives
        ps[s] = override(ps[s], {"coil.fixed_current_a": 0.2, "control.kp_per_c": -30.0})
    ps[7] = override(ps[7], {"magnets.distance_m": 0.093, "control.kp_per_c": -30.0})
    qs = [override(p, {"marble.volume_m3": 1.2e-8 * (1 + 0.04 * s), "marble.beta": 0.9 + 0.02 * s})
          for s, p in enumerate(ps)]
    ens = Ensemble(MODULE, ps, qs)
    assert ens.lean_refusal() == ""
    res = ens.run(log_paths=[tmp_path / f"e{i}.csv" for i in range(n)])
    assert [r.metrics["kernel"] for r in res] == ["lean"] * n
    assert res[3].metrics["saturated_fraction"] > 0 and res[7].metrics["captured"]
    assert res[0].metrics["saturated_fraction"] == 0 and not res[0].metrics["captured"]
    _check(MODULE, ps, qs, res, tmp_path, (0, 3, 7, n - 1))
    assert len({r.metrics["mae_mm"] for r in res}) == n


def _touching(x2_m):
    return touching(x2_m)


@pytest.mark.parametrize("attach", [True, False])
def test_marbles_that_touch_are_their_runs_alone(attach, tmp_path):
    """A contact makes a bond (capillary.attach) in the run alone: the lean loop stops that
    member after the step for Python's Bonds.after_step and goes on; without attach the
    contact changes nothing. Either way each member is its run alone."""
    module = _touching(0.0335)
    base = override(MODULE.default_params(), {"task.duration_s": 2.0,
                                              "capillary.attach": attach})
    ps = [override(base, {"sim.seed": s}) for s in range(3)]
    ens = Ensemble(module, ps, ps)
    res = ens.run(log_paths=[tmp_path / f"e{i}.csv" for i in range(3)])
    assert {r.metrics["kernel"] for r in res} == {"lean"}  # a bond's member stays on
    if attach:
        assert any(e["kind"] == "attach" for e in res[0].metrics["events"])
    _check(module, ps, ps, res, tmp_path, (0, 2))


def test_robust_two_marbles_with_ensembles_gives_the_same_results_csv(tmp_path, capsys):
    from sandbox.cli import main

    common = ["robust", "two-marbles", "--runs", "4", "--duration", "1", "--workers", "1",
              "--uncertain", "marble.beta=10%", "--quiet", "--no-plot"]
    assert main([*common, "--out", str(tmp_path / "a")]) == 0
    capsys.readouterr()
    assert main([*common, "--out", str(tmp_path / "b"), "--ensemble", "4"]) == 0
    assert "member by member" not in capsys.readouterr().err
    a, b = (list(csv.DictReader((tmp_path / x / "results.csv").read_text().splitlines()))
            for x in ("a", "b"))
    assert len(a) == len(b) == 4 and list(a[0]) == list(b[0])
    bb = {r["run_id"]: r for r in b}
    for r in a:
        assert {c for c in r if r[c] != bb[r["run_id"]][c]} <= MACHINE
    assert len({r["mae_mm"] for r in a}) == 4
    assert {r["kernel"] for r in b} == {"lean"}  # batched, not member by member


def test_what_a_two_marble_ensemble_does_member_by_member_is_said():
    p = MODULE.default_params()
    assert batching_note(MODULE, p) == ""
    note = batching_note(MODULE, override(p, {"control.map": "axis"}))
    assert note.startswith("two-marbles runs member by member (") and "map" in note
    assert len(note.splitlines()) == 1
