"""Bonds on the ensemble's lean loop (issue 25 item 3): members whose marbles touch, bond and
break stay on the lean loop (a member stops after such a step for Python's Bonds.after_step,
then its tick goes on in C), each member its run alone bit for bit, events at their steps."""

from __future__ import annotations

import json

from touching_marbles import touching

from sandbox.ensemble import Ensemble
from sandbox.params import override
from sandbox.tasks import get
from sandbox.tasks.runner import jsonable, run_scenario

MACHINE = {"wall_s", "realtime_factor", "kernel"}  # the machine and the path taken
MODULE = get("two-marbles")


def test_members_that_bond_and_break_are_their_runs_alone(tmp_path):
    module = touching(0.0335)
    base = override(MODULE.default_params(), {"task.duration_s": 1.5})
    sets = [
        {"capillary.pull_off_model": "fixed", "capillary.pull_off_n": 1e-6},  # bond, break, ...
        {"capillary.pull_off_model": "fixed", "capillary.pull_off_n": 3e-6, "sim.seed": 4},
        {},  # the default pull-off: a bond that holds
        {"capillary.attach": False, "sim.seed": 2},  # a contact, no bond
        {"capillary.pull_off_model": "fixed", "capillary.pull_off_n": 2e-6,
         "control.kp_per_c": -7.0},
    ]
    ps = [override(base, s) for s in sets]
    ens = Ensemble(module, ps, ps)
    assert ens.lean_refusal() == ""
    n = len(ps)
    res = ens.run(log_paths=[tmp_path / f"e{i}.csv" for i in range(n)])
    assert [r.metrics["kernel"] for r in res] == ["lean"] * n
    kinds = [[e["kind"] for e in jsonable(r.metrics)["events"]] for r in res]
    assert kinds[0].count("detach") >= 2 and kinds[0].count("attach") >= 3
    assert "detach" in kinds[1] and kinds[2] == ["attach"] and kinds[3] == []
    for i in range(n):
        assert not res[i].error
        d = tmp_path / f"alone{i}"
        alone = run_scenario(module, ps[i], d, plant=module.make_world(ps[i]), plots=False,
                             screenshots_s=(), lean=False)
        assert alone.metrics["kernel"] == "c"  # its bonds are the kernel's too
        got = {k: v for k, v in jsonable(res[i].metrics).items() if k not in MACHINE}
        want = json.loads(json.dumps(
            {k: v for k, v in jsonable(alone.metrics).items() if k not in MACHINE}))
        assert json.loads(json.dumps(got)) == want  # the events' times and forces too
        assert (tmp_path / f"e{i}.csv").read_bytes() == (d / "log.csv").read_bytes()
    # the worlds' own event logs are left as the runs alone leave theirs
    w0 = ens.worlds[0]
    assert [e.kind for e in w0.events] == kinds[0]
    assert len(w0.events) == w0.event_log.popped
