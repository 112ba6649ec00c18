"""A single run on the lean loop (issue 15) writes what run_loop's path writes, byte for byte."""

from __future__ import annotations

import csv
import json

import pytest
from lean_pair import lean_and_loop, same_metrics

from sandbox.ensemble import Ensemble, lockstep_refusal
from sandbox.tasks import get
from sandbox.tasks.runner import resolve_params


def _both(tmp_path, sets, duration, shots=(), name="setup1"):
    m = get(name)
    return lean_and_loop(tmp_path, m, resolve_params(m, sets=sets, duration_s=duration), shots)


@pytest.mark.parametrize(
    ("sets", "duration", "what"),
    [
        ((), 3.0, ""),
        (("coil.max_current_a=0.9",), 20.0, "saturated"),  # the achieved force from Python
        (("task.x0_m=-0.074",), 0.5, "captured"),  # in tick 1's steps (after the Python step)
        (("task.x0_m=-0.07",), 0.5, "captured"),  # in tick 2's
        (("camera.latency_frames=3", "camera.pixel_size_m=0", "sim.seed=4"), 2.0, ""),
    ],
)
def test_lean_run_writes_the_same_bytes(tmp_path, sets, duration, what):
    out = _both(tmp_path, sets, duration, shots=(0.0, 0.4) if not what else ())
    (rl, dl), (rr, dr) = out[True], out[False]
    assert rl.metrics["kernel"] == "lean" and rr.metrics["kernel"] == "c"
    assert (dl / "log.csv").read_bytes() == (dr / "log.csv").read_bytes()
    ml = same_metrics(dl, dr)
    assert rl.rows == rr.rows and rl.events == rr.events
    for png in dr.glob("*.png"):
        assert (dl / png.name).read_bytes() == png.read_bytes()
    if what == "saturated":
        assert 0.0 < ml["saturated_fraction"] < 1.0
    if what == "captured":
        assert ml["captured"] and [e["kind"] for e in ml["events"]] == ["captured"]
    if not what:
        assert len(list(dl.glob("*.png"))) == 2


@pytest.mark.parametrize(
    ("name", "sets", "duration"),
    [
        ("setup2", (), 6.0),
        ("setup2", ("task.amplitude_m=0.06",), 6.0),  # the angle limit clips
        ("setup3", (), 6.0),
        ("setup3", ("task.x0_m=-0.06", "sim.seed=2"), 4.0),
    ],
)
def test_setups_2_and_3_on_the_lean_loop_write_the_same_bytes(tmp_path, name, sets, duration):
    """Issue 25: Setup 2's and 3's paper maps have stacked kernels, so their runs take the
    lean loop too (angle commands, one or two magnets): the same log, metrics and plots."""
    out = _both(tmp_path, sets, duration, name=name)
    (rl, dl), (rr, dr) = out[True], out[False]
    assert rl.metrics["kernel"] == "lean" and rr.metrics["kernel"] != "lean"
    assert (dl / "log.csv").read_bytes() == (dr / "log.csv").read_bytes()
    ml = same_metrics(dl, dr)
    header = (dl / "log.csv").read_text().splitlines()[0]
    assert "cmd_magnet1_angle_deg" in header
    assert ("cmd_magnet2_angle_deg" in header) == (name == "setup3")
    if "task.amplitude_m=0.06" in sets:
        assert ml["saturated_fraction"] > 0 and "angle_limit" in (dl / "log.csv").read_text()


