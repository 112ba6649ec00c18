"""carry on the ensemble's lean loop (issue 25 item 3): its supervisor (the protocol's
sequencer) is each member's own, called member by member in the lean loop's tick; the
physics, controller, map and camera are batched. Each member is its run alone bit for bit:
log.csv bytes (the dispense's commands, ``supervised``, the step events in the events
column), metrics (its early stop, the protocol's record, carry_metrics) and params."""

from __future__ import annotations

import json

from sandbox.ensemble import Ensemble, batching_note, check_supported
from sandbox.params import override, params_document
from sandbox.tasks import get
from sandbox.tasks.runner import jsonable, run_scenario

MACHINE = {"wall_s", "realtime_factor", "kernel"}  # the machine and the path taken
MODULE = get("carry")
# a short carry: attached within a second, carried to -3 cm, held, dispensed (26 s)
SHORT = {"task.duration_s": 30.0, "task.liquid_x_m": 0.012, "task.dispense_s": 6.0,
         "task.period_s": 40.0, "task.settle_s": 1.0}


def test_carry_members_are_their_runs_alone(tmp_path):
    base = override(MODULE.default_params(), SHORT)
    sets = [
        {},
        {"sim.seed": 3, "liquid.beta": 1.1},
        {"sim.seed": 5, "marble.beta": 0.9, "control.kp_per_c": -6.0},
        # never attached, released on the gap, settling past the run's end: its whole duration
        {"capillary.attach": False, "sim.seed": 7, "task.settle_s": 10.0},
    ]
    ps = [override(base, s) for s in sets]
    ens = Ensemble(MODULE, ps, ps)
    assert ens.lean_refusal() == ""
    n = len(ps)
    res = ens.run(log_paths=[tmp_path / f"e{i}.csv" for i in range(n)])
    assert [r.metrics["kernel"] for r in res] == ["lean"] * n
    got = [jsonable(r.metrics) for r in res]
    # the dispense happened and its supervisor stopped the run; the last member ran on
    for g in got[:3]:
        kinds = {e["kind"] for e in g["events"]}
        assert {"attach", "detach", "captured", "step_started", "step_done"} <= kinds
        assert g["stopped_by"] == "reattached" and g["sim_s"] < 29.0
    assert got[3]["stopped_by"] == "" and got[3]["sim_s"] == 30.0
    for i in range(n):
        assert not res[i].error
        d = tmp_path / f"alone{i}"
        alone = run_scenario(MODULE, ps[i], d, plant=MODULE.make_world(ps[i]), plots=False,
                             screenshots_s=(), lean=False)
        mine = {k: v for k, v in got[i].items() if k not in MACHINE}
        want = {k: v for k, v in jsonable(alone.metrics).items() if k not in MACHINE}
        assert json.loads(json.dumps(mine)) == json.loads(json.dumps(want))
        log = (tmp_path / f"e{i}.csv").read_bytes()
        assert log == (d / "log.csv").read_bytes()
        assert b",180.0,0.0,0,dispense," in log  # the supervisor's command and reason
        doc = json.loads((d / "params.json").read_text())
        assert json.loads(json.dumps(params_document(ps[i], MODULE.NAME))) == doc


def test_carry_is_batched_and_says_what_is_member_by_member():
    check_supported("carry")  # no longer refused
    note = batching_note(MODULE, override(MODULE.default_params(), SHORT))
    assert note.startswith("carry: its supervisor") and "member by member" in note
    assert "physics, controller, map and camera are batched" in note


def test_a_member_whose_supervisor_fails_ends_alone():
    """A supervisor that raises ends its member with that error (its run alone raises it);
    the others go on, their results as in an ensemble without it."""
    ps = [override(MODULE.default_params(), {**SHORT, "sim.seed": s}) for s in (1, 2)]
    ens = Ensemble(MODULE, ps, ps)
    sup = ens.scenarios[1].supervisor

    def failing(tick):
        if tick.k == 40:
            raise RuntimeError("the sequencer failed")
        return sup(tick)

    ens.scenarios[1].supervisor = failing
    res = ens.run()
    assert res[1].error == "the sequencer failed" and ens.last.ticks_of(1) == 40
    alone = Ensemble(MODULE, ps[:1], ps[:1]).run()[0]
    mine = {k: v for k, v in jsonable(res[0].metrics).items() if k not in MACHINE}
    assert mine == {k: v for k, v in jsonable(alone.metrics).items() if k not in MACHINE}
