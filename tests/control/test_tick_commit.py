"""A tick is recorded whole or not at all (:class:`sandbox.control.loop.TickGuard`): a real
SIGINT raised at each point of a tick's bookkeeping (``signal.raise_signal`` from inside the
call, so the point is exact, not a matter of timing) ends the run with that tick's row in the
log and in the rows the metrics read, its events and its supervisor's step events, never one
without the other. On main a signal there cut the row while the events (the sequencer's
``step_done`` of that tick) were already in ``metrics.json``, or lost a chunk of the lean
loop's rows from the log that the metrics counted."""

from __future__ import annotations

import csv
import json
import signal

import pytest

from sandbox.params import override
from sandbox.protocol import Protocol
from sandbox.protocol.runtime import Sequencer, protocol_params, run_protocol
from sandbox.tasks import get
from sandbox.tasks.runner import run_scenario

SHORT = {
    "setup": 1,
    "marbles": [{"id": "fm", "kind": "ferrofluid", "x_m": 0.0}],
    "steps": [{"do": "move", "marble": "fm", "to_m": 0.004, "speed_m_s": 0.004,
               "on_schedule": True},
              {"do": "hold", "duration_s": 0.5}],
}
K = 30  # the move's planned end, t = 1 s: the tick of its step_done and the hold's start


@pytest.fixture(autouse=True)
def _sigint_raises():
    """SIGINT as a terminal's Ctrl-C (a suite started in the background ignores it)."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


def _at(k_now, k):
    if k_now() == k:
        signal.raise_signal(signal.SIGINT)


def _consistent(out, last_k, period=1 / 30):
    """The folder's log ends at tick ``last_k``; the metrics read those rows and the events
    of those ticks, no more and no less."""
    with open(out / "log.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    m = json.loads((out / "metrics.json").read_text())
    assert len(rows) == last_k + 1
    t_last = float(rows[-1]["t_s"])
    assert m["interrupted"] and m["status"] == "interrupted"
    assert m["sim_s"] == t_last and abs(t_last - last_k * period) < 1e-9
    logged = [e for r in rows for e in r["events"].split(";") if e]
    assert [e["kind"] for e in m["events"]] == logged
    steps = [e for e in logged if e.startswith("step_")]
    assert [e["kind"] for e in m.get("step_events", [])] == steps
    return rows, m


POINTS = ["pop_events", "sequencer", "apply", "sink", "stop"]


@pytest.mark.parametrize("point", POINTS)
def test_run_loop_records_the_tick_a_signal_lands_in_whole(point, tmp_path, monkeypatch):
    from sandbox.control import loop

    parsed = Protocol.from_dict(SHORT).check()
    params = protocol_params(parsed, seed=0)
    from sandbox.protocol.runtime import make_world

    world = make_world(parsed, params)
    tick_k = {"k": -1}
    call = Sequencer.__call__

    def seq(self, tick):
        tick_k["k"] = tick.k
        r = call(self, tick)
        if point == "sequencer":
            _at(lambda: tick.k, K)  # after it noted the step's end and started the next
        return r

    monkeypatch.setattr(Sequencer, "__call__", seq)
    if point == "pop_events":
        pop = world.pop_events

        def popped():
            ev = pop()
            _at(lambda: round(world.t_s * 30), K)
            return ev

        world.pop_events = popped
    elif point == "apply":
        apply = world.apply

        def applied(cmd):
            apply(cmd)
            _at(lambda: tick_k["k"], K)

        world.apply = applied
    elif point == "sink":
        log = loop.CsvLog.__call__

        def logged(self, row):
            log(self, row)
            _at(lambda: round(row["t_s"] * 30), K)

        monkeypatch.setattr(loop.CsvLog, "__call__", logged)
    elif point == "stop":
        stop = Sequencer.stop

        def stopped(self, tick):
            why = stop(self, tick)
            _at(lambda: tick.k, K)
            return why

        monkeypatch.setattr(Sequencer, "stop", stopped)
    with pytest.raises(KeyboardInterrupt):
        run_protocol(parsed, params, tmp_path, plant=world, plots=False)
    rows, m = _consistent(tmp_path, K)
    assert rows[-1]["events"] == "step_done;step_started"
    assert [s["status"] for s in m["protocol"]["steps"]] == ["done", "interrupted"]


def test_the_lean_loop_records_the_tick_a_signal_lands_in_whole(tmp_path, monkeypatch):
    """carry on the lean loop: the signal inside its sequencer's call on the tick of the
    attach (the fetch done, the carry started)."""
    module = get("carry")
    params = override(module.default_params(), {"task.duration_s": 15.0})
    call = Sequencer.__call__
    k_attach = 433  # (the attach's tick in this run: its log's events say so)

    def seq(self, tick):
        r = call(self, tick)
        _at(lambda: tick.k, k_attach)
        return r

    monkeypatch.setattr(Sequencer, "__call__", seq)
    with pytest.raises(KeyboardInterrupt):
        run_scenario(module, params, tmp_path, plots=False, screenshots_s=(), lean=True)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["kernel"] == "lean"
    rows, _ = _consistent(tmp_path, k_attach)
    assert rows[-1]["events"] == "attach;step_done;step_started"


def test_a_signal_in_the_lean_loop_s_log_write_loses_no_row(tmp_path, monkeypatch):
    """setup1 on the lean loop: the signal while its first chunk of rows is being written
    (CHUNK_TICKS rows): the chunk on disk, the metrics of those rows."""
    import sandbox.ensemble as ensemble
    from sandbox.tasks.lean import CHUNK_TICKS

    module = get("setup1")
    params = override(module.default_params(), {"task.duration_s": 20.0})
    write = ensemble._LogColumns.write

    def written(self, fh, header):
        signal.raise_signal(signal.SIGINT)  # (noted: the rows go on being written)
        write(self, fh, header)

    monkeypatch.setattr(ensemble._LogColumns, "write", written)
    with pytest.raises(KeyboardInterrupt):
        run_scenario(module, params, tmp_path, plots=False, screenshots_s=(), lean=True)
    _consistent(tmp_path, CHUNK_TICKS - 1)
