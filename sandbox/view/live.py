"""The run's side of ``--live``: a feed the control loop writes into without waiting.

The loop thread calls :meth:`LiveHook.on_tick` (after the task supervisor, before the
command is applied) and :meth:`LiveHook.on_row` (after the row is logged). Both only append
to a list or replace one slot, so a browser that is slow or gone never slows the loop: the
server thread sends the newest frame when a page is ready for one and skips the rest
(frames are dropped for the viewer, never for the controller). A frame is only made while a
page is connected, and at most ``frame_hz`` per wall-clock second; in simulation it is
rendered in the loop thread (the world's state is only valid there), on the rig it is a
reference to the camera image plus the tracked positions, drawn and encoded by the server.

``--pace F`` makes a simulated run take ``t_s / F`` of wall time (1.0: real time) by sleeping
after each row; without it nothing waits. This module and the runner are the command-line
side of a run: they read the wall clock, the controllers and the loop do not.

Stop from the page is Ctrl-C: :meth:`LiveFeed.request_stop` sends SIGINT to the main thread
(interrupting a sleep at once, as a terminal's Ctrl-C does), so the loop, the rig's safe stop
and the output files take exactly the Ctrl-C path; the feed remembers that it was the
viewer (``stopped_by = "viewer_stop"`` in ``metrics.json``).
"""

from __future__ import annotations

import bisect
import math
import operator
import secrets
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, overload

import numpy as np

FRAME_BUDGET = 0.02
"""Most of the loop's wall time spent making frames for the page in a run that goes as fast as
it can (a render in simulation, no ``--pace``): after a frame that took ``c`` s the next comes
``c / FRAME_BUDGET`` s later at the earliest. A paced run sleeps most of its wall time, so only
``frame_hz`` bounds its frames."""

UNPACED_FRAME_HZ = 2.0
"""Most frames per wall-clock second for the page of a run without ``--pace`` (it runs many
times faster than real time: the page cannot follow the motion anyway). Each shown frame is
the page's CPU (headless Chromium: about 1.6 % of a core per frame per s), which on a 2-core
machine is taken from the run's (docs/viewer.md)."""

UNPACED_ROWS_EVERY_S = 0.5
"""A run without ``--pace`` sends its page new rows at most this often, s: the page redraws
its plots twice a second while a run goes, so more often is only decoding."""

RECORD_EVERY_S = 0.1
"""A rig run's camera frames saved in ``frames/``: at most one per this much run time, s."""

RECORD_MAX_BYTES = 500 * 2**20
"""The recorded frames of one run stop at this size (a 10 Hz JPEG stream of a 640x360 camera
is about 0.3 MB/s: half an hour)."""

VIEWER_STOP = "viewer_stop"
"""``stopped_by`` (and the rig's ``exit_reason``) of a run stopped from the page."""


class _Block:
    """A chunk of the lean loop's rows, kept as a way to make them: ``make(lists)`` returns
    the chunk's columns (``columns``: ``[(key, values)]``, and ``dicts()``, as
    :class:`sandbox.ensemble._LogColumns`; ``lists=False``: the numeric values as numpy
    arrays), read again from the loop's own column arrays. So the loop keeps nothing for the
    viewer; a reader makes what it reads, in its thread."""

    __slots__ = ("make", "n")

    def __init__(self, n: int, make: Callable[[bool], Any]):
        self.n, self.make = int(n), make


