"""The loop runner: measure, control, actuate, record, once per camera frame.

The runner knows only the :class:`~sandbox.control.plant.Plant` interface, so the same
controller, actuation map and trajectories run on the simulated world and on the rig. It
reads no clock: tick times are ``t0 + k * period`` and the plant is asked to reach them
(the world simulates, the rig waits on absolute deadlines).

Missing frames: a tick without a new frame holds the previous command; two in a row send the
safe command (coil current 0, magnets held where they are) until frames come back.

Late ticks: a plant on a wall clock (the rig) can be past a tick's time when it is asked to
reach it. When it is a whole period or more behind, the loop skips to the newest tick that
is due (its time is on the grid, at or before the plant's clock) instead of running the
missed ones in a burst; ``LoopResult.skipped_ticks`` counts them. A simulated world always
lands on the tick's time, so it never skips.
"""

from __future__ import annotations

import csv
import functools
import io
import math
import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

from sandbox.control.controller import Controller, ForceRequest
from sandbox.control.plant import ActuationMap, Measurement, Plant, PlantEvent
from sandbox.control.trajectories import Trajectory
from sandbox.magnetics.plant_io import ActuationResult, ActuatorCommand


@dataclass
class Tick:
    """What a supervisor sees on one tick (and may change by returning a new result)."""

    k: int
    t_s: float
    measurement: Measurement
    x_d_m: np.ndarray
    f_des_n: np.ndarray
    result: ActuationResult
    events: list[PlantEvent]
    plant: Plant  # the plant being run (the runner's imaging renders from its simulated side)


Supervisor = Callable[[Tick], ActuationResult | None]


@runtime_checkable
class TickOnlySupervisor(Protocol):
    """A supervisor that reads only its :class:`Tick` (time, measurement, events) and its
    world's synced state, so that an ensemble may call each member's own inside a batched
    tick (the protocol's sequencer declares it: ``tick_only = True``)."""

    tick_only: Literal[True]

    def __call__(self, tick: Tick) -> ActuationResult | None: ...


def write_whole(fh: Any, text: str) -> None:
    """Append ``text`` (whole lines) to the file ``fh`` in one ``write`` system call, past
    Python's buffers, so that a process killed at any moment leaves the file ending in a
    whole line: the OS has all of ``text`` or none of it. A file without a descriptor (a
    StringIO) gets ``write`` and ``flush``."""
    if not text:
        return
    try:
        fd = fh.fileno()
    except (AttributeError, OSError, io.UnsupportedOperation):
        fh.write(text)
        fh.flush()
        return
    fh.flush()  # whatever the caller wrote before goes first
    data = memoryview(text.encode(getattr(fh, "encoding", None) or "utf-8"))
    while data:  # a regular file takes it in one call; only a full disk writes less
        data = data[os.write(fd, data):]


class CsvLog:
    """A CSV sink that writes a header on the first row and whole lines on a time basis.

    Rows are formatted as they come and kept as whole lines; they go to the file (one
    ``write`` call of whole lines, :func:`write_whole`, so no truncated row is ever left)
    when ``flush_s`` has passed since the last write (``flush_s = 0``: every row, one write
    per row: the rig's 30 rows a second), on :meth:`flush` and :meth:`close`. The caller
    calls :meth:`flush` before closing the file (the runner does, also on Ctrl-C and on an
    exception). A run killed outright (SIGKILL) loses the rows of the last ``flush_s`` at
    most, and leaves no half row (short of Linux cutting the write at a 4 KB page boundary
    inside it, the microseconds a SIGKILL can land in).

    Parameters
    ----------
    fh : text file
        Open for writing; the caller owns it.
    flush_s : float
        Longest time between writes, in s of ``clock`` (0: every row).
    clock : callable
        Monotonic seconds (the log's own timing; the loop never reads it).
    """

    def __init__(
        self, fh: io.TextIOBase, flush_s: float = 1.0, clock: Callable[[], float] = time.monotonic
    ):
        self.fh = fh
        self.flush_s = float(flush_s)
        self._clock = clock
        self._buf = io.StringIO()  # formatted rows not written yet (whole lines)
        self._w: Any = None
        self._fields: list[str] = []
        self._next_flush = 0.0

    def __call__(self, row: dict[str, Any]) -> None:
        if self._w is None:
            self._fields = list(row)
            self._w = csv.writer(self._buf, lineterminator="\n")
            self._w.writerow(self._fields)
        # as csv.DictWriter(extrasaction="ignore", restval=""): the first row's columns; the
        # csv module writes a float as str(v), which is _fmt's repr / nan / inf: only other
        # types go through _fmt
        get = row.get
        self._w.writerow(
            [v if type(v) in _PLAIN else _fmt(v) for v in [get(k, "") for k in self._fields]]
        )
        if self.flush_s <= 0.0:
            self.flush()
            return
        now = self._clock()
        if now >= self._next_flush:
            self.flush()

    def flush(self) -> None:
        """Write every formatted row to the file now (one write call)."""
        text = self._buf.getvalue()
        if text:
            self._buf.seek(0)
            self._buf.truncate()
            write_whole(self.fh, text)
        else:
            self.fh.flush()
        if self.flush_s > 0.0:
            self._next_flush = self._clock() + self.flush_s


