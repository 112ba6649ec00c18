"""The viewer in a real browser (headless Chromium through Selenium).

* ``sandbox view`` on a finished carry run: the attach is marked, moving the time cursor
  changes the plots and the pool frame, and the frame is the renderer's at that time;
* ``sandbox hw run setup1 --live`` against the emulator: positions and frames arrive, Stop
  without the token is refused and the run goes on, the Stop button's ZERO is the host's
  next command and the coils are at 0 A from then on (the emulator's log), the log is
  intact and the metrics say why it stopped. (Whether the page costs the loop overruns is
  a speed figure: ``python -m benchmarks.bench_live --rig``.)
"""

from __future__ import annotations

import csv
import json
import os
import statistics
import time
import urllib.error
import urllib.request

import cv2
import numpy as np
import pytest
from _view_helpers import TIMING_NICE, sandbox_cmd, wait_js

pytest.importorskip("aiohttp")
By = pytest.importorskip("selenium.webdriver.common.by").By
ActionChains = pytest.importorskip("selenium.webdriver.common.action_chains").ActionChains
Keys = pytest.importorskip("selenium.webdriver.common.keys").Keys

# one worker: one Chromium for the module (the browser fixture), not one on each
pytestmark = pytest.mark.xdist_group("browser")

ATTACH_BGR = (192, 101, 21)  # the page's colour of attach markers, #1565c0


def _dark_u(img: np.ndarray) -> float:
    m = img.max(axis=2) < 60
    m[:30] = False
    return float(np.nonzero(m)[1].mean())


def _shot(el) -> np.ndarray:
    """The pool image on the page at its own size (the page scales it to its width): its
    pixels as the browser decoded them, drawn on a canvas of its natural size."""
    drv = el.parent
    url = drv.execute_script(
        "const i = arguments[0], c = document.createElement('canvas');"
        "c.width = i.naturalWidth; c.height = i.naturalHeight;"
        "c.getContext('2d').drawImage(i, 0, 0); return c.toDataURL('image/png');", el)
    import base64

    png = base64.b64decode(url.split(",", 1)[1])
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)


def _plot_x(drv, plot_id: str, t_s: float) -> float:
    """Where ``t_s`` is on a plot's time axis as drawn: CSS px from the panel's left edge."""
    d = drv.execute_script(
        "const c = document.getElementById(arguments[0]);"
        "return [Number(c.dataset.left), Number(c.dataset.right), Number(c.dataset.tmin),"
        " Number(c.dataset.tmax)];", plot_id)
    return d[0] + (d[1] - d[0]) * (t_s - d[2]) / (d[3] - d[2])


def _plot_offset(drv, plot_id: str, t_s: float) -> tuple[int, int]:
    """The offset from the panel's centre (Selenium's origin) of ``t_s`` on its time axis, at
    the middle of the plotting area's height."""
    el = drv.find_element(By.ID, plot_id)
    top, bottom = drv.execute_script(
        "const c = document.getElementById(arguments[0]);"
        "return [Number(c.dataset.top), Number(c.dataset.bottom)];", plot_id)
    return (int(round(_plot_x(drv, plot_id, t_s) - el.size["width"] / 2)),
            int(round((top + bottom) / 2 - el.size["height"] / 2)))


def _click_plot(drv, plot_id: str, t_s: float) -> None:
    el = drv.find_element(By.ID, plot_id)
    ActionChains(drv).move_to_element_with_offset(el, *_plot_offset(drv, plot_id, t_s)) \
        .click().perform()


@pytest.fixture
def viewers():
    """``viewers(*run_dirs)``: the viewer of those runs served from this process (what
    ``sandbox view`` serves, without a fresh interpreter and its imports for each page;
    tests/view/test_view_basics.py runs ``sandbox view`` itself); all are stopped after."""
    from sandbox.view.rundir import RunDir
    from sandbox.view.server import Viewer

    made = []

    def start(*run_dirs):
        v = Viewer([RunDir(d) for d in run_dirs], port=0).start()
        made.append(v)
        return v

    yield start
    for v in made:
        v.stop()