class RowLog(Sequence[dict[str, Any]]):
    """A live run's rows so far: appended by the loop thread, read by the server's threads.

    Rows come one at a time (:meth:`append`, :func:`~sandbox.control.loop.run_loop`'s dicts)
    or a chunk at a time as columns (:meth:`extend_block`, the lean loop's chunk, which it
    has built for ``log.csv`` anyway): the loop thread then does no per-row work for the
    viewer at all; the dicts of a chunk are made only when a reader asks for them (scrubbing
    back), in the reader's thread, and the page's binary rows come from the columns at C
    speed (:meth:`values`). Reads see whole rows only: the count is raised after the row is
    stored (one attribute store, atomic under the GIL).

    Reads like a list of dicts: ``len``, ``rows[i]``, ``rows[a:b]``, iteration.
    """

    def __init__(self) -> None:
        self._parts: list[Any] = []  # lists of dicts and _Blocks, in row order
        self._starts: list[int] = []  # the first row index of each part
        self._n = 0
        self._lock = threading.Lock()  # readers making a block's dicts
        self._keys: list[str] | None = None
        self._last: tuple[Any, list[dict[str, Any]]] | None = None  # the last block read

    def append(self, row: dict[str, Any]) -> None:
        parts = self._parts
        if parts and type(parts[-1]) is list:
            parts[-1].append(row)
        else:
            self._starts.append(self._n)
            parts.append([row])
        self._n += 1

    def extend_block(self, n: int, make: Callable[[bool], Any]) -> None:
        """``n`` rows of the lean loop, made by ``make(lists)`` when read (:class:`_Block`)."""
        if n > 0:
            self._starts.append(self._n)
            self._parts.append(_Block(n, make))
            self._n += int(n)

    def __len__(self) -> int:
        return self._n

    def __bool__(self) -> bool:
        return self._n > 0

    def _spans(self, a: int, b: int):
        """(part, lo, hi) pieces covering rows ``a:b``."""
        starts, parts = self._starts, self._parts
        j = max(0, bisect.bisect_right(starts, a) - 1)
        while a < b and j < len(parts):
            s0 = starts[j]
            part = parts[j]
            n = part.n if isinstance(part, _Block) else len(part)
            lo, hi = a - s0, min(b - s0, n)
            if hi > lo:
                yield part, lo, hi
                a = s0 + hi
            j += 1

    def _dicts_of(self, part: Any) -> list[dict[str, Any]]:
        if isinstance(part, _Block):
            with self._lock:
                last = self._last
                if last is None or last[0] is not part:
                    last = self._last = (part, part.make(True).dicts())
                return last[1]
        return part

    @overload
    def __getitem__(self, i: int) -> dict[str, Any]: ...

    @overload
    def __getitem__(self, i: slice) -> list[dict[str, Any]]: ...

    def __getitem__(self, i: int | slice) -> dict[str, Any] | list[dict[str, Any]]:
        n = self._n
        if isinstance(i, slice):
            a, b, step = i.indices(n)
            out: list[dict[str, Any]] = []
            for part, lo, hi in self._spans(a, b):
                out.extend(self._dicts_of(part)[lo:hi])
            return out[::step] if step != 1 else out
        k = operator.index(i)
        k = k + n if k < 0 else k
        if not 0 <= k < n:
            raise IndexError("row index out of range")
        for part, lo, _ in self._spans(k, k + 1):
            return self._dicts_of(part)[lo]
        raise IndexError("row index out of range")  # pragma: no cover

    def __iter__(self) -> Iterator[dict[str, Any]]:
        return iter(self[:])

    def keys(self) -> list[str]:
        """The first row's keys, in order (``log.csv``'s columns); [] before any row."""
        if not self._n:
            return []
        if self._keys is None:
            part = self._parts[0]
            self._keys = ([k for k, _ in part.make(False).columns] if isinstance(part, _Block)
                          else list(part[0]))
        return list(self._keys)

    def values(self, a: int, b: int, columns: list[str]
               ) -> tuple[np.ndarray, list[tuple[float, str]]]:
        """Rows ``a:b`` as float64 ``(b - a, len(columns))`` (booleans 0/1) and their events
        ``[(t_s, "kind;kind")]``: one numpy conversion per piece, no dict for a chunk."""
        pieces: list[np.ndarray] = []
        events: list[tuple[float, str]] = []
        pick = operator.itemgetter(*columns)
        one = len(columns) == 1
        for part, lo, hi in self._spans(a, b):
            if isinstance(part, _Block):  # numpy views of the loop's arrays: no float objects
                cols = dict(part.make(False).columns)
                pieces.append(np.column_stack([cols[c][lo:hi] for c in columns]))
                ev, ts = cols.get("events"), cols["t_s"]
                if ev is not None:
                    events.extend((float(ts[j]), ev[j]) for j in range(lo, hi) if ev[j])
            else:
                rows = part[lo:hi]
                v = np.array([pick(r) for r in rows], dtype="<f8")
                pieces.append(v.reshape(-1, 1) if one else v)
                events.extend((r["t_s"], r["events"]) for r in rows if r.get("events"))
        body = (np.concatenate(pieces) if len(pieces) > 1 else pieces[0] if pieces
                else np.zeros((0, len(columns))))
        return np.ascontiguousarray(body, dtype="<f8"), events


METRICS_EVERY_S = 0.5
"""A live page's metrics are computed at most this often, s (its plots redraw at 2 Hz)."""

