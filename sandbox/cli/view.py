"""``sandbox view RUN_DIR [RUN_DIR2]`` and the ``--live``/``--pace`` options of the run commands.

Only argparse at import time: the server (aiohttp) is imported when a page is served, and a
missing ``[view]`` extra is a one-line error (exit 2).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path
from typing import Any

from sandbox.errors import ConfigError, check_range

DEFAULT_PORT = 8765
ALL_INTERFACES = ("0.0.0.0", "::", "")


def _host_warning(host: str) -> None:
    if host in ALL_INTERFACES or not (host.startswith("127.") or host in ("localhost", "::1")):
        from sandbox.view.live import warn

        warn(f"the viewer listens on {host or 'all interfaces'}: anyone who can reach this "
             "machine can watch, and anyone with the printed URL (its token) can stop the run")


def add_view_parser(sub: Any) -> None:
    """Register ``sandbox view`` on the ``sandbox`` command's subparsers."""
    from sandbox.argtypes import whole

    s = sub.add_parser("view", help="replay run folders in the browser (prints the URL)")
    s.add_argument("run_dirs", nargs="+", metavar="RUN_DIR",
                   help="a run folder (log.csv, params.json); two for side by side")
    s.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1; 0.0.0.0 warns)")
    s.add_argument("--port", type=whole(0, 65535, "(TCP port)"), default=DEFAULT_PORT,
                   help=f"TCP port (default {DEFAULT_PORT}; 0: any free port)")
    s.set_defaults(func=cmd_view)


def add_live_arguments(ap: argparse.ArgumentParser, pace: bool) -> None:
    """``--live`` (and ``--pace`` in simulation) with the page's ``--host``/``--view-port``."""
    from sandbox.argtypes import whole

    g = ap.add_argument_group("live view (the [view] extra)")
    g.add_argument("--live", action="store_true",
                   help="serve a page that shows the run as it goes, with a Stop button")
    if pace:
        g.add_argument("--pace", type=float, default=None, metavar="F",
                       help="simulated s per wall-clock s (1.0: real time; default: as fast "
                       "as it goes)")
    g.add_argument("--host", default="127.0.0.1",
                   help="address of the live page (default 127.0.0.1; 0.0.0.0 warns)")
    g.add_argument("--view-port", type=whole(0, 65535, "(TCP port)"), default=DEFAULT_PORT,
                   help=f"TCP port of the live page (default {DEFAULT_PORT}; 0: any)")
    g.add_argument("--live-wait", type=float, default=0.0, metavar="S",
                   help="with --live: wait up to S s for a page to connect before the run "
                   "starts (default 0: start at once)")
    g.add_argument("--linger", type=float, default=None, metavar="S",
                   help="with --live: after the run, keep serving its page at most S s while "
                   "a page is open (default: until every page is closed, or Ctrl-C; 0: stop "
                   "at once)")
    if not pace:
        from sandbox.view.live import RECORD_EVERY_S

        g.add_argument("--record-every", type=float, default=RECORD_EVERY_S, metavar="S",
                       help="with --live: save a camera frame with the tracker's overlay in "
                       f"the run folder's frames/ every S s of the run (default {RECORD_EVERY_S:g}"
                       "; 0: none)")


def cmd_view(args: argparse.Namespace) -> int:
    """``sandbox view``: load the runs, serve until Ctrl-C."""
    from sandbox.view import require_server
    from sandbox.view.rundir import RunDir

    if len(args.run_dirs) > 2:
        raise ConfigError(f"RUN_DIR: got {len(args.run_dirs)} folders, allowed 1 or 2")
    runs = [RunDir(p) for p in args.run_dirs]
    require_server()
    from sandbox.view.server import Viewer

    viewer = Viewer(runs, host=args.host, port=args.port).start()
    _host_warning(args.host)  # once it listens: a host it cannot bind is one line alone
    print(f"viewing {', '.join(str(r.path) for r in runs)} at {viewer.url}"
          f"{viewer.also_served()}", flush=True)
    print("Ctrl-C to stop", file=sys.stderr, flush=True)
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        viewer.stop()
    return 0