def test_replay_cursor_moves_the_frame_and_plots_and_attach_is_marked(browser, carry_run,
                                                                      viewers):
    from sandbox.view.rundir import RunDir

    m = json.loads((carry_run / "metrics.json").read_text())
    t_att = m["attached_at_s"]
    browser.get(viewers(carry_run).url)
    wait_js(browser, "window.viewer && window.viewer.ready")
    img = browser.find_element(By.ID, "pool0")
    wait_js(browser, "document.getElementById('pool0').dataset.loading === '0'")
    first = _shot(img)

    # the attach: listed, and a marker of its colour on the plot at its time
    li = browser.find_element(By.CSS_SELECTOR, '#events li[data-kind="attach"]')
    assert float(li.get_attribute("data-t")) == pytest.approx(t_att)
    cv = browser.find_element(By.ID, "plot-position")
    assert f"attach@{t_att:.3f}" in cv.get_attribute("data-events")
    x_att = browser.execute_script(
        "return Math.round(window.viewer.charts['plot-position'].valToPos(arguments[0], 'x',"
        " true));", t_att)
    column = browser.execute_script(
        "const c = document.querySelector('#plot-position canvas');"
        "return Array.from(c.getContext('2d').getImageData(arguments[0], 0, 1, c.height).data);",
        x_att)
    rgba = np.array(column).reshape(-1, 4)
    hits = np.all(np.abs(rgba[:, :3] - np.array(ATTACH_BGR[::-1])) < 40, axis=1)
    assert hits.sum() > 40  # a dashed vertical line over the plot's height

    # move the cursor: click the plot near t = 18 s
    before = cv.get_attribute("data-cursor-x"), browser.execute_script(
        "return document.querySelector('#plot-error canvas').toDataURL();")
    _click_plot(browser, "plot-position", 18.0)
    t_cur = wait_js(browser, "window.viewer.cursor > 0 && window.viewer.cursor")
    assert t_cur == pytest.approx(18.0, abs=0.1)
    wait_js(browser, "(() => { const i = document.getElementById('pool0');"
                     " return i.dataset.loading === '0' &&"
                     " Number(i.dataset.requested) === window.viewer.cursor; })()")
    after = cv.get_attribute("data-cursor-x"), browser.execute_script(
        "return document.querySelector('#plot-error canvas').toDataURL();")
    assert float(after[0]) - float(before[0]) == pytest.approx(
        _plot_x(browser, "plot-position", t_cur) - _plot_x(browser, "plot-position", 0.0),
        abs=1.0)
    assert after[1] != before[1]  # the other plots' cursors moved too
    assert browser.find_element(By.ID, "tcur").text == f"t = {t_cur:.2f} s"

    # the pool frame on the page is the renderer's at the frame's time, and the marble has
    # moved to where the run's own screenshot at 18 s has it
    t_frame = float(img.get_attribute("data-t"))
    run = RunDir(carry_run)
    assert t_frame == pytest.approx(float(run.t_s[run.index_at(t_cur)]))
    shown = _shot(img)
    want = run.frame(t_frame)
    assert shown.shape == want.shape
    assert np.abs(shown.astype(int) - want.astype(int)).mean() < 1.0
    shot18 = cv2.imread(str(carry_run / "screenshot_18s.png"))
    assert _dark_u(shown) == pytest.approx(_dark_u(shot18), abs=1.5)
    # the dark pixels (both marbles) moved right, ~98 px: by 18 s the FM is 17.8 mm right of
    # its start and the liquid marble 13.2 mm left of its own (the 4 cm capillary cutoff; with
    # the old 16 mm one 18.9 and 12.1 mm, over 100 px)
    assert _dark_u(shown) - _dark_u(first) > 80