UNPACED_METRICS_EVERY_S = 2.0
"""The same for a run without ``--pace`` (it goes hundreds of times faster than real time:
its metrics are over ever more rows, and the page cannot follow them anyway)."""

METRICS_BUDGET = 0.01
"""Most of the server's wall time spent on the live metrics: after a computation that took
``c`` s the next comes ``c / METRICS_BUDGET`` s later at the earliest (its thread shares the
GIL with the control loop; a computation is O(rows so far): 5 ms over 216 000 rows alone,
up to 50 ms beside a fast run)."""

class LiveMetrics:
    """A live run's metrics over the rows its pages got, computed by
    :mod:`sandbox.control.metrics` (the one definition that ``metrics.json`` uses) and pushed
    to the pages by the server.

    The server hands over the float64 values of each rows message it made for a page
    (:meth:`offer`, kept by reference: no row is read from the loop's log a second time for
    the metrics); a computation appends them, once and in order, to growing column arrays
    and hands the functions those columns (their columnar path: the same bits as on the
    rows' dicts).
    One object serves every page: :meth:`latest` recomputes at most every
    ``METRICS_EVERY_S`` (``UNPACED_METRICS_EVERY_S`` without ``--pace``) and within
    ``METRICS_BUDGET`` of the wall time.

    Parameters
    ----------
    feed : LiveFeed
        The run (its controlled marbles).
    energy_model : callable
        ``energy_model() -> {"resistance_ohm", "servo_hold_w", "servo_move_j_per_deg"}`` or
        None (no ``params.json`` yet): the energy estimate from the rows, as on the rig
        (:func:`~sandbox.control.metrics.energy_from_rows`).
    clock : callable
        Wall clock for the rate, s.
    """

    def __init__(self, feed: LiveFeed, energy_model: Callable[[], dict[str, float] | None],
                 clock: Callable[[], float] = time.perf_counter):
        self.feed, self.energy_model, self.clock = feed, energy_model, clock
        self._cols: list[str] | None = None
        self._buf: np.ndarray | None = None  # (columns, capacity); rows 0.._n filled
        self._n = 0
        self._pending: list[np.ndarray] = []  # offered, not yet in the buffer
        self._offered = 0
        self._lock = threading.Lock()  # the pending list (offers from the event loop)
        self._computing = threading.Lock()  # one computation at a time (worker threads)
        self._at = -math.inf
        self._gap_s = METRICS_EVERY_S
        self.result: dict[str, Any] | None = None
        self.rows = 0
        """Rows that :attr:`result` is over."""

    def offer(self, a: int, columns: list[str], values: np.ndarray) -> None:
        """Rows ``a:a + len(values)`` (``values``: ``(n, len(columns))`` float64, as sent to a
        page); kept, by reference, when they are the next rows (another page's resend is
        ignored). They are copied into the columns only by the next computation."""
        with self._lock:
            if a != self._offered or not len(values):
                return
            if self._cols is None:
                self._cols = list(columns)
            elif list(columns) != self._cols:
                return
            self._pending.append(values)
            self._offered += len(values)

    def columns(self) -> dict[str, np.ndarray]:
        """The rows offered so far as columns (``{name: float array}``), views of the buffer
        (the next call writes past them, or into a new buffer)."""
        with self._lock:
            pending, self._pending = self._pending, []
        if self._cols is None:
            return {}
        if pending:
            n = self._n + sum(len(v) for v in pending)
            cap = 0 if self._buf is None else self._buf.shape[1]
            if n > cap:  # the capacity doubles: the copy is amortised O(1) per row
                buf = np.empty((len(self._cols), max(2 * cap, n, 1024)))
                if self._buf is not None:
                    buf[:, :self._n] = self._buf[:, :self._n]
                self._buf = buf
            assert self._buf is not None
            for v in pending:
                self._buf[:, self._n:self._n + len(v)] = np.asarray(v, dtype=float).T
                self._n += len(v)
        if self._buf is None:
            return {}
        return {c: self._buf[j, :self._n] for j, c in enumerate(self._cols)}

    def compute(self) -> dict[str, Any] | None:
        """The metrics over every row offered so far (None before the first), JSON-safe:
        ``live_rows``, ``live_t_s``, ``mae_mm``, ``rmse_mm``, ``max_error_mm``, ``marbles``
        (per controlled marble, as ``metrics.json``), ``energy_estimate_j`` and
        ``energy_estimate_by_actuator_j`` (with an energy model), ``actuators`` (min, max,
        p2, p98 of the commanded values) and ``saturated_fraction``."""
        from sandbox.control.metrics import (
            actuator_ranges,
            energy_from_rows,
            saturated_fraction,
            tracking,
        )
        from sandbox.tasks.runner import jsonable

        with self._computing:
            t0 = self.clock()
            cols = self.columns()
            n = len(cols["t_s"]) if "t_s" in cols else 0
            if not n:
                return None
            if self.result is not None and n == self.rows:
                return self.result
            summary, per = tracking(cols, self.feed.controlled)
            out: dict[str, Any] = {"live_rows": n, "live_t_s": float(cols["t_s"][-1]),
                                   **summary, "marbles": per}
            em = self.energy_model()
            if em is not None:
                e = energy_from_rows(cols, em["resistance_ohm"], em["servo_hold_w"],
                                     em["servo_move_j_per_deg"])
                out["energy_estimate_j"] = e.pop("total")
                out["energy_estimate_by_actuator_j"] = e
            out["actuators"] = actuator_ranges(cols)
            out["saturated_fraction"] = saturated_fraction(cols)
            self.result, self.rows = jsonable(out), n  # strict JSON, as metrics.json
            cost = self.clock() - t0
            self._at = t0
            every = UNPACED_METRICS_EVERY_S if self.feed.unpaced else METRICS_EVERY_S
            self._gap_s = max(every, cost / METRICS_BUDGET)
            return self.result

    def due(self) -> bool:
        """The last computation is older than the rate and the budget allow."""
        return self.clock() - self._at >= self._gap_s

    def latest(self, force: bool = False) -> dict[str, Any] | None:
        """:meth:`compute` when due (or ``force``), else the last result."""
        if force or self.due():
            return self.compute()
        return self.result