_PLAIN = frozenset({float, str, int})  # written by csv exactly as _fmt would give them


def _fmt(v: Any) -> Any:
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else str(v))
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    return v


@dataclass
class LoopResult:
    """Rows of the log (one dict per tick) and why the loop ended."""

    rows: list[dict[str, Any]] = field(default_factory=list)
    interrupted: bool = False
    stopped_by: str = ""
    events: list[PlantEvent] = field(default_factory=list)
    skipped_ticks: int = 0


class TickGuard:
    """Holds the stop signals while a tick's bookkeeping is committed, so that a tick is
    recorded whole or not at all (its row in the log and in the rows the metrics read, its
    events, its supervisor's state), never in part.

    While :meth:`hold` is in force, SIGINT (and SIGTERM/SIGHUP where a Python handler makes
    them ``KeyboardInterrupt``, :func:`sandbox.cli.run.stop_signals_as_interrupt`) are noted,
    not acted on; :meth:`release` runs the noted signal's own handler (which raises
    ``KeyboardInterrupt``) at the end of the commit. A second signal while one is noted acts
    at once (a commit that hangs can still be stopped). The handlers are put in place once
    for the run (:meth:`__enter__`, restored by :meth:`__exit__`); a hold and a release are
    two attribute writes a tick. Off the main thread (where no signal handler runs) and for
    a signal whose handler is not Python's (ignored, the OS default) nothing changes.

    The cost of holding: a Ctrl-C (or the viewer's Stop) lands at the end of the tick being
    committed, one tick's bookkeeping later (with ``--pace``, after that row's wait).
    """

    SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP")
                    if hasattr(signal, n))

    def __init__(self) -> None:
        self.holding = False
        self.pending: tuple[Any, int, Any] | None = None  # (handler, signum, frame)
        self._old: dict[int, Any] = {}

    def __enter__(self) -> TickGuard:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                old = signal.getsignal(sig)
                if callable(old):
                    self._old[sig] = old
                    signal.signal(sig, self._noted)
        return self

    def __exit__(self, *exc: Any) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()
        self.holding = False
        self.pending = None  # (a signal noted while the loop was already ending)

    def _noted(self, signum: int, frame: Any) -> None:
        old = self._old.get(signum)
        if old is None:  # pragma: no cover - (handlers restored meanwhile)
            return
        if self.holding and self.pending is None:
            self.pending = (old, signum, frame)
            return
        old(signum, frame)

    def hold(self) -> None:
        """From now on the stop signals wait for :meth:`release`."""
        self.holding = True

    def release(self) -> None:
        """The commit is done: a signal noted meanwhile acts now (raises)."""
        self.holding = False
        p = self.pending
        if p is not None:
            self.pending = None
            p[0](p[1], p[2])


def safe_command(last: ActuatorCommand) -> ActuatorCommand:
    """Coil current 0, magnets held at their last angles (the firmware's safe state)."""
    return ActuatorCommand(0.0, tuple(last.magnet_angles_deg))


def held(last: ActuatorCommand | None, missing: int, n: int) -> ActuationResult:
    """The tick without a finite measurement (the ``missing``-th in a row, >= 1) of ``n``
    controlled marbles: the last command again (none yet: ``ActuatorCommand()``), from the
    second such tick in a row the safe command; not saturated, no force (NaN, (n,) in N), the
    reason ``hold`` or ``no_frames``. The one rule of run_loop, the envs and the ensembles."""
    hold = last if last is not None else ActuatorCommand()
    first = missing < 2
    return ActuationResult(hold if first else safe_command(hold), False, np.full(n, np.nan),
                           "hold" if first else "no_frames")


#: Where the first tick falls after a frame on a plant whose frames arrive on a grid (the rig),
#: in periods: soon after the frame (``measure`` waits for one that is late), so the sub-frame
#: delay of the rig path stays well inside the half frame at which its whole-frame latency would
#: round either way (issue 27 item 6).
TICK_AFTER_FRAME = 0.1


