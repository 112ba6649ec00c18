"""What ``--live`` costs: ``python -m benchmarks.bench_live [--pairs N] [--rig]``.

* Simulation (in this process, as ``sandbox run NAME --live`` runs, without ``--pace``): per
  scenario (``carry``, its own ~85 s; ``setup3`` 900 s on the per-tick loop; ``setup1``
  7200 s on the lean loop in C) and per page condition (``none``: nobody watching;
  ``chromium``: headless Chromium showing the page, connected and drawn before the run as
  with ``--live-wait``; ``client``: a websocket client in another process that decodes
  everything), ``N`` pairs of runs without and with ``--live``, the order alternating in
  each pair (off-live, live-off, ...) so a drift of the shared machine falls on both. The
  cost is the median of the per-pair ratios (live / off - 1) of the loop's wall time, of the
  whole process's CPU time (the server's threads as well; Chromium's own CPU is in its
  processes) and of the loop thread's CPU time, each with a 95 % bootstrap interval of that
  median (the pairs resampled). One line per condition, with the verdict against the 10 %
  target: ``met`` when the interval's top is within it, ``met by the median, not beyond the
  noise`` when only the median is, else ``MISSED``.
* Rig (``--rig``): ``sandbox hw run setup1`` against a fresh emulator per run without
  ``--live``, with it, and with a websocket-client page (``--live-wait``); overruns, ticks and
  the latest tick. Target: no added overruns at 30 fps. With headless Chromium as the page:
  ``tests/view/test_view_browser.py``.

``uptime`` is printed before and after: figures from a shared machine are noisy, and only
the pairs of one invocation are compared.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from hardware.emulator_process import EmulatorProcess

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
CASES = ("off", "live", "live+page")


class _Page(threading.Thread):
    """A websocket client that takes everything a page gets until the server closes."""

    def __init__(self, url: str):
        super().__init__(daemon=True)
        self.url = url.split("?")[0].rstrip("/").replace("http://", "ws://") + "/ws"
        self.frames = self.rows = 0

    def run(self) -> None:
        asyncio.run(self._go())

    async def _go(self) -> None:
        import aiohttp

        async with aiohttp.ClientSession() as s:
            for _ in range(100):
                try:
                    ws = await s.ws_connect(self.url)
                    break
                except aiohttp.ClientError:
                    await asyncio.sleep(0.05)
            else:
                return
            async for msg in ws:
                if msg.type == aiohttp.WSMsgType.BINARY:  # header line + JPEG or rows
                    head = json.loads(bytes(msg.data).split(b"\n", 1)[0])
                    if head["type"] == "rows":
                        self.rows += head["n"]
                    else:
                        self.frames += 1
                    continue
                if msg.type != aiohttp.WSMsgType.TEXT:
                    break
                m = json.loads(msg.data)
                if m["type"] == "frame":
                    self.frames += 1
                elif m["type"] == "rows":
                    self.rows += len(m["rows"])
                elif m["type"] == "status" and m["state"] in ("finished", "stopped", "failed"):
                    break  # the page is closed: the host serves it until then


def _run(args: list[str], case: str) -> tuple[dict[str, Any], _Page | None]:
    """A ``sandbox`` subprocess for one case; its metrics and the page client, if any."""
    cmd = [sys.executable, "-m", "sandbox", *args]
    if case != "off":
        cmd += ["--live", "--view-port", "0"]
    if case == "live+page":  # the page connects first (the run waits for it), then the run
        cmd += ["--live-wait", "30"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    page = None
    if case == "live+page":
        assert p.stdout is not None
        line = p.stdout.readline()
        m = re.search(r"http://\S+", line)
        assert m, line
        page = _Page(m.group(0))
        page.start()
    _, err = p.communicate(timeout=300)
    if p.returncode not in (0,):
        raise RuntimeError(f"{' '.join(args)} [{case}]: exit {p.returncode}: {err.strip()}")
    out = Path(args[args.index("--out") + 1])
    return json.loads((out / "metrics.json").read_text()), page


_CLIENT = r"""
import asyncio, json, sys
import aiohttp
async def go():
    async with aiohttp.ClientSession() as s:
        ws = await s.ws_connect(sys.argv[1])
        await ws.send_str(json.dumps({"type": "ready"}))
        async for msg in ws:
            if msg.type == aiohttp.WSMsgType.BINARY:
                json.loads(bytes(msg.data).split(b"\n", 1)[0])
                continue
            if msg.type != aiohttp.WSMsgType.TEXT:
                break
            m = json.loads(msg.data)
            if m.get("type") == "status" and m.get("state") in ("finished", "stopped", "failed"):
                break
