"""Issue 25 item 3: two- and three-marble ensembles with every stacking controller kind and
observer (PID, LQI, sliding mode on a raw or Kalman observer; PI + FF behind a Kalman filter;
two-marble MPC, its plans one tick kernel) batched on the lean loop, each member its run alone
bit for bit."""

from __future__ import annotations

import pytest
from lean_pair import lean_and_loop

from sandbox import jit
from sandbox.control.controller import PIFeedForward
from sandbox.control.mpc import StackedMPC
from sandbox.control.observer import Observed, RawObserver, _KalmanGroups
from sandbox.control.statefb import StateFeedback
from sandbox.ensemble import Ensemble, batching_note
from sandbox.params import override
from sandbox.tasks import get
from sandbox.tasks.runner import jsonable, run_scenario

MACHINE = {"wall_s", "realtime_factor", "kernel"}  # the machine and the path taken
OBSERVER = {"none": RawObserver, "kalman": _KalmanGroups, "kalman-groups": _KalmanGroups}
PARTS = {"kalman": 1, "kalman-groups": 2}  # the stacked Kalman filters' parameter sets
# members' kinds, mixed in one ensemble (StateFeedback.stack takes a law per entry): two-marble
# members 4 (8 entries), three-marble members 3 (9 entries), numba's ticks when installed; PI +
# FF behind a Kalman filter on two marbles (three: the same Observed.stack, its alone runs'
# allocator is the costly part of this file); "kalman-groups": the members' nominal marbles in
# two sets, so two stacked filters (_KalmanGroups' parts), their entries gathered in member
# order
# two-marble MPC: 8 members on two filters' sets (numba's compiled ticks when installed),
# their horizons and cost scales apart, one pair with a cost that keeps its plan on the
# cosines' box (the active set, not the unconstrained plan); 3 on raw observers (the Python
# source on lists)
CASES = [
    ("two-marbles", 0.5, "none", ("pid", "lqi", "smc", "pid")),
    ("two-marbles", 0.5, "kalman-groups", ("lqi", "smc", "pid", "lqi")),
    ("two-marbles", 0.5, "kalman", ("pi_ff",) * 4),
    ("two-marbles", 0.5, "kalman-groups", ("mpc",) * jit.THRESHOLD),
    ("two-marbles", 0.5, "none", ("mpc",) * 3),
    ("three-marbles", 0.3, "none", ("pid", "lqi", "smc")),
    ("three-marbles", 0.3, "kalman", ("smc", "pid", "lqi")),
]


def _MPC(s: int) -> dict:
    """Member ``s``'s MPC settings: horizons 10, 15, 25, two position scales, and members 2
    and 5 with a stiff position cost (their plans sit on the box)."""
    stiff = s in (2, 5)
    return {"control.mpc_horizon_steps": (10, 15, 25)[s % 3],
            "control.mpc_x_scale_m": 1e-4 if stiff else 5e-4 * (1 + 0.2 * (s % 2)),
            "control.mpc_f_scale_n": 1e-6 if stiff else 3e-7}


def _strip(m):
    return {k: v for k, v in jsonable(m).items() if k not in MACHINE}


@pytest.mark.parametrize("name, duration_s, observer, kinds", CASES)
def test_multi_marble_kinds_are_batched_and_each_member_is_its_run_alone(
        name, duration_s, observer, kinds, tmp_path):
    """The members' controllers (each member its own kind, seed, gains and plant) are stacked
    into one, the lean loop takes them (not member by member), and every member's metrics and
    log bytes are those of its run alone on run_loop's path."""
    module = get(name)
    members = len(kinds)
    base = override(module.default_params(), {"task.duration_s": duration_s,
                                              "observer.kind": observer.split("-")[0]})
    vol = base.marble.volume_m3
    ps = [override(base, {"sim.seed": s, "control.kind": kind,
                          "control.kp_per_c": -5.0 - 0.7 * s,
                          "control.smc_gain_n": 2e-7 * (1 + 0.2 * s),
                          "control.lqi_x_max_m": 1e-3 * (1 + 0.1 * s),
                          "marble.volume_m3": vol * (1 + 0.05 * (s % 2) * (observer != "kalman")),
                          **(_MPC(s) if kind == "mpc" else {})})
          for s, kind in enumerate(kinds)]
    for p in ps:
        assert batching_note(module, p) == ""
    qs = [override(p, {"marble.beta": 0.9 + 0.05 * s}) for s, p in enumerate(ps)]
    ens = Ensemble(module, ps, qs)
    assert ens.lean_refusal() == ""
    res = ens.run(log_paths=[tmp_path / f"e{i}.csv" for i in range(members)])
    assert [r.metrics["kernel"] for r in res] == ["lean"] * members
    ls = ens.last  # the lean loop that ran (Ensemble.lockstep would draw the noise again)
    assert ls is not None
    nm = ls.nm
    assert nm == {"two-marbles": 2, "three-marbles": 3}[name]
    ctl = ls.pi  # the members' controllers stacked into one, nm entries a member
    if kinds[0] == "pi_ff":
        assert type(ctl) is Observed and type(ctl.inner) is PIFeedForward
        assert ctl.inner.kp.size == members * nm
    elif kinds[0] == "mpc":
        assert type(ctl) is StackedMPC and ctl._plans.M == members and ctl._plans.nm == nm
        assert ctl._plans.numba == (jit.path(members) == "numba")
    else:
        assert isinstance(ctl, StateFeedback)
        assert ctl._stacked is not None and ctl._stacked[0].size == members * nm
    assert type(ctl.observer) is OBSERVER[observer]
    if observer in PARTS:
        assert len(ctl.observer.parts) == PARTS[observer]
    logs = set()
    for i in range(members):
        alone = run_scenario(module, ps[i], tmp_path / f"m{i}", plant=module.make_world(qs[i]),
                             plots=False, screenshots_s=(), lean=False)
        assert alone.metrics["kernel"] != "lean"
        assert _strip(res[i].metrics) == _strip(alone.metrics)
        log = (tmp_path / f"m{i}" / "log.csv").read_bytes()
        assert (tmp_path / f"e{i}.csv").read_bytes() == log
        logs.add(log)
    assert len(logs) == members  # the members differ: the comparison can fail


@pytest.mark.parametrize("kind", ["pid", "mpc"])
def test_a_single_two_marble_run_takes_the_lean_loop_with_the_same_bytes(kind, tmp_path):
    """The single run is the ensemble of one (sandbox.tasks.lean): a state-feedback kind on a
    Kalman filter and MPC (its plan the tick kernel of one member) take it too, with the
    bytes of run_loop's path."""
    module = get("two-marbles")
    p = override(module.default_params(), {"task.duration_s": 1.0, "sim.seed": 2,
                                           "control.kind": kind, "observer.kind": "kalman"})
    assert batching_note(module, p) == ""
    runs = lean_and_loop(tmp_path, module, p)
    (lean, dl), (loop, dd) = runs[True], runs[False]
    assert lean.metrics["kernel"] == "lean" and loop.metrics["kernel"] != "lean"
    assert _strip(lean.metrics) == _strip(loop.metrics)
    for f in ("log.csv", "params.json"):
        assert (dl / f).read_bytes() == (dd / f).read_bytes()