@dataclass
class LiveFrame:
    """One frame for the page: tick, time and the image (or how to draw it)."""

    seq: int
    k: int
    t_s: float
    wall_s: float
    """Wall-clock time (``time.time()``, s since the epoch) of the tick that made it."""
    image: Any
    """BGR uint8 ``(H, W, 3)`` array, or a callable returning one (drawn by the server)."""


@dataclass
class LiveFeed:
    """What a run shares with the viewer's server thread.

    Written by the loop thread (rows, frames, status) and read by the server thread; each
    write is one list append or one attribute store, atomic under the GIL.
    """

    name: str
    scenario: str
    controlled: list[int]
    n_marbles: int
    token: str = field(default_factory=lambda: secrets.token_urlsafe(18))
    frame_hz: float = 10.0
    """Most frames made for the page per wall-clock second: the page's decoding and drawing
    may share the cores with the loop (at 15 and 20 a rig run beside the emulator met more
    overruns with headless Chromium attached; docs/viewer.md)."""
    rig: bool = False
    unpaced: bool = False
    """A simulated run as fast as it goes (no ``--pace``): its page gets rows at most every
    ``UNPACED_ROWS_EVERY_S`` (set by the runner)."""
    rows: RowLog = field(default_factory=RowLog)
    frame: LiveFrame | None = None
    viewers: int = 0
    ready_pages: int = 0
    """Pages that said they have drawn themselves (``--live-wait`` waits for one)."""
    state: str = "starting"
    """``starting`` (before the loop, e.g. ``--live-wait``), ``running``, ``stopping`` or
    ``writing`` (the loop is over, the outputs are written), then ``finished``, ``stopped`` or
    ``failed``."""
    stop_reason: str = ""
    stop_wall_s: float | None = None
    safe_state: Callable[[], dict[str, Any]] | None = None
    """The rig's safe-stop record (``zero_sent``, ``current_after_a``...), polled by the page."""
    final: dict[str, Any] = field(default_factory=dict)
    alarms: list[dict[str, Any]] = field(default_factory=list)
    """What went wrong, for the page's alarm list: ``{"kind": ..., "text": ...}`` (see
    :func:`alarm_kind`); the rig's safe-stop reason is added to these by :meth:`status`."""
    run_dir: Path | None = None
    """The run's folder (``params.json`` is there from the start), set by the runner."""
    recorded: list[tuple[float, Path]] = field(default_factory=list)
    """Camera frames saved so far (``t_s``, file), in time order (the rig's recorder)."""
    notify: Callable[[], None] | None = None
    """Set by the server: wakes it at once (a new frame, a state change); never blocks."""
    wall_clock: Callable[[], float] = time.time
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    _seq: int = 0
    _main_ident: int | None = None

    @property
    def running(self) -> bool:
        return self.state == "running"

    def start(self) -> None:
        """The run's loop is about to start (called from the main thread).

        Raises KeyboardInterrupt (the Ctrl-C path) when the page's Stop came before the
        start (during ``--live-wait`` or the run's set-up): the run never goes."""
        self._main_ident = threading.main_thread().ident
        with self._lock:
            if not self.stop_reason:
                self.state = "running"
        self.wake()
        if self.stop_reason:
            raise KeyboardInterrupt(self.stop_reason)

    def end(self, state: str, final: dict[str, Any] | None = None) -> None:
        """The loop is over: ``finished``, ``stopped`` or ``failed``, with a summary."""
        if final:
            self.final = dict(final)
        self.state = state
        self.wake()

    def wake(self) -> None:
        """Tell the server something is new (a frame, a state): it sends at once."""
        notify = self.notify
        if notify is not None:
            try:
                notify()
            except RuntimeError:  # the server's event loop is already closed
                pass

    def push_row(self, row: dict[str, Any]) -> None:
        self.rows.append(row)

    def push_block(self, n: int, make: Callable[[bool], Any]) -> None:
        """``n`` rows of the lean loop, made by ``make(lists)`` when read (:class:`RowLog`)."""
        self.rows.extend_block(n, make)

    def wants_frame(self, last_wall_s: float, now_s: float) -> bool:
        """A page is connected and the last frame is at least ``1 / frame_hz`` old."""
        return self.viewers > 0 and now_s - last_wall_s >= 1.0 / self.frame_hz

    def push_frame(self, k: int, t_s: float, wall_s: float, image: Any) -> None:
        self._seq += 1
        self.frame = LiveFrame(self._seq, int(k), float(t_s), float(wall_s), image)
        self.wake()

    @property
    def stoppable(self) -> bool:
        """There is something to stop: the run has not started yet or is running, and no
        Stop was accepted."""
        return self.state in ("starting", "running") and not self.stop_reason

    def request_stop(self, reason: str = VIEWER_STOP) -> bool:
        """Stop the run as Ctrl-C does (once); False if there is nothing to stop
        (:attr:`stoppable`).

        Called from the server thread. Before the loop started (``starting``) the request is
        only recorded: the waiting main thread (``--live-wait``) or :meth:`start` ends the run
        before it goes; while it runs, SIGINT goes to the main thread.
        """
        with self._lock:
            if not self.stoppable:
                return False
            self.stop_reason = reason
            self.stop_wall_s = self.wall_clock()
            starting = self.state == "starting"
        self.wake()
        if starting:
            return True
        ident = self._main_ident or threading.main_thread().ident
        if hasattr(signal, "pthread_kill") and ident is not None:
            signal.pthread_kill(ident, signal.SIGINT)
        else:  # pragma: no cover - Windows: same KeyboardInterrupt, at the next bytecode
            import _thread

            _thread.interrupt_main()
        return True

    def status(self) -> dict[str, Any]:
        """For the page: run state, stop request and (on the rig) the zeroing's acknowledgement."""
        out: dict[str, Any] = {
            "state": self.state,
            "ticks": len(self.rows),
            "stop_reason": self.stop_reason,
            "stop_wall_ms": None if self.stop_wall_s is None else self.stop_wall_s * 1e3,
            "viewers": self.viewers,
        }
        if self.safe_state is not None:
            s = dict(self.safe_state())
            out["zero_sent"] = bool(s.get("zero_sent"))
            out["zero_attempted"] = bool(s.get("zero_attempted"))
            out["current_after_a"] = s.get("current_after_a")
            out["safe_reason"] = s.get("reason")
        alarms = list(self.alarms)
        reason = str(out.get("safe_reason") or "")
        kind = alarm_kind(reason)
        if kind and not any(_same_alarm(a["text"], reason) for a in alarms):
            alarms.append({"kind": kind, "text": reason})
        out["alarms"] = alarms
        out["stoppable"] = self.stoppable
        if self.final:
            out["final"] = self.final
        return out


