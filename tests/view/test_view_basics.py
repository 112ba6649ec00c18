"""The viewer without a browser: run folders read back, pool frames, the live feed, the Stop
token, bad input (one line, exit 2)."""

from __future__ import annotations

import csv
import json
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request

import cv2
import numpy as np
import pytest
from _view_helpers import ENV, sandbox_cmd

from sandbox.errors import ConfigError


def dark_centroid_px(img: np.ndarray) -> tuple[float, float]:
    """Centroid of the ferrofluid marble's dark pixels below the text line, (u, v) px."""
    m = img.max(axis=2) < 60
    m[:30] = False  # the text line at the top is dark too
    v, u = np.nonzero(m)
    assert u.size > 20
    return float(u.mean()), float(v.mean())


def test_frame_rerendered_from_the_log_puts_the_marble_where_the_run_had_it(carry_run):
    from sandbox.view.rundir import RunDir

    run = RunDir(carry_run)
    shot = cv2.imread(str(carry_run / "screenshot_18s.png"))
    img = run.frame(18.0)
    assert img.shape == shot.shape
    u_shot, v_shot = dark_centroid_px(shot)
    u, v = dark_centroid_px(img)
    assert abs(u - u_shot) < 0.5 and abs(v - v_shot) < 1.0
    # and it moves with the log: 1 mm of the marble's x is a * 1 mm pixels
    from sandbox.world.render import default_view_m, pixel_mapping

    world, _ = run._template_world()
    a, _ = pixel_mapping(img.shape[1], img.shape[0], default_view_m(world))
    k0, k1 = run.index_at(5.0), run.index_at(15.0)
    dx_m = run.data["x0_true_m"][k1] - run.data["x0_true_m"][k0]
    du = dark_centroid_px(run.frame(15.0))[0] - dark_centroid_px(run.frame(5.0))[0]
    assert du == pytest.approx(a * dx_m, abs=0.5)


def test_series_events_and_summary(carry_run):
    from sandbox.view.rundir import RunDir

    run = RunDir(carry_run)
    m = json.loads((carry_run / "metrics.json").read_text())
    with open(carry_run / "log.csv") as fh:
        rows = list(csv.DictReader(fh))
    s = run.series()
    assert len(s["t_s"]) == len(rows) == run.summary()["n_ticks"]
    assert s["x0_true_m"][100] == float(rows[100]["x0_true_m"])
    ev = run.events()
    att = [e for e in ev if e["kind"] == "attach"]
    assert len(att) == 1 and att[0]["t"] == pytest.approx(m["attached_at_s"])
    assert run.controlled == [0] and run.n_marbles == 2
    assert run.index_at(-1.0) == 0 and run.index_at(1e9) == len(rows) - 1


def test_not_a_run_dir_is_a_one_line_error(tmp_path):
    from sandbox.view.rundir import RunDir

    with pytest.raises(ConfigError, match="not a folder"):
        RunDir(tmp_path / "nope")
    with pytest.raises(ConfigError, match="not a run directory"):
        RunDir(tmp_path)
    r = subprocess.run(sandbox_cmd("view", str(tmp_path)), capture_output=True, text=True,
                       env=ENV, timeout=60)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "not a run directory" in r.stderr