def first_tick_s(plant: Plant, period_s: float) -> float:
    """Plant time of the loop's first tick, s: ``plant.t_s``, or on a plant with a frame grid
    (``frame_phase_s``: the plant time of its newest frame, the rig's) the first time on that
    grid, :data:`TICK_AFTER_FRAME` of a period after a frame, at or after ``plant.t_s``.

    Without it the rig's ticks fell at whatever phase of the frame grid the runner's set-up
    left (58 ms, 1.7 frames, in one traced run), and the fitted whole-frame latency came out
    one too many in 3 of 5 emulator runs.
    """
    t = float(plant.t_s)
    phase = getattr(plant, "frame_phase_s", None)
    if phase is None or not math.isfinite(phase) or period_s <= 0.0:
        return t
    n = math.ceil((t - phase) / period_s - TICK_AFTER_FRAME - 1e-9)
    return float(phase) + (n + TICK_AFTER_FRAME) * period_s


def supervise(supervisor: Supervisor | None, tick: Tick) -> tuple[ActuationResult, bool]:
    """The tick's task-logic step: ``supervisor`` (task logic, or None) may replace the tick's
    command; returns the result to apply (also left in ``tick.result``) and whether the
    supervisor replaced it (the row's ``supervised``)."""
    if supervisor is not None:
        new = supervisor(tick)
        if new is not None:
            tick.result = new
            return new, True
    return tick.result, False


def run_loop(
    plant: Plant,
    controller: Controller,
    actuation_map: ActuationMap,
    trajectories: Sequence[Trajectory],
    *,
    duration_s: float,
    period_s: float,
    controlled: Sequence[int] = (0,),
    sink: Callable[[dict[str, Any]], None] | None = None,
    supervisor: Supervisor | None = None,
    progress: Callable[[float], None] | None = None,
    stop: Callable[[Tick], str] | None = None,
) -> LoopResult:
    """Run the closed loop for ``duration_s`` at one tick per ``period_s``.

    Parameters
    ----------
    plant : Plant
        The world or the rig.
    controller : Controller
        See :class:`sandbox.control.controller.Controller`: ``update`` returns the desired
        forces (or a ForceRequest, whose note goes to the row's ``reason``, or an
        ActuationResult that bypasses the map), ``saturation`` gets what was delivered.
    actuation_map : ActuationMap
        Desired forces and measured positions to commands (Setup1Map ... TwoMarbleMap).
    trajectories : sequence of Trajectory
        One per controlled marble.
    duration_s, period_s : float
        Run length and control period in s.
    controlled : sequence of int
        Indices (into the measurement) of the controlled marbles, one per trajectory.
    sink : callable, optional
        Gets each row as it is produced (e.g. :class:`CsvLog`).
    supervisor : callable, optional
        Task logic: may replace the command on a tick (dispense, press onto the needle...).
    progress : callable, optional
        Called with the fraction done.
    stop : callable, optional
        Returns a non-empty reason to end the run early (e.g. "extraction_complete").

    Returns
    -------
    LoopResult
    """
    ctl = list(controlled)
    n_ticks = int(round(duration_s / period_s))
    t0 = first_tick_s(plant, period_s)
    out = LoopResult()
    sim = plant.simulated  # the truth for the log, or None on the rig
    last_cmd: ActuatorCommand | None = None
    missing = 0
    k = -1
    guard = TickGuard()  # the stop signals wait while a tick is committed
    guard.__enter__()
    try:
        while k < n_ticks:
            k += 1
            t = t0 + k * period_s
            plant.advance_to(t)
            behind = plant.t_s - t
            if behind >= period_s:  # late by a period or more: skip the missed ticks
                due = min(k + int(math.floor(behind / period_s)), n_ticks)
                out.skipped_ticks += due - k
                k = due
                t = t0 + k * period_s
            meas = plant.measure()
            refs = np.array([tr(t - t0) for tr in trajectories]).reshape(-1, 3)
            x_d, v_d, a_d = refs[:, 0], refs[:, 1], refs[:, 2]
            x_all = np.asarray(meas.x_m, float)
            x = x_all[ctl] if x_all.size else np.full(len(ctl), np.nan)
            valid = bool(meas.valid) and bool(np.all(np.isfinite(x)))
            if valid:
                missing = 0
                out_c = controller.update(t - t0, x, x_d, v_d, a_d)
                if isinstance(out_c, ActuationResult):  # the controller drives the actuators
                    res = out_c
                    f_des = np.asarray(res.force_n, float)
                    controller.saturation(f_des, res.force_n, res.saturated)
                else:
                    note = ""
                    if isinstance(out_c, ForceRequest):
                        f_des, note = out_c.force_n, out_c.note
                    else:
                        f_des = out_c
                    res = actuation_map.command(f_des, x)
                    controller.saturation(f_des, res.force_n, res.saturated)
                    if note:  # e.g. an MPC that fell back on this tick says why
                        reason = f"{res.reason};{note}" if res.reason else note
                        res = ActuationResult(res.command, res.saturated, res.force_n, reason)
            else:
                missing += 1
                f_des = np.full(len(ctl), np.nan)
                res = held(last_cmd, missing, len(ctl))
            # the tick's commit: from its events to its row in the log and in the rows, a
            # stop signal waits (TickGuard): a tick is recorded whole (the supervisor's state,
            # the events, both rows) or, stopped before this point, not at all
            guard.hold()
            events = plant.pop_events()
            tick = Tick(k, t - t0, meas, x_d, f_des, res, events, plant)
            res, supervised = supervise(supervisor, tick)
            plant.apply(res.command)
            last_cmd = res.command
            out.events.extend(events)
            row = _row(tick, res, x_all, ctl, plant, None if sim is None else sim.true_x_m())
            row["supervised"] = supervised
            if sink is not None:
                sink(row)
            out.rows.append(row)
            if progress is not None:
                progress(k / max(n_ticks, 1))
            why = stop(tick) if stop is not None else ""
            guard.release()  # (a Ctrl-C noted meanwhile is raised here, the tick recorded)
            if why:
                out.stopped_by = why
                break
    except KeyboardInterrupt:
        out.interrupted = True
        out.stopped_by = "interrupted"
    finally:
        guard.__exit__()
    return out


