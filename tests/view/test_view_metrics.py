"""The live page's metrics: computed by the server with sandbox.control.metrics (the one
definition metrics.json uses) over the rows so far, and pushed over the websocket."""

from __future__ import annotations

import asyncio
import json
import math
import threading
import time

import numpy as np
import pytest

from sandbox.control.metrics import (
    actuator_ranges,
    energy_from_rows,
    saturated_fraction,
    tracking,
)
from sandbox.tasks import get
from sandbox.tasks.runner import jsonable as json_safe
from sandbox.tasks.runner import resolve_params, run_scenario
from sandbox.view.live import LiveFeed, LiveHook, LiveMetrics


@pytest.fixture(scope="module")
def setup3_rows(tmp_path_factory):
    """A 6 s setup3 run's rows (two servos and the coil), some marked supervised and one
    error missing: every branch of the metrics' rules is taken."""
    m = get("setup3")
    r = run_scenario(m, resolve_params(m, duration_s=6.0),
                     tmp_path_factory.mktemp("m") / "run", plots=False, screenshots_s=())
    rows = [dict(row) for row in r.rows]
    for row in rows[40:60]:
        row["supervised"] = True
    rows[70]["err0_m"] = math.nan
    rows[71]["saturated"] = True
    return rows


def _expected(rows, controlled, em):
    summary, per = tracking(rows, controlled)
    e = energy_from_rows(rows, em["resistance_ohm"], em["servo_hold_w"],
                         em["servo_move_j_per_deg"])
    return json_safe({"live_rows": len(rows), "live_t_s": rows[-1]["t_s"], **summary,
                      "marbles": per, "energy_estimate_j": e.pop("total"),
                      "energy_estimate_by_actuator_j": e,
                      "actuators": actuator_ranges(rows),
                      "saturated_fraction": saturated_fraction(rows)})


def test_the_metrics_on_columns_are_those_on_the_rows_bit_for_bit(setup3_rows):
    rows = setup3_rows
    cols = {k: np.array([float(r[k]) for r in rows]) for k in rows[0]
            if k not in ("reason", "events")}
    assert tracking(cols, [0]) == tracking(rows, [0])
    assert actuator_ranges(cols) == actuator_ranges(rows)
    assert energy_from_rows(cols, 3.1, 0.2, 1e-3) == energy_from_rows(rows, 3.1, 0.2, 1e-3)
    assert saturated_fraction(cols) == saturated_fraction(rows)
    assert {"coil", "magnet1", "magnet2"} <= set(energy_from_rows(cols, 3.1, 0.2, 1e-3))
    # the supervised ticks and the missing error are left out (the rule, not a no-op)
    plain = tracking([{**r, "supervised": False} for r in rows], [0])
    assert plain[0]["mae_mm"] != tracking(rows, [0])[0]["mae_mm"]


def test_live_metrics_follow_the_rows_as_they_come(setup3_rows):
    """The rows messages' values offered in pieces (past the buffer's first capacity, 1024
    rows), at any row count, give the functions on the rows so far; a resend (another
    page's) is ignored; the rate is bounded (a clock that does not move: no recomputation)."""
    feed = LiveFeed(name="setup3", scenario="setup3", controlled=[0], n_marbles=1)
    em = {"resistance_ohm": 2.5, "servo_hold_w": 0.3, "servo_move_j_per_deg": 2e-3}
    now = [0.0]
    lm = LiveMetrics(feed, lambda: em, clock=lambda: now[0])
    assert lm.latest() is None
    rows = setup3_rows + [dict(setup3_rows[-1], t_s=setup3_rows[-1]["t_s"] + k / 30)
                          for k in range(1, 1000)]
    for r in rows:
        feed.push_row(r)
    cols = [c for c in feed.rows.keys() if c not in ("reason", "events")]

    def offer(a: int, b: int) -> None:
        lm.offer(a, cols, feed.rows.values(a, b, cols)[0])

    done = 0
    for n in (1, 7, 50, 1100, 1150):
        offer(done, n)
        offer(0, 3)  # a second page from the start: ignored
        done = n
        got = lm.latest(force=True)
        assert got == _expected(rows[:n], [0], em), n
        json.dumps(got, allow_nan=False)
    offer(done, done + 5)
    assert lm.latest()["live_rows"] == 1150  # not due: the last result
    now[0] += 0.5
    assert lm.latest()["live_rows"] == 1155


def test_the_page_is_pushed_the_metrics_of_sandbox_control_metrics_over_its_rows(tmp_path):
    """A paced live run with a websocket client: every metrics message is the functions of
    sandbox.control.metrics on the run's first ``live_rows`` rows (the energy estimated with
    the run's params.json), several came while the run went, each over more rows."""
    aiohttp = pytest.importorskip("aiohttp")
    from sandbox.view.server import Viewer

    feed = LiveFeed(name="carry", scenario="carry", controlled=[0], n_marbles=2)
    viewer = Viewer(feed=feed, port=0).start()
    got: list[dict] = []
    final: list[dict] = []

    async def page():
        async with aiohttp.ClientSession() as s, s.ws_connect(
                f"ws://127.0.0.1:{viewer.port}/ws") as ws:
            async for msg in ws:
                if msg.type != aiohttp.WSMsgType.TEXT:
                    continue
                m = json.loads(msg.data)
                if m["type"] == "metrics":
                    got.append(m["metrics"])
                elif m["type"] == "status" and m["state"] == "finished":
                    final.append(m)
                    return

    th = threading.Thread(target=lambda: asyncio.run(page()), daemon=True)
    th.start()
    deadline = time.monotonic() + 20
    while feed.viewers < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    module = get("carry")
    params = resolve_params(module, duration_s=10.0)
    r = run_scenario(module, params, tmp_path / "run", plots=False, screenshots_s=(),
                     live=LiveHook(feed, pace=8.0))  # 301 rows in 1.25 s
    feed.end("finished")
    th.join(20)
    viewer.stop(0.5)
    assert final and got
    pj = json.loads((tmp_path / "run" / "params.json").read_text())["params"]
    em = {"resistance_ohm": pj["coil"]["resistance_ohm"],
          "servo_hold_w": pj["magnets"]["servo_hold_w"],
          "servo_move_j_per_deg": pj["magnets"]["servo_move_j_per_deg"]}
    for m in got:
        assert m == _expected(r.rows[:m["live_rows"]], [0], em)
    assert len(r.rows) == 301 and len(got) >= 2  # at most every 0.5 s of the 1.25 s
    assert [m["live_rows"] for m in got] == sorted({m["live_rows"] for m in got})
    assert got[-1]["live_rows"] <= len(r.rows) and got[-1]["live_rows"] > 30
