"""Every controller kind through ``sandbox hw run`` against the emulator (issue 16, item 6).

One emulator for the module (its world is made afresh for every host connection), one short
run per kind on the same 30 fps tick deadline as the simulation. Robust on a loaded machine:
a run must complete with every tick accounted for (run, or counted as skipped), overruns
counted, the kind recorded in params.json and each tick's host compute measured by the run
itself (``hardware.host_tick_us`` in metrics.json); the typical tick must fit its period. A
run the rig's safety ended under load (see ``LOAD_ENDINGS``) runs once more.
The cost figures themselves are a benchmark (``python -m benchmarks.bench_controllers
--rig``, docs/performance.md), not asserted here.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from emulated_rig import Emulator  # tests/ is on sys.path (tests/conftest.py)

from sandbox.cli import main

KINDS = ("pi_ff", "pid", "lqi", "smc", "mpc")
# every kind on Setup 1 (the coil); the two-marble map (two servos, Eq 16-18) with two of them,
# with the camera's default latency (one frame): their 2 s cover the start transient (marble 0
# overshoots 3-4 mm at 10 mm/s about 1.3 s in), which the runaway guard must let coast
CASES = [("setup1", k) for k in KINDS] + [("two-marbles", "pid"), ("two-marbles", "mpc")]
DURATION_S = 2.0
FPS = 30.0


@pytest.fixture(scope="module")
def emulators(tmp_path_factory):
    """One emulator per scenario for the whole module, started when first asked for."""
    made: dict[str, Emulator] = {}

    def get(scenario: str) -> Emulator:
        if scenario not in made:
            for e in made.values():  # the cases come scenario by scenario: one at a time
                e.stop()
            tmp = tmp_path_factory.mktemp(f"emu-{scenario}")
            made[scenario] = Emulator(tmp, "--scenario", scenario, seed=5)
        return made[scenario]

    yield get
    for e in made.values():
        e.stop()


@pytest.fixture
def emulator(emulators):
    return emulators("setup1")


def test_a_bad_kind_on_the_rig_path_is_one_line_before_the_port(emulator, tmp_path, capsys):
    before = len(emulator.received())
    rc = main(["hw", "run", "setup1", "--port", emulator.info["PORT"],
               "--camera", emulator.info["CAMERA"], "--calib", emulator.info["CALIB"],
               "--duration", "1", "--out", str(tmp_path / "bad"), "--quiet",
               "--set", "control.kind=nosuch"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "control.kind" in err
    assert len(emulator.received()) == before  # refused before the port was opened
    assert not Path(tmp_path / "bad" / "log.csv").exists()


# A host or emulator starved of the CPU for 250 ms (a machine loaded many times over; seen at
# load 8-15 on 2 cores) trips the firmware's command watchdog, or leaves the emulated marble
# to drift on a stale current until the runaway guard stops the run: the rig's safety
# working, not the controller failing. Such a run gets one more try; a controller that
# really runs away (a sign error) fails both.
LOAD_ENDINGS = ("NOT_ENABLED", "safe stop: runaway")


def _hw_run(emulator: Emulator, scenario: str, kind: str, out: Path, capsys) -> int:
    rc = main(["hw", "run", scenario, "--port", emulator.info["PORT"],
               "--camera", emulator.info["CAMERA"], "--calib", emulator.info["CALIB"],
               "--duration", str(DURATION_S), "--out", str(out), "--quiet", "--no-plots",
               "--seed", "5", "--set", f"control.kind={kind}"])
    err = capsys.readouterr().err
    assert rc == 0 or any(e in err for e in LOAD_ENDINGS), err
    return rc


@pytest.mark.parametrize(("scenario", "kind"), CASES)
def test_every_controller_kind_runs_on_the_rig_path(emulators, tmp_path, capsys, scenario, kind):
    emulator = emulators(scenario)
    out = tmp_path / f"hw-{kind}"
    if _hw_run(emulator, scenario, kind, out, capsys) != 0:  # once more, on a fresh world
        print(f"{scenario} {kind}: ended by the rig's safety under load; run again")
        out = tmp_path / f"hw-{kind}-again"
        assert _hw_run(emulator, scenario, kind, out, capsys) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "completed" and not m["interrupted"]
    doc = json.loads((out / "params.json").read_text())
    assert doc["params"]["control"]["kind"] == kind
    hw = m["hardware"]
    n_ticks = int(round(DURATION_S * FPS)) + 1  # ticks 0..N of the loop
    assert hw["ticks"] + hw["skipped_ticks"] >= n_ticks - 1
    assert isinstance(hw["overruns"], int) and 0 <= hw["overruns"] <= hw["ticks"]
    cost = hw["host_tick_us"]
    assert cost["ticks"] >= hw["ticks"] - 1  # every tick that got a command was timed
    # the deadline: the typical tick's compute fits well inside one period (33 ms)
    assert 0.0 < cost["median"] < 0.5e6 / FPS
    print(f"{kind}: host compute per tick median {cost['median']:.0f} us, p95 "
          f"{cost['p95']:.0f} us; overruns {hw['overruns']} of {hw['ticks']} ticks")
    with (out / "log.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == hw["ticks"]
    # the controller commanded on the ticks with a frame (not the hold/zero path): Setup 1
    # the coil current, the two-marble map both magnets' angles
    keys = ["cmd_coil_current_a"] if scenario == "setup1" else [
        "cmd_magnet1_angle_deg", "cmd_magnet2_angle_deg"]
    valid = [r for r in rows if r["frame_valid"] == "1"]
    assert len(valid) >= len(rows) // 2
    for key in keys:
        cmds = [float(r[key]) for r in valid]
        assert all(math.isfinite(c) for c in cmds) and len(set(cmds)) > 1, key


def test_host_tick_summary_is_in_us():
    from hardware.rig import compute_summary_us

    s = compute_summary_us([1e-4, 3e-4, 2e-4, 1e-3])
    assert s["ticks"] == 4 and s["max"] == pytest.approx(1000.0)
    assert s["median"] == pytest.approx(250.0) and 300.0 < s["p95"] < 1000.0
    assert compute_summary_us([]) == {"ticks": 0}


# -- the runaway guard on a marble with inertia ------------------------------------------------

TAU_S = 0.6  # m / c of the default marble
FPS_GUARD = 30.0


def _coast(guard, v0_m_s, push_n_per_c, e0_m=1e-3, pushed_away=False, seconds=3.0):
    """A marble moving away from its set-point (at 0) at ``v0``, pushed with a force of
    ``push * c`` (m/s) towards it as the host believes; the force really acts towards it, or
    away (a sign error: ``pushed_away``). ``m dv/dt = F - c v`` at 300 Hz, the guard at 30 Hz
    with 0.05 mm of camera noise. Returns (reason, time, farthest error in m)."""
    rng = np.random.default_rng(2)
    x, v, dt = e0_m, v0_m_s, 1 / 300
    far = 0.0
    for k in range(int(seconds * 300)):
        a = (push_n_per_c if pushed_away else -push_n_per_c) - v  # per c: (F - c v) / c
        v += a / TAU_S * dt
        x += v * dt
        far = max(far, x)
        if k % 10 == 0:
            why = guard.update(k * dt, [x + rng.normal(0, 5e-5)], [0.0], [-push_n_per_c])
            if why:
                return why, k * dt, far
    return "", seconds, far


def test_guard_lets_a_braked_overshoot_coast():
    from hardware.rig import RunawayGuard

    # the two-marble start: 12 mm/s away, pushed back with a force worth 5 mm/s of drag
    why, _, far = _coast(RunawayGuard(coast_s=TAU_S), 12e-3, 5e-3)
    assert why == "" and far > 4e-3  # it coasted over 4 mm away, and was let be
    # without the coasting allowance (the guard before) the same overshoot is a "runaway"
    why, t, _ = _coast(RunawayGuard(), 12e-3, 5e-3)
    assert why.startswith("runaway: marble 0") and t < 1.0


def test_guard_still_stops_a_sign_error_with_the_coasting_allowance():
    from hardware.rig import RunawayGuard

    for v0 in (0.0, 12e-3):  # from rest, and from the same overshoot's speed
        why, t, far = _coast(RunawayGuard(coast_s=TAU_S), v0, 10e-3, pushed_away=True)
        assert why.startswith("runaway: marble 0"), v0
        assert t < 1.5 and far < 20e-3, (v0, t, far)


def test_guard_judges_the_two_marble_map_with_the_magnets_own_fields():
    from hardware.cli import guard_force_map
    from sandbox.magnetics.actuation import build_actuation_map
    from sandbox.magnetics.plant_io import ActuatorCommand
    from sandbox.params import default_params

    paper = build_actuation_map(default_params(), "two-marbles")
    judge = guard_force_map(paper)
    assert judge.model == "axis" and paper.model == "paper"
    # marble 0 of the two-marble start, 1.1 s in: the paper's map says it is pushed back
    # (towards -x), the full on-axis model (its attraction to magnet 2) that it is not
    cmd, x = ActuatorCommand(1.5, (84.18, 85.07)), np.array([0.0335, -0.01524])
    assert paper.force(cmd, x)[0] < -50e-9 and judge.force(cmd, x)[0] > 50e-9
    assert guard_force_map(judge) is judge  # a model-aware map judges by itself