asyncio.run(go())
"""

#: Simulated runs: scenario -> duration, s (None: its own; carry ends at the dispense, ~85 s).
#: setup3 runs on the per-tick loop (Python), setup1 on the lean loop (C), with --live as well.
LEAN = ("setup1",)  # on the lean loop the hooks run once per chunk of 256 ticks
SIM_RUNS: dict[str, float | None] = {"carry": None, "setup3": 900.0, "setup1": 7200.0}
PAGES = ("none", "chromium", "client")
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync",
                  "--force-device-scale-factor=1", "--window-size=1400,1200")


class _Chromium:
    """Headless Chromium through Selenium, started once; ``open(url)`` shows a live page."""

    def __init__(self) -> None:
        import shutil

        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service

        chromium = shutil.which("chromium") or shutil.which("chromium-browser")
        driver_bin = shutil.which("chromedriver")
        if not chromium or not driver_bin:
            raise RuntimeError("needs chromium and chromium-driver")
        opts = webdriver.ChromeOptions()
        opts.binary_location = chromium
        for f in CHROMIUM_FLAGS:
            opts.add_argument(f)
        self._profile = tempfile.TemporaryDirectory()
        opts.add_argument(f"--user-data-dir={self._profile.name}")
        self.driver = webdriver.Chrome(options=opts, service=Service(executable_path=driver_bin))
        self.driver.set_page_load_timeout(30)

    def open(self, url: str) -> None:
        self.driver.get(url)

    def blank(self) -> None:
        self.driver.get("about:blank")

    def close(self) -> None:
        self.driver.quit()
        self._profile.cleanup()


def _sim_once(module: Any, params: Any, live: bool, page: str,
              chromium: _Chromium | None) -> dict[str, float]:
    """One simulated run in this process, as ``sandbox run NAME [--live]`` runs it (without
    ``--pace``), with a page attached when ``page`` says so (connected and drawn before the
    run starts, as ``--live-wait`` does). Wall time of the loop (``metrics.json``'s
    ``wall_s``), CPU time of the loop's thread and of the whole process (the server's threads
    as well) over the run."""
    import gc

    from sandbox.cli.view import wait_for_page
    from sandbox.tasks.runner import run_scenario
    from sandbox.view.live import LiveFeed, LiveHook

    hook = viewer = client = None
    if live:
        from sandbox.view.server import Viewer

        feed = LiveFeed(name=module.NAME, scenario=module.NAME, controlled=[0], n_marbles=1)
        hook = LiveHook(feed)
        viewer = Viewer(feed=feed, port=0).start()
        if page == "chromium":
            assert chromium is not None
            chromium.open(viewer.url)
        elif page == "client":  # a websocket client in another process that decodes everything
            client = subprocess.Popen([sys.executable, "-c", _CLIENT,
                                       f"ws://127.0.0.1:{viewer.port}/ws"], env=ENV)
        if page != "none" and not wait_for_page(feed, 30.0):
            raise RuntimeError(f"no {page} page connected in 30 s")
    gc.collect()
    with tempfile.TemporaryDirectory() as tmp:
        g0 = _page_cpu_s()
        c0, p0 = time.thread_time(), time.process_time()
        r = run_scenario(module, params, tmp, plots=False, screenshots_s=(), live=hook)
        c1, p1 = time.thread_time(), time.process_time()
        g1 = _page_cpu_s()
    out = {"wall_s": float(r.metrics["wall_s"]), "loop_cpu_s": c1 - c0,
           "process_cpu_s": p1 - p0, "sim_s": float(r.metrics["sim_s"]),
           "other_threads_cpu_s": (p1 - p0) - (c1 - c0), "ticks": float(len(r.rows)),
           "page_cpu_s": g1 - g0}
    if viewer is not None:
        assert hook is not None
        out["frames"] = float(hook.feed.frame.seq if hook.feed.frame else 0)
        out["frames_s"] = hook.frames_s
        hook.feed.end("finished", {"ticks": len(r.rows)})
        if chromium is not None and page == "chromium":
            chromium.blank()  # the page is closed (the server serves it until then)
        viewer.stop(10.0)
    if client is not None:
        client.wait(30)
    time.sleep(0.3)  # the page's last drawing (and the machine) settles before the next run
    return out


def _page_cpu_s() -> float:
    """CPU time so far of this process's child processes (Chromium and its driver), s; NaN
    without psutil."""
    try:
        import psutil
    except ImportError:
        return float("nan")
    tot = 0.0
    for c in psutil.Process().children(recursive=True):
        try:
            t = c.cpu_times()
            tot += t.user + t.system
        except psutil.Error:
            continue
    return tot


def _hook_us_per_tick(n: int = 100000) -> float:
    """The per-tick hooks with nobody watching (``on_tick`` + ``on_row``), us per tick."""
    from types import SimpleNamespace

    from sandbox.view.live import LiveFeed, LiveHook

    hook = LiveHook(LiveFeed(name="x", scenario="x", controlled=[0], n_marbles=1),
                    framer=lambda t: None)
    tick, row = SimpleNamespace(k=1, t_s=0.1), {"t_s": 0.1}
    on_tick, on_row = hook.on_tick, hook.on_row
    t0 = time.perf_counter()
    for _ in range(n):
        on_tick(tick)
        on_row(row)
    return 1e6 * (time.perf_counter() - t0) / n


def _bootstrap_median(x: list[float], n: int = 4000, seed: int = 0) -> tuple[float, float]:
    """95 % interval of the median of ``x`` by the bootstrap (resampling the pairs)."""
    import numpy as np

    a = np.asarray(x, float)
    rng = np.random.default_rng(seed)
    med = np.median(a[rng.integers(0, len(a), (n, len(a)))], axis=1)
    lo, hi = np.percentile(med, [2.5, 97.5])
    return float(lo), float(hi)


def bench_sim(pairs: int, scenarios: list[str], pages: list[str]) -> dict[str, Any]:
    """Per scenario and page: ``pairs`` pairs of runs without and with ``--live``, the order
    alternating (ABBA...), so a drift of the machine falls on both; the cost is the median of
    the per-pair ratios (with its 95 % bootstrap interval), of the wall time and of the
    process's CPU time."""
    from sandbox.tasks import get
    from sandbox.tasks.runner import resolve_params

    chromium = None
    if "chromium" in pages:
        try:
            chromium = _Chromium()
        except Exception as exc:  # noqa: BLE001 - no browser here: say so, measure the rest
            print(f"no Chromium page: {exc}", file=sys.stderr)
            pages = [p for p in pages if p != "chromium"]
    results: dict[str, Any] = {}
    hook_us = _hook_us_per_tick()
    try:
        for name in scenarios:
            module = get(name)
            params = resolve_params(module, duration_s=SIM_RUNS.get(name))
            _sim_once(module, params, False, "none", None)  # warm: imports, caches, OpenCV
            for page in pages:  # and the browser's first page (its own start-up)
                _sim_once(module, params, True, page, chromium)
            for page in pages:
                runs: dict[str, list[dict[str, float]]] = {"off": [], "live": []}
                for i in range(pairs):
                    order = (False, True) if i % 2 == 0 else (True, False)
                    for live in order:
                        runs["live" if live else "off"].append(
                            _sim_once(module, params, live, page, chromium))
                ratios = {k: [b[k] / a[k] for a, b in zip(runs["off"], runs["live"],
                                                          strict=True)]
                          for k in ("wall_s", "process_cpu_s", "loop_cpu_s")}
                cost = {k: 100.0 * (statistics.median(v) - 1.0) for k, v in ratios.items()}
                ci = {k: tuple(100.0 * (x - 1.0) for x in _bootstrap_median(v))
                      for k, v in ratios.items()}
                off_wall = statistics.median(x["wall_s"] for x in runs["off"])
                lv = runs["live"]
                own = {  # the viewer's own work in the run's process, and the page's CPU
                    "frames_pct": 100 * statistics.median(x["frames_s"] / x["wall_s"] for x in lv),
                    "server_pct": 100 * statistics.median(
                        (b["other_threads_cpu_s"] - a["other_threads_cpu_s"]) / b["wall_s"]
                        for a, b in zip(runs["off"], lv, strict=True)),
                    "page_pct": 100 * statistics.median(x["page_cpu_s"] / x["wall_s"]
                                                        for x in lv),
                    "hooks_pct": 100 * hook_us * 1e-6 * statistics.median(
                        x["ticks"] / x["wall_s"] for x in lv) if name not in LEAN else 0.0,
                }
                results[f"{name}/{page}"] = {
                    "scenario": name, "page": page, "pairs": pairs,
                    "sim_s": runs["off"][0]["sim_s"], "off_wall_s": off_wall,
                    "live_wall_s": statistics.median(x["wall_s"] for x in runs["live"]),
                    "cost_pct": cost, "ci95_pct": ci, "own": own,
                    "frames_median": statistics.median(x.get("frames", 0) for x in runs["live"]),
                    "runs": runs,
                }
                print(_sim_line(results[f"{name}/{page}"]), flush=True)
    finally:
        if chromium is not None:
            chromium.close()
    return results