def test_plots_legends_linked_zoom_hover_export_colours_and_a_1280_layout(browser, carry_run,
                                                                           viewers, tmp_path):
    """Two runs side by side: uPlot charts with axis labels in units, a legend per chart with
    each run's own colours, one zoom and pan for every chart (drag, shift+wheel, double
    click), hover values in every legend at the same time, CSV and PNG of what is shown,
    empty panels that say why, a frame that failed is asked for again, and the page at
    1280 x 800 without sideways scrolling."""
    import base64

    url = viewers(carry_run, carry_run).url
    browser.set_window_size(1280, 800)
    try:
        browser.get(url)
        wait_js(browser, "window.viewer && window.viewer.ready")
        wait_js(browser, "document.getElementById('pool1').dataset.loading === '0'")
        sw, iw = browser.execute_script(
            "return [document.documentElement.scrollWidth, window.innerWidth];")
        assert sw <= iw, (sw, iw)
        ids = ["plot-position", "plot-error", "plot-current", "plot-angles", "plot-forces"]
        axes = browser.execute_script(
            "return arguments[0].map((id) => window.viewer.charts[id].axes.map((a) => a.label));",
            ids)
        assert axes == [["t (s)", "x (mm)"], ["t (s)", "error (mm)"], ["t (s)", "I (A)"],
                        ["t (s)", "angle (deg)"], ["t (s)", "F (µN)"]]
        # legends: every line named, each run in its own colours
        legend = browser.execute_script(
            "return Array.from(document.querySelectorAll('#plot-position .u-series')).map("
            "(el) => [el.querySelector('.u-label').textContent,"
            " getComputedStyle(el.querySelector('.u-marker')).borderColor]);")
        names = [n for n, _ in legend]
        assert names[1:] == ["[1] x0", "[1] x1", "[1] x_d0", "[2] x0", "[2] x1", "[2] x_d0"]
        colours = dict(legend)
        assert not {colours["[1] x0"], colours["[1] x1"]} & {colours["[2] x0"], colours["[2] x1"]}

        # zoom by dragging over one plot: every plot shows the same range
        el = browser.find_element(By.ID, "plot-error")
        x5, y = _plot_offset(browser, "plot-error", 5.0)
        x10, _ = _plot_offset(browser, "plot-error", 10.0)
        ActionChains(browser).move_to_element_with_offset(el, x5, y).click_and_hold() \
            .move_by_offset((x10 - x5) // 2, 0).move_by_offset(x10 - x5 - (x10 - x5) // 2, 0) \
            .release().perform()
        ranges = wait_js(browser, "window.viewer.zoom && arguments.length === 0 && "
                                  "Object.values(window.viewer.charts).map((u) => "
                                  "[u.scales.x.min, u.scales.x.max])")
        assert len(ranges) == 5 and all(r == ranges[0] for r in ranges), ranges
        assert ranges[0][0] == pytest.approx(5.0, abs=0.15)
        assert ranges[0][1] == pytest.approx(10.0, abs=0.15)
        assert browser.execute_script("return window.viewer.cursor;") == 0.0  # a drag, no click
        # pan: shift + wheel moves every plot by a tenth of the range
        browser.execute_script(
            "const o = window.viewer.charts['plot-current'].over, r = o.getBoundingClientRect();"
            "o.dispatchEvent(new WheelEvent('wheel', {deltaY: 100, shiftKey: true, bubbles: true,"
            " cancelable: true, clientX: r.left + 50, clientY: r.top + 20}));")
        panned = browser.execute_script(
            "return Object.values(window.viewer.charts).map((u) =>"
            " [u.scales.x.min, u.scales.x.max]);")
        span = ranges[0][1] - ranges[0][0]
        assert all(r == panned[0] for r in panned)
        assert panned[0][0] == pytest.approx(ranges[0][0] + 0.1 * span, abs=1e-9)

        # hover over one plot: every legend shows its values at that time, with units
        xh, yh = _plot_offset(browser, "plot-error", 8.0)
        ActionChains(browser).move_to_element_with_offset(el, xh, yh).perform()
        vals = wait_js(browser, "(() => { const v = (id) => Array.from(document.querySelectorAll("
                                "'#' + id + ' .u-value')).map((e) => e.textContent);"
                                " const a = v('plot-error'), b = v('plot-current');"
                                " return a[0] !== '–' && b[1] !== '–' && [a, b,"
                                " v('plot-position')]; })()")
        t_h = float(vals[0][0].split()[0])
        assert t_h == pytest.approx(8.0, abs=0.1) and vals[1][0] == vals[0][0]  # same time
        assert vals[1][1].endswith(" A") and vals[2][1].endswith(" mm")
        with open(carry_run / "log.csv") as fh:
            rows = list(csv.DictReader(fh))
        k = min(range(len(rows)), key=lambda j: abs(float(rows[j]["t_s"]) - t_h))
        assert float(vals[2][1].split()[0]) == pytest.approx(
            1e3 * float(rows[k]["x0_true_m"]), abs=2e-3)

        # CSV of what is shown: the zoomed range, units in the header, the log's values
        text = browser.execute_script("return window.viewer.exportCSV('plot-position');")
        lines = text.strip().splitlines()
        assert lines[0] == ('"t (s)","[1] x0 (mm)","[1] x1 (mm)","[1] x_d0 (mm)","[2] x0 (mm)",'
                            '"[2] x1 (mm)","[2] x_d0 (mm)"')
        body = [[float(v) for v in ln.split(",")] for ln in lines[1:]]
        t = [r[0] for r in body]
        assert min(t) >= panned[0][0] - 1e-6 and max(t) <= panned[0][1] + 1e-6
        assert len(body) == sum(1 for r in rows if panned[0][0] - 1e-9 <= float(r["t_s"])
                                <= panned[0][1] + 1e-9)
        by_t = {float(r["t_s"]): r for r in rows}
        for r in body[::25]:
            assert r[1] == pytest.approx(1e3 * float(by_t[r[0]]["x0_true_m"]), rel=1e-12)
            assert r[4] == r[1]  # the same run twice
        # PNG of what is shown: the chart with its title and legend
        url = browser.execute_script(
            "return window.viewer.exportPNG('plot-position');")
        img = cv2.imdecode(np.frombuffer(base64.b64decode(url.split(",", 1)[1]), np.uint8),
                           cv2.IMREAD_COLOR)
        w, h = browser.execute_script(
            "const c = document.querySelector('#plot-position canvas');"
            " return [c.width, c.height];")
        assert img.shape[1] == w and img.shape[0] > h
        assert (img.max(axis=2) < 100).sum() > 500  # text, axes and lines drawn on white
        # double-click: the whole run again, in every plot
        ActionChains(browser).move_to_element_with_offset(el, xh, yh).double_click().perform()
        whole = wait_js(browser, "!window.viewer.zoom && Object.values(window.viewer.charts).map("
                                 "(u) => [u.scales.x.min, u.scales.x.max])")
        t_end = float(rows[-1]["t_s"])
        assert all(r[0] == 0.0 and r[1] == pytest.approx(t_end) for r in whole), whole

        # a frame that fails is asked for again (the first try of the next one fails here)
        browser.execute_script(
            "const real = window.fetch; let failed = 0;"
            "window.fetch = (u, o) => (String(u).includes('/frame') && !failed++ ?"
            " Promise.reject(new Error('test')) : real(u, o));"
            "setCursor(12.0);")
        wait_js(browser, "window.viewerStats.frameRetries >= 1 && (() => { const i ="
                         " document.getElementById('pool0'); return i.dataset.loading === '0'"
                         " && Number(i.dataset.requested) === 12; })()", 20)
    finally:
        browser.set_window_size(1400, 1200)

    # a panel with nothing to show says why
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "params.json").write_bytes((carry_run / "params.json").read_bytes())
    with open(carry_run / "log.csv") as fh, open(bare / "log.csv", "w", newline="") as out:
        r = csv.DictReader(fh)
        keep = [c for c in r.fieldnames if "magnet" not in c]
        wr = csv.DictWriter(out, keep, extrasaction="ignore")
        wr.writeheader()
        wr.writerows(r)
    browser.get(viewers(bare).url)
    wait_js(browser, "window.viewer && window.viewer.ready")
    assert "moves no magnet" in browser.find_element(By.CSS_SELECTOR, "#plot-angles p.empty").text
    assert browser.execute_script("return Object.keys(window.viewer.charts).length;") == 4