ALARM_WORDS = (("thermal", "thermal"), ("watchdog", "watchdog"), ("wdt", "watchdog"),
               ("runaway", "runaway guard"),
               ("camera lost", "camera lost"), ("no frame", "camera lost"),
               ("captured", "capture"))
"""Words of a safe-stop reason or an error (``hardware.rig``, ``hardware.driver``) and the
alarm each one is."""


def _same_alarm(a: str, b: str) -> bool:
    """The rig's safe-stop reason (``error: <message>``) and the run's error (``<message>``)
    are one alarm."""
    def norm(t: str) -> str:
        t = " ".join(t.split()).lower()
        return t[len("error: "):] if t.startswith("error: ") else t

    return norm(a) == norm(b)


def alarm_kind(text: str) -> str:
    """The alarm a safe-stop reason or error is (``thermal``, ``watchdog``, ``runaway guard``,
    ``camera lost``, ``capture``, else ``error`` for any other ``error: ...``/``safe stop``
    reason); "" for an ordinary end (``interrupted``, a normal stop)."""
    low = text.lower()
    for word, kind in ALARM_WORDS:
        if word in low:
            return kind
    return "error" if low.startswith(("error", "safe stop")) else ""


class LiveHook:
    """Hooks of :func:`sandbox.tasks.runner.run_scenario` for a live run.

    Parameters
    ----------
    feed : LiveFeed
        Where rows and frames go.
    pace : float, optional
        Simulated seconds per wall-clock second (1.0: real time); None: as fast as it goes.
    framer : callable, optional
        ``framer(tick) -> image or callable``; the runner sets one from the plant's renderer
        when it can draw itself, ``sandbox hw run`` one from the camera.
    clock : callable
        Wall clock for the pacing and the frame rate, s (``time.perf_counter``).
    sleep : callable
        ``sleep(dt_s)``.
    """

    def __init__(self, feed: LiveFeed, pace: float | None = None,
                 framer: Callable[[Any], Any] | None = None,
                 clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep):
        self.feed, self.pace, self.framer = feed, pace, framer
        self.clock, self.sleep = clock, sleep
        self._t0_wall: float | None = None
        self._last_frame = -1e9
        self._gap_s = 0.0  # from the cost of the last frame (FRAME_BUDGET)
        self.realtime = pace is not None
        """The run goes at the wall clock's speed (paced, or the rig: set by ``hw run``); else
        as fast as it can, and frames for the page are budgeted (``FRAME_BUDGET``,
        ``UNPACED_FRAME_HZ``)."""
        self.recorder: FrameRecorder | None = None
        """The rig's camera frames saved in the run folder (``sandbox hw run --live``)."""
        self._end: Any = None  # the newest tick (the lean loop: a way to make it), for end_frame
        self.frames_s = 0.0
        """Wall time the loop spent making frames for the page, s (benchmarks/bench_live.py)."""

    def begin(self) -> None:
        """The loop starts. A run as fast as it goes makes its first frame for the page
        ``1 / UNPACED_FRAME_HZ`` later, not at once: showing a frame is the page's CPU (decoding,
        drawing), which on a small machine this run shares, and a short run would pay for it
        in full; the page gets the pool at the run's end from :meth:`end_frame`."""
        if not self.realtime:
            self._last_frame = self.clock()
            self._gap_s = 1.0 / UNPACED_FRAME_HZ

    def end_frame(self) -> None:
        """The loop is over: a run as fast as it goes shows a watching page the pool at its
        last tick (the loop's world as it was left: a run that raised shows nothing more)."""
        if self.realtime or self.framer is None or not self.feed.viewers or self._end is None:
            return
        try:
            tick = self._end() if callable(self._end) else self._end
            img = self.framer(tick)
        except Exception:  # noqa: BLE001 - the run's own error (if any) is what is reported
            return
        if img is not None:
            self.feed.push_frame(tick.k, tick.t_s, self.feed.wall_clock(), img)

    def on_tick(self, tick: Any) -> None:
        """A frame for the page when one is wanted, one for the recorder when due (cheap
        otherwise)."""
        if self.recorder is not None:
            self.recorder.offer(tick)
        self._end = tick
        if self.framer is None or not self.feed.viewers:  # nobody watching: not even a clock
            return
        now = self.clock()
        if now - self._last_frame < self._gap_s or not self.feed.wants_frame(
                self._last_frame, now):
            return
        self._make_frame(tick, now)

    def on_block(self, n: int, make: Callable[[bool], Any],
                 tick_at_end: Callable[[], Any]) -> None:
        """The lean loop's chunk of ``n`` rows (``make(lists)``: their columns, as written to
        ``log.csv``), and a frame of the chunk's last tick when one is wanted
        (``tick_at_end()`` builds that tick, only then). Never paced (a paced run takes the
        per-tick loop)."""
        self.feed.push_block(n, make)
        self._end = tick_at_end
        if self.framer is None or not self.feed.viewers:
            return
        now = self.clock()
        if now - self._last_frame < self._gap_s or not self.feed.wants_frame(
                self._last_frame, now):
            return
        self._make_frame(tick_at_end(), now)

    def _make_frame(self, tick: Any, now: float) -> None:
        assert self.framer is not None
        self._last_frame = now
        img = self.framer(tick)
        cost = self.clock() - now
        self.frames_s += cost
        if not self.realtime:  # as fast as it goes: frames take at most FRAME_BUDGET of it
            self._gap_s = max(cost / FRAME_BUDGET, 1.0 / UNPACED_FRAME_HZ)
        if img is not None:
            self.feed.push_frame(tick.k, tick.t_s, self.feed.wall_clock(), img)

    def on_row(self, row: dict[str, Any]) -> None:
        """Share the row; with ``pace``, wait until its time has come on the wall clock."""
        self.feed.rows.append(row)
        if self.pace is None:
            return
        now = self.clock()
        if self._t0_wall is None:
            self._t0_wall = now - float(row["t_s"]) / self.pace
        rest = self._t0_wall + float(row["t_s"]) / self.pace - now
        if rest > 0:
            self.sleep(rest)