class LiveSession:
    """The feed, the hook and the server of one ``--live`` run (see :func:`start_live`)."""

    def __init__(self, feed: Any, hook: Any, viewer: Any, linger_s: float | None = None):
        self.feed, self.hook, self.viewer = feed, hook, viewer
        self.linger_s = linger_s
        """``--linger``: after the run, serve an open page at most this long, s (None: until
        every page is closed)."""
        self.record_every_s = 0.0
        """``--record-every`` of ``sandbox hw run``: camera frames saved per run second."""

    def record_to(self, out_dir: Any) -> None:
        """``sandbox hw run``: save the camera frames (tracker overlay) in ``out_dir/frames``
        every ``record_every_s`` of the run, from a worker thread (see
        :class:`~sandbox.view.live.FrameRecorder`); the page scrubs back over them."""
        from sandbox.view.live import FrameRecorder

        if self.record_every_s > 0 and self.hook.framer is not None:
            self.hook.recorder = FrameRecorder(Path(out_dir) / "frames", self.hook.framer,
                                               every_s=self.record_every_s,
                                               saved=self.feed.recorded)

    @property
    def stopped_from_viewer(self) -> bool:
        return bool(self.feed.stop_reason)

    def rig_exit(self, section: dict[str, Any]) -> None:
        """In a rig run's ``hardware`` metrics: ``exit_reason = "viewer_stop"`` after a Stop
        from the page (the safe stop's own record keeps the Ctrl-C path's reason)."""
        from sandbox.view.live import VIEWER_STOP

        if self.hook.recorder is not None:  # the frames still queued are written first
            section["frames"] = self.hook.recorder.close()
        if self.stopped_from_viewer:
            section["exit_reason"] = VIEWER_STOP
            section["stopped_from_viewer"] = True

    def close(self, state: str, final: dict[str, Any] | None = None,
              linger_s: float | None = -1.0) -> None:
        """The run is over: tell the pages how it ended, then keep serving them (the plots,
        scrubbing back) until every page is closed, ``linger_s`` at most (default: the
        session's ``--linger``; None: no limit), or Ctrl-C.

        ``state`` is the caller's (``finished``, ``stopped``, ``failed``); ``final`` its summary
        (``sandbox run``: the run folder; ``sandbox hw run``: the ``hardware`` section). The
        run folder's ``metrics.json`` is added as ``metrics``; an error (the section's or the
        metrics') makes the state ``failed`` and is shown as an alarm.
        """
        from sandbox.view.live import alarm_kind

        final = dict(final or {})
        out = final.get("out")
        if out is None and self.feed.run_dir is not None:
            out = str(self.feed.run_dir)
        if out is not None:
            try:
                final["metrics"] = json.loads((Path(out) / "metrics.json").read_text())
            except (OSError, ValueError):
                pass
        error = final.get("error") or (final.get("metrics") or {}).get("error")
        if error:
            state = "failed"
            self.feed.alarms.append({"kind": alarm_kind(str(error)) or "error",
                                     "text": str(error)})
        self.feed.end(state, final)
        linger = self.linger_s if linger_s == -1.0 else linger_s
        if self.feed.viewers > 0 and linger != 0:
            until = "until it is closed" if linger is None else f"for {linger:g} s at most"
            print(f"run over ({state}): still serving {self.viewer.url} {until} (Ctrl-C to "
                  "quit)", file=sys.stderr, flush=True)
        try:
            self.viewer.stop(linger)
        except KeyboardInterrupt:  # Ctrl-C while the page is served: stop serving now
            self.viewer.stop(0.0)


PAGE_SETTLE_S = 1.0
"""``--live-wait``: a connected client that never says it is ready (not the page) is taken as
ready this long after it connected, s."""


