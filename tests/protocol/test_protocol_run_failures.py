"""A single ``sandbox protocol run FILE`` that fails part way: the failure recorded in its
folder (``metrics.json``'s ``status`` ``failed`` with the error's line, the log up to the
failure, the step it was in), one line on stderr naming the error and the folder, exit 1,
never a traceback; and what in the sequencer could raise mid-run: a path planned from a lost
frame (a step failure with its reason now) or a motion shorter than the clock's resolution
(a jump now, not a ``t1_s`` error)."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
from short_protocol import SHORT  # tests/ is on sys.path (tests/conftest.py)

from sandbox.cli import main
from sandbox.protocol import Protocol
from sandbox.protocol.runtime import make_world, protocol_params, run_protocol


def _rows(path):
    with open(path / "log.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_a_sequencer_that_raises_is_one_line_exit_1_and_its_folder_records_it(
        tmp_path, capsys, monkeypatch):
    """(On main this escaped as a RuntimeError traceback.)"""
    from sandbox.protocol.runtime import Sequencer

    call = Sequencer.__call__

    def failing(self, tick):
        if tick.k >= 20:
            raise RuntimeError("the sequencer failed\nsecond line")
        return call(self, tick)

    monkeypatch.setattr(Sequencer, "__call__", failing)
    f = tmp_path / "p.toml"
    f.write_text(SHORT)
    out = tmp_path / "out"
    assert main(["protocol", "run", str(f), "--seed", "3", "--no-plots", "--quiet", "--out",
                 str(out)]) == 1
    err = capsys.readouterr().err
    assert err == (f"sandbox: error: RuntimeError: the sequencer failed (partial log (20 ticks, "
                   f"to t = 0.633 s) and metrics in {out})\n")
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "failed" and m["error"] == "RuntimeError: the sequencer failed"
    assert m["ticks"] == 20 and m["protocol"]["status"] == "failed"
    assert len(_rows(out)) == 20  # ticks 0..19: the rows before the failing tick, all kept


FETCH = {
    "setup": 3,
    "marbles": [{"id": "fm", "kind": "ferrofluid", "x_m": 0.0},
                {"id": "lm", "kind": "liquid", "x_m": 0.02}],
    "steps": [{"do": "hold", "duration_s": 0.2},
              {"do": "fetch", "marble": "fm", "target": "lm", "speed_m_s": 0.004}],
}


def test_a_fetch_whose_target_is_not_measured_at_its_start_fails_with_why(tmp_path):
    """A fetch plans its path to the contact point from the target's measurement at its
    start; a lost frame there (NaN, as the rendered camera's dropped frames) gave a path to
    NaN and a ``t1_s = nan`` ParameterError mid-run (exit 2, as if bad input). Now the step
    fails with its reason (its ``on_failure`` decides), the run ends as a failed protocol."""
    parsed = Protocol.from_dict(FETCH).check()
    params = protocol_params(parsed, {"task.duration_s": 2.0}, seed=0)
    world = make_world(parsed, params)
    measure = world.measure

    def lost_at_the_fetch(*a, **kw):
        m = measure(*a, **kw)
        if 0.19 < world.t_s < 0.25:  # the frames around the fetch's start (0.2 s)
            x = np.array(m.x_m, float)
            x[1] = math.nan
            m = type(m)(t_s=m.t_s, x_m=x, valid=m.valid, y_m=m.y_m)
        return m

    world.measure = lost_at_the_fetch
    res = run_protocol(parsed, params, tmp_path, plant=world, plots=False)
    steps = res.metrics["protocol"]["steps"]
    assert [s["status"] for s in steps] == ["done", "failed"]
    assert steps[1]["reason"] == "'lm' not measured at the step's start (a lost frame)"
    assert res.metrics["status"] == "failed"


TINY = """name = "tiny"
setup = 1

[[marbles]]
id = "fm"
kind = "ferrofluid"
x_m = 0.0

[[steps]]
do = "hold"
duration_s = 0.5

[[steps]]
do = "move"
marble = "fm"
to_m = 1e-20
speed_m_s = 0.01
"""


def test_a_motion_shorter_than_the_clock_s_resolution_is_a_jump(tmp_path, capsys):
    """1e-20 m at 0.01 m/s from t = 0.5 s: t0 + duration == t0 in floating point; the check
    and the run raised ``t1_s = 0.5 s is invalid: allowed > t0_s = 0.5 s`` (exit 2, naming no
    key of the protocol). Now it is a jump of the set-point at the step's start."""
    f = tmp_path / "tiny.toml"
    f.write_text(TINY)
    assert main(["protocol", "check", str(f), "--no-plots", "--out", str(tmp_path / "c")]) == 0
    assert main(["protocol", "run", str(f), "--no-plots", "--quiet", "--out",
                 str(tmp_path / "r")]) == 0
    m = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert m["protocol"]["status"] == "completed"
    assert [s["status"] for s in m["protocol"]["steps"]] == ["done", "done"]
    assert "error" not in capsys.readouterr().err


def test_sandbox_run_that_fails_part_way_is_one_line_and_exit_1_too(tmp_path, capsys,
                                                                    monkeypatch):
    """The same for ``sandbox run`` (one definition: sandbox.cli.run.run_in_folder): a
    controller of the user's that raises after 0.5 s (on main: its traceback)."""
    from sandbox.control import controller

    class Buggy:
        def __init__(self, params, *, n=1, actuation_map=None, trajectories=None):
            self.n = n

        def update(self, t_s, x_m, x_d_m, v_d_m_s, a_d_m_s2):
            if t_s > 0.5:
                raise ZeroDivisionError("in my controller")
            return np.zeros(self.n)

        def saturation(self, desired_n, achieved_n, saturated=True):
            pass

        def reset(self):
            pass

    monkeypatch.setitem(controller.CONTROLLERS, "buggy", Buggy)
    out = tmp_path / "run"
    assert main(["run", "setup1", "--duration", "1", "--no-plots", "--quiet", "--set",
                 "control.kind=buggy", "--out", str(out)]) == 1
    assert capsys.readouterr().err == (
        f"sandbox: error: ZeroDivisionError: in my controller (partial log (16 ticks, to "
        f"t = 0.500 s) and metrics in {out})\n")
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "failed" and len(_rows(out)) == 16