class FrameRecorder:
    """Saves a rig run's camera frames with the tracker's overlay in ``frames/`` as JPEG.

    The loop thread calls :meth:`offer` every tick; at most one frame per ``every_s`` of run
    time (ticks with a new camera frame only) is handed to a worker thread through a short
    queue, which draws the overlay, encodes and writes ``frames/<t_s>.jpg`` (``t_s`` with
    three decimals, zero-padded: the names sort by time). A full queue drops the frame (the
    loop never waits for the disk); past ``max_bytes`` nothing more is written. What was
    saved and dropped is in :meth:`summary` (the run's ``hardware`` metrics).

    Parameters
    ----------
    folder : Path
        Where the frames go (made here).
    framer : callable
        ``framer(tick) -> callable returning a BGR image, or None`` (:func:`camera_framer`).
    every_s : float
        Run time between saved frames, s.
    max_bytes : int
        Most bytes written.
    saved : list, optional
        ``(t_s, path)`` of every saved frame is appended here (the live page's history).
    """

    def __init__(self, folder: Path, framer: Callable[[Any], Any],
                 every_s: float = RECORD_EVERY_S, max_bytes: int = RECORD_MAX_BYTES,
                 quality: int = 85, saved: list[tuple[float, Path]] | None = None):
        import queue

        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.framer, self.every_s, self.max_bytes = framer, float(every_s), int(max_bytes)
        self.quality = int(quality)
        self.saved: list[tuple[float, Path]] = saved if saved is not None else []
        self.dropped = 0
        self.bytes = 0
        self.full = False
        self._next_t = -math.inf
        self._q: queue.Queue = queue.Queue(maxsize=4)
        self._thread = threading.Thread(target=self._work, name="sandbox-view-recorder",
                                        daemon=True)
        self._thread.start()

    def offer(self, tick: Any) -> None:
        """Loop thread: hand the tick's frame over when one is due (never waits)."""
        if tick.t_s < self._next_t or self.full:
            return
        meas = getattr(tick, "measurement", None)
        if meas is not None and not bool(meas.valid):
            return  # no new camera frame at this tick: the next one will do
        draw = self.framer(tick)
        if draw is None:
            return
        if self.every_s > 0:  # on a grid of every_s: a late frame does not shift the rest
            self._next_t = (math.floor(tick.t_s / self.every_s + 1e-6) + 1) * self.every_s - 1e-9
        try:
            self._q.put_nowait((float(tick.t_s), draw))
        except Exception:  # queue.Full: the disk or the worker is behind
            self.dropped += 1

    def _work(self) -> None:
        import cv2

        while True:
            job = self._q.get()
            if job is None:
                self._q.task_done()
                return
            try:
                t_s, draw = job
                img = draw() if callable(draw) else draw
                ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
                if not ok:
                    continue
                if self.bytes + buf.size > self.max_bytes:
                    self.full = True
                    continue
                p = self.folder / f"{t_s:010.3f}.jpg"
                p.write_bytes(buf.tobytes())
                self.bytes += int(buf.size)
                self.saved.append((t_s, p))
            except Exception:  # noqa: S112 - a frame that cannot be saved is a dropped one
                self.dropped += 1
            finally:
                self._q.task_done()

    def close(self, timeout_s: float = 5.0) -> dict[str, Any]:
        """Write what is queued, stop the worker; returns :meth:`summary`."""
        if self._thread.is_alive():
            self._q.put(None)
            self._thread.join(timeout_s)
        return self.summary()

    def summary(self) -> dict[str, Any]:
        """``frames_saved``, ``frames_dropped``, ``frames_bytes``, ``frames_every_s`` and
        whether the size limit was reached (``frames_limit_reached``)."""
        return {"frames_dir": self.folder.name, "frames_saved": len(self.saved),
                "frames_dropped": self.dropped, "frames_bytes": self.bytes,
                "frames_every_s": self.every_s, "frames_limit_reached": self.full}


