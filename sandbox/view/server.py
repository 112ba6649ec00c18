"""The viewer's web server (aiohttp, the ``[view]`` extra), run in a thread of its own.

Routes (all on ``127.0.0.1`` unless ``--host`` says otherwise):

* ``GET /`` the page; ``GET /static/...`` its script and style, ``/static/vendor/...`` the
  plotting library (uPlot), all shipped in the package;
* ``GET /api/info`` mode (``replay`` or ``live``) and each run's summary and metrics;
* ``GET /api/run/{i}/series`` a replayed run's log columns and events;
* ``GET /api/run/{i}/frame?t=S`` the pool of run ``i`` at ``S`` s, PNG;
* ``GET /ws`` a live run's status and its metrics over the rows so far (JSON text
  messages), rows (binary: a JSON header line, then float64 values) and frames (binary: a
  JSON header line, then the JPEG) as they come;
* ``GET /api/live/frame?t=S`` a live run's pool at ``S`` s, for scrubbing back: the recorded
  camera frame at or before ``S`` on the rig (JPEG), else re-rendered from the rows so far (PNG);
* ``POST /api/stop`` stop the live run: 403 without the run's token (``X-Token`` header or
  ``?token=``) or without a same-origin ``Origin``.

Only the operator's browser (the model of Jupyter Server's ``allow_origin`` and
``allow_remote_access``): every request, the websocket's handshake included, is refused (403,
one line on stderr) when its ``Host`` is not the address the server is bound to (a
DNS-rebinding page's Host is its own name), when it has an ``Origin`` other than the page's
own, or when the browser says it comes from another site (``Sec-Fetch-Site``). Every response
carries ``Referrer-Policy: no-referrer`` and a Content-Security-Policy that lets the page load
and connect to nothing but this server.

The socket is bound in the caller's thread, so a port in use is a one-line
:class:`~sandbox.errors.ConfigError` before anything runs.
"""

from __future__ import annotations

import asyncio
import bisect
import errno
import hmac
import json
import math
import socket
import threading
import time
from importlib import resources
from pathlib import Path
from typing import Any

from aiohttp import WSMsgType, web

from sandbox.errors import ConfigError
from sandbox.view.live import UNPACED_ROWS_EVERY_S, LiveFeed, LiveMetrics
from sandbox.view.rundir import RunDir, read_plan

STATIC = Path(str(resources.files("sandbox.view") / "static"))

ROWS_EVERY_S = 0.1
"""A live page gets new rows at most this often, s (its plots redraw at 2 Hz); frames and state
changes wake the sender at once (:attr:`LiveFeed.notify`)."""

STATUS_EVERY_S = 0.5
"""A live page's status with only a new tick count is sent at most this often, s (any other
change at once)."""

MAX_ROWS_PER_MESSAGE = 2000
"""Rows in one message every ``ROWS_EVERY_S`` (scaled with the interval of a run without
``--pace``): a page behind a fast run catches up at 20000 rows per s, and at once at the end."""
LIVE_COLUMNS_SKIP = ("reason", "events")

LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
ALL_INTERFACES = ("0.0.0.0", "::", "")

MAX_REFUSALS_LOGGED = 20
"""Refused requests logged one line each; after that one line per 100 (a page that retries
must not flood the operator's terminal)."""


def content_security_policy(host: str) -> str:
    """The page's CSP for a request to ``host`` (``name:port``, already allowed): scripts,
    styles and images from this server only (images also from the page's own ``blob:`` URLs),
    connections to it and its websocket only, no frames, forms, plugins or base URL."""
    return ("default-src 'none'; script-src 'self'; style-src 'self'; "
            "img-src 'self' blob: data:; "
            f"connect-src 'self' ws://{host}; font-src 'self'; base-uri 'none'; "
            "form-action 'none'; frame-ancestors 'none'; object-src 'none'")


SECURITY_HEADERS = {
    "Referrer-Policy": "no-referrer",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Cross-Origin-Resource-Policy": "same-origin",
    "Cross-Origin-Opener-Policy": "same-origin",
}


def split_host(value: str) -> tuple[str, int | None]:
    """``Host`` header value -> (lower-case name without brackets, port or None)."""
    value = value.strip().lower()
    if value.startswith("["):  # [v6]:port
        name, _, rest = value[1:].partition("]")
        port = rest[1:] if rest.startswith(":") else ""
    elif value.count(":") == 1:
        name, _, port = value.partition(":")
    else:
        name, port = value, ""
    try:
        return name, (int(port) if port else None)
    except ValueError:
        return name, -1


