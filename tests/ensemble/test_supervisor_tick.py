"""What a batched member's supervisor reads of its Tick is what its run alone's reads
(issue 25 item 1): the measurement (x and y of the same frame, its time), on the per-tick
path (extract with a needle of Python's) and on the lean loop (carry, extract), for a
supervisor that reads every tick (no ``quiet_until_s``: called on every tick)."""

from __future__ import annotations

import math

import numpy as np

from sandbox.control.loop import run_loop
from sandbox.ensemble import Ensemble
from sandbox.params import override
from sandbox.tasks import get


class Reading:
    """A user's supervisor around the scenario's own: notes each tick's measurement."""

    tick_only = True  # it reads only its tick: an ensemble calls it inside the batched tick

    def __init__(self, inner):
        self.inner, self.seen = inner, []

    def __call__(self, tick):
        m = tick.measurement
        self.seen.append((tick.k, float(m.t_s), m.x_m.tolist(), m.y_m.tolist()))
        return self.inner(tick)


def _alone(module, p):
    w, sc = module.make_world(p), module.build(p)
    sup = Reading(sc.supervisor)
    run_loop(w, sc.controller, sc.actuation_map, sc.trajectories, duration_s=sc.duration_s,
             period_s=1.0 / p.camera.fps, controlled=sc.controlled, supervisor=sup,
             stop=sc.stop)
    return sup.seen


def _batched(module, ps, lean):
    ens = Ensemble(module, ps, ps)
    assert (ens.lean_refusal() == "") is lean
    sups = []
    for sc in ens.scenarios:
        sc.supervisor = Reading(sc.supervisor)
        sups.append(sc.supervisor)
    res = ens.run()
    assert not any(r.error for r in res)
    assert [r.metrics["kernel"] == "lean" for r in res] == [lean] * len(ps)
    return [s.seen for s in sups]


def _check(module, ps, lean):
    got = _batched(module, ps, lean)
    for p, mine in zip(ps, got, strict=True):
        want = _alone(module, p)
        assert len(mine) == len(want) > 30
        assert mine == want  # x, y (finite: the frame's), the frame's time, tick by tick
        assert all(math.isfinite(v) for _, _, _, ys in mine for v in ys)


def test_per_tick_supervisor_reads_the_frames_y():
    module = get("extract")
    # a needle whose uptake law is Python's keeps extract on the per-tick path
    base = override(module.default_params(), {"task.duration_s": 2.0, "needle.mode": "washburn",
                                              "needle.washburn_radius_m": 2e-3})
    ps = [override(base, {"sim.seed": s, "camera.noise_std_m": 2e-5}) for s in (1, 2)]
    _check(module, ps, lean=False)


def test_lean_extract_supervisor_reads_the_frames_y():
    module = get("extract")
    base = override(module.default_params(), {"task.duration_s": 2.0})
    ps = [override(base, {"sim.seed": s, "camera.noise_std_m": 2e-5}) for s in (1, 2)]
    _check(module, ps, lean=True)


def test_lean_supervisor_reads_the_frames_y():
    module = get("carry")
    base = override(module.default_params(), {"task.duration_s": 2.0})
    ps = [override(base, {"sim.seed": s}) for s in (4, 5)]
    _check(module, ps, lean=True)
    # the y differs between frames (noise): a NaN or a constant would not be the frame's
    ys = np.array([y for _, _, _, y in _alone(module, ps[0])])
    assert np.unique(ys[:, 0]).size > 5


def test_set_points_are_grouped_only_when_they_give_the_same_bits():
    """The lean loop reads members' set-points once per group of equal path objects
    (``_path_key``): by value for the trajectories' frozen dataclasses, 0.0 apart from -0.0,
    a NaN only the same object, other objects by identity."""
    from sandbox.control.trajectories import Constant, Piecewise, Sine
    from sandbox.ensemble import _path_key
    from sandbox.protocol.runtime import Setpoint

    assert _path_key(Sine(0.02, 80.0)) == _path_key(Sine(0.02, 80.0))
    assert _path_key(Sine(0.02, 80.0)) != _path_key(Sine(0.02, 80.0, phase_rad=1e-300))
    assert _path_key(Constant(0.0)) != _path_key(Constant(-0.0))
    assert _path_key(Constant(float("nan"))) != _path_key(Constant(float("nan")))
    pw = Piecewise((0.0, 1.0), (Sine(0.01, 5.0), Constant(0.0)))
    assert _path_key(pw) == _path_key(Piecewise((0.0, 1.0), (Sine(0.01, 5.0), Constant(0.0))))

    class Mine:  # a user's trajectory: only itself
        def __call__(self, t):
            return (t, 1.0, 0.0)

    m = Mine()
    assert _path_key(m) == _path_key(m) and _path_key(m) != _path_key(Mine())
    a, b = Setpoint(0.01), Setpoint(0.01)
    assert _path_key(a) == _path_key(b)
    b.ahead.append((2.0, Constant(0.02)))
    assert _path_key(a) != _path_key(b)