def _sim_line(r: dict[str, Any]) -> str:
    """One line per condition: the cost with its interval, and whether it is within 10 %."""
    c, ci = r["cost_pct"], r["ci95_pct"]
    hi = ci["wall_s"][1]
    verdict = ("met" if hi <= 10.0 else "met by the median, not beyond the noise"
               if c["wall_s"] <= 10.0 else "MISSED")
    page = {"none": "no page", "chromium": "headless Chromium page",
            "client": "websocket-client page"}[r["page"]]
    return (f"sim {r['scenario']} {r['sim_s']:g} s, {page}: --live costs wall "
            f"{c['wall_s']:+.1f} % [95 % CI {ci['wall_s'][0]:+.1f}, {hi:+.1f}], process CPU "
            f"{c['process_cpu_s']:+.1f} % [{ci['process_cpu_s'][0]:+.1f}, "
            f"{ci['process_cpu_s'][1]:+.1f}], loop CPU {c['loop_cpu_s']:+.1f} % (median of "
            f"{r['pairs']} paired ratios; without --live {r['off_wall_s']:.2f} s, "
            f"{r['sim_s'] / r['off_wall_s']:.0f}x real time; {r['frames_median']:.0f} frames "
            f"made): target <= 10 % {verdict}\n  of which the viewer's own work in the run's "
            f"process: hooks {r['own']['hooks_pct']:.1f} % and frames "
            f"{r['own']['frames_pct']:.1f} % of the loop's wall, server threads "
            f"{r['own']['server_pct']:.1f} % of a core; the page's own CPU "
            f"{r['own']['page_pct']:.0f} % of a core (on the same 2 cores)")


