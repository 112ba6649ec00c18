"""``--live`` without ``--pace`` on the lean loop (issue 15's C loop): the same run, the page
fed a chunk at a time, the Stop from the page on the same path as Ctrl-C."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from sandbox.tasks import get
from sandbox.tasks.runner import resolve_params, run_scenario
from sandbox.view.live import LiveFeed, LiveHook, RowLog


def _watched_hook(frames: dict[int, np.ndarray]) -> LiveHook:
    """A hook with a page connected that wants every frame it can get (a clock that moves a
    second per reading); the frames made are kept by tick."""
    feed = LiveFeed(name="setup1", scenario="setup1", controlled=[0], n_marbles=1,
                    frame_hz=1e9)
    feed.viewers = 1
    feed.push_frame = lambda k, t_s, wall_s, img: frames.__setitem__(int(k), img)  # type: ignore[method-assign]
    now = [0.0]

    def clock() -> float:
        now[0] += 1.0
        return now[0]

    hook = LiveHook(feed, clock=clock)
    hook.realtime = True  # no frame budget: a frame wherever the loop offers one
    return hook


@pytest.mark.slow  # several seconds: handed out first (tests/conftest.py)
def test_live_on_the_lean_loop_is_the_same_run_and_feeds_the_page_the_same(tmp_path):
    m = get("setup1")
    p = resolve_params(m, duration_s=12.0)  # 361 ticks: chunks end at ticks 255 and 360
    plain = run_scenario(m, p, tmp_path / "plain", plots=False, screenshots_s=())
    lean_frames: dict[int, np.ndarray] = {}
    loop_frames: dict[int, np.ndarray] = {}
    hook = _watched_hook(lean_frames)
    lean = run_scenario(m, p, tmp_path / "lean", plots=False, screenshots_s=(), live=hook)
    loop_hook = _watched_hook(loop_frames)
    loop = run_scenario(m, p, tmp_path / "loop", plots=False, screenshots_s=(),
                        live=loop_hook, lean=False)
    # the run is the same bytes with and without --live
    log = (tmp_path / "plain" / "log.csv").read_bytes()
    assert (tmp_path / "lean" / "log.csv").read_bytes() == log
    assert (tmp_path / "loop" / "log.csv").read_bytes() == log
    assert lean.rows == plain.rows == loop.rows
    # the lean run's feed holds chunks of columns; read back they are run_loop's rows
    rows = hook.feed.rows
    assert isinstance(rows, RowLog) and len(rows) == 361 == len(loop_hook.feed.rows)
    assert rows[:] == loop_hook.feed.rows[:] == plain.rows
    assert rows[255] == plain.rows[255] and rows[-1] == plain.rows[-1]
    assert rows[250:260] == plain.rows[250:260]
    # ... and the page's binary rows from the columns equal those from the dicts
    cols = [c for c in rows.keys() if c not in ("reason", "events")]
    for a, b in ((0, 361), (100, 300), (250, 256), (360, 361)):
        v1, e1 = rows.values(a, b, cols)
        v2, e2 = loop_hook.feed.rows.values(a, b, cols)
        assert v1.shape == (b - a, len(cols)) and v1.tobytes() == v2.tobytes()
        assert e1 == e2
    # a frame at each chunk's last tick, the per-tick loop's frame of that tick, pixel for pixel
    assert sorted(lean_frames) == [255, 360]
    for k, img in lean_frames.items():
        assert img.shape == loop_frames[k].shape and np.array_equal(img, loop_frames[k])
    assert not np.array_equal(lean_frames[255], lean_frames[360])


def test_a_stop_from_the_page_ends_a_lean_run_like_ctrl_c(tmp_path, monkeypatch):
    pytest.importorskip("aiohttp")
    from sandbox.cli import main

    blocks: list[int] = []
    feeds: list[LiveFeed] = []
    real = LiveHook.on_block

    def on_block(self, n, make, tick_at_end):  # the page's Stop, as the server calls it
        real(self, n, make, tick_at_end)
        blocks.append(len(self.feed.rows))
        if len(blocks) == 3:
            feeds.append(self.feed)
            assert self.feed.request_stop()

    monkeypatch.setattr(LiveHook, "on_block", on_block)
    monkeypatch.setattr("sandbox.tasks.lean.CHUNK_TICKS", 10)
    out = tmp_path / "o"
    rc = main(["run", "setup1", "--live", "--view-port", "0", "--duration", "60", "--out",
               str(out), "--quiet", "--no-plots"])
    assert rc == 130 and 3 <= len(blocks) <= 4  # stopped within a chunk of the request
    m = json.loads((out / "metrics.json").read_text())
    assert m["interrupted"] is True and m["stopped_by"] == "viewer_stop"
    with (out / "log.csv").open() as fh:
        logged = list(csv.DictReader(fh))
    t = np.array([float(r["t_s"]) for r in logged])
    assert blocks[2] <= len(logged) <= blocks[2] + 10  # the rows up to the Stop, a chunk
    assert np.all(np.diff(t) > 0) and len(feeds[0].rows) == len(logged)  # the page: all
    assert all(None not in r.values() for r in logged)
    assert m["sim_s"] == float(logged[-1]["t_s"])


def test_a_fast_run_shows_its_first_frame_late_and_its_last_tick_at_the_end():
    """Without --pace the page's first frame comes 1 / UNPACED_FRAME_HZ after the start (a
    short run does not pay for showing one), and the page gets the pool at the last tick."""
    from types import SimpleNamespace

    from sandbox.view.live import UNPACED_FRAME_HZ

    def hook_for(realtime: bool):
        made: list[int] = []
        feed = LiveFeed(name="x", scenario="x", controlled=[0], n_marbles=1)
        feed.viewers = 1
        now = [100.0]
        hook = LiveHook(feed, framer=lambda tick: made.append(tick.k) or np.zeros((2, 2, 3)),
                        clock=lambda: now[0])
        hook.realtime = realtime
        hook.begin()
        return hook, made, now

    hook, made, now = hook_for(False)
    gap = 1.0 / UNPACED_FRAME_HZ
    for k in range(10):  # 10 ticks within the first gap: no frame
        now[0] += 0.9 * gap / 10
        hook.on_tick(SimpleNamespace(k=k, t_s=k / 30))
    assert made == []
    now[0] += 0.2 * gap
    hook.on_tick(SimpleNamespace(k=10, t_s=10 / 30))
    assert made == [10]  # then at the bounded rate
    hook.on_tick(SimpleNamespace(k=11, t_s=11 / 30))
    hook.end_frame()
    assert made == [10, 11] and hook.feed.frame.k == 11  # the last tick, at the end
    hook.feed.viewers = 0
    hook.end_frame()
    assert made == [10, 11]  # nobody watching: nothing made
    rig, made_rt, _ = hook_for(True)  # paced, or the rig: frames from the first tick on
    rig.on_tick(SimpleNamespace(k=0, t_s=0.0))
    rig.end_frame()
    assert made_rt == [0]