def _row(
    tick: Tick,
    res: ActuationResult,
    x_all: np.ndarray,
    ctl: list[int],
    plant: Plant,
    true_x: np.ndarray | None,
) -> dict[str, Any]:
    row: dict[str, Any] = {"t_s": float(tick.t_s)}
    x_keys, c_keys = _row_keys(len(x_all), tuple(ctl))
    # tolist: the Python floats float() gives of each float64 entry
    xs = np.asarray(x_all, float).tolist()
    ts = np.asarray(true_x, float).tolist() if true_x is not None else None
    for i, (k_true, k_meas) in enumerate(x_keys):
        row[k_true] = ts[i] if ts is not None else math.nan
        row[k_meas] = xs[i]
    xd = np.asarray(tick.x_d_m, float).tolist()
    fd = np.asarray(tick.f_des_n, float).tolist()
    for j, (k_xd, k_err, k_f, k_true, k_meas) in enumerate(c_keys):
        row[k_xd] = xd[j]
        ref = row[k_true] if ts is not None else row[k_meas]
        row[k_err] = ref - xd[j]
        row[k_f] = fd[j]
    for key, v in res.command.as_dict().items():
        row[_CMD.get(key) or _prefixed(_CMD, "cmd_", key)] = v
    for key, v in plant.actuator_state().items():
        row[_ACT.get(key) or _prefixed(_ACT, "act_", key)] = float(v)
    row["saturated"] = bool(res.saturated)
    row["reason"] = res.reason
    row["frame_valid"] = bool(tick.measurement.valid)
    row["events"] = ";".join(e.kind for e in tick.events)
    sim = plant.simulated
    if sim is not None:
        row.update(sim.log_columns())  # plant extras (issue 17: Reynolds numbers)
    return row


_CMD: dict[str, str] = {}  # a command's or actuator's key to its column (made once)
_ACT: dict[str, str] = {}


def _prefixed(cache: dict[str, str], prefix: str, key: str) -> str:
    cache[key] = col = prefix + key
    return col


@functools.lru_cache(maxsize=256)
def _row_keys(n: int, ctl: tuple[int, ...]) -> tuple[tuple[tuple[str, str], ...],
                                                      tuple[tuple[str, ...], ...]]:
    """A row's column names: each marble's ``(x{i}_true_m, x{i}_meas_m)``, each controlled
    marble's ``(xd{i}_m, err{i}_m, fdes{i}_n, x{i}_true_m, x{i}_meas_m)`` (made once per
    shape, not every tick)."""
    return (tuple((f"x{i}_true_m", f"x{i}_meas_m") for i in range(n)),
            tuple((f"xd{i}_m", f"err{i}_m", f"fdes{i}_n", f"x{i}_true_m", f"x{i}_meas_m")
                  for i in ctl))
