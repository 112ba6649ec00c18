"""The sequencer's quiet ticks (``Sequencer.quiet_until_s``): a tick without events before the
running step's clock end or deadline is skipped, and the run is the same bytes as when the
sequencer decides every tick."""

from __future__ import annotations

import json
import math

from sandbox.protocol import Protocol
from sandbox.protocol.runtime import Sequencer, protocol_params, run_protocol

DOC = {
    "setup": 3,
    "marbles": [{"id": "fm", "kind": "ferrofluid", "x_m": 0.0},
                {"id": "lm", "kind": "liquid", "x_m": 0.03}],
    "steps": [
        {"do": "move", "marble": "fm", "to_m": -0.004, "speed_m_s": 0.002},  # waits for tol_m
        {"do": "hold", "marble": "fm", "duration_s": 0.5},
        {"do": "wait", "duration_s": 0.3},
        {"do": "move", "marble": "fm", "to_m": 0.0, "speed_m_s": 0.002, "on_schedule": True},
        {"do": "fetch", "marble": "fm", "target": "lm", "speed_m_s": 0.0005, "timeout_s": 0.7,
         "on_failure": "skip"},
    ],
}


def _run(tmp_path, name, monkeypatch, every_tick):
    orig = Sequencer.__call__
    seen = {"quiet": 0, "ticks": 0}

    def call(self, tick):
        seen["ticks"] += 1
        if tick.t_s < self.quiet_until_s and not tick.events:
            seen["quiet"] += 1
        if every_tick:
            self.quiet_until_s = -math.inf  # the sequencer decides on this tick again
        return orig(self, tick)

    monkeypatch.setattr(Sequencer, "__call__", call)
    parsed = Protocol.from_dict(DOC).check()
    out = tmp_path / name
    run_protocol(parsed, protocol_params(parsed, seed=0), out, plots=False)
    monkeypatch.setattr(Sequencer, "__call__", orig)
    m = json.loads((out / "metrics.json").read_text())
    for k in ("wall_s", "realtime_factor"):
        m.pop(k, None)
    return (out / "log.csv").read_bytes(), m, seen


def test_quiet_ticks_are_skipped_and_change_no_byte(tmp_path, monkeypatch):
    log_q, m_q, seen = _run(tmp_path, "quiet", monkeypatch, every_tick=False)
    log_e, m_e, _ = _run(tmp_path, "every", monkeypatch, every_tick=True)
    assert m_q["protocol"]["status"] == "completed"
    assert [s["status"] for s in m_q["protocol"]["steps"]] == [
        "done", "done", "done", "done", "skipped"]
    assert seen["quiet"] > 0.7 * seen["ticks"]  # most ticks are skipped
    assert log_q == log_e
    assert m_q == m_e
