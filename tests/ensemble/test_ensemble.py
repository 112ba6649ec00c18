"""Ensembles (issue 15): each member's metrics are those of the same run alone, bit for bit."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from sandbox.control.controller import PIFeedForward
from sandbox.ensemble import Ensemble, check_supported
from sandbox.errors import ConfigError
from sandbox.magnetics.actuation import REASONS, Setup1Map
from sandbox.params import override
from sandbox.tasks import get
from sandbox.tasks.runner import jsonable, run_scenario

MACHINE = {"wall_s", "realtime_factor", "kernel"}  # the machine and the path taken


def _alone(module, p, q, tmp_path, i):
    plant = module.make_world(q)
    res = run_scenario(
        module, p, tmp_path / f"m{i}", plant=plant, plots=False, screenshots_s=(), lean=False
    )  # run_loop's path: the reference
    return {k: v for k, v in jsonable(res.metrics).items() if k not in MACHINE}


@pytest.mark.parametrize(
    ("name", "duration"),
    [("setup1", 3.0), ("setup2", 1.5), ("setup3", 1.5), ("mixing-a", 1.5), ("mixing-b", 1.5)],
)
def test_members_match_single_runs_bit_for_bit(name, duration, tmp_path):
    module = get(name)
    base = override(module.default_params(), {"task.duration_s": duration})
    n = 12
    ps = [override(base, {"sim.seed": s, "control.kp_per_c": -2.0 - 0.1 * s}) for s in range(n)]
    # a randomised plant under each member's controller; member 5 with a near-singular start
    qs = [
        override(
            p, {"marble.volume_m3": 1.2e-8 * (1 + 0.05 * s), "coil.k_t_per_a": 1.8e-3 - 1e-5 * s}
        )
        for s, p in enumerate(ps)
    ]
    res = Ensemble(module, ps, qs).run()
    assert len(res) == n
    for i in (0, 5, n - 1):  # a sample of members, each run alone
        got = {k: v for k, v in jsonable(res[i].metrics).items() if k not in MACHINE}
        assert got == _alone(module, ps[i], qs[i], tmp_path, i)
    maes = [r.metrics["mae_mm"] for r in res]
    assert len(set(maes)) == n  # the members really differ


# issue 25: every kind that stacks, on the lean loop (12 members: numba's compiled ticks when
# it is installed), each member with its own gains or filter; the reference is run_loop's
KINDS = {
    "pid": ({"control.kind": "pid"}, lambda s: {"control.kd_per_c": -1.0 - 0.1 * s}),
    "lqi": ({"control.kind": "lqi"}, lambda s: {"control.lqi_x_max_m": 1e-3 * (1 + 0.1 * s)}),
    "smc": ({"control.kind": "smc", "camera.latency_frames": 2},
            lambda s: {"control.smc_gain_n": 2e-7 * (1 + 0.2 * s)}),
    "pid+raw": ({"control.kind": "pid", "observer.kind": "none"},
                lambda s: {"observer.velocity_filter_s": 0.05 * (1 + s)}),
    "pi_ff+kalman": ({"observer.kind": "kalman", "camera.latency_frames": 3},
                     lambda s: {"control.kp_per_c": -2.0 - 0.1 * s}),
    # Kalman filters that differ (three sets): one stacked filter per set
    "pid+kalmans": ({"control.kind": "pid"},
                    lambda s: {"observer.force_std_n": 3e-8 * (1 + s % 3)}),
    # a nominal model per member: LQI gains and Kalman filter each its own
    "lqi+models": ({"control.kind": "lqi"},
                   lambda s: {"marble.density_kg_m3": 1500.0 * (1 + 0.03 * s)}),
}


@pytest.mark.parametrize("kind", list(KINDS))
def test_members_of_every_stacking_kind_match_single_runs_bit_for_bit(kind, tmp_path):
    module = get("setup1")
    sets, per = KINDS[kind]
    base = override(module.default_params(), {"task.duration_s": 2.0, **sets})
    n = 12
    ps = [override(base, {"sim.seed": s, "coil.max_current_a": 0.3 + 0.1 * s, **per(s)})
          for s in range(n)]
    qs = [override(p, {"marble.volume_m3": 1.2e-8 * (1 + 0.05 * s)}) for s, p in enumerate(ps)]
    ens = Ensemble(module, ps, qs, logs=True)
    assert ens.lean_refusal() == ""  # batched: no member by member
    res = ens.run()
    for i in (0, 7, n - 1):
        got = {k: v for k, v in jsonable(res[i].metrics).items() if k not in MACHINE}
        assert got == _alone(module, ps[i], qs[i], tmp_path, i)
        ens.member_log(i, tmp_path / f"e{i}.csv")
        alone = (tmp_path / f"m{i}" / "log.csv").read_bytes()
        assert (tmp_path / f"e{i}.csv").read_bytes() == alone
    assert len({r.metrics["mae_mm"] for r in res}) == n
    assert any(r.metrics["saturated_fraction"] > 0 for r in res)  # the anti-windup's part


def test_state_feedback_on_the_per_tick_path_is_each_members_run(tmp_path):
    """A coil DAC keeps an ensemble off the lean loop; its per-tick path stacks the kinds
    too (mixed laws in one stack)."""
    module = get("setup1")
    base = override(module.default_params(), {"task.duration_s": 1.0, "actuators.dac_bits": 8})
    ps = [override(base, {"sim.seed": s, "control.kind": k})
          for s, k in enumerate(["pid", "lqi", "smc", "lqi"])]
    ens = Ensemble(module, ps)
    assert "DAC" in ens.lean_refusal()
    res = ens.run()
    for i in (1, 2):
        got = {k: v for k, v in jsonable(res[i].metrics).items() if k not in MACHINE}
        assert got == _alone(module, ps[i], ps[i], tmp_path, i)


def test_member_logs_are_the_single_runs_bytes(tmp_path):
    module = get("setup1")
    base = override(module.default_params(), {"task.duration_s": 4.0})
    n = 9
    ps = [override(base, {"sim.seed": s, "coil.max_current_a": 1.0 + 0.05 * s}) for s in range(n)]
    qs = [override(p, {"marble.volume_m3": 1.2e-8 * (1 + 0.04 * s)}) for s, p in enumerate(ps)]
    # member 4 starts near the magnet: captured in its second tick, and goes on
    qs[4] = override(qs[4], {"task.x0_m": -0.07})
    ens = Ensemble(module, ps, qs, logs=True)
    assert ens.lean_refusal() == ""
    res = ens.run()
    assert res[4].metrics["captured"] and not res[3].metrics["captured"]
    for i in (0, 4, n - 1):
        ens.member_log(i, tmp_path / f"e{i}.csv")
        _alone(module, ps[i], qs[i], tmp_path, i)
        alone = (tmp_path / f"m{i}" / "log.csv").read_bytes()
        assert (tmp_path / f"e{i}.csv").read_bytes() == alone
    assert any(r.metrics["saturated_fraction"] > 0 for r in res)


@pytest.mark.parametrize("name", ["setup2", "setup3", "mixing-a", "setup1"])
def test_member_logs_on_the_per_tick_path_are_the_single_runs_bytes(name, tmp_path):
    module = get(name)
    base = override(module.default_params(), {"task.duration_s": 1.5})
    ps = [override(base, {"sim.seed": s, "control.kp_per_c": -2.0 - 0.1 * s}) for s in range(4)]
    qs = [override(p, {"marble.volume_m3": 1.2e-8 * (1 + 0.05 * s)}) for s, p in enumerate(ps)]
    ens = Ensemble(module, ps, qs, lean=False)  # setup2/3 never take the lean loop
    assert ens.lean_refusal() != ""
    paths = [tmp_path / f"e{i}.csv" if i in (0, 3) else None for i in range(4)]
    ens.run(log_paths=paths)
    assert not (tmp_path / "e1.csv").exists()
    for i in (0, 3):
        _alone(module, ps[i], qs[i], tmp_path, i)
        alone = (tmp_path / f"m{i}" / "log.csv").read_bytes()
        assert paths[i].read_bytes() == alone


def test_a_coil_dac_rounds_the_members_current_as_alone(tmp_path):
    module = get("setup1")
    p = override(module.default_params(), {"task.duration_s": 2.0, "actuators.dac_bits": 6})
    ps = [p, override(p, {"sim.seed": 3})]
    ens = Ensemble(module, ps)
    assert "DAC" in ens.lean_refusal()  # the per-tick path, with Actuators.command's rounding
    got = {k: v for k, v in jsonable(ens.run()[1].metrics).items() if k not in MACHINE}
    assert got == _alone(module, ps[1], ps[1], tmp_path, 1)


def test_member_log_after_the_run_needs_the_lean_loop():
    module = get("setup2")
    p = override(module.default_params(), {"task.duration_s": 0.2, "control.map": "axis"})
    ens = Ensemble(module, [p], logs=True)
    assert "map" in ens.lean_refusal()
    with pytest.raises(ConfigError, match="lean loop"):
        ens.run()


def test_stacked_pi_is_each_members_controller_with_saturation():
    rng = np.random.default_rng(3)
    n = 7
    ctls = [
        PIFeedForward(-2e-5 * (1 + i), -1e-5 * (1 + i), 2.8e-5, 1.7e-5, integral_limit_n=lim)
        for i, lim in enumerate([1e-6, np.inf, 1e-7, 1e-6, 1e-6, 2e-7, np.inf])
    ]
    vec = PIFeedForward.stack(ctls)  # the members' controllers as one, entry by entry
    for k in range(40):
        t = k / 30.0
        x, xd = rng.normal(0, 0.01, n), rng.normal(0, 0.01, n)
        vd, ad = rng.normal(0, 0.01, n), rng.normal(0, 0.01, n)
        mask = rng.random(n) > 0.2
        fv = vec.update(t, x, xd, vd, ad, active=mask)
        ach = fv * rng.uniform(0.5, 1.0, n)
        sat = rng.random(n) > 0.5
        vec.saturation(fv, ach, sat, active=mask)
        for i in np.flatnonzero(mask):
            fs = ctls[i].update(t, x[i : i + 1], xd[i : i + 1], vd[i : i + 1], ad[i : i + 1])
            assert fs[0] == fv[i]
            ctls[i].saturation(fs, ach[i : i + 1], bool(sat[i]))
        assert np.array_equal(vec.integral[mask], [c.integral[0] for c in np.array(ctls)[mask]])


def test_stacked_state_feedback_is_each_members_controller_with_saturation():
    """Issue 25: PID, LQI and sliding mode mixed in one stack (raw observers, each its own
    filter), masked entries keeping their state: entry by entry what each does alone."""
    from sandbox.control.observer import RawObserver
    from sandbox.control.statefb import LQI, PID, SlidingMode, StateFeedback

    rng = np.random.default_rng(5)
    m, c = 1.7e-5, 2.8e-5
    ctls = []
    for i in range(9):
        ob = RawObserver(0.05 * (i % 3))
        if i % 3 == 0:
            ctls.append(PID(-6 * c, -c * (1 + i), -c, ob, m, c, integral_limit_n=2e-7 * (i + 1)))
        elif i % 3 == 1:
            ctls.append(LQI(np.array([1e-5, 2e-4, 5e-5]) * (1 + 0.1 * i), ob, m, c))
        else:
            ctls.append(SlidingMode(2.0 + i, 2e-7, 1e-3, ob, m, c))
    vec = StateFeedback.stack(ctls)
    n = len(ctls)
    for k in range(40):
        t = k / 30.0
        x, xd = rng.normal(0, 0.01, n), rng.normal(0, 0.01, n)
        vd, ad = rng.normal(0, 0.01, n), rng.normal(0, 0.01, n)
        mask = rng.random(n) > 0.2
        fv = vec.update(t, x, xd, vd, ad, active=mask)
        ach = fv * rng.uniform(0.5, 1.0, n)
        sat = rng.random(n) > 0.5
        vec.saturation(fv, ach, sat, active=mask)
        for i in np.flatnonzero(mask):
            fs = ctls[i].update(t, x[i : i + 1], xd[i : i + 1], vd[i : i + 1], ad[i : i + 1])
            assert fs[0] == fv[i]
            ctls[i].saturation(fs, ach[i : i + 1], bool(sat[i]))
        assert np.array_equal(vec.integral[mask], [ctls[i].integral[0]
                                                    for i in np.flatnonzero(mask)])
    assert np.any(vec.integral != 0.0)


def test_stacked_setup1_map_is_each_members_map():
    rng = np.random.default_rng(4)
    maps = [Setup1Map(1.0, 1.4e-8 * (1 + 0.1 * i), 3.25, -0.1, 1.8e-3, 2.0) for i in range(50)]
    f = rng.normal(0, 2e-6, 50)
    x = rng.uniform(-0.08, 0.08, 50)
    x[3] = -0.1  # on the magnet: singular
    f[7] = 1e-3  # far beyond the current limit
    cur, sat, force, code = Setup1Map.stack(maps).command_many(f, x)
    reasons = [REASONS[c] for c in code.tolist()]
    for i, m in enumerate(maps):
        r = m.command(f[i : i + 1], x[i : i + 1])
        assert r.command.coil_current_a == cur[i]
        assert r.saturated == sat[i] and r.reason == reasons[i]
        assert r.force_n[0] == force[i] or (np.isnan(r.force_n[0]) and np.isnan(force[i]))
    assert reasons[3] == "singular" and reasons[7] == "current_limit"


def test_scenarios_with_task_logic_are_refused():
    check_supported("setup1")
    # (carry, extract and a protocol's scenario are batched with their sequencers:
    # test_carry_ensemble.py, test_extract_ensemble.py, tests/protocol/test_protocol_ensemble.py)
    check_supported("protocol")
    with pytest.raises(ConfigError, match="ensembles run setup1") as e:
        check_supported("my-task")
    assert "task logic" in str(e.value) and len(str(e.value).splitlines()) == 1


def test_sweep_with_ensembles_gives_the_same_results_csv(tmp_path):
    from sandbox.cli import main

    common = ["sweep", "setup1", "--seeds", "5", "--duration", "1", "--workers", "1", "--quiet"]
    assert main([*common, "--out", str(tmp_path / "a")]) == 0
    assert main([*common, "--out", str(tmp_path / "b"), "--ensemble", "3"]) == 0
    a = list(csv.DictReader((tmp_path / "a" / "results.csv").read_text().splitlines()))
    b = list(csv.DictReader((tmp_path / "b" / "results.csv").read_text().splitlines()))
    assert list(a[0]) == list(b[0]) and len(a) == len(b) == 5
    bb = {r["run_id"]: r for r in b}
    for r in a:
        diff = {c for c in r if r[c] != bb[r["run_id"]][c]}
        assert diff <= MACHINE
    for r in a:  # each member's folder: the bytes of its run alone (log.csv from the lean loop)
        for f in ("params.json", "log.csv"):
            one, ens = (tmp_path / x / "runs" / r["run_id"] / f for x in ("a", "b"))
            assert ens.read_bytes() == one.read_bytes()


def test_dask_ensembles_give_the_local_pools_results_csv(tmp_path):
    pytest.importorskip("dask.distributed", reason="dask is not installed (extra 'cluster')")
    from sandbox.cli import main

    common = ["robust", "setup1", "--runs", "6", "--duration", "1", "--ensemble", "3",
              "--uncertain", "marble.volume_m3=10%", "--uncertain", "coil.k_t_per_a=5%",
              "--quiet", "--no-plot"]
    assert main([*common, "--out", str(tmp_path / "pool"), "--workers", "2"]) == 0
    dask = ["--scheduler", "local", "--workers", "1"]  # one worker starts fastest
    assert main([*common, "--out", str(tmp_path / "dask"), *dask]) == 0
    a, b = (
        list(csv.DictReader((tmp_path / x / "results.csv").read_text().splitlines()))
        for x in ("pool", "dask")
    )
    assert len(a) == len(b) == 6 and list(a[0]) == list(b[0])
    bb = {r["run_id"]: r for r in b}
    for r in a:
        assert {c for c in r if r[c] != bb[r["run_id"]][c]} <= MACHINE
    assert len({r["mae_mm"] for r in a}) == 6  # the plants differ


@pytest.mark.parametrize("name, said", [
    ("extract", "extract: its supervisor"),  # batched, its sequencer member by member
    ("carry", "carry: its supervisor"),  # batched, its supervisor member by member
])
def test_sweep_ensemble_says_what_runs_member_by_member(tmp_path, capsys, name, said):
    """Issue 25: a scenario the ensemble cannot batch (wholly) is not refused: what goes
    member by member is said in one line, and the rows and run folders are those without
    --ensemble."""
    from sandbox.cli import main

    common = ["sweep", name, "--seeds", "2", "--duration", "0.5", "--workers", "1",
              "--quiet"]
    assert main([*common, "--out", str(tmp_path / "a")]) == 0
    capsys.readouterr()
    assert main([*common, "--out", str(tmp_path / "b"), "--ensemble", "2"]) == 0
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("--ensemble")]
    assert len(err) == 1 and said in err[0]
    a = list(csv.DictReader((tmp_path / "a" / "results.csv").read_text().splitlines()))
    b = list(csv.DictReader((tmp_path / "b" / "results.csv").read_text().splitlines()))
    assert len(a) == len(b) == 2
    bb = {r["run_id"]: r for r in b}
    for r in a:
        assert {c for c in r if r[c] != bb[r["run_id"]][c]} <= MACHINE
        for f in ("params.json", "log.csv"):
            one, ens = (tmp_path / x / "runs" / r["run_id"] / f for x in ("a", "b"))
            assert ens.read_bytes() == one.read_bytes()


def test_what_an_ensemble_does_member_by_member_is_said():
    from sandbox.ensemble import batching_note

    assert batching_note(get("setup1"), get("setup1").default_params()) == ""
    m2 = get("setup2")
    assert batching_note(m2, m2.default_params()) == ""  # the paper's map stacks
    p2 = override(m2.default_params(), {"control.map": "axis"})
    assert "the actuation map (Setup2Map, control.map 'axis')" in batching_note(m2, p2)
    for kind in ("pid", "lqi", "smc", "mpc"):  # issue 25: every built-in kind stacks
        p = override(get("setup1").default_params(), {"control.kind": kind})
        assert batching_note(get("setup1"), p) == ""


def test_members_that_cannot_share_an_ensemble_run_one_by_one_and_say_so(tmp_path, capsys):
    """A group whose members cannot be one ensemble (here two camera rates) runs its members
    one by one, with one line that says so (never silently slower), and the rows of a
    sweep without --ensemble."""
    from sandbox.cli import main

    common = ["sweep", "setup1", "--grid", "camera.fps=30,60", "--duration", "0.5",
              "--workers", "1", "--quiet", "--no-run-dirs"]
    assert main([*common, "--out", str(tmp_path / "a")]) == 0
    capsys.readouterr()
    assert main([*common, "--out", str(tmp_path / "b"), "--ensemble", "2"]) == 0
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("--ensemble")]
    assert len(err) == 1 and "2 members run one by one" in err[0], err
    a, b = (list(csv.DictReader((tmp_path / x / "results.csv").read_text().splitlines()))
            for x in ("a", "b"))
    bb = {r["run_id"]: r for r in b}
    assert len(a) == len(b) == 2
    for r in a:
        assert {c for c in r if r[c] != bb[r["run_id"]][c]} <= MACHINE
