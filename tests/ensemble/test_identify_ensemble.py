"""The identification experiment in ensembles (issue 25 item 3): its multi-sine is a trajectory
like the others, so ``--ensemble`` batches it; each member is its run alone, bit for bit."""

from __future__ import annotations

import math

import pytest

from sandbox.control.trajectories import FadeIn, Sine, Sum, multisine
from sandbox.ensemble import Ensemble, batching_note
from sandbox.errors import ParameterError
from sandbox.params import override
from sandbox.tasks import get
from sandbox.tasks.runner import jsonable, run_scenario

MACHINE = {"wall_s", "realtime_factor", "kernel"}  # the machine and the path taken


def _members(setup: int, n: int):
    module = get("identify")
    # 4.5 s: past the 4 s fade-in, into the full excitation
    base = override(module.default_params(), {"task.duration_s": 4.5, "task.setup": setup})
    # two excitations (task.scale) among the members: each read once a tick, for its members
    ps = [override(base, {"sim.seed": s, "control.kp_per_c": -2.0 - 0.1 * s,
                          "task.scale": 1.0 - 0.2 * (s % 2)}) for s in range(n)]
    # a randomised plant (drag, as `robust --uncertain beta=10%`) under each member's gains
    qs = [override(p, {"marble.beta": 1.0 + 0.08 * (s - n / 2)}) for s, p in enumerate(ps)]
    return module, ps, qs


@pytest.mark.parametrize(("setup", "lean"), [(1, True), (2, True), (3, False)])
def test_identify_members_are_their_runs_alone_bit_for_bit(setup, lean, tmp_path):
    """Setup 1 and 2 on the lean loop, Setup 3 on the per-tick path: each member's metrics and
    ``log.csv`` are those of its run alone on run_loop's path."""
    module, ps, qs = _members(setup, 5)
    ens = Ensemble(module, ps, qs, lean=lean)
    assert (ens.lean_refusal() == "") is lean
    paths = [tmp_path / f"e{i}.csv" for i in range(len(ps))]
    res = ens.run(log_paths=paths)
    assert all(r.metrics["kernel"] == ("lean" if lean else "c") for r in res)
    for i in (0, 1, len(ps) - 1):
        alone = run_scenario(module, ps[i], tmp_path / f"m{i}", plant=module.make_world(qs[i]),
                             plots=False, screenshots_s=(), lean=False)
        want = {k: v for k, v in jsonable(alone.metrics).items() if k not in MACHINE}
        got = {k: v for k, v in jsonable(res[i].metrics).items() if k not in MACHINE}
        assert got == want
        assert paths[i].read_bytes() == (tmp_path / f"m{i}" / "log.csv").read_bytes()
    assert len({r.metrics["mae_mm"] for r in res}) == len(ps)  # the members really differ


def _masked(path):
    return [ln for ln in path.read_text().splitlines()
            if not ln.lstrip().startswith(('"wall_s"', '"realtime_factor"'))]


@pytest.mark.parametrize("setup", [1, 2])
def test_robust_identify_with_ensembles_writes_each_runs_files(setup, tmp_path, capsys):
    """``sandbox robust identify --ensemble``: batched (no line saying member by member), and
    each run's ``params.json``, ``log.csv`` and ``metrics.json`` are the bytes of the run
    without ``--ensemble`` (but for ``wall_s`` and ``realtime_factor``)."""
    from sandbox.cli import main

    common = ["robust", "identify", "--uncertain", "beta=10%", "--runs", "3", "--run-dirs",
              "--duration", "1", "--workers", "1", "--quiet", "--no-plot",
              "--set", f"task.setup={setup}"]
    assert main([*common, "--out", str(tmp_path / "a")]) == 0
    capsys.readouterr()
    assert main([*common, "--out", str(tmp_path / "b"), "--ensemble", "3"]) == 0
    assert not [ln for ln in capsys.readouterr().err.splitlines() if "--ensemble" in ln]
    runs = sorted(p.name for p in (tmp_path / "a" / "runs").iterdir())
    assert len(runs) == 3
    for r in runs:
        one, ens = (tmp_path / x / "runs" / r for x in ("a", "b"))
        for f in ("params.json", "log.csv"):
            assert (ens / f).read_bytes() == (one / f).read_bytes()
        assert _masked(ens / "metrics.json") == _masked(one / "metrics.json")
        assert '"kernel": "lean"' in (ens / "metrics.json").read_text()


def test_identify_is_said_to_be_batched():
    m = get("identify")
    for setup in (1, 2, 3):
        assert batching_note(m, override(m.default_params(), {"task.setup": setup})) == ""


def test_multisine_is_its_sines_summed_and_faded_in():
    tr = multisine((0.012, 0.004), (30.0, 8.0), (0.0, math.pi / 4), centre_m=0.002, ramp_s=4.0)
    assert tr == multisine((0.012, 0.004), (30.0, 8.0), (0.0, math.pi / 4), 0.002, 4.0)
    sines = Sum((Sine(0.012, 30.0), Sine(0.004, 8.0, phase_rad=math.pi / 4)))
    assert tr == FadeIn(sines, 4.0, 0.002)
    assert tr(-1.0) == tr(0.0) == (0.002, 0.0, 0.0)  # at rest before the fade-in
    x, v, a = sines(10.0)
    assert tr(10.0) == (0.002 + x, v, a)  # after it, the sum itself
    # the fade-in's derivatives are the position's (central differences, mid-ramp)
    h = 1e-5
    xp, vp, _ = tr(2.0 + h)
    xm, vm, _ = tr(2.0 - h)
    _, v0, a0 = tr(2.0)
    assert v0 == pytest.approx((xp - xm) / (2 * h), rel=1e-6)
    assert a0 == pytest.approx((vp - vm) / (2 * h), rel=1e-6)
    with pytest.raises(ParameterError, match="phases_rad"):
        multisine((0.01, 0.002), (30.0,), (0.0, 0.5))
    with pytest.raises(ParameterError, match="ramp_s"):
        FadeIn(sines, -1.0)
