"""Lost frames (no finite measurement of a controlled marble for a stretch of ticks): run_loop
holds the last command, then sends the safe command from the second such tick (reasons
``hold``, ``no_frames``), its controller and map not called. The lean loop (a single run and
an ensemble's member) and the ensemble's per-tick path do the same: the same bytes of
``log.csv`` and ``metrics.json`` as run_loop's path. (On main the lean loop ended the run
with "ensemble: a member had no finite measurement" and the per-tick path raised.)

The frames are lost through the camera's generator: its draws at given places of its stream
are NaN, so the frames they noise are NaN on either path (run_loop's camera draws each
frame's noise as it exposes it, the lean loop draws them all from the same stream first)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from lean_pair import MACHINE, same_folders

from sandbox.ensemble import Ensemble, batching_note
from sandbox.errors import ConfigError
from sandbox.params import override
from sandbox.tasks import get
from sandbox.tasks.runner import jsonable, run_scenario

LOST = range(30, 34)  # the frames lost: 4 in a row, from t = 1 s


class _LostFrames:
    """A camera generator whose normal draws for frames ``lost`` (default :data:`LOST`) are
    NaN (``per`` draws a frame: the x and y of each marble)."""

    def __init__(self, rng, per: int, lost: range = LOST):
        self.rng, self.pos = rng, 0
        self.lo, self.hi = per * lost.start, per * lost.stop

    def standard_normal(self, size=None):
        d = np.array(self.rng.standard_normal(size), float, ndmin=1)
        i = np.arange(self.pos, self.pos + d.size)
        d[(i >= self.lo) & (i < self.hi)] = math.nan
        self.pos += d.size
        return d


def _world(module, p, lose: bool | range):
    w = module.make_world(p)
    if lose:
        w.camera.rng = _LostFrames(w.camera.rng, 2 * len(w.bodies.marbles),
                                   LOST if lose is True else lose)
    return w


def _reasons(path):
    import csv

    with open(path, newline="") as fh:
        return [r["reason"] for r in csv.DictReader(fh)]


@pytest.mark.parametrize(("name", "sets"), [
    ("setup1", {}), ("setup1", {"control.kind": "pid", "observer.kind": "kalman"}),
    ("setup2", {}), ("two-marbles", {}), ("carry", {}),
])
def test_a_single_lean_run_holds_as_run_loop_does(name, sets, tmp_path):
    module = get(name)
    p = override(module.default_params(), {"task.duration_s": 2.0, **sets})
    res = {}
    for lean in (True, False):
        d = tmp_path / ("lean" if lean else "loop")
        res[lean] = run_scenario(module, p, d, plant=_world(module, p, True), plots=False,
                                 screenshots_s=(), lean=lean)
    assert res[True].metrics["kernel"] == "lean" and res[False].metrics["kernel"] != "lean"
    m = same_folders(tmp_path / "lean", tmp_path / "loop")
    assert m["status"] == "completed"
    reasons = _reasons(tmp_path / "lean" / "log.csv")
    assert reasons[LOST.start] == "hold" and reasons[LOST.stop - 1] == "no_frames"


def _member_and_alone(module, ps, lose, lean, tmp_path):
    """Members ``ps`` batched (``lose``: a member's index, whose frames :data:`LOST` are
    lost, or {member: the frames it loses}) and each alone on run_loop's path: per member
    (same log bytes, same metrics, its batched metrics)."""
    lose = {lose: LOST} if isinstance(lose, int) else lose
    ws = [_world(module, p, lose.get(i, False)) for i, p in enumerate(ps)]
    paths = [tmp_path / f"e{i}.csv" for i in range(len(ps))]
    ens = Ensemble(module, ps, worlds=ws, lean=lean)
    assert (ens.lean_refusal() == "") == lean
    got = ens.run(log_paths=paths)
    out = []
    for i, p in enumerate(ps):
        d = tmp_path / f"alone{i}"
        run_scenario(module, p, d, plant=_world(module, p, lose.get(i, False)), plots=False,
                     screenshots_s=(), lean=False)
        alone = {k: v for k, v in json.loads((d / "metrics.json").read_text()).items()
                 if k not in MACHINE}
        mine = {k: v for k, v in jsonable(got[i].metrics).items() if k not in MACHINE}
        out.append((paths[i].read_bytes() == (d / "log.csv").read_bytes(), mine == alone,
                    got[i].metrics))
    return out


@pytest.mark.parametrize("lean", [True, False])
def test_an_ensemble_member_that_loses_frames_is_its_run_alone(lean, tmp_path):
    module = get("setup1")
    base = override(module.default_params(), {"task.duration_s": 2.0})
    ps = [override(base, {"sim.seed": s, "control.kp_per_c": -2.0 - 0.1 * s}) for s in range(3)]
    for same_log, same_metrics, m in _member_and_alone(module, ps, 0, lean, tmp_path):
        assert same_log and same_metrics and m["status"] == "completed"


# stacked controllers and maps with per-member state beyond PI + FF's: the Kalman filter
# (entries sharing a covariance and tick times: split where a member holds), the actuator
# array's allocation (warm start, wall sides, the law's cache: left as they were); members
# losing frames at different times (several splits); from jit.THRESHOLD members numba's ticks
# (there the members' nominal marbles in two sets: two filters, _KalmanGroups, each split)
STACKED = [
    ("setup1", 2.0, {"observer.kind": "kalman"}, 3, True),
    ("setup1", 2.0, {"observer.kind": "kalman"}, 3, False),
    ("setup1", 2.0, {"observer.kind": "kalman", "control.kind": "lqi"}, 8, True),
    ("two-marbles", 1.5, {"observer.kind": "kalman", "control.kind": "pid"}, 3, True),
    ("two-marbles", 1.5, {"observer.kind": "kalman", "control.kind": "mpc"}, 3, True),
    ("three-marbles", 1.5, {}, 8, True),
    ("three-marbles", 1.5, {"observer.kind": "kalman", "control.kind": "smc"}, 3, True),
]


@pytest.mark.parametrize(("name", "duration_s", "sets", "members", "lean"), STACKED)
def test_a_stacked_member_that_loses_frames_alone_is_its_run_alone(
        name, duration_s, sets, members, lean, tmp_path):
    """A member whose frames are lost while the others tick holds as its run alone (the
    last command, then the safe one); every member's log and metrics are its run alone's.
    (On main such a member ended, failed: "its stacked controller (a Kalman filter) or map
    (an actuator array's) cannot hold it alone".)"""
    module = get(name)
    base = override(module.default_params(), {"task.duration_s": duration_s, **sets})
    vol = base.marble.volume_m3
    ps = [override(base, {"sim.seed": s, "marble.volume_m3": vol * (1 + 0.05 * (s % 2)
                                                                   * (members > 3))})
          for s in range(members)]
    lose = {0: LOST, members - 1: range(35, 37)}
    for i, (same_log, same_metrics, m) in enumerate(
            _member_and_alone(module, ps, lose, lean, tmp_path)):
        assert m["status"] == "completed" and (same_log, same_metrics) == (True, True), i
    for i, lost in lose.items():
        reasons = _reasons(tmp_path / f"e{i}.csv")
        assert reasons[lost.start] == "hold" and reasons[lost.stop - 1] == (
            "no_frames" if len(lost) > 1 else "hold")


def test_the_rendered_camera_is_not_batched_and_the_note_says_so():
    """Both ensemble paths measure the plain camera model's frames: a rendered camera (its
    tracker, its dropped frames) was measured as the truth on the per-tick path."""
    module = get("setup1")
    p = override(module.default_params(), {"camera.model": "rendered",
                                           "camera.drop_prob": 0.2})
    with pytest.raises(ConfigError, match="camera.model 'rendered'"):
        Ensemble(module, [p, p])
    assert "runs member by member (camera.model 'rendered'" in batching_note(module, p)