@pytest.mark.parametrize(
    ("name", "sets"),
    [
        ("setup1", ("control.kind=pid", "coil.max_current_a=0.9")),
        ("setup1", ("control.kind=lqi", "camera.latency_frames=3")),
        ("setup1", ("control.kind=smc", "observer.kind=none")),
        ("setup1", ("observer.kind=kalman",)),
        ("setup2", ("control.kind=lqi",)),
        ("setup3", ("control.kind=pid", "observer.kind=none")),
    ],
)
def test_every_stacking_kind_on_the_lean_loop_writes_the_same_bytes(tmp_path, name, sets):
    """Issue 25: PID, LQI and sliding mode (raw or Kalman observer) and PI + FF behind an
    observer are tick kernels too: their single runs take the lean loop, same bytes."""
    out = _both(tmp_path, sets, 4.0, name=name)
    (rl, dl), (rr, dr) = out[True], out[False]
    assert rl.metrics["kernel"] == "lean" and rr.metrics["kernel"] != "lean"
    assert (dl / "log.csv").read_bytes() == (dr / "log.csv").read_bytes()
    ml = same_metrics(dl, dr)
    if "coil.max_current_a=0.9" in sets:
        assert 0.0 < ml["saturated_fraction"] < 1.0


def test_the_lean_loop_is_taken_only_where_it_holds():
    m = get("setup1")
    ok = Ensemble(m, [resolve_params(m, duration_s=0.1)])
    assert lockstep_refusal(ok) == "" and ok.lockstep() is not None
    dist = Ensemble(m, [resolve_params(m, sets=["disturbance.force_std_n=1e-7"], duration_s=0.1)])
    assert lockstep_refusal(dist) != ""  # the disturbance steps in Python
    s2 = get("setup2")
    assert lockstep_refusal(Ensemble(s2, [resolve_params(s2, duration_s=0.1)])) == ""
    axis = resolve_params(s2, sets=["control.map=axis"], duration_s=0.1)
    assert "map" in lockstep_refusal(Ensemble(s2, [axis]))
    # a control period that is not the frame period: no plan, run_loop's path
    mpc = Ensemble(m, [resolve_params(m, sets=["control.kind=mpc"], duration_s=0.1)])
    assert lockstep_refusal(mpc) == ""  # issue 25: MPC's plans are a tick kernel too
    odd = Ensemble(m, [resolve_params(m, sets=["sim.dt_s=0.007"], duration_s=0.2)])
    assert odd.lockstep() is None


def test_ctrl_c_on_the_lean_loop_keeps_the_log(tmp_path, monkeypatch):
    from sandbox.cli import main
    from sandbox.ensemble import _Lockstep

    real = _Lockstep.run

    def run_then_interrupt(self, upto=None):
        if self.done >= 30:
            raise KeyboardInterrupt
        return real(self, upto)

    monkeypatch.setattr(_Lockstep, "run", run_then_interrupt)
    monkeypatch.setattr("sandbox.tasks.lean.CHUNK_TICKS", 10)
    out = tmp_path / "o"
    assert main(["run", "setup1", "--out", str(out), "--quiet", "--no-plots"]) == 130
    with (out / "log.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 31 and float(rows[-1]["t_s"]) == 1.0  # chunks end at 1 (screenshot), 11...
    m = json.loads((out / "metrics.json").read_text())
    assert m["interrupted"] is True and m["stopped_by"] == "interrupted"
    assert m["sim_s"] == float(rows[-1]["t_s"])


def test_lockstep_before_run_does_not_move_the_run(tmp_path):
    """Building the lean loop draws the members' camera noise: ``lockstep()`` called before
    ``run()`` is the object the run uses, so the members' logs and metrics are those of a run
    that never asked (a second build would have drawn the next frames' noise)."""
    m = get("setup1")
    sets = ["camera.noise_std_m=2e-5"]

    def members(ask: bool) -> tuple[list, list[bytes]]:
        ens = Ensemble(m, [resolve_params(m, sets=sets, duration_s=0.5, seed=s) for s in (1, 2)])
        if ask:
            assert ens.lockstep() is ens.lockstep() is not None
        paths = [tmp_path / f"{ask}-{i}.csv" for i in range(2)]
        res = ens.run(log_paths=paths)
        wall = {"wall_s", "realtime_factor"}
        return ([{k: v for k, v in r.metrics.items() if k not in wall} for r in res],
                [p.read_bytes() for p in paths])

    plain, asked = members(False), members(True)
    assert plain == asked and plain[1][0] != plain[1][1]