def _rows_message(rows: Any, a: int, b: int, columns: list[str]) -> tuple[bytes, Any]:
    """Rows ``a:b`` of the feed's :class:`~sandbox.view.live.RowLog` as one binary message:
    a JSON header line ``{"type": "rows", "n": N, "events": [[t_s, "kind;kind"]...]}``, a
    newline, then ``N x len(columns)`` float64 values (little endian, row-major, in the
    columns' order; booleans 0/1); and those values as an array (the live metrics' copy).

    C-speed on purpose (itemgetter or the lean loop's columns, one numpy conversion, no float
    formatting): this thread shares the GIL with the control loop.
    """
    body, events = rows.values(a, b, columns)
    head = json.dumps({"type": "rows", "n": int(body.shape[0]), "events": events}).encode()
    return head + b"\n" + body.tobytes(), body


def _warm_encoder() -> None:
    import cv2
    import numpy as np

    cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))


def bind(host: str, port: int) -> socket.socket:
    """A listening TCP socket on ``host:port``; :class:`ConfigError` when it cannot be had."""
    if not 0 <= int(port) <= 65535:
        raise ConfigError(f"--port {port}: allowed 0..65535 (0: any free port)")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise ConfigError(f"--host {host}: {exc.strerror}") from None
    family = infos[0][0]
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(infos[0][4])
    except OSError as exc:
        sock.close()
        if exc.errno == errno.EADDRINUSE:
            raise ConfigError(f"--port {port}: in use on {host} (pick another, 0: any)") from None
        raise ConfigError(f"--host {host} --port {port}: {exc.strerror}") from None
    sock.listen(16)
    sock.setblocking(False)
    return sock



def _query_time_s(request: web.Request) -> float:
    """The ``t`` query parameter in s (default 0); HTTP 400 unless a finite number."""
    try:
        t = float(request.query.get("t", "0"))
    except ValueError:
        raise web.HTTPBadRequest(text="t: expected a time in s") from None
    if not math.isfinite(t):
        raise web.HTTPBadRequest(text="t: expected a finite time in s")
    return t