def _emulator(tmp: Path) -> EmulatorProcess:
    return EmulatorProcess(["--seed", "7", "--calib-out", str(tmp / "calib.json")], env=ENV,
                           cwd=tmp)


def bench_rig(repeats: int, duration_s: float) -> dict[str, Any]:
    res: dict[str, list[dict[str, float]]] = {c: [] for c in CASES}
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        for r in range(repeats):
            for case in CASES:
                try:
                    with _emulator(tmp) as e:
                        out = tmp / f"hw-{case}-{r}"
                        m, _ = _run(["hw", "run", "setup1", *e.host_args(), "--duration",
                                     str(duration_s), "--quiet", "--no-plots", "--out", str(out)],
                                    case)
                except RuntimeError as exc:  # e.g. the watchdog tripped on a loaded machine
                    print(f"rig [{case}] failed: {exc}", file=sys.stderr)
                    continue
                hw = m["hardware"]
                res[case].append({"overruns": hw["overruns"], "ticks": hw["ticks"],
                                  "max_late_ms": 1e3 * hw["max_late_s"]})
    return {"runs": res, "overruns_median": {
        c: statistics.median(x["overruns"] for x in v) for c, v in res.items() if v}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_live")
    ap.add_argument("--pairs", "--repeats", type=int, default=10,
                    help="pairs of simulated runs (without, with --live) per condition")
    ap.add_argument("--scenarios", default=",".join(SIM_RUNS),
                    help=f"simulated runs (default {','.join(SIM_RUNS)})")
    ap.add_argument("--pages", default="none,chromium",
                    help=f"page conditions, of {','.join(PAGES)} (default none,chromium)")
    ap.add_argument("--rig", action="store_true", help="also the rig path (emulator)")
    ap.add_argument("--rig-only", action="store_true", help="only the rig path")
    ap.add_argument("--rig-repeats", type=int, default=3)
    ap.add_argument("--rig-duration", type=float, default=5.0)
    ap.add_argument("--json", action="store_true", help="print every run's figures as JSON")
    a = ap.parse_args(argv)
    pages = [p for p in a.pages.split(",") if p]
    bad = [p for p in pages if p not in PAGES]
    if bad:
        ap.error(f"--pages: {','.join(bad)}: allowed {','.join(PAGES)}")
    t0 = time.monotonic()
    print(f"uptime: {_uptime()}", flush=True)
    out: dict[str, Any] = {}
    if not a.rig_only:
        out["sim"] = bench_sim(a.pairs, [s for s in a.scenarios.split(",") if s], pages)
    if a.rig or a.rig_only:
        out["rig"] = bench_rig(a.rig_repeats, a.rig_duration)
        for c, v in out["rig"]["runs"].items():
            print(f"rig setup1 {a.rig_duration:g} s [{c}]: "
                  + "; ".join(f"{x['overruns']}/{x['ticks']} overruns, max late "
                              f"{x['max_late_ms']:.1f} ms" for x in v))
    if a.json:
        print(json.dumps(out, indent=1))
    print(f"uptime: {_uptime()} ({time.monotonic() - t0:.0f} s)")
    return 0


def _uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "?"


if __name__ == "__main__":
    sys.exit(main())