def test_a_fast_stop_whose_stopping_snapshot_was_overtaken_still_shows_stopping(browser,
                                                                                 carry_run,
                                                                                 viewers):
    """The server sends snapshots: when the run ends before the snapshot of its stopping
    phase goes out, the page gets running, then stopped with the Stop's reason. The stopping
    phase happened (the Stop was accepted), so the timeline shows it, Stop disabled."""
    browser.get(viewers(carry_run).url)
    wait_js(browser, "window.viewer && window.viewer.ready")
    base = {"ticks": 10, "viewers": 1, "alarms": [], "stop_wall_ms": None}
    browser.execute_script(
        "viewer.applyStatus(arguments[0]); viewer.applyStatus(arguments[1]);",
        {**base, "state": "running", "stop_reason": "", "stoppable": True},
        {**base, "state": "stopped", "stop_reason": "viewer", "stoppable": False,
         "stop_wall_ms": 1.0})
    timeline = browser.execute_script("return window.viewer.timeline;")
    assert [t.split(" (")[0] for t in timeline[-3:]] == ["running", "stopping", "stopped"], timeline
    states = dict(browser.execute_script("return window.viewerStats.stopButton;"))
    assert states == {"running": True, "stopping": False, "stopped": False}, states


def test_a_page_opened_during_live_wait_stops_the_run_and_shows_every_state(browser, procs,
                                                                            tmp_path):
    """The documented way to start a run: the page opened while the run waits for it. Stop
    is enabled while the run waits and while it runs (the page's history does not matter),
    the Escape key stops it, every state change is shown, and the simulated run's stop ends
    in "stopped" (nothing waits for a rig). The finished run's page stays served until it is
    closed."""
    out = tmp_path / "run"
    p = procs(sandbox_cmd("run", "setup1", "--duration", "600", "--live", "--pace", "1",
                          "--live-wait", "60", "--view-port", "0", "--out", str(out),
                          "--quiet", "--no-plots"))
    browser.get(p.url())  # the run is waiting for it
    wait_js(browser, "window.viewer && window.viewer.ready")
    wait_js(browser, "window.viewerStats.status.state === 'running' && "
                     "window.viewerStats.rows > 10", 30)
    # the metrics while the run goes: pushed by the server, shown in the table
    wait_js(browser, "window.viewerStats.liveMetrics && window.viewerStats.liveMetrics.live_rows"
                     " > 0 && document.querySelector('#metrics tr[data-key=\"mae_mm\"]')", 30)
    stop = browser.find_element(By.ID, "stop")
    assert stop.is_displayed() and stop.is_enabled()
    assert p.proc.poll() is None
    browser.find_element(By.TAG_NAME, "body").send_keys(Keys.ESCAPE)
    try:
        wait_js(browser, "window.viewerStats.status.state === 'stopped'", 60)
    except AssertionError:
        seen = browser.execute_script("return [window.viewer.timeline, window.viewerStats.status,"
                                      " window.viewerStats.stopCode];")
        raise AssertionError(f"page {seen}; run {''.join(p.err)}") from None
    assert not stop.is_enabled()
    timeline = browser.execute_script("return window.viewer.timeline;")
    states = browser.execute_script("return window.viewerStats.stopButton;")

    def at(prefix: str) -> int:
        return next(i for i, t in enumerate(timeline) if t.startswith(prefix))

    assert at("waiting for the run to start") < at("running") < at("Stop sent") < at(
        "stopped (from the viewer)"), timeline
    assert any(t.startswith("stopping") for t in timeline), timeline
    assert dict(states) == {"starting": True, "running": True, "stopping": False,
                            "stopped": False}, states
    ack = browser.find_element(By.ID, "ack").text
    assert "stopped from the viewer" in ack and "rig" not in ack
    assert browser.find_element(By.ID, "status").get_attribute("data-state") == "stopped"
    time.sleep(0.5)
    assert p.proc.poll() is None  # still serving the finished run's page
    # ... which still scrubs back: the pool half way, re-rendered by the server
    t_half = browser.execute_script("const t = window.viewer.tmax / 2; setCursor(t); return t;")
    wait_js(browser, "(() => { const i = document.getElementById('pool0');"
                     " return i.dataset.source === 'rendered' && i.dataset.loading === '0'; })()")
    assert float(browser.find_element(By.ID, "pool0").get_attribute("data-t")) <= t_half
    # the metrics table is the run's metrics.json, nested entries included
    m = json.loads((out / "metrics.json").read_text())
    wait_js(browser, "document.querySelector('#metrics tr[data-key=\"marbles.0.mae_mm\"]')")
    # the live figures the server pushed last are sandbox.control.metrics over those rows
    live = browser.execute_script("return window.viewerStats.liveMetrics;")
    browser.get("about:blank")
    assert p.proc.wait(20) == 130
    assert m["interrupted"] is True and m["stopped_by"] == "viewer_stop"
    from sandbox.control.metrics import actuator_ranges, energy_from_rows, tracking

    with open(out / "log.csv") as fh:
        rows = [{k: float(v) if k not in ("reason", "events") else v for k, v in r.items()}
                for r in csv.DictReader(fh)]
    n = live["live_rows"]
    assert 0 < n <= len(rows)
    rows = rows[:n]
    assert live["live_t_s"] == rows[-1]["t_s"]
    summary, per = tracking(rows, [0])  # over log.csv's digits: equal to 1e-9
    for k in ("mae_mm", "rmse_mm", "max_error_mm"):
        assert live[k] == pytest.approx(summary[k], rel=1e-9)
        assert live["marbles"]["0"][k] == pytest.approx(per["0"][k], rel=1e-9)
    for name, r in actuator_ranges(rows).items():
        assert live["actuators"][name] == pytest.approx(r, rel=1e-9)
    pj = json.loads((out / "params.json").read_text())["params"]
    e = energy_from_rows(rows, pj["coil"]["resistance_ohm"], pj["magnets"]["servo_hold_w"],
                         pj["magnets"]["servo_move_j_per_deg"])
    assert live["energy_estimate_j"] == pytest.approx(e["total"], rel=1e-9)


