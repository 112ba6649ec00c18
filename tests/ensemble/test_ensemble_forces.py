"""Issue 26 item 2: an ensemble calls a vectorised added force once a step for all members,
and each member's run is its run alone, byte for byte (log.csv) and bit for bit (metrics)."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest
from failing_forces import fails_for_seed  # tests/ is on sys.path (tests/conftest.py)

from sandbox.ensemble import Ensemble, batching_note
from sandbox.errors import ConfigError
from sandbox.params import override
from sandbox.tasks import get
from sandbox.tasks.runner import jsonable, run_scenario
from sandbox.world.forces import ForceContext, registered

sys.path.insert(0, str(Path(__file__).parents[1] / "world" / "toyforce_pkg"))
from toyforce import SpringToOrigin  # noqa: E402  (a package outside sandbox)

MACHINE = {"wall_s", "realtime_factor", "kernel"}
SPRING = {"forces.spring.impl": "toyforce:SpringToOrigin", "forces.spring.k_n_per_m": 4e-6}


def _members(n: int, duration: float = 1.0, **kv) -> list:
    base = override(get("setup1").default_params(), {"task.duration_s": duration, **kv})
    return [override(base, {"sim.seed": s, "control.kp_per_c": -2.0 - 0.1 * s}) for s in range(n)]


def _alone(p, tmp_path, i, lean=False, plant=None):
    module = get("setup1")
    res = run_scenario(module, p, tmp_path / f"m{i}", plant=module.make_world(plant or p),
                       plots=False, screenshots_s=(), lean=lean)  # False: run_loop's, the reference
    return {k: v for k, v in jsonable(res.metrics).items() if k not in MACHINE}


def test_members_with_a_configured_force_are_batched_and_each_its_run_alone(tmp_path):
    ps = _members(6, **SPRING)
    qs = [override(p, {"marble.volume_m3": 1.2e-8 * (1 + 0.05 * s)}) for s, p in enumerate(ps)]
    ens = Ensemble(get("setup1"), ps, qs, logs=True)
    assert ens.lean_refusal() == ""  # batched: the force does not send it member by member
    res = ens.run()
    free_qs = [override(p, {"marble.volume_m3": 1.2e-8 * (1 + 0.05 * s)})
               for s, p in enumerate(_members(6))]
    free = Ensemble(get("setup1"), _members(6), free_qs).run()
    for i in (0, 5):  # a sample of members, each run alone on its plant
        got = {k: v for k, v in jsonable(res[i].metrics).items() if k not in MACHINE}
        assert got == _alone(ps[i], tmp_path, i, plant=qs[i])
        ens.member_log(i, tmp_path / f"e{i}.csv")
        alone = (tmp_path / f"m{i}" / "log.csv").read_bytes()
        assert (tmp_path / f"e{i}.csv").read_bytes() == alone
        assert res[i].metrics["mae_mm"] != free[i].metrics["mae_mm"]  # the spring acted
    assert ens.worlds[0].forces()["spring"][0, 0] != 0.0  # World.forces() reports it


@dataclasses.dataclass(frozen=True)
class Counting(SpringToOrigin):
    """The toy spring, counting its calls and their members."""

    name: str = "counting"
    calls: list = dataclasses.field(default_factory=list, compare=False)

    def forces_n(self, ctx: ForceContext) -> np.ndarray:
        self.calls.append(ctx.members)
        return super().forces_n(ctx)

    compiled = None  # type: ignore[assignment]


def test_a_registered_force_is_called_once_a_step_for_every_member():
    f = Counting()
    with registered(f):
        ps = _members(5, 0.5)
        ens = Ensemble(get("setup1"), ps)
    steps = ens.worlds[0].dt_s
    ens.run()
    n_steps = round(0.5 / steps)
    # a fresh world's first step is its own (members = 1), then one call per step for all
    assert f.calls.count(1) == 5 and f.calls.count(5) == n_steps - 1
    assert len(f.calls) == 5 + n_steps - 1


def test_a_single_run_with_a_force_takes_the_lean_loop_with_the_same_bytes(tmp_path):
    p = _members(1, 1.0, **SPRING)[0]
    lean = _alone(p, tmp_path, 0, lean=True)
    assert lean == _alone(p, tmp_path, 1)
    assert (tmp_path / "m0" / "log.csv").read_bytes() == (tmp_path / "m1" / "log.csv").read_bytes()


@dataclasses.dataclass(frozen=True)
class PerMember(SpringToOrigin):
    name: str = "per_member_spring"
    per_member: bool = True

    def forces_n(self, ctx: ForceContext) -> np.ndarray:
        assert ctx.members == 1
        return -ctx.params.marble.chi * 0.0 + super().forces_n(ctx)


def test_a_per_member_force_runs_member_by_member_and_says_so(tmp_path):
    kv = {"forces.pm.impl": f"{__name__}:PerMember"}
    ps = _members(3, 0.5, **kv)
    ens = Ensemble(get("setup1"), ps)
    assert "the force 'pm' is per member" in ens.lean_refusal()
    note = batching_note(get("setup1"), ps[0])
    assert "\n" not in note and "'pm' is per member (per_member = True)" in note
    res = ens.run()
    got = {k: v for k, v in jsonable(res[2].metrics).items() if k not in MACHINE}
    assert got == _alone(ps[2], tmp_path, 2)


def test_a_force_failing_for_one_member_ends_that_member_only(tmp_path):
    ps = _members(4, 0.5, **fails_for_seed(2))
    res = Ensemble(get("setup1"), ps).run()
    assert res[2].error == "force 'fails' returned a non-finite value at t = 0.2 s (marble id 0)"
    with pytest.raises(Exception, match="non-finite value at t = 0.2 s") as e:
        _alone(ps[2], tmp_path, 2)
    assert str(e.value) == res[2].error  # its run alone ends with the same line
    got = {k: v for k, v in jsonable(res[3].metrics).items() if k not in MACHINE}
    assert got == _alone(ps[3], tmp_path, 3)


@dataclasses.dataclass(frozen=True)
class ReadsParams(SpringToOrigin):
    name: str = "reads_params"

    def forces_n(self, ctx: ForceContext) -> np.ndarray:
        return super().forces_n(ctx) * ctx.params.marble.chi / ctx.params.marble.chi

    compiled = None  # type: ignore[assignment]


def test_a_vectorised_force_reading_one_members_entry_is_one_line():
    ps = _members(2, 0.3, **{"forces.rp.impl": f"{__name__}:ReadsParams"})
    with pytest.raises(ConfigError, match=r"force 'rp': ctx\.params is one member's entry") as e:
        Ensemble(get("setup1"), ps).run()
    assert "\n" not in str(e.value) and "per_member = True" in str(e.value)


@pytest.mark.parametrize("name", ["setup2", "setup1"])
def test_the_per_tick_path_batches_the_forces_too_with_each_members_bytes(name, tmp_path):
    module = get(name)
    base = override(module.default_params(), {"task.duration_s": 1.0, **SPRING})
    ps = [override(base, {"sim.seed": s, "control.kp_per_c": -2.0 - 0.1 * s}) for s in range(3)]
    f = Counting()
    with registered(f):
        ens = Ensemble(module, ps, lean=False)  # the per-tick path (as a map that does not stack)
    paths = [tmp_path / f"e{i}.csv" for i in range(3)]
    res = ens.run(log_paths=paths)
    assert f.calls.count(3) > 0.9 * round(1.0 / ens.worlds[0].dt_s)  # one call for all members
    for i in (0, 2):
        with registered(f):
            plant = module.make_world(ps[i])
        r = run_scenario(module, ps[i], tmp_path / f"m{i}", plant=plant, plots=False,
                         screenshots_s=(), lean=False)
        got = {k: v for k, v in jsonable(res[i].metrics).items() if k not in MACHINE}
        assert got == {k: v for k, v in jsonable(r.metrics).items() if k not in MACHINE}
        assert paths[i].read_bytes() == (tmp_path / f"m{i}" / "log.csv").read_bytes()


@pytest.mark.parametrize("lean", [True, False])
def test_a_capture_with_a_force_is_reported_as_alone(lean, tmp_path):
    module = get("setup1")
    ps = _members(3, 1.0, **SPRING)
    ps[1] = override(ps[1], {"task.x0_m": -0.07})  # captured in its second tick, goes on
    ens = Ensemble(module, ps, lean=lean)
    assert (ens.lean_refusal() == "") == lean
    paths = [tmp_path / f"e{i}.csv" for i in range(3)]
    res = ens.run(log_paths=paths)
    assert res[1].metrics["captured"] and not res[0].metrics["captured"]
    for i in (0, 1):
        assert {k: v for k, v in jsonable(res[i].metrics).items() if k not in MACHINE} == _alone(
            ps[i], tmp_path, i)
        assert paths[i].read_bytes() == (tmp_path / f"m{i}" / "log.csv").read_bytes()