def camera_framer(camera_tap: Any, calibration: Any, controlled: list[int]) -> Callable:
    """``framer`` for the rig: the newest camera frame with the tracker's overlay.

    Returns a callable per tick that the server thread runs (the loop only stores the
    image reference and the positions).
    """

    def framer(tick: Any) -> Any:
        frame = camera_tap.last
        if frame is None:
            return None
        img = frame.image
        x = np.asarray(tick.measurement.x_m, float)
        y = np.asarray(getattr(tick.measurement, "y_m", np.zeros_like(x)), float)
        if y.shape != x.shape:
            y = np.zeros_like(x)
        xd = np.asarray(tick.x_d_m, float)
        valid = bool(tick.measurement.valid)
        text = f"t = {tick.t_s:6.2f} s" + ("" if valid else "  (no new frame)")
        return lambda: draw_tracker_overlay(img, calibration, x, y, xd, controlled, text)

    return framer


def draw_tracker_overlay(image: np.ndarray, calibration: Any, x_m: np.ndarray, y_m: np.ndarray,
                         xd_m: np.ndarray, controlled: list[int], text: str) -> np.ndarray:
    """A copy of the camera image (gray or BGR) with the tracked marbles circled, their ids,
    green ticks at the desired x of the controlled ones and a line of text."""
    import cv2

    img = image if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    img = img.copy()
    pts = np.column_stack([np.nan_to_num(x_m), np.nan_to_num(y_m)])
    px = np.asarray(calibration.to_px(pts), float).reshape(-1, 2)
    r = max(4, int(round(0.012 * img.shape[1])))
    for i, (u, v) in enumerate(px.tolist()):
        if not (np.isfinite(x_m[i]) and np.isfinite(u) and np.isfinite(v)):
            continue
        cv2.circle(img, (int(round(u)), int(round(v))), r, (0, 0, 255), 1, cv2.LINE_AA)
        cv2.putText(img, str(i), (int(u) + r, int(v) - r), cv2.FONT_HERSHEY_PLAIN, 1.0,
                    (0, 0, 255), 1, cv2.LINE_8)
    if len(xd_m):
        dpts = np.column_stack([np.nan_to_num(xd_m), np.zeros(len(xd_m))])
        dpx = np.asarray(calibration.to_px(dpts), float).reshape(-1, 2)
        for j, (u, v) in enumerate(dpx.tolist()):
            if j < len(xd_m) and np.isfinite(xd_m[j]) and np.isfinite(u):
                cv2.line(img, (int(round(u)), int(v) - 2 * r), (int(round(u)), int(v) - r),
                         (0, 160, 0), 2, cv2.LINE_AA)
    # top right: the camera's own picture may have text at the top left
    (tw, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_PLAIN, 1.0, 1)
    cv2.putText(img, text, (max(6, img.shape[1] - tw - 8), 16), cv2.FONT_HERSHEY_PLAIN, 1.0,
                (0, 0, 255), 1, cv2.LINE_8)
    return img


class CameraTap:
    """Wraps the rig's frame source and keeps the newest frame read (for the live view).

    Everything else goes to the wrapped source unchanged.
    """

    def __init__(self, source: Any):
        self._source = source
        self.last: Any = None

    def read(self, timeout_s: float | None = None) -> Any:
        frame = self._source.read(timeout_s) if timeout_s is not None else self._source.read()
        if frame is not None:
            self.last = frame
        return frame

    def __getattr__(self, name: str) -> Any:
        return getattr(self._source, name)

    def close(self) -> None:
        self._source.close()


def warn(msg: str) -> None:
    """One warning line on stderr."""
    print(f"sandbox: warning: {msg}", file=sys.stderr, flush=True)