def _emulator(procs, tmp_path, nice=None):
    e = procs(sandbox_cmd("hw", "emulate", "--seed", "7", "--log", str(tmp_path / "emu.csv"),
                          "--calib-out", str(tmp_path / "calib.json")), cwd=tmp_path, nice=nice)
    info = {}
    for key in ("PORT", "CAMERA", "CALIB"):
        info[key] = e.wait_line(rf"^{key} ").split(None, 1)[1].strip()
    return info


def _post(url: str) -> int:
    try:
        with urllib.request.urlopen(urllib.request.Request(url, method="POST"), timeout=10) as r:
            return r.status
    except urllib.error.HTTPError as e:
        return e.code


def _hw_args(emu: dict[str, str], out, duration_s: float, *extra: str) -> list[str]:
    return sandbox_cmd("hw", "run", "setup1", "--port", emu["PORT"], "--camera",
                       emu["CAMERA"], "--calib", emu["CALIB"], "--duration", str(duration_s),
                       "--out", str(out), "--quiet", "--no-plots", *extra)


def _start_live_rig(procs, tmp_path):
    """Emulator + ``hw run setup1 --live``, running at least 5 ticks; the page's URL.

    On a machine loaded far beyond its 2 cores the rig link can fail while starting (a late
    reply to HELLO or ENABLE, the firmware's 250 ms watchdog before the first command),
    before any page is open and with or without --live; such a start is tried once more.
    Any failure after the run started is a failure."""
    for attempt in range(2):
        d = tmp_path / f"try{attempt}"
        d.mkdir()
        emu = _emulator(procs, d, nice=TIMING_NICE)
        out = d / "hw"
        host = procs(_hw_args(emu, out, 60.0, "--live", "--view-port", "0",
                              "--trace", str(d / "trace.txt")), nice=TIMING_NICE)
        try:
            url = host.url()
        except AssertionError:  # the pre-flight failed (HELLO, banner...)
            if attempt == 0:
                continue
            raise
        base = url.split("/?token=")[0]
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(base + "/api/info", timeout=10) as r:
                    st = json.loads(r.read())["live"]["status"]
            except (urllib.error.URLError, ConnectionError):
                st = {"state": "ended", "ticks": 0}
            if st["state"] not in ("starting", "running"):
                host.proc.wait(10)
                err = "".join(host.err)
                if attempt == 0 and st["ticks"] < 5:
                    break  # a start-up failure of the link under overload: once more
                raise AssertionError(f"the run ended: {st} {err}")
            if st["ticks"] >= 5:
                return d, host, url, base
            time.sleep(0.05)
        else:
            raise AssertionError("the run did not start: " + "".join(host.err))
    raise AssertionError("the run did not start twice: " + "".join(host.err))


