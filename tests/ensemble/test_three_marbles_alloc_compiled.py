"""Issue 25: a three-marble ensemble large enough for the allocator's compiled kernel (numba,
from ``sandbox.jit.THRESHOLD`` members on): each member's log and metrics are its run alone's
(the Python source of the same kernel, one member), byte for byte."""

from __future__ import annotations

import pytest

from sandbox import jit
from sandbox.arrays import allocation
from sandbox.ensemble import Ensemble
from sandbox.params import override
from sandbox.tasks import get
from sandbox.tasks.runner import jsonable, run_scenario

pytestmark = pytest.mark.skipif(jit._load() is None, reason=jit.status() or "numba missing")

MACHINE = {"wall_s", "realtime_factor", "kernel"}
MODULE = get("three-marbles")


def _strip(m):
    return {k: v for k, v in jsonable(m).items() if k not in MACHINE}


# both on one worker: the first compiles the allocator kernel (about 17 s of CPU, cold), the
# second loads it from numba's cache
@pytest.mark.xdist_group("allocator_kernel")
def test_compiled_allocator_members_are_their_runs_alone(tmp_path, monkeypatch):
    n = jit.THRESHOLD
    calls = []
    compiled = allocation._TICK.compiled
    monkeypatch.setattr(allocation._TICK, "compiled", lambda: calls.append(1) or compiled())
    base = override(MODULE.default_params(), {"task.duration_s": 1.0})
    ps = [override(base, {"sim.seed": s, "control.kp_per_c": -5.0 - 0.5 * s}) for s in range(n)]
    ps[5] = override(ps[5], {"control.kp_per_c": -60.0})  # saturates
    qs = [override(p, {"marble.volume_m3": 5.0e-9 * (1 + 0.04 * s)}) for s, p in enumerate(ps)]
    res = Ensemble(MODULE, ps, qs).run(log_paths=[tmp_path / f"e{i}.csv" for i in range(n)])
    assert len(calls) == 31  # every tick of the ensemble (1 s at 30 fps, ticks 0..30) compiled
    assert res[5].metrics["saturated_fraction"] > res[0].metrics["saturated_fraction"]
    for i in (0, 3, 5, n - 1):
        alone = run_scenario(MODULE, ps[i], tmp_path / f"m{i}", plant=MODULE.make_world(qs[i]),
                             plots=False, screenshots_s=(), lean=False)
        assert _strip(res[i].metrics) == _strip(alone.metrics)
        log = (tmp_path / f"m{i}" / "log.csv").read_bytes()
        assert (tmp_path / f"e{i}.csv").read_bytes() == log