def test_port_in_use_and_missing_extra(carry_run, monkeypatch, capsys):
    from sandbox.cli import main

    pytest.importorskip("aiohttp")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        assert main(["view", str(carry_run), "--port", str(port)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"--port {port}: in use" in err[0]
        assert main(["run", "setup1", "--live", "--view-port", str(port), "--duration", "1",
                     "--out", str(carry_run.parent / "x"), "--quiet"]) == 2
        assert "in use" in capsys.readouterr().err
        assert not (carry_run.parent / "x").exists()  # nothing ran
    monkeypatch.setitem(sys.modules, "aiohttp", None)  # the [view] extra is not installed
    assert main(["view", str(carry_run), "--port", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "[view] extra" in err[0]
    assert main(["run", "setup1", "--pace", "1", "--duration", "1", "--quiet"]) == 2
    assert "--pace: only with --live" in capsys.readouterr().err


def test_live_hook_drops_frames_for_the_viewer_never_rows():
    from types import SimpleNamespace

    from sandbox.view.live import LiveFeed, LiveHook

    feed = LiveFeed(name="x", scenario="x", controlled=[0], n_marbles=1, frame_hz=10.0)
    now = [0.0]
    slept: list[float] = []
    made: list[int] = []

    def framer(tick):
        made.append(tick.k)
        return np.zeros((2, 2, 3), np.uint8)

    hook = LiveHook(feed, pace=2.0, framer=framer, clock=lambda: now[0],
                    sleep=lambda dt: (slept.append(dt), now.__setitem__(0, now[0] + dt)))
    for k in range(60):  # 2 s of ticks at 30 Hz, at pace 2: 1 s of wall time
        tick = SimpleNamespace(k=k, t_s=k / 30)
        if k == 30:
            feed.viewers = 1  # a page connects half way
        hook.on_tick(tick)
        hook.on_row({"t_s": k / 30})
    assert len(feed.rows) == 60
    assert now[0] == pytest.approx(59 / 30 / 2.0)  # paced: t_s / pace of wall time
    assert made and min(made) >= 30  # no frame is made while nobody watches
    assert 4 <= len(made) <= 6  # ~0.5 s at <= 10 frames per wall second
    assert feed.frame is not None and feed.frame.k == made[-1]


def test_live_sim_stop_needs_the_token_then_stops_like_ctrl_c(tmp_path, procs):
    pytest.importorskip("aiohttp")
    out = tmp_path / "run"
    p = procs(sandbox_cmd("run", "setup1", "--duration", "600", "--live", "--pace", "2",
                          "--view-port", "0", "--out", str(out), "--quiet", "--no-plots"))
    url = p.url()
    base, _, token = url.partition("/?token=")
    assert len(token) >= 20

    def post(path: str, origin: str | None = base) -> int:
        headers = {"Origin": origin} if origin else {}
        try:
            with urllib.request.urlopen(urllib.request.Request(base + path, method="POST",
                                                               headers=headers),
                                        timeout=10) as r:
                return r.status
        except urllib.error.HTTPError as e:
            return e.code

    assert post("/api/stop") == 403
    assert post("/api/stop?token=" + "x" * len(token)) == 403
    # the right token, but not from the page: no Origin, or another site's
    assert post("/api/stop?token=" + token, origin=None) == 403
    assert post("/api/stop?token=" + token, origin="http://evil.example") == 403
    def status() -> dict:
        with urllib.request.urlopen(base + "/api/info", timeout=10) as r:
            info = json.loads(r.read())
        assert info["mode"] == "live"
        return info["live"]["status"]

    deadline = time.monotonic() + 30
    while status()["state"] != "running" and time.monotonic() < deadline:
        time.sleep(0.05)
    ticks = status()["ticks"]
    time.sleep(0.3)
    assert p.proc.poll() is None and status()["ticks"] > ticks  # refused: the run goes on
    assert post("/api/stop?token=" + token) == 200
    assert p.proc.wait(20) == 130
    m = json.loads((out / "metrics.json").read_text())
    assert m["interrupted"] is True and m["stopped_by"] == "viewer_stop"
    with open(out / "log.csv") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["t_s"]) for r in rows])
    assert len(rows) > ticks and np.all(np.diff(t) > 0)
    assert all(None not in r.values() for r in rows)  # every row complete
    assert "stopped from the viewer" in "".join(p.err)


def test_all_interfaces_warns(carry_run, procs):
    pytest.importorskip("aiohttp")
    p = procs(sandbox_cmd("view", str(carry_run), "--host", "0.0.0.0", "--port", "0"))
    url = p.url()
    assert url.startswith("http://127.0.0.1:")
    # stderr has its own pump thread: the warning, written before the URL, may land after it
    deadline = time.monotonic() + 10.0
    while not any("warning" in line and "0.0.0.0" in line for line in p.err):
        assert time.monotonic() < deadline, f"no warning on stderr: {''.join(p.err)!r}"
        time.sleep(0.02)
    port = url.split(":")[2].split("/")[0]
    line = p.wait_line(r"http://")  # the URLs it really serves, this machine's name too
    assert f"on all interfaces: also http://{socket.gethostname()}:{port}/" in line
    with urllib.request.urlopen(url + "api/info", timeout=10) as r:
        assert json.loads(r.read())["mode"] == "replay"


def test_a_page_that_never_reads_does_not_hold_up_the_run_or_other_pages(tmp_path):
    """A stalled page (its socket never read) fills its buffers; the run still logs every
    tick, and a second page still gets the rows and the final status."""
    pytest.importorskip("aiohttp")
    import asyncio
    import base64
    import os
    import threading

    import aiohttp

    from sandbox.tasks import get
    from sandbox.tasks.runner import resolve_params, run_scenario
    from sandbox.view.live import LiveFeed, LiveHook
    from sandbox.view.server import Viewer

    feed = LiveFeed(name="carry", scenario="carry", controlled=[0], n_marbles=2,
                    frame_hz=200.0)
    viewer = Viewer(feed=feed, port=0).start()
    stalled = socket.create_connection(("127.0.0.1", viewer.port))
    stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    key = base64.b64encode(os.urandom(16)).decode()
    stalled.sendall(f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{viewer.port}\r\nUpgrade: "
                    f"websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                    "Sec-WebSocket-Version: 13\r\n\r\n"
                    .encode())
    got = {"rows": 0, "frames": 0, "final": None, "t": []}

    async def page():
        async with aiohttp.ClientSession() as s, s.ws_connect(
                f"ws://127.0.0.1:{viewer.port}/ws", compress=15) as ws:
            got["compress"] = ws.compress  # offered by the client, refused by the server
            async for msg in ws:
                if msg.type == aiohttp.WSMsgType.BINARY:
                    head, body = bytes(msg.data).split(b"\n", 1)
                    m = json.loads(head)
                    if m["type"] == "rows":
                        vals = np.frombuffer(body, "<f8").reshape(m["n"], -1)
                        got["t"].extend(vals[:, 0].tolist())
                    else:
                        assert body[:2] == b"\xff\xd8"  # JPEG
                else:
                    m = json.loads(msg.data)
                if m["type"] == "rows":
                    got["rows"] += m["n"]
                elif m["type"] == "frame":
                    got["frames"] += 1
                elif m["type"] == "status" and m["state"] == "finished":
                    got["final"] = m

    th = threading.Thread(target=lambda: asyncio.run(page()), daemon=True)
    th.start()
    deadline = time.monotonic() + 20
    while feed.viewers < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert feed.viewers == 2
    module = get("carry")
    params = resolve_params(module, duration_s=20.0)
    hook = LiveHook(feed)
    r = run_scenario(module, params, tmp_path / "run", plots=False, screenshots_s=(),
                     live=hook)
    feed.end("finished")
    deadline = time.monotonic() + 20
    while got["final"] is None and time.monotonic() < deadline:
        time.sleep(0.02)
    t_stop = time.monotonic()
    viewer.stop(0.5)
    print(f"viewer stopped in {time.monotonic() - t_stop:.2f} s")
    stalled.close()
    th.join(5)
    assert len(r.rows) == 601 == len(feed.rows)  # every tick, whatever the pages do
    assert got["rows"] == 601 and got["final"] is not None
    assert got["compress"] == 0  # no permessage-deflate: no zlib in the run's process
    assert got["t"] == [row["t_s"] for row in r.rows]  # every row, in order, bit for bit
    assert 0 < got["frames"] <= feed.frame.seq  # frames are dropped for the viewer


def test_rig_overlay_circles_the_tracked_marbles_where_the_calibration_puts_them():
    from hardware.emulator import calibration_for
    from sandbox.view.live import draw_tracker_overlay

    w, h = 640, 180
    cal = calibration_for(w, h, (-0.05, 0.05))
    img = np.full((h, w), 200, np.uint8)  # a grey camera frame
    x = np.array([-0.02, 0.015])
    out = draw_tracker_overlay(img, cal, x, np.zeros(2), np.array([0.01]), [0], "t = 1.00 s")
    assert out.shape == (h, w, 3) and img.max() == 200  # drawn on a copy
    red = (out[:, :, 2] > 180) & (out[:, :, 1] < 80)
    red[:30] = False  # the text line
    px = np.asarray(cal.to_px(np.column_stack([x, np.zeros(2)])), float)
    r = 8  # the ring's radius at this width (1.2 % of it); the id label sits above it
    for u, v in px:
        j0, i0 = int(round(u)) - r - 2, int(round(v)) - r + 1
        near = red[i0:int(round(v)) + r + 2, j0:int(round(u)) + r + 3]
        vs, us = np.nonzero(near)
        assert us.size > 20
        assert us.mean() + j0 == pytest.approx(u, abs=1.0)  # a ring around the marble
        assert vs.mean() + i0 == pytest.approx(v, abs=1.5)
        assert not near[r - 3:r + 1, r:r + 4].any()  # ... and not on it
    green = (out[:, :, 1] > 120) & (out[:, :, 0] < 80) & (out[:, :, 2] < 80)
    ug = np.nonzero(green)[1]
    u_d = float(np.asarray(cal.to_px(np.array([[0.01, 0.0]])))[0, 0])
    assert ug.size and abs(ug.mean() - u_d) < 1.5  # the desired-x tick


def _tick(k: int, valid: bool = True, fps: float = 30.0):
    from types import SimpleNamespace

    return SimpleNamespace(k=k, t_s=k / fps, measurement=SimpleNamespace(valid=valid))


def test_frame_recorder_saves_every_kth_frame_in_time_order_and_drops_never_waits(tmp_path):
    import threading

    from sandbox.view.live import FrameRecorder
    from sandbox.view.rundir import RunDir

    def framer(tick):  # a frame whose grey level is its tick number
        return lambda: np.full((24, 32, 3), tick.k, np.uint8)

    rec = FrameRecorder(tmp_path / "frames", framer, every_s=0.1)
    for k in range(61):  # 2 s at 30 Hz; every 4th tick without a new camera frame
        rec.offer(_tick(k, valid=k % 4 != 1))
        rec._q.join()  # ticks 33 ms apart: the worker keeps up
    s = rec.close()
    ts = [t for t, _ in rec.saved]
    assert s["frames_saved"] == len(ts) and s["frames_dropped"] == 0
    assert 19 <= len(ts) <= 21 and ts == sorted(ts)  # ~10 per s of the run
    assert np.all(np.diff(ts) >= 0.05) and np.all(np.diff(ts) < 0.15)
    for t, p in rec.saved:
        assert float(p.stem) == pytest.approx(t, abs=5e-4)
        img = cv2.imread(str(p))
        k = round(t * 30)
        assert k % 4 != 1 and abs(float(img.mean()) - k) < 2  # the frame of that tick
    # a run folder with frames/ shows them at the scrubbed time (at or before it)
    (tmp_path / "params.json").write_text(json.dumps({"scenario": "setup1"}))
    (tmp_path / "log.csv").write_text("t_s,x0_meas_m\n0.0,0.0\n2.0,0.0\n")
    run = RunDir(tmp_path)
    assert run.summary()["recorded_frames"]
    t_want = max(t for t in ts if t <= 1.05)
    assert abs(float(run.frame(1.05).mean()) - round(t_want * 30)) < 2

    # a worker that cannot keep up: offers return at once, the frames are dropped
    gate = threading.Event()

    def slow(tick):
        return lambda: (gate.wait(10), np.zeros((8, 8, 3), np.uint8))[1]

    rec2 = FrameRecorder(tmp_path / "f2", slow, every_s=0.0)
    for k in range(30):
        rec2.offer(_tick(k))
    gate.set()
    s2 = rec2.close()
    assert s2["frames_dropped"] > 0 and s2["frames_saved"] + s2["frames_dropped"] == 30
    # the size limit: nothing more once reached
    rec3 = FrameRecorder(tmp_path / "f3", framer, every_s=0.0, max_bytes=2000)
    for k in range(40):
        rec3.offer(_tick(k))
    s3 = rec3.close()
    assert s3["frames_limit_reached"] and s3["frames_bytes"] <= 2000
    assert 0 < s3["frames_saved"] < 40


def test_live_scrub_back_shows_the_runs_frame_at_that_time(tmp_path):
    """The live page's history: the pool re-rendered from the rows so far is the replay's
    frame at that time (sim), and a rig run's recorded frame at or before it."""
    pytest.importorskip("aiohttp")
    from sandbox.tasks import get
    from sandbox.tasks.runner import resolve_params, run_scenario
    from sandbox.view.live import LiveFeed, LiveHook
    from sandbox.view.rundir import LiveRun, RunDir
    from sandbox.view.server import Viewer

    feed = LiveFeed(name="carry", scenario="carry", controlled=[0], n_marbles=2)
    viewer = Viewer(feed=feed, port=0).start()
    base = f"http://127.0.0.1:{viewer.port}"
    try:
        with pytest.raises(urllib.error.HTTPError) as e:  # nothing to show before the run
            urllib.request.urlopen(base + "/api/live/frame?t=1", timeout=10)
        assert e.value.code == 404
        # the error's response holds the socket and pytest.raises' traceback makes a cycle:
        # unclosed, it warned (ResourceWarning, an error here) in whichever test the
        # collector ran next
        e.value.close()
        module = get("carry")
        params = resolve_params(module, duration_s=20.0)
        run_scenario(module, params, tmp_path / "run", plots=False, screenshots_s=(),
                     live=LiveHook(feed))
        replay = RunDir(tmp_path / "run")
        for t in (4.0, 12.34, 19.0):
            with urllib.request.urlopen(f"{base}/api/live/frame?t={t}", timeout=30) as r:
                assert r.headers["X-Frame-Source"] == "rendered"
                t_f = float(r.headers["X-Frame-T"])
                img = cv2.imdecode(np.frombuffer(r.read(), np.uint8), cv2.IMREAD_COLOR)
            assert t_f == pytest.approx(float(replay.t_s[replay.index_at(t)]))
            assert np.array_equal(img, replay.frame(t))
        assert dark_centroid_px(replay.frame(19.0))[0] - dark_centroid_px(
            replay.frame(4.0))[0] > 50  # the marble moved: the frames differ by time
        # rows logged later are seen by the same history
        hist = LiveRun(tmp_path / "run", feed.rows[:100])
        assert hist.row_at(100.0)["t_s"] == pytest.approx(99 / 30)
        hist._rows.extend(feed.rows[100:200])
        assert hist.row_at(100.0)["t_s"] == pytest.approx(199 / 30)
        # a rig run's recorded frames win over a re-render
        fr = tmp_path / "rec"
        fr.mkdir()
        for t in (1.0, 2.0, 3.0):
            p = fr / f"{t:010.3f}.jpg"
            p.write_bytes(cv2.imencode(".jpg", np.full((20, 30, 3), int(t * 50), np.uint8))[1]
                          .tobytes())
            feed.recorded.append((t, p))
        with urllib.request.urlopen(f"{base}/api/live/frame?t=2.5", timeout=10) as r:
            assert r.headers["X-Frame-Source"] == "recorded"
            assert float(r.headers["X-Frame-T"]) == 2.0
            assert r.read() == (fr / "000002.000.jpg").read_bytes()
    finally:
        feed.end("finished")
        viewer.stop(0.5)


def test_live_wait_holds_the_run_until_a_page_connects(tmp_path, procs):
    pytest.importorskip("aiohttp")
    import asyncio

    import aiohttp

    out = tmp_path / "run"
    p = procs(sandbox_cmd("run", "carry", "--duration", "1", "--live", "--live-wait", "60",
                          "--view-port", "0", "--out", str(out), "--quiet", "--no-plots"))
    base = p.url().partition("/?token=")[0]
    time.sleep(1.0)
    with urllib.request.urlopen(base + "/api/info", timeout=10) as r:
        live = json.loads(r.read())["live"]
    st = live["status"]
    assert st["state"] == "starting" and st["ticks"] == 0 and p.proc.poll() is None
    assert live["n_marbles"] == 1  # before the run is built: not yet known
    assert any("waiting up to 60 s" in line for line in p.err)
    got: list[str] = []
    facts: dict = {}

    async def page():
        async with aiohttp.ClientSession() as s, s.ws_connect(
                base.replace("http://", "ws://") + "/ws") as ws:
            async for msg in ws:
                data = msg.data if msg.type == aiohttp.WSMsgType.TEXT else bytes(
                    msg.data).split(b"\n", 1)[0]
                m = json.loads(data)
                got.append(m["type"])
                if m["type"] == "columns":  # the run's facts as the runner set them
                    facts.update(m)
                if m["type"] == "status" and m["state"] in ("finished", "stopped", "failed"):
                    break  # the page is closed: the run's process may end

    asyncio.run(asyncio.wait_for(page(), 60))
    assert p.proc.wait(30) == 0
    assert "rows" in got and (out / "metrics.json").is_file(), (got, "".join(p.err))
    assert facts["n_marbles"] == 2 and facts["controlled"] == [0] and facts["scenario"] == "carry"
    assert "x1_true_m" in facts["columns"]


def test_live_wait_starts_when_the_page_is_ready_or_a_client_settled():
    from types import SimpleNamespace

    from sandbox.cli.view import PAGE_SETTLE_S, wait_for_page

    now = [0.0]

    def run(events):  # events: {time: (viewers, ready_pages)}; returns (result, time)
        now[0] = 0.0
        feed = SimpleNamespace(viewers=0, ready_pages=0)

        def sleep(dt):
            now[0] += dt
            for t, (v, r) in events.items():
                if now[0] >= t:
                    feed.viewers, feed.ready_pages = v, r

        return wait_for_page(feed, 10.0, clock=lambda: now[0], sleep=sleep), now[0]

    ok, t = run({2.0: (1, 0), 2.3: (1, 1)})  # a page connects, draws itself 0.3 s later
    assert ok and t == pytest.approx(2.3, abs=0.03)
    ok, t = run({2.0: (1, 0)})  # a client that never says it is ready
    assert ok and t == pytest.approx(2.0 + PAGE_SETTLE_S, abs=0.03)
    ok, t = run({})  # nobody: the run starts anyway at the end of the wait
    assert not ok and t == pytest.approx(10.0, abs=0.03)


def test_a_stop_while_the_run_waits_for_its_page_cancels_it(tmp_path, procs):
    """Stop is there to be pressed from the moment the page shows: during ``--live-wait``
    it cancels the run before anything starts (exit 130, no log, the page told)."""
    pytest.importorskip("aiohttp")
    out = tmp_path / "run"
    p = procs(sandbox_cmd("run", "setup1", "--duration", "5", "--live", "--live-wait", "60",
                          "--view-port", "0", "--out", str(out), "--quiet", "--no-plots"))
    base, _, token = p.url().partition("/?token=")
    with urllib.request.urlopen(base + "/api/info", timeout=10) as r:
        st = json.loads(r.read())["live"]["status"]
    assert st["state"] == "starting" and st["stoppable"] is True
    req = urllib.request.Request(base + "/api/stop", method="POST",
                                 headers={"X-Token": token, "Origin": base})
    with urllib.request.urlopen(req, timeout=10) as r:
        assert r.status == 200 and json.loads(r.read())["stopping"] is True
    assert p.proc.wait(20) == 130
    assert not (out / "log.csv").exists()  # nothing ran
    assert "stopped from the viewer before the run started: nothing ran" in "".join(p.err)


def test_how_a_run_ended_is_shown_as_alarms_and_states(tmp_path):
    """The rig's safe-stop reasons and errors are alarms of their kind; a run whose summary
    has an error ends ``failed`` whatever the caller said; a viewer Stop is no alarm."""
    from types import SimpleNamespace

    from sandbox.cli.view import LiveSession
    from sandbox.view.live import LiveFeed, alarm_kind

    assert alarm_kind("safe stop: runaway: marble 0 moved 12.0 mm away") == "runaway guard"
    assert alarm_kind("error: rig said NOT_ENABLED (send ENABLE; a watchdog trip disables "
                      "the rig)") == "watchdog"
    assert alarm_kind("error: rig said THERMAL_LIMIT (coil I^2 t budget used up)") == "thermal"
    assert alarm_kind("error: camera lost: no frame for 1.6 s") == "camera lost"
    assert alarm_kind("error: lost port /dev/ttyACM0: gone") == "error"
    assert alarm_kind("interrupted") == "" and alarm_kind("") == ""

    safe = {"zero_attempted": True, "zero_sent": True, "current_after_a": 0.0,
            "reason": "safe stop: runaway: marble 0 moved 12.0 mm away"}
    feed = LiveFeed(name="setup1", scenario="setup1", controlled=[0], n_marbles=1, rig=True)
    feed.safe_state = lambda: safe
    st = feed.status()
    assert st["alarms"] == [{"kind": "runaway guard", "text": safe["reason"]}]
    assert st["zero_sent"]
    stopped_viewer = SimpleNamespace(stop=lambda linger: None, url="http://x/", viewers=0)
    (tmp_path / "metrics.json").write_text(json.dumps({"status": "safe_stop",
                                                        "error": safe["reason"]}))
    feed.run_dir = tmp_path
    LiveSession(feed, None, stopped_viewer).close("stopped", {"error": safe["reason"]})
    st = feed.status()
    assert st["state"] == "failed" and st["final"]["metrics"]["status"] == "safe_stop"
    assert [a["kind"] for a in st["alarms"]] == ["runaway guard"]  # once, not twice
    # the rig's "error: <message>" and the run's "<message>" are one alarm
    lost = LiveFeed(name="setup1", scenario="setup1", controlled=[0], n_marbles=1, rig=True)
    lost.safe_state = lambda: {"zero_attempted": True, "zero_sent": True,
                               "reason": "error: camera lost: no frame for 1.6 s"}
    LiveSession(lost, None, stopped_viewer).close("stopped",
                                                  {"error": "camera lost: no frame for 1.6 s"})
    assert lost.status()["state"] == "failed"
    assert [a["kind"] for a in lost.status()["alarms"]] == ["camera lost"]
    # a Stop from the page is no alarm, and the state stays the caller's
    ok = LiveFeed(name="setup1", scenario="setup1", controlled=[0], n_marbles=1, rig=True)
    ok.safe_state = lambda: {"zero_attempted": True, "zero_sent": True, "reason": "interrupted"}
    LiveSession(ok, None, stopped_viewer).close("stopped", {"error": None})
    assert ok.status()["state"] == "stopped" and ok.status()["alarms"] == []


@pytest.mark.slow  # several seconds: handed out first (tests/conftest.py)
def test_a_stop_on_the_rigs_waiting_page_cancels_the_run_before_the_coils_are_enabled(
        tmp_path, procs):
    """``hw run --live --live-wait``: a Stop while the host waits for its page ends it before
    ENABLE (the emulator never sees a command with current), exit 130, no run folder."""
    pytest.importorskip("aiohttp")
    e = procs(sandbox_cmd("hw", "emulate", "--seed", "7", "--log", str(tmp_path / "emu.csv"),
                          "--calib-out", str(tmp_path / "calib.json")), cwd=tmp_path)
    info = {k: e.wait_line(rf"^{k} ").split(None, 1)[1].strip()
            for k in ("PORT", "CAMERA", "CALIB")}
    out = tmp_path / "hw"
    h = procs(sandbox_cmd("hw", "run", "setup1", "--port", info["PORT"], "--camera",
                          info["CAMERA"], "--calib", info["CALIB"], "--duration", "60", "--out",
                          str(out), "--quiet", "--no-plots", "--live", "--view-port", "0",
                          "--live-wait", "60"))
    base, _, token = h.url().partition("/?token=")
    req = urllib.request.Request(base + "/api/stop", method="POST",
                                 headers={"X-Token": token, "Origin": base})
    with urllib.request.urlopen(req, timeout=10) as r:
        assert r.status == 200 and json.loads(r.read())["status"]["state"] == "starting"
    assert h.proc.wait(30) == 130
    assert not out.exists()
    assert "nothing ran" in "".join(h.err)
    deadline = time.monotonic() + 20  # the emulator logs the host's leaving
    while time.monotonic() < deadline and "host_gone" not in (tmp_path / "emu.csv").read_text():
        time.sleep(0.05)
    with open(tmp_path / "emu.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert rows and all(float(r["current_a"]) == 0.0 for r in rows)
    got = [r["line"].split("*")[0].split() for r in rows if r["event"] == "rx"]
    assert got and not any(w in ("ENABLE", "SET") for words in got for w in words), got