def test_hw_live_stop_button_zeroes_the_coils_and_records_why(browser, procs, viewers,
                                                              tmp_path):
    # an operator opens the page once the run goes (not while the coils are being enabled)
    tmp_path, host, url, base = _start_live_rig(procs, tmp_path)
    out = tmp_path / "hw"
    browser.get(url)
    wait_js(browser, "window.viewer && window.viewer.ready")
    # positions and frames arrive
    try:
        wait_js(browser, "window.viewerStats.rows > 30 && window.viewerStats.frames > 10", 30)
    except AssertionError:
        stats = browser.execute_script("return JSON.stringify(window.viewerStats);")
        raise AssertionError(f"page {stats[:500]}; host {''.join(host.err)}") from None
    # drawn on the page's next frames (waited for: a loaded machine's page paints late)
    wait_js(browser, "document.getElementById('readout').textContent.includes('x0 ')")
    assert browser.find_element(By.ID, "pool0").get_attribute("data-k")

    # Stop without the token: refused, the run goes on
    ticks = browser.execute_script("return window.viewerStats.status.ticks;")
    assert _post(base + "/api/stop") == 403
    assert _post(base + "/api/stop?token=wrong") == 403
    wait_js(browser, f"window.viewerStats.status.ticks > {ticks + 15}")
    assert host.proc.poll() is None

    # the page keeps up: a new frame on the page within 100 ms of the tick that made it.
    # The statistic: the median and the 90th percentile over the run's frames once the page
    # has loaded (its first 10 frames left out: they come while Chromium is still busy
    # with the page's own start), both at most 100 ms. The median is the typical delay;
    # p90 says that the delay is not just typical but the rule, while one frame in ten may
    # meet a scheduling stall of the shared 2-core machine (the maximum is printed). Judged
    # when the machine is not loaded by others (load average at most LOADED, as for the
    # overruns below): beyond that their processes, not the viewer, decide the delays.
    wait_js(browser, "window.viewerStats.latencies.length >= 40", 30)
    lat = browser.execute_script("return window.viewerStats.latencies;")[10:]
    med, p90 = statistics.median(lat), float(np.percentile(lat, 90))
    arr = browser.execute_script("return window.viewerStats.arrivals;")[10:]
    print(f"frame latency tick -> page: median {med:.1f} ms, p90 {p90:.1f} ms, "
          f"max {max(lat):.1f} ms over {len(lat)} frames (tick -> message in the page: "
          f"median {statistics.median(arr):.1f} ms, p90 {np.percentile(arr, 90):.1f} ms)")
    load = os.getloadavg()[0]
    assert (med <= 100.0 and p90 <= 100.0) or load > LOADED, (med, p90, load)

    # scrub back while the run goes on: the pool shows the camera frame recorded at that
    # time (tracker overlay), the plots' cursor stays there, and "live" brings the newest back
    cv = browser.find_element(By.ID, "plot-position")
    t_live = float(cv.get_attribute("data-tmax"))  # the time axis as drawn
    k_live = int(browser.find_element(By.ID, "pool0").get_attribute("data-k"))
    t_back = 0.4 * t_live
    _click_plot(browser, "plot-position", t_back)
    t_cur = wait_js(browser, "!window.viewer.follow && window.viewer.cursor")
    t_max = browser.execute_script("return window.viewer.tmax;")  # it may be redrawn wider
    assert t_back - 0.05 <= t_cur <= 0.4 * t_max + 0.05 < t_max - 0.5  # in the past
    wait_js(browser, "(() => { const i = document.getElementById('pool0');"
                     " return i.dataset.source === 'recorded' && i.dataset.loading === '0' &&"
                     " Number(i.dataset.requested) === window.viewer.cursor; })()")
    pool = browser.find_element(By.ID, "pool0")
    t_frame = float(pool.get_attribute("data-t"))
    assert t_cur - 0.2 <= t_frame <= t_cur + 1e-6  # the frame recorded at or before it
    rec = out / "frames" / f"{t_frame:010.3f}.jpg"
    want = cv2.imread(str(rec))
    shown = _shot(pool)
    assert shown.shape == want.shape
    assert np.abs(shown.astype(int) - want.astype(int)).mean() < 2.0  # the same JPEG
    ticks = browser.execute_script("return window.viewerStats.status.ticks;")
    wait_js(browser, f"window.viewerStats.status.ticks > {ticks + 10}")  # the run goes on
    assert float(pool.get_attribute("data-t")) == t_frame  # ... and the past stays shown
    assert browser.execute_script("return window.viewer.cursor;") == t_cur
    browser.find_element(By.ID, "follow").click()
    k_new = wait_js(browser, "window.viewer.follow && document.getElementById('pool0')"
                             ".dataset.source === 'live' && Number(document.getElementById("
                             "'pool0').dataset.k)")
    assert k_new > k_live + 10

    # Stop: the coils are at 0 within 300 ms of the click, the page shows the acknowledgement.
    # The click's time is the page's (its handler's Date.now()): WebDriver's own dispatch of
    # a click takes up to a few hundred ms on a loaded machine and is no part of the viewer.
    button = browser.find_element(By.ID, "stop")
    t_webdriver = time.monotonic()
    button.click()
    wait_js(browser, "document.getElementById('ack').textContent.includes('acknowledged')")
    wait_js(browser, "window.viewerStats.status.state === 'stopped'")
    epoch = time.time() - time.monotonic()
    st = browser.execute_script("return window.viewerStats;")
    timeline = browser.execute_script("return window.viewer.timeline;")
    assert any(t.startswith("rig acknowledged zeroing") for t in timeline), timeline
    assert not browser.find_element(By.ID, "stop").is_enabled()
    time.sleep(0.5)
    assert host.proc.poll() is None  # the finished run's page is still served ...
    browser.get("about:blank")
    assert host.proc.wait(20) == 130  # ... until it is closed
    t_click = st["stopClickMs"] / 1e3 - epoch
    assert t_click >= t_webdriver - 0.05
    with open(tmp_path / "emu.csv") as fh:
        e_rows = list(csv.DictReader(fh))
    # the emulator logs time since its boot: map it to this clock through the host's trace
    # (time.monotonic) of the same lines; the smallest difference is the offset plus the
    # least transfer delay, so the mapped times are early by at most that delay (< 2 ms)
    sent, sent_all = {}, []
    for ln in (tmp_path / "trace.txt").read_text().splitlines():
        t_s, direction, line = ln.split(" ", 2)
        if direction == "tx":
            sent.setdefault(line.split("*")[0], float(t_s))  # without the checksum
            sent_all.append((line.split("*")[0], float(t_s)))
    offset = min(float(r["t_s"]) - sent[r["line"].split("*")[0]] for r in e_rows
                 if r["event"] == "rx" and r["line"].split("*")[0] in sent)
    t_mono = [float(r["t_s"]) - offset for r in e_rows]
    assert any(float(r["current_a"]) != 0.0 for r, t in zip(e_rows, t_mono, strict=True)
               if t < t_click)  # it was energised
    t_zero = min(t for r, t in zip(e_rows, t_mono, strict=True)
                 if t >= t_click and float(r["current_a"]) == 0.0)
    # where the time went: WebDriver's click, server, host's ZERO on the wire, emulator at 0 A
    t_server = st["status"]["stop_wall_ms"] / 1e3 - epoch if st["status"]["stop_wall_ms"] \
        else float("nan")
    t_zero_tx = min((t for line, t in sent_all if line.split(" ", 1)[-1].startswith("ZERO")
                     and t >= t_click), default=float("nan"))
    print(f"coil current 0 in the emulator {1e3 * (t_zero - t_click):.0f} ms after the click "
          f"(WebDriver's click took {1e3 * (t_click - t_webdriver):.0f} ms; server "
          f"+{1e3 * (t_server - t_click):.0f} ms, ZERO sent +{1e3 * (t_zero_tx - t_click):.0f} "
          f"ms)")
    # the Stop's ZERO is the host's next command once the server has the Stop (the SET of a
    # tick in flight then may still go out first), and the firmware is at 0 A from the look
    # that got it on: in the order of what went over the wire, not in ms (a loaded
    # machine's are its own; the figures above are printed)
    t_got = t_server if t_server == t_server else t_click  # (NaN: the server's time unknown)
    cmds = [line.split(" ", 1)[-1] for line, t in sent_all if t >= t_got]
    # a command sent again after a late reply (a new seq, the same line) is one command
    cmds = [c for i, c in enumerate(cmds) if i == 0 or c != cmds[i - 1]]
    verbs_after = [c.split()[0] for c in cmds]
    assert "ZERO" in verbs_after and verbs_after.index("ZERO") <= 1, cmds
    i_zero = next(i for i, (r, t) in enumerate(zip(e_rows, t_mono, strict=True))
                  if t >= t_click and r["event"] == "rx" and " ZERO" in r["line"])
    states = [r for r in e_rows[i_zero + 1:] if r["event"] == "state"]
    assert states and all(float(r["current_a"]) == 0.0 for r in states), states[:3]
    assert float(e_rows[-1]["current_a"]) == 0.0

    # the log is intact and the metrics say why it stopped
    with open(out / "log.csv") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["t_s"]) for r in rows])
    assert len(rows) > ticks + 15 and np.all(np.diff(t) > 0)
    assert all(None not in r.values() for r in rows)
    m = json.loads((out / "metrics.json").read_text())
    hw = m["hardware"]
    assert m["interrupted"] is True and m["stopped_by"] == "viewer_stop"
    assert hw["exit_reason"] == "viewer_stop" and hw["zero_sent"]
    assert hw["safe_stop"]["current_after_a"] == 0.0
    # the watchdog never tripped (exit 130 by the Stop, not a rig error) and every tick is in
    # the log (the overruns with and without the page: the next test)
    print(f"rig loop with --live and a page: {hw['overruns']} overruns in {hw['ticks']} ticks "
          f"(max late {1e3 * hw['max_late_s']:.1f} ms)")
    assert isinstance(hw["overruns"], int) and abs(hw["ticks"] - len(rows)) <= 1

    # the camera frames were saved in the run folder, every 0.1 s of the run, up to the Stop
    frames = sorted((out / "frames").glob("*.jpg"))
    t_end = float(t[-1])
    assert hw["frames"]["frames_saved"] == len(frames) and hw["frames"]["frames_every_s"] == 0.1
    assert 0.7 * t_end / 0.1 <= len(frames) <= t_end / 0.1 + 2
    t_rec = [float(p.stem) for p in frames]
    assert t_rec[0] < 0.2 and t_rec[-1] > t_end - 0.5
    img = cv2.imread(str(frames[len(frames) // 2]))
    assert img.shape[:2] == (128, 1024)  # the emulator's camera, with the overlay in red:
    assert ((img[:, :, 2] > 180) & (img[:, :, 1] < 80)).sum() > 30

    # `sandbox view` on the rig run shows the recorded camera frames at the scrubbed time
    browser.get(viewers(out).url)
    wait_js(browser, "window.viewer && window.viewer.ready")
    assert "camera frames" in browser.find_element(By.CSS_SELECTOR, "#pools figcaption").text
    cv = browser.find_element(By.ID, "plot-position")
    t_want = 0.6 * t_end
    _click_plot(browser, "plot-position", t_want)
    t_cur = wait_js(browser, "window.viewer.cursor > 0 && window.viewer.cursor")
    wait_js(browser, "(() => { const i = document.getElementById('pool0');"
                     " return i.dataset.loading === '0' &&"
                     " Number(i.dataset.requested) === window.viewer.cursor; })()")
    j = max(i for i, tr in enumerate(t_rec) if tr <= t_cur + 1e-9)
    shown = _shot(browser.find_element(By.ID, "pool0"))
    want = cv2.imread(str(frames[j]))
    assert shown.shape == want.shape
    assert np.abs(shown.astype(int) - want.astype(int)).mean() < 1.0
    other = cv2.imread(str(frames[max(0, j - 20)]))
    assert np.abs(shown.astype(int) - other.astype(int)).mean() > np.abs(
        shown.astype(int) - want.astype(int)).mean()  # not just any frame: that one


LOADED = 1.5 * (os.cpu_count() or 1)
"""Load average above which other sessions' processes, not the viewer, decide a frame's
delay to the page on this machine (emulator, host and Chromium share its cores with them):
the page-latency check then only prints its figures."""

# ---------------------------------------------------------------- a protocol run's plan
PLAN = {"steps": [{"index": 0, "kind": "move", "marbles": ["0"], "start_s": 0.0, "end_s": 5.0},
                  {"index": 1, "kind": "hold", "marbles": ["0"], "start_s": 5.0, "end_s": 10.0},
                  {"index": 2, "kind": "carry", "marbles": ["0", "1"], "start_s": 10.0,
                   "end_s": 20.0}],
        "marbles": {"0": {"t_s": [0.0, 5.0, 20.0], "x_m": [-0.03, 0.0, 0.01]}}}


def _current(drv, t_s: float) -> list:
    drv.execute_script("setCursor(arguments[0]);", t_s)
    return drv.execute_script("return window.viewerStats.currentSteps;")


def test_a_protocol_runs_plan_and_current_step_in_a_replay(browser, carry_run, tmp_path):
    """A hand-made plan.json and step events in metrics.json: the steps are listed, the
    current one follows the time cursor by the events (a failed step is marked, the step
    after it never started); a run without the file shows no plan, a broken file says why."""
    import shutil

    from sandbox.view.rundir import RunDir
    from sandbox.view.server import Viewer

    run = tmp_path / "protocol"
    shutil.copytree(carry_run, run)
    (run / "plan.json").write_text(json.dumps(PLAN))
    m = json.loads((run / "metrics.json").read_text())
    # the carry (its protocol now) logs its own steps: replaced by the hand-made ones
    m["events"] = [e for e in m["events"] if not e["kind"].startswith("step_")]
    m["events"] += [{"t": 0.5, "kind": "step_started", "index": 0},
                    {"t": 5.0, "kind": "step_done", "index": 0},
                    {"t": 5.0, "kind": "step_started", "index": 1},
                    {"t": 12.0, "kind": "step_failed", "index": 1, "why": "marble lost"}]
    (run / "metrics.json").write_text(json.dumps(m))
    broken = tmp_path / "broken"
    shutil.copytree(carry_run, broken)
    (broken / "plan.json").write_text('{"steps": [{"index": 0, "start_s": 1}]}')
    viewer = Viewer(runs=[RunDir(run), RunDir(carry_run)], port=0).start()
    try:
        browser.get(viewer.url)
        wait_js(browser, "window.viewer && window.viewer.ready")
        assert browser.find_element(By.ID, "planbox").is_displayed()
        items = browser.find_elements(By.CSS_SELECTOR, "#plan li")
        assert [li.get_attribute("data-index") for li in items] == ["0", "1", "2"]
        assert "carry (0, 1) 10.00–20.00 s" in items[2].text
        assert _current(browser, 0.2) == [[], []]  # before step_started
        assert _current(browser, 3.0) == [[0], []]
        assert "step 0 move of 3" in browser.find_element(By.ID, "step").text
        assert _current(browser, 7.0) == [[1], []]
        assert _current(browser, 15.0) == [[], []]  # step 1 failed: nothing runs after it
        wait_js(browser, "document.querySelector('#plan li[data-index=\"1\"]')"
                         ".dataset.state === 'failed'")
        assert browser.find_element(By.CSS_SELECTOR, '#plan li[data-index="0"]') \
            .get_attribute("data-state") == "done"
        assert not browser.find_element(By.ID, "step").is_displayed()
        # a click on a step moves the cursor to its planned start
        browser.find_element(By.CSS_SELECTOR, '#plan li[data-index="1"]').click()
        assert browser.execute_script("return window.viewer.cursor;") == pytest.approx(5.0)
    finally:
        viewer.stop()
    for runs in ([RunDir(carry_run)], [RunDir(broken)]):
        viewer = Viewer(runs=runs, port=0).start()
        try:
            browser.get(viewer.url)
            wait_js(browser, "window.viewer && window.viewer.ready")
            box = browser.find_element(By.ID, "planbox")
            if runs[0].path == carry_run:  # no plan.json: nothing about a plan
                assert not box.is_displayed()
            else:
                assert box.is_displayed()
                note = browser.find_element(By.ID, "plannote").text
                assert "plan not shown" in note and "steps[0].end_s" in note, note
        finally:
            viewer.stop()


def test_a_live_protocol_run_shows_its_plan_and_the_step_it_is_in(browser, carry_run,
                                                                 tmp_path):
    """Live: the plan from the run folder, the current step from the logged step events
    (the log's events column: the k-th step_started is the plan's k-th step)."""
    import shutil

    from sandbox.view.live import LiveFeed
    from sandbox.view.rundir import RunDir
    from sandbox.view.server import Viewer

    d = tmp_path / "live"
    d.mkdir()
    shutil.copy(carry_run / "params.json", d / "params.json")
    (d / "plan.json").write_text(json.dumps(PLAN))
    src = RunDir(carry_run)
    feed = LiveFeed(name="live", scenario="carry", controlled=[0], n_marbles=2)
    feed.run_dir, feed.state = d, "running"
    viewer = Viewer(feed=feed, port=0).start()

    def push(a: int, b: int, events: dict[int, str]) -> None:
        for k in range(a, b):
            row = {c: float(v[k]) for c, v in src.data.items()}
            feed.push_row({**row, "reason": "", "events": events.get(k, "")})
        feed.wake()

    try:
        browser.get(viewer.url)
        wait_js(browser, "window.viewer && window.viewer.ready")
        push(0, 90, {15: "step_started"})  # to 3 s; step 0 from 0.5 s
        wait_js(browser, "window.viewerStats.rows >= 90 && window.viewerStats.currentSteps"
                         " && window.viewerStats.currentSteps[0].length === 1")
        assert browser.execute_script("return window.viewerStats.currentSteps;") == [[0]]
        assert [li.get_attribute("data-index")
                for li in browser.find_elements(By.CSS_SELECTOR, "#plan li")] == ["0", "1", "2"]
        push(90, 240, {150: "step_done;step_started"})  # to 8 s: step 1 from 5 s
        wait_js(browser, "window.viewerStats.rows >= 240 && "
                         "window.viewerStats.currentSteps[0][0] === 1")
        assert "step 1 hold of 3" in browser.find_element(By.ID, "step").text
        assert browser.find_element(By.CSS_SELECTOR, '#plan li[data-index="0"]') \
            .get_attribute("data-state") == "done"
    finally:
        feed.end("finished")
        browser.get("about:blank")
        viewer.stop(1.0)