def wait_for_page(feed: Any, wait_s: float, clock: Any = time.monotonic,
                  sleep: Any = time.sleep) -> bool:
    """Wait until a page has drawn itself (its ``ready`` message), at most ``wait_s``; a page's
    own start (scripts, first drawing) is then not in the run. True if one came; False at
    once when the page's Stop came first (``feed.stop_reason``)."""
    deadline = clock() + wait_s
    since = None
    while clock() < deadline:
        if getattr(feed, "stop_reason", ""):
            return False
        if feed.ready_pages > 0:
            return True
        if feed.viewers > 0:
            since = clock() if since is None else since
            if clock() - since >= PAGE_SETTLE_S:
                return True
        else:
            since = None
        sleep(0.02)
    return False


def start_live(args: argparse.Namespace, *, name: str, rig: bool = False,
               framer: Any = None) -> LiveSession | None:
    """With ``--live``: bind the page's port, start serving, print the URL; else None.

    Raises :class:`ConfigError` (exit 2, before the run starts) for a missing extra, a port
    in use or a bad ``--pace``.
    """
    pace = getattr(args, "pace", None)
    if pace is not None:
        check_range("--pace", pace, "", 0.0, 1e6, lo_open=True)
        if not args.live:
            raise ConfigError("--pace: only with --live (a paced run is for watching)")
    if not args.live:
        return None
    from sandbox.view import require_server

    require_server()
    from sandbox.view.live import LiveFeed, LiveHook
    from sandbox.view.server import Viewer

    # the run fills in its controlled marbles and marble count (run_scenario)
    feed = LiveFeed(name=name, scenario=name, controlled=[0], n_marbles=1, rig=rig)
    wait_s = float(getattr(args, "live_wait", 0.0) or 0.0)
    check_range("--live-wait", wait_s, "s", 0.0, 86400.0)
    linger = getattr(args, "linger", None)
    if linger is not None:
        check_range("--linger", linger, "s", 0.0, 1e7)
    viewer = Viewer(feed=feed, host=args.host, port=args.view_port).start()
    _host_warning(args.host)  # once it listens: a host it cannot bind is one line alone
    print(f"live view: {viewer.url}{viewer.also_served()}", flush=True)
    session = LiveSession(feed, LiveHook(feed, pace=pace, framer=framer), viewer, linger)
    if wait_s > 0:  # the operator opens the page first, then the run (coils) starts
        print(f"waiting up to {wait_s:g} s for a page to connect", file=sys.stderr, flush=True)
        wait_for_page(feed, wait_s)
        if feed.stop_reason:  # Stop on the waiting page: the run never starts
            print("stopped from the viewer before the run started: nothing ran",
                  file=sys.stderr, flush=True)
            session.close("stopped", {"note": "stopped before the run started: nothing ran"})
            raise KeyboardInterrupt(feed.stop_reason)
    return session


def start_rig_live(args: argparse.Namespace, name: str, rig: Any, camera: Any,
                   calibration: Any, scenario: Any) -> LiveSession | None:
    """``sandbox hw run --live``: :func:`start_live` with the camera frame and the tracker's
    overlay as the page's frames, and the rig's safe-stop record as its status."""
    if not args.live:
        return None
    import numpy as np

    from sandbox.view.live import camera_framer, draw_tracker_overlay

    # OpenCV's first drawing calls (~10 ms, partly under the GIL) now, not at the first frame
    z = np.zeros(1)
    draw_tracker_overlay(np.zeros((16, 16), np.uint8), calibration, z, z, z, [0], "t")
    every = float(getattr(args, "record_every", 0.0) or 0.0)
    check_range("--record-every", every, "s", 0.0, 3600.0)
    session = start_live(args, name=name, rig=True,
                         framer=camera_framer(camera, calibration, list(scenario.controlled)))
    if session is not None:
        session.feed.safe_state = lambda: rig.safe_stop
        session.record_every_s = every
        session.hook.realtime = True  # the rig's loop waits on the wall clock by itself
    return session