class Viewer:
    """The page's server for replayed runs and/or one live feed.

    Parameters
    ----------
    runs : list of RunDir
        Runs to replay (``sandbox view``); empty for a live run.
    feed : LiveFeed, optional
        The live run (``--live``).
    host, port : str, int
        Where to listen (port 0: any free port).
    """

    def __init__(self, runs: list[RunDir] | None = None, feed: LiveFeed | None = None,
                 host: str = "127.0.0.1", port: int = 0):
        self.runs = list(runs or [])
        self.feed = feed
        self.host = host
        self.sock = bind(host, port)
        self.port = int(self.sock.getsockname()[1])
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._runner: web.AppRunner | None = None
        self._jpeg: tuple[int, bytes] = (0, b"")
        self._stopping = False
        self._news: asyncio.Event | None = None  # set (and replaced) when the feed has news
        self._history: Any = None  # LiveRun over the feed, made at the first scrub
        self.error: BaseException | None = None
        self._energy: dict[str, float] | None = None
        self._metrics = LiveMetrics(feed, self._energy_model) if feed is not None else None
        self.refused = 0
        """Requests refused for their Host, Origin or token so far (each logged, see
        ``MAX_REFUSALS_LOGGED``)."""
        self._names = self._host_names(host)

    @staticmethod
    def _host_names(host: str) -> set[str]:
        """Host names (lower case) a request may carry: the bound address, and its loopback
        names; on all interfaces also this machine's name (any of its IP addresses is checked
        against the connection's own, :meth:`_host_ok`)."""
        h = host.strip("[]").lower()
        names = {h}
        if h in ALL_INTERFACES or h in LOOPBACK_NAMES or h.startswith("127."):
            names.update(LOOPBACK_NAMES)
        if h in ALL_INTERFACES:
            for n in (socket.gethostname(), socket.getfqdn()):
                names.add(n.lower())
        names.discard("")
        return names

    def also_served(self) -> str:
        """For the printed line: where else the page is served (``--host 0.0.0.0``), else ""."""
        if self.host.strip("[]") not in ALL_INTERFACES:
            return ""
        q = f"?token={self.feed.token}" if self.feed is not None else ""
        name = socket.gethostname()
        return (f" (on all interfaces: also http://{name}:{self.port}/{q} and at this "
                f"machine's IP addresses, port {self.port})")

    @property
    def url(self) -> str:
        """The page's address, with the Stop token of a live run."""
        host = self.host if self.host not in ("0.0.0.0", "::", "") else "127.0.0.1"
        if ":" in host:
            host = f"[{host}]"
        q = f"?token={self.feed.token}" if self.feed is not None else ""
        return f"http://{host}:{self.port}/{q}"

    # ------------------------------------------------------------ thread
    def start(self) -> Viewer:
        """Serve from a daemon thread; returns once the server accepts connections."""
        self._thread = threading.Thread(target=self._serve, name="sandbox-view", daemon=True)
        self._thread.start()
        self._ready.wait(10)
        if self.error is not None:
            raise ConfigError(f"viewer: {self.error}")
        return self

    def _serve(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        asyncio.set_event_loop(loop)
        try:
            loop.run_until_complete(self._setup())
        except Exception as exc:  # reported by start()
            self.error = exc
            self._ready.set()
            return
        self._ready.set()
        try:
            loop.run_forever()
        finally:
            loop.run_until_complete(self._cleanup())
            loop.close()

    # ------------------------------------------------------------ only the operator's browser
    def _host_ok(self, request: web.Request) -> bool:
        name, port = split_host(request.headers.get("Host", ""))
        if port != self.port:
            return False
        if name in self._names:
            return True
        # on all interfaces, an IP literal is allowed when it is the address this connection
        # came in on (a rebinding page's Host is a name, never the IP it resolved to)
        sock = request.transport.get_extra_info("sockname") if request.transport else None
        return (self.host.strip("[]") in ALL_INTERFACES and sock is not None
                and name == str(sock[0]).lower())

    def _origin_ok(self, request: web.Request, required: bool) -> bool:
        """The page's own origin (``http://`` + its Host), or none when ``required`` is
        False (a client that is no browser: a browser always sends one for a websocket and a
        POST)."""
        site = request.headers.get("Sec-Fetch-Site", "")
        if site and site not in ("same-origin", "none"):
            return False
        origin = request.headers.get("Origin")
        if origin is None:
            return not required
        return origin.lower() == "http://" + request.headers.get("Host", "").lower()

    def _refuse(self, request: web.Request, why: str) -> web.Response:
        from sandbox.view.live import warn

        self.refused += 1
        if self.refused <= MAX_REFUSALS_LOGGED or self.refused % 100 == 0:
            peer = request.remote or "?"
            warn(f"viewer refused {request.method} {request.path} from {peer}: {why} "
                 f"({self.refused} refused so far)")
        return web.json_response({"error": f"forbidden: {why}"}, status=403)

    @web.middleware
    async def _guard(self, request: web.Request, handler: Any) -> web.StreamResponse:
        if not self._host_ok(request):
            return self._refuse(request, f"Host {request.headers.get('Host', '')!r} is not "
                                "this server's address")
        if not self._origin_ok(request, required=False):
            return self._refuse(request, f"Origin {request.headers.get('Origin')!r} "
                                f"(Sec-Fetch-Site {request.headers.get('Sec-Fetch-Site')!r}) "
                                "is not this page")
        return await handler(request)

    async def _headers(self, request: web.Request, response: web.StreamResponse) -> None:
        response.headers.update(SECURITY_HEADERS)
        # the websocket the page may open: its own Host once that is allowed, else ours
        host = request.headers.get("Host", "") if self._host_ok(request) else \
            f"{self.url.split('/')[2]}"
        response.headers["Content-Security-Policy"] = content_security_policy(host)

    async def _setup(self) -> None:
        app = web.Application(middlewares=[self._guard])
        app.on_response_prepare.append(self._headers)
        app.add_routes([
            web.get("/", self._index),
            web.get("/static/{name}", self._static),
            web.get("/static/vendor/{name}", self._vendor),
            web.get("/api/info", self._info),
            web.get("/api/run/{i}/series", self._series),
            web.get("/api/run/{i}/frame", self._frame),
            web.get("/api/live/frame", self._live_frame),
            web.post("/api/stop", self._stop),
            web.get("/ws", self._ws),
        ])
        # a page that stopped reading must not hold the shutdown up
        if self.feed is not None:  # the encoder's first call and its worker thread now,
            loop = asyncio.get_running_loop()
            await loop.run_in_executor(None, _warm_encoder)  # not mid-run
            self._news = asyncio.Event()

            def news() -> None:  # the run's threads: one self-pipe write, never a wait
                loop.call_soon_threadsafe(self._announce)

            self.feed.notify = news
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False,
                                     shutdown_timeout=0.5)
        await self._runner.setup()
        await web.SockSite(self._runner, self.sock).start()

    async def _cleanup(self) -> None:
        if self._runner is not None:
            await self._runner.cleanup()

    def _announce(self) -> None:
        """Event-loop thread: wake every live page's sender."""
        if self._news is not None:
            news, self._news = self._news, asyncio.Event()
            news.set()

    def stop(self, linger_s: float | None = 0.0) -> None:
        """Stop serving once every page is closed, waiting ``linger_s`` at most (None: no
        limit; a KeyboardInterrupt ends the wait)."""
        if self._loop is None or self._thread is None:
            return
        deadline = math.inf if linger_s is None else time.monotonic() + linger_s
        while self.feed is not None and time.monotonic() < deadline:
            if self.feed.viewers <= 0:  # a page stays connected until it is closed
                break
            time.sleep(0.01)
        self._stopping = True
        if self.feed is not None:
            self.feed.notify = None
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(5)

    # ------------------------------------------------------------ handlers
    async def _index(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def _static(self, request: web.Request) -> web.StreamResponse:
        name = request.match_info["name"]
        p = STATIC / name
        if "/" in name or name.startswith(".") or not p.is_file():
            raise web.HTTPNotFound()
        return web.FileResponse(p)

    async def _vendor(self, request: web.Request) -> web.StreamResponse:
        """The vendored plotting library (uPlot, static/vendor/), cached by the browser."""
        name = request.match_info["name"]
        p = STATIC / "vendor" / name
        if "/" in name or name.startswith(".") or not p.is_file():
            raise web.HTTPNotFound()
        return web.FileResponse(p, headers={"Cache-Control": "max-age=86400"})

    def _run(self, request: web.Request) -> RunDir:
        try:
            return self.runs[int(request.match_info["i"])]
        except (ValueError, IndexError):
            raise web.HTTPNotFound(text="no such run") from None

    async def _info(self, request: web.Request) -> web.Response:
        loop = asyncio.get_running_loop()
        runs = [await loop.run_in_executor(None, r.summary) for r in self.runs]
        info: dict[str, Any] = {"mode": "live" if self.feed is not None else "replay",
                                "runs": runs}
        if self.feed is not None:
            f = self.feed
            info["live"] = {"name": f.name, "scenario": f.scenario, "controlled": f.controlled,
                            "n_marbles": f.n_marbles, "rig": f.rig, "status": f.status()}
        return web.json_response(info, dumps=lambda o: json.dumps(o, allow_nan=False))

    async def _series(self, request: web.Request) -> web.Response:
        run = self._run(request)
        loop = asyncio.get_running_loop()
        body = await loop.run_in_executor(
            None, lambda: json.dumps({"series": run.series(), "events": run.events(),
                                      "plan": run.plan, "plan_problem": run.plan_problem},
                                     allow_nan=False))
        return web.Response(text=body, content_type="application/json")

    async def _frame(self, request: web.Request) -> web.Response:
        run = self._run(request)
        t = _query_time_s(request)
        loop = asyncio.get_running_loop()
        png = await loop.run_in_executor(None, run.frame_png, t)
        k = run.index_at(t)
        return web.Response(body=png, content_type="image/png",
                            headers={"X-Frame-T": repr(float(run.t_s[k])),
                                     "Cache-Control": "no-store"})

    async def _live_frame(self, request: web.Request) -> web.Response:
        feed = self.feed
        if feed is None:
            raise web.HTTPNotFound(text="not a live run")
        t = _query_time_s(request)
        loop = asyncio.get_running_loop()
        rec = feed.recorded
        if rec:  # the rig's recorded camera frames (tracker overlay): the one at or before t
            j = max(0, bisect.bisect_right([r[0] for r in rec], t + 1e-9) - 1)
            t_f, path = rec[j]
            body = await loop.run_in_executor(None, path.read_bytes)
            return web.Response(body=body, content_type="image/jpeg",
                                headers={"X-Frame-T": repr(float(t_f)), "X-Frame-Source":
                                         "recorded", "Cache-Control": "no-store"})
        if feed.run_dir is None or not feed.rows:
            raise web.HTTPNotFound(text="no frame yet")
        if self._history is None:
            from sandbox.view.rundir import LiveRun

            self._history = LiveRun(feed.run_dir, feed.rows)
        hist = self._history
        png, t_f = await loop.run_in_executor(None, hist.frame_png_at, t)
        return web.Response(body=png, content_type="image/png",
                            headers={"X-Frame-T": repr(float(t_f)), "X-Frame-Source":
                                     "rendered", "Cache-Control": "no-store"})

    async def _stop(self, request: web.Request) -> web.Response:
        feed = self.feed
        token = request.headers.get("X-Token") or request.query.get("token") or ""
        if feed is None or not hmac.compare_digest(token.encode(), feed.token.encode()):
            return self._refuse(request, "Stop needs the run's token")
        if not self._origin_ok(request, required=True):
            return self._refuse(request, "Stop needs a request from the page itself (Origin)")
        if not feed.request_stop():
            return web.json_response({"error": f"nothing to stop ({feed.state})",
                                      "status": feed.status()}, status=409)
        return web.json_response({"stopping": True, "status": feed.status()})

    # ------------------------------------------------------------ live
    def _encoded(self, fr: Any) -> bytes:
        """The frame as one binary message, encoded once for every page: a JSON header
        (tick, time, wall time), a newline, the JPEG bytes."""
        if self._jpeg[0] == fr.seq:
            return self._jpeg[1]
        import cv2

        img = fr.image() if callable(fr.image) else fr.image
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])
        head = json.dumps({"type": "frame", "k": fr.k, "t_s": fr.t_s,
                           "wall_ms": fr.wall_s * 1e3}).encode()
        data = head + b"\n" + buf.tobytes() if ok else b""
        self._jpeg = (fr.seq, data)
        return data

    def _energy_model(self) -> dict[str, float] | None:
        """The run's coil resistance (ohm) and servo model (W held, J per deg moved) from its
        ``params.json``, for the live metrics' energy estimate; None when not there."""
        if self._energy is None and self.feed is not None and self.feed.run_dir is not None:
            try:
                p = json.loads((self.feed.run_dir / "params.json").read_text())["params"]
                self._energy = {"resistance_ohm": float(p["coil"]["resistance_ohm"]),
                                "servo_hold_w": float(p["magnets"]["servo_hold_w"]),
                                "servo_move_j_per_deg": float(
                                    p["magnets"]["servo_move_j_per_deg"])}
            except (OSError, ValueError, KeyError, TypeError):
                return None
        return self._energy

    async def _ws(self, request: web.Request) -> web.WebSocketResponse:
        # no permessage-deflate: JPEGs and float64 rows hardly shrink, and zlib in this thread
        # (and inflating in the page) was half of the server's CPU beside a fast run
        ws = web.WebSocketResponse(heartbeat=None, max_msg_size=1 << 20, compress=False)
        await ws.prepare(request)
        feed = self.feed
        if feed is None:
            await ws.close()
            return ws
        feed.viewers += 1
        reader = asyncio.ensure_future(self._drain(ws))
        loop = asyncio.get_running_loop()
        try:
            sent_rows, sent_frame, sent_status, sent_ticks = 0, 0, None, -1
            sent_metrics = 0
            lm = self._metrics
            status_at = -math.inf
            rows_at = -math.inf
            columns: list[str] | None = None
            while not ws.closed and not reader.done() and not self._stopping:
                news = self._news
                n = len(feed.rows)
                now = loop.time()
                # a run as fast as it goes: fewer, larger rows messages (the same rows per s)
                every = UNPACED_ROWS_EVERY_S if feed.unpaced else ROWS_EVERY_S
                if n > sent_rows and (now - rows_at >= every or not feed.running):
                    rows_at = now
                    if columns is None:
                        columns = [c for c in feed.rows.keys() if c not in LIVE_COLUMNS_SKIP]
                        plan, plan_problem = (
                            await loop.run_in_executor(None, read_plan, feed.run_dir)
                            if feed.run_dir is not None else (None, ""))
                        await ws.send_str(json.dumps({
                            "type": "columns", "columns": columns,
                            "plan": plan, "plan_problem": plan_problem,
                            # the run's facts as the runner set them (after --live-wait)
                            "controlled": feed.controlled, "n_marbles": feed.n_marbles,
                            "scenario": feed.scenario}))
                    hi = min(n, sent_rows + int(MAX_ROWS_PER_MESSAGE * every / ROWS_EVERY_S))
                    msg, body = _rows_message(feed.rows, sent_rows, hi, columns)
                    if lm is not None:  # the values just made, not made again for it
                        lm.offer(sent_rows, columns, body)
                    sent_rows = hi
                    await ws.send_bytes(msg)
                # the metrics over the rows so far (sandbox.control.metrics, in a worker
                # thread, at a bounded rate, while the run goes: at its end the page shows
                # its metrics.json)
                if lm is not None and feed.running and sent_rows > sent_metrics and (
                        lm.due() or lm.rows > sent_metrics):
                    try:
                        m = await loop.run_in_executor(None, lm.latest)
                    except Exception as exc:  # noqa: BLE001 - the page keeps everything else
                        from sandbox.view.live import warn

                        warn(f"viewer: live metrics failed, no more sent: {exc}")
                        lm = None
                        m = None
                    if m is not None and m["live_rows"] != sent_metrics:
                        sent_metrics = m["live_rows"]
                        await ws.send_str(json.dumps({"type": "metrics", "metrics": m},
                                                     allow_nan=False))
                fr = feed.frame
                if fr is not None and fr.seq != sent_frame:
                    sent_frame = fr.seq
                    data = await loop.run_in_executor(None, self._encoded, fr)
                    if data:
                        await ws.send_bytes(data)
                st = feed.status()
                if st["state"] in ("finished", "stopped", "failed") and sent_rows < len(
                        feed.rows):
                    continue  # rows logged while this frame was sent: those before the end
                moved = {**st, "ticks": None} != sent_status  # more than the tick count
                if moved or (now - status_at >= STATUS_EVERY_S and st["ticks"] != sent_ticks):
                    sent_status, sent_ticks, status_at = {**st, "ticks": None}, st["ticks"], now
                    await ws.send_str(json.dumps({"type": "status", **st}, default=str))
                    if st["state"] in ("finished", "stopped", "failed"):
                        # the run is over: nothing more will come, but the page stays
                        # served (plots, scrubbing back) until it is closed or the server stops
                        while not reader.done() and not self._stopping and not ws.closed:
                            await asyncio.sleep(0.2)
                        break
                if sent_rows < len(feed.rows) and not feed.running:
                    continue  # the rest of the rows, then the last status
                if news is not None and not news.is_set():
                    # rows waiting: until their interval is over; none: a whole interval (a
                    # frame or a state change wakes it at once). Not a 1 ms poll before the
                    # first row, which took the GIL from the run's start-up 300 times a second
                    pending = len(feed.rows) > sent_rows
                    wait = max(0.001, rows_at + every - loop.time()) if pending else every
                    try:
                        await asyncio.wait_for(news.wait(), wait)
                    except TimeoutError:
                        pass
                else:
                    await asyncio.sleep(0.001)
        except (ConnectionResetError, RuntimeError, asyncio.CancelledError):
            pass  # the page went away: nothing in the run changes
        finally:
            feed.viewers -= 1
            reader.cancel()
            if not ws.closed:
                await ws.close()
        return ws

    async def _drain(self, ws: web.WebSocketResponse) -> None:
        """Read what the page sends, so a close is noticed: only ``{"type": "ready"}`` (the
        page has drawn itself) means anything (``LiveFeed.ready_pages``, for
        ``--live-wait``)."""
        ready = False
        try:
            async for msg in ws:
                if msg.type in (WSMsgType.CLOSE, WSMsgType.ERROR):
                    break
                if msg.type == WSMsgType.TEXT and not ready and self.feed is not None:
                    try:
                        ready = json.loads(msg.data).get("type") == "ready"
                    except (ValueError, AttributeError):
                        continue
                    if ready:
                        self.feed.ready_pages += 1
        finally:
            if ready and self.feed is not None:
                self.feed.ready_pages -= 1
