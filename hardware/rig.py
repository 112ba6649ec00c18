"""The rig as a :class:`~sandbox.control.plant.Plant`: serial driver + camera + tracker.

:class:`RigPlant` is what ``sandbox hw run`` hands to the same loop runner, controller,
actuation map and trajectories that drive the simulated world:

* ``t_s`` -- seconds since :meth:`RigPlant.start` on the monotonic clock;
* ``advance_to(t_s)`` -- sleeps until the absolute deadline ``t0 + t_s``; a deadline already
  passed is counted as an overrun and the loop goes on at once; a whole period or more late,
  the loop skips to the newest due tick (counted in ``skipped_ticks``), so lateness never
  accumulates;
* ``measure()`` -- the newest camera frame (waiting up to ``frame_timeout_s`` for one, but
  never past the end of the tick's period) through the tracker (predictions = the last
  positions) and the pixel-to-metre calibration; ``valid=False`` when no new frame came since
  the last call;
* ``apply(cmd)`` -- host clamps (current within the driver's limit, angles within its range),
  then one ``SET`` line; the firmware's acknowledgement is kept as the actual state. With a
  rig layout (:mod:`hardware.rig_layout`, issue 29) every actuator goes to its own channel
  through its own limits and calibration: ``SET`` and, for servos 3.. and coils 2..,
  ``SETV``/``SETC`` lines (:meth:`~hardware.driver.RigDriver.set_channels`);
* ``actuator_state()`` -- from the last acknowledgement, with the world's keys
  (``coil_current_a``, ``magnet1_angle_deg``...).

Safety: :meth:`RigPlant.close` (and leaving the ``with`` block) sends ZERO on every exit path,
then DISABLE and a final ZERO, so the last command on the wire is always the zeroing one. A
KeyboardInterrupt or a hardware failure inside ``measure``/``apply``/``advance_to`` zeroes the
coils at once, before the exception travels up. A lost port is recorded as a tried zero
(``safe_stop["zero_attempted"]``). The firmware's 250 ms command watchdog covers a host that
dies without any of this.

The camera and the plant must share the clock: frame stamps (``Frame.t_s``) are taken on
``time.monotonic`` by :class:`hardware.camera.OpenCVCamera` and by the emulator.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from hardware.driver import LinkError
from hardware.realtime import DeadlineClock
from sandbox.control.plant import Measurement
from sandbox.errors import HardwareError, ParameterError, check_range
from sandbox.magnetics.plant_io import ActuatorCommand

if TYPE_CHECKING:  # hints only: the plant takes any objects with these interfaces
    from hardware.camera import FrameSource
    from hardware.driver import RigDriver
    from hardware.tracker import CameraCalibration, Tracker

__all__ = ["RigPlant", "RunawayGuard", "scenario_n_angles"]

FRAME_WAIT_RESERVE = 0.25
"""Fraction of a period kept free at the end of a tick for tracking and the SET round trip:
``measure`` stops waiting for a frame at ``deadline + (1 - FRAME_WAIT_RESERVE) * period``."""


def scenario_n_angles(scenario: Any) -> int:
    """How many magnet angles the scenario's actuation map commands (0: fixed magnets)."""
    x0 = np.array([float(tr(0.0)[0]) for tr in scenario.trajectories])
    res = scenario.actuation_map.command(np.zeros(len(scenario.controlled)), x0)
    return len(res.command.magnet_angles_deg)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


class RigPlant:
    """The real rig (or its emulator) behind the Plant interface.

    Parameters
    ----------
    driver : hardware.driver.RigDriver
        Connected driver (banner seen, HELLO done); ``enable()`` is the caller's.
    camera : hardware.camera.FrameSource
        Frame source stamped on ``clock``.
    tracker : hardware.tracker.Tracker or sequence of Tracker
        One tracker, or several whose marbles are concatenated in order (e.g. dark
        ferrofluid marbles, then a light liquid marble).
    calibration : hardware.tracker.CameraCalibration
        Pixels to metres.
    n_marbles : int
        Marbles in each measurement (the trackers' total).
    n_angles : int, optional
        Magnet angles the setup uses (keys of :meth:`actuator_state`); default: as many as
        the commands carry.
    clock, sleep : callable
        Monotonic clock in s and ``sleep(dt_s)`` (injected in tests).
    frame_timeout_s : float
        How long ``measure`` waits for a new frame when none is pending, s. Keep it at least
        one camera period so a tick whose deadline falls just before a frame gets it.
    camera_lost_s : float
        No frame for this long is a failure (HardwareError), s.
    max_link_errors : int
        Consecutive commands without a reply (after the driver's own retries) tolerated
        before the link counts as lost.
    initial_x_m : sequence of float, optional
        Where each marble is expected on the first frame (NaN: anywhere), m; gives the
        tracker the scenario's identities (e.g. the trajectories' start points). Without it
        the first frame numbers the marbles by increasing x.
    period_s : float, optional
        The control period, s (``1 / camera.fps``): bounds the frame wait and counts skipped
        ticks. Default: the difference of the first two ``advance_to`` times.
    rig_layout : hardware.rig_layout.RigLayout, optional
        Which actuator is on which channel, with each one's limits and calibration (the rig's
        calibration file). None: protocol 3's wiring, at most two magnets on servos 1 and 2
        and the coil on channel 1, one ``SET`` per tick.
    """

    def __init__(
        self,
        driver: RigDriver,
        camera: FrameSource,
        tracker: Tracker | Sequence[Tracker],
        calibration: CameraCalibration,
        *,
        n_marbles: int,
        n_angles: int | None = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        frame_timeout_s: float = 0.05,
        camera_lost_s: float = 2.0,
        max_link_errors: int = 5,
        initial_x_m: Sequence[float] | np.ndarray | None = None,
        period_s: float | None = None,
        rig_layout: Any = None,
    ):
        self.rig_layout = rig_layout
        self._commanded_deg: tuple[float, ...] = ()
        self.driver = driver
        self.camera = camera
        self.trackers = list(tracker) if isinstance(tracker, Sequence) else [tracker]
        self.calibration = calibration
        self.n_marbles = int(n_marbles)
        total = sum(int(t.n_marbles) for t in self.trackers)
        if total != self.n_marbles:
            raise ParameterError("n_marbles", n_marbles, "", f"{total} (the trackers' total)")
        self.n_angles = n_angles
        self._infer_angles = n_angles is None
        self._predict: np.ndarray | None = None
        if initial_x_m is not None:
            x0 = np.asarray(initial_x_m, float).reshape(-1)
            if x0.size != self.n_marbles:
                raise ParameterError("initial_x_m", x0.size, "marbles", f"{self.n_marbles}")
            pts = np.column_stack([x0, np.zeros_like(x0)])
            px = np.asarray(calibration.to_px(np.nan_to_num(pts)), float).reshape(-1, 2)
            px[~np.isfinite(x0)] = np.nan
            self._predict = px
        self._clock = clock
        self._dc = DeadlineClock(clock, sleep)
        self.frame_timeout_s = float(frame_timeout_s)
        self.camera_lost_s = float(camera_lost_s)
        self.max_link_errors = int(max_link_errors)
        self.period_s = None if period_s is None else float(period_s)
        self._deadline: float | None = None  # time of the tick being run, s since start
        self._enable: Callable[[], Any] | None = None
        self.skipped_ticks = 0
        self.lateness: list[tuple[float, float]] = []
        """(tick time, how late ``advance_to`` found it), s, for every tick asked for."""
        self.compute_s: list[float] = []
        """Host compute of every tick, s: from ``measure`` returning to ``apply`` being called
        (the controller, its observer, the actuation map, the task logic)."""
        self._t_measured: float | None = None
        # counters
        self.missed_frames = 0
        self.reconnects = 0  # the host never reconnects mid-run: a lost port ends the run
        self.link_errors = 0
        self.ticks = 0
        self._consecutive_link_errors = 0
        # state
        self._pending: Any = None  # a frame read before the first measure
        self._last_frame_wall: float | None = None
        self._last_frame_t: float | None = None  # the newest frame's own stamp (clock s)
        self._ack: Any = None
        self._angles_held: list[float] = [90.0, 90.0]
        self._last_meas: Measurement | None = None
        self._closed = False
        self.exit_reason = ""
        self.safe_stop: dict[str, Any] = {"zero_attempted": False, "zero_sent": False}

    # ------------------------------------------------------------ plant interface
    @property
    def t_s(self) -> float:
        """Seconds since :meth:`start` on the monotonic clock."""
        return self._dc.t_s

    @property
    def frame_phase_s(self) -> float | None:
        """Plant time (s) of the newest frame's own stamp (None before one, or before
        :meth:`start`): the loop puts its ticks on this frame grid
        (:func:`sandbox.control.loop.first_tick_s`). The stamp, not when it was read: a frame
        read from a queue is late, its stamp is still on the grid."""
        if self._last_frame_t is None or self._dc.t0 is None:
            return None
        return self._last_frame_t - self._dc.t0

    @property
    def overruns(self) -> int:
        """Ticks whose deadline had already passed when ``advance_to`` was called."""
        return self._dc.overruns

    @property
    def max_late_s(self) -> float:
        return self._dc.max_late_s

    def prime(self, frame: Any) -> None:
        """Keep a frame read before the plant was made (pre-flight) for the first measure."""
        self._pending = frame
        self._last_frame_wall = float(self._clock())
        self._last_frame_t = float(frame.t_s)

    def start(self, sync_timeout_s: float = 1.0, enable: Callable[[], Any] | None = None
              ) -> None:
        """Time zero: just after a fresh frame arrives, so deadlines fall after frames.

        Reads the driver's current state (ZERO's acknowledgement) for the held angles.
        ``enable`` (e.g. ``driver.enable``) is called at the first tick, right before its first
        command, so whatever the caller does between start and the loop (the runner writes
        files, builds the scenario) never runs into the firmware's 250 ms watchdog.
        """
        self._enable = enable
        try:
            self._ack = self._as_channels(self.driver.zero())
            self._angles_held = [self._ack.angle1_deg, self._ack.angle2_deg]
        except AttributeError:  # pragma: no cover - a driver without zero()
            pass
        frame = self.camera.read(sync_timeout_s)
        if frame is not None:
            self._pending = frame
            self._last_frame_wall = float(self._clock())
            self._last_frame_t = float(frame.t_s)
        self._dc.start()

    def advance_to(self, t_s: float) -> None:
        """Wait until ``t0 + t_s`` (absolute deadline; late -> overrun, no catching up).

        A whole period or more late, the loop runner skips to the newest due tick; the
        skipped ones are counted here.
        """
        with self._guard("advance_to"):
            t_s = float(t_s)
            if self.period_s is None and self._deadline is not None and t_s > self._deadline:
                self.period_s = t_s - self._deadline
            late = self._dc.wait_until(t_s)
            if self._enable is not None:
                enable, self._enable = self._enable, None
                enable()
            self.lateness.append((t_s, late))
            self._deadline = t_s
            if self.period_s and late >= self.period_s:
                n = int(math.floor(late / self.period_s))
                self.skipped_ticks += n
                self._deadline = t_s + n * self.period_s

    def measure(self) -> Measurement:
        """Newest frame -> tracker -> calibration (see the module docstring)."""
        with self._guard("measure"):
            meas = self._measure()
        self._t_measured = float(self._clock())  # host compute: from here to apply()
        return meas

    def _measure(self) -> Measurement:
        self.ticks += 1
        frame = self.camera.read(0.0)
        if frame is None and self._pending is None:
            wait = self.frame_timeout_s
            if self.period_s and self._deadline is not None:  # never past the tick's period
                end = self._deadline + (1.0 - FRAME_WAIT_RESERVE) * self.period_s
                wait = min(wait, max(0.0, end - self._dc.t_s))
            frame = self.camera.read(wait)
        if frame is None:
            frame = self._pending
        self._pending = None
        now = float(self._clock())
        if frame is None:
            self.missed_frames += 1
            if (
                self._last_frame_wall is not None
                and now - self._last_frame_wall > self.camera_lost_s
            ):
                raise HardwareError(
                    f"camera lost: no frame for {now - self._last_frame_wall:.1f} s"
                )
            last = self._last_meas
            x = last.x_m if last is not None else np.full(self.n_marbles, np.nan)
            y = last.y_m if last is not None else np.full(self.n_marbles, np.nan)
            return Measurement(self.t_s, np.asarray(x, float), False, np.asarray(y, float))
        self._last_frame_wall = now
        self._last_frame_t = float(frame.t_s)
        pos = []
        k = 0
        for tr in self.trackers:
            n = int(tr.n_marbles)
            pred = None if self._predict is None else self._predict[k : k + n]
            pos.append(tr.track(frame.image, pred).positions_px)
            k += n
        self._predict = None  # from now on the tracker predicts from its last positions
        px = np.concatenate(pos, axis=0) if pos else np.zeros((0, 2))
        xy = np.asarray(self.calibration.to_m(px), float).reshape(-1, 2)
        t0 = self._dc.t0 if self._dc.t0 is not None else now
        meas = Measurement(float(frame.t_s) - t0, xy[:, 0].copy(), True, xy[:, 1].copy())
        self._last_meas = meas
        return meas

    def apply(self, command: ActuatorCommand) -> None:
        """Clamp on the host, send one SET, keep the acknowledgement."""
        if self._t_measured is not None:
            self.compute_s.append(float(self._clock()) - self._t_measured)
            self._t_measured = None
        with self._guard("apply"):
            self._apply(command)

    def _clamp(self, command: ActuatorCommand) -> tuple[float, tuple[float, float]]:
        lim = float(self.driver.current_limit_a)
        i = float(command.coil_current_a)
        i = 0.0 if not math.isfinite(i) else min(max(i, -lim), lim)
        lo, hi = self.driver.angle_range_deg
        angles = list(command.magnet_angles_deg)
        if len(angles) > 2:
            raise ParameterError("magnet_angles_deg", tuple(angles), "deg", "at most 2 on the rig")
        if self._infer_angles:
            self.n_angles = max(self.n_angles or 0, len(angles))
        out = list(self._angles_held)
        for k, a in enumerate(angles):
            a = float(a)
            out[k] = min(max(a, lo), hi) if math.isfinite(a) else out[k]
        return i, (out[0], out[1])

    def _as_channels(self, ack: Any) -> Any:
        """With a rig layout: an :class:`~hardware.driver.Ack` (ZERO's, coil 1 and servos 1,
        2 only) as a :class:`~hardware.driver.ChannelAck`, the other channels as last known
        (unused servos at the firmware's boot angle)."""
        if self.rig_layout is None or ack is None or hasattr(ack, "angles_deg"):
            return ack
        from hardware.driver import ChannelAck
        from hardware.rig_layout import SERVO_HOME_DEG

        drv = self.driver
        n_s, n_c = int(getattr(drv, "n_servos", 2)), int(getattr(drv, "n_coils", 1))
        last = self._ack if hasattr(self._ack, "angles_deg") else None
        angles = list(last.angles_deg) if last is not None else [SERVO_HOME_DEG] * n_s
        angles += [SERVO_HOME_DEG] * (n_s - len(angles))
        angles[0], angles[1] = ack.angle1_deg, ack.angle2_deg
        cur = [float(ack.current_a)] + [0.0] * (n_c - 1)  # ZERO zeroes every channel
        tgt = [float(ack.target_current_a)] + [0.0] * (n_c - 1)
        return ChannelAck(tuple(cur), tuple(tgt), tuple(angles[:n_s]), ack.t_s)

    def _apply(self, command: ActuatorCommand) -> None:
        if self.rig_layout is not None:
            self._apply_channels(command)
            return
        i, angles = self._clamp(command)
        if self._send(lambda: self.driver.set_all(i, angles)) is not None:
            self._angles_held = [angles[0], angles[1]]

    def _send(self, send: Callable[[], Any]) -> Any:
        """``send()``'s acknowledgement (kept as the last one), or None after a link error.

        No reply, or acks that did not match, in every attempt: keep going on the last
        acknowledgement for a few ticks (the firmware watchdog still guards the coils);
        ``max_link_errors`` commands in a row is a :class:`HardwareError`.
        """
        try:
            ack = send()
        except LinkError as exc:
            self.link_errors += 1
            self._consecutive_link_errors += 1
            if self._consecutive_link_errors >= self.max_link_errors:
                raise HardwareError(
                    f"{_one_line(exc)} ({self._consecutive_link_errors} commands in a row)"
                ) from None
            return None
        self._consecutive_link_errors = 0
        self._ack = ack
        return ack

    def _apply_channels(self, command: ActuatorCommand) -> None:
        """Every actuator to its channel, through its own limits and calibration."""
        drv = self.driver
        n_s, n_c = int(drv.n_servos), int(drv.n_coils)
        held = list(self._ack.angles_deg) if hasattr(self._ack, "angles_deg") else []
        currents, angles = self.rig_layout.channel_values(command, held, n_s, n_c)
        lim = float(drv.current_limit_a)
        lo, hi = drv.angle_range_deg
        currents = [min(max(i, -lim), lim) for i in currents]
        angles = [min(max(a, lo), hi) for a in angles]
        self._commanded_deg = tuple(float(a) for a in command.magnet_angles_deg)
        if self._infer_angles:
            self.n_angles = max(self.n_angles or 0, len(self._commanded_deg))
        ack = self._send(lambda: drv.set_channels(currents, angles))
        if ack is not None:
            self._angles_held = [ack.angle1_deg, ack.angle2_deg]

    def pop_events(self) -> list[Any]:
        """Plant events since the last call: the rig reports none (its faults raise)."""
        return []

    @property
    def simulated(self) -> None:
        """The rig has no simulation side (no truth, energy or rendering of its own)."""
        return None

    def actuator_state(self) -> dict[str, float]:
        """From the last acknowledgement: ``coil_current_a``, ``magnet1_angle_deg``..."""
        ack = self._ack
        if self.rig_layout is not None and hasattr(ack, "angles_deg"):
            st = self.rig_layout.actuator_state(ack.currents_a, ack.angles_deg,
                                                self._commanded_deg)
            n = self.n_angles if self.n_angles is not None else self.rig_layout.n_magnets
            return {k: v for k, v in st.items()
                    if not k.startswith("magnet") or int(k[6:].split("_")[0]) <= n}
        out = {"coil_current_a": float(ack.current_a) if ack is not None else 0.0}
        n = self.n_angles or 0
        vals = (
            (ack.angle1_deg, ack.angle2_deg) if ack is not None else tuple(self._angles_held)
        )
        for k in range(min(n, 2)):
            out[f"magnet{k + 1}_angle_deg"] = float(vals[k])
        return out

    # ------------------------------------------------------------ safety
    class _Guard:
        def __init__(self, plant: RigPlant, where: str):
            self.plant, self.where = plant, where

        def __enter__(self) -> None:
            return None

        def __exit__(self, exc_type, exc, tb) -> Literal[False]:
            if exc_type is None:
                return False
            if issubclass(exc_type, KeyboardInterrupt):
                self.plant.zero_now("interrupted")
            elif issubclass(exc_type, HardwareError):
                self.plant.zero_now(f"error: {_one_line(exc)}")
            return False

    def _guard(self, where: str) -> RigPlant._Guard:
        return RigPlant._Guard(self, where)

    def zero_now(self, reason: str) -> dict[str, Any]:
        """Leave the rig safe at once (idempotent): ZERO, then DISABLE and a final ZERO.

        If the first ZERO fails (a lost port), nothing else is tried, so the last command
        attempted is the zeroing one. Returns :attr:`safe_stop`.
        """
        if self.safe_stop["zero_attempted"]:
            return self.safe_stop
        s = self.safe_stop
        s["zero_attempted"] = True
        s["reason"] = reason
        self.exit_reason = self.exit_reason or reason
        interrupted: BaseException | None = None
        errors: list[str] = []
        for step in ("zero", "disable", "zero"):
            try:
                r = getattr(self.driver, step)()
            except KeyboardInterrupt as e:  # keep making it safe, re-raise afterwards
                interrupted = e
                errors.append(f"{step}: interrupted")
                continue
            except Exception as e:  # cleanup tries what it can, whatever failed
                errors.append(f"{step}: {_one_line(e)}")
                if step == "zero" and not s["zero_sent"]:
                    break  # lost port: the zeroing attempt stays the last command
                continue
            if step == "zero":
                s["zero_sent"] = True
                s["current_after_a"] = float(getattr(r, "current_a", 0.0))
                self._ack = self._as_channels(r)
            else:
                s["disabled"] = True
        s.setdefault("disabled", False)
        s["error"] = "; ".join(errors) if errors else None
        s["last_command"] = getattr(self.driver, "last_sent", "")
        if interrupted is not None:
            raise interrupted
        return s

    def close(self, reason: str = "normal") -> dict[str, Any]:
        """Safe stop (if not done yet), then release the camera and the port."""
        if not self._closed:
            self._closed = True
            try:
                self.zero_now(reason)
            finally:
                for obj in (self.camera, self.driver):
                    try:
                        obj.close()
                    except Exception:  # noqa: S110 - best effort release after the safe stop
                        pass
        return self.safe_stop

    def __enter__(self) -> RigPlant:
        return self

    def __exit__(self, exc_type, exc, tb) -> Literal[False]:
        if exc_type is None:
            reason = "normal"
        elif issubclass(exc_type, KeyboardInterrupt):
            reason = "interrupted"
        elif issubclass(exc_type, HardwareError):
            reason = f"error: {_one_line(exc)}"
        else:
            reason = f"exception: {type(exc).__name__}: {_one_line(exc)}"
        self.close(reason)
        return False

    def counters(self) -> dict[str, Any]:
        """Overruns, missed frames, reconnects, link errors and friends (for metrics.json)."""
        drv = self.driver
        return {
            "ticks": self.ticks,
            "overruns": self.overruns,
            "skipped_ticks": self.skipped_ticks,
            "ack_mismatches": int(getattr(drv, "ack_mismatches", 0)),
            "damaged_replies": int(getattr(drv, "damaged_replies", 0)),
            "max_late_s": self.max_late_s,
            "missed_frames": self.missed_frames,
            "reconnects": self.reconnects,
            "link_errors": self.link_errors,
            "stale_replies": int(getattr(drv, "stale_replies", 0)),
            "bad_lines_received": int(getattr(drv, "bad_lines_received", 0)),
            "firmware_events": [getattr(e, "raw", str(e)) for e in getattr(drv, "events", [])],
        }


def compute_summary_us(compute_s: Sequence[float]) -> dict[str, float | int]:
    """Median, 95th percentile and maximum of per-tick host compute times, in us."""
    if not compute_s:
        return {"ticks": 0}
    v = np.asarray(compute_s, float) * 1e6
    return {
        "ticks": int(v.size),
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "max": float(v.max()),
    }


class RunawayGuard:
    """Host-side runaway detection: the marble runs away while pushed back.

    A sign error anywhere between the camera and the coils (a calibration with a flipped
    scale, a camera turned round, a coil wired the other way) turns the feedback positive:
    the controller pushes the marble towards its set-point and it moves away, faster and
    faster, at full current. Each tick, for every controlled marble with a valid position:
    it counts as *running away* when it moved away from its set-point since the last valid
    tick (at least ``min_speed_m_s``) while the commanded force pointed towards the
    set-point. ``min_ticks`` such ticks in a row, covering at least ``min_travel_m`` and ending
    at least ``min_error_m`` from the set-point, and further than the marble can coast, is a
    runaway.

    An overshoot also moves away against the force, but the force brakes it: a marble of
    mass m and drag c moving away at speed v comes to rest within ``v m / c`` even unpushed,
    so a run that began ``e0`` from the set-point and never went faster than ``v_max`` (over
    three ticks: the camera's noise averaged down) ends within ``e0 + coast_s v_max`` of it;
    a sign error is not braked and goes past that, ``coast_s`` or so after it would have
    been stopped without this allowance. For Setup 1's slow references the allowance is a
    fraction of a millimetre; the two-marble start overshoots at 10-13 mm/s with
    ``m / c = 0.6 s`` and coasts 3-5 mm away against a braking force, which the fixed
    thresholds alone took for a runaway.

    It also fires when the measured position does not respond to the force at all (a
    frozen camera, a calibration that maps every pixel to one point, a marble stuck to the
    channel): over the last ``stuck_window_s`` of unsupervised valid ticks, a free marble
    (mass m, drag c, starting at rest: ``m v' = F - c v``, integrated exactly per tick with
    the commanded force ``F``) would have moved ``stuck_free_m`` or more, yet the measured
    position stayed within ``stuck_moved_m``. At the defaults (1 s, 5 mm, 0.3 mm) and the
    nominal marble (m / c = 0.6 s) that takes a steady 0.28 uN; a marble that follows its
    force moves 17 times the 0.3 mm, a model off by a factor of 3 still 5 times.

    Parameters
    ----------
    min_ticks : int
        Consecutive running-away ticks, at 30 fps 8 ticks = 0.27 s.
    min_travel_m, min_error_m, min_speed_m_s : float
        Distance run away (m), distance from the set-point (m), speed away (m/s).
    coast_s : float
        The marble's mechanical time constant ``m / c`` in s (0: no coasting allowance).
        ``sandbox hw run`` gives the nominal marble's.
    drag_n_s_per_m : float, optional
        The marble's drag c in N s/m; with ``coast_s`` (its ``m / c``) it turns on the
        no-response check (None: off).
    stuck_window_s, stuck_free_m, stuck_moved_m : float
        The no-response check's window (s), the free marble's displacement over it (m) and
        the measured motion below which that is no response (m).
    """

    def __init__(self, min_ticks: int = 8, min_travel_m: float = 2e-3,
                 min_error_m: float = 3e-3, min_speed_m_s: float = 2e-3,
                 coast_s: float = 0.0, drag_n_s_per_m: float | None = None,
                 stuck_window_s: float = 1.0, stuck_free_m: float = 5e-3,
                 stuck_moved_m: float = 0.3e-3):
        self.min_ticks = int(min_ticks)
        self.min_travel_m = float(min_travel_m)
        self.min_error_m = float(min_error_m)
        self.min_speed_m_s = float(min_speed_m_s)
        if not (math.isfinite(coast_s) and coast_s >= 0.0):
            raise ParameterError("coast_s", coast_s, "s", ">= 0 (the marble's mass / drag)")
        self.coast_s = float(coast_s)
        if drag_n_s_per_m is not None and not (math.isfinite(drag_n_s_per_m)
                                               and drag_n_s_per_m > 0.0):
            raise ParameterError("drag_n_s_per_m", drag_n_s_per_m, "N s/m", "> 0")
        self.drag_n_s_per_m = None if drag_n_s_per_m is None else float(drag_n_s_per_m)
        self.stuck_window_s = check_range("stuck_window_s", stuck_window_s, "s", 0.0, lo_open=True)
        self.stuck_free_m = check_range("stuck_free_m", stuck_free_m, "m", 0.0, lo_open=True)
        self.stuck_moved_m = check_range("stuck_moved_m", stuck_moved_m, "m", 0.0)
        # per marble: (t, x, force) of the unsupervised valid ticks of the last window
        self._window: dict[int, list[tuple[float, float, float]]] = {}
        self._last: dict[int, tuple[float, float]] = {}
        self._hist: dict[int, list[tuple[float, float]]] = {}
        # per marble: ticks, travel (m), |error| when the run began (m), fastest away (m/s)
        self._run: dict[int, tuple[int, float, float, float]] = {}

    def free_displacement_m(self, window: Sequence[tuple[float, float, float]]) -> float:
        """How far a free marble starting at rest moves under the window's forces, m: each
        tick's force held until the next tick (exact solution of ``m v' = F - c v``)."""
        c = self.drag_n_s_per_m
        if c is None:
            return 0.0
        tau = self.coast_s
        d = v = 0.0
        for (t0, _, f), (t1, _, _) in zip(window, window[1:], strict=False):
            dt = t1 - t0
            if not math.isfinite(f):
                f = 0.0
            vt = f / c  # terminal speed
            decay = math.exp(-dt / tau) if tau > 0 else 0.0
            d += vt * dt + (v - vt) * tau * (1.0 - decay)
            v = vt + (v - vt) * decay
        return d

    def _stuck(self, j: int, t_s: float, x: float, f: float) -> str:
        if self.drag_n_s_per_m is None:
            return ""
        win = self._window.setdefault(j, [])
        win.append((t_s, x, f))
        while len(win) > 2 and t_s - win[1][0] >= self.stuck_window_s:
            del win[0]
        span = t_s - win[0][0]
        if span < self.stuck_window_s:
            return ""
        free = self.free_displacement_m(win)
        xs = [w[1] for w in win]
        moved = max(xs) - min(xs)
        if abs(free) >= self.stuck_free_m and moved < self.stuck_moved_m:
            return (f"no response: marble {j} moved {moved * 1e3:.2f} mm in {span:.1f} s while "
                    f"the commanded force would move a free marble {abs(free) * 1e3:.1f} mm; "
                    "check the camera (frozen?), its calibration and the marble")
        return ""

    def update(self, t_s: float, x_m: Sequence[float] | np.ndarray,
               x_d_m: Sequence[float] | np.ndarray, force_n: Sequence[float] | np.ndarray,
               supervised: bool = False) -> str:
        """One tick (positions and set-points in m, forces in N, one per controlled marble);
        returns "" or a one-line reason. ``supervised``: task logic drove this tick (a
        press, a dispense): the no-response window starts afresh."""
        if supervised:
            self._window.clear()
        for j, (x, xd, f) in enumerate(zip(x_m, x_d_m, force_n, strict=False)):
            x, xd, f = float(x), float(xd), float(f)
            if not (math.isfinite(x) and math.isfinite(xd)):
                continue
            if not supervised:
                why = self._stuck(j, float(t_s), x, f)
                if why:
                    return why
            last = self._last.get(j)
            self._last[j] = (t_s, x)
            if last is None or t_s <= last[0]:
                continue
            hist = self._hist.setdefault(j, [last])
            hist.append((t_s, x))
            del hist[:-4]
            e = x - xd
            v = (x - last[1]) / (t_s - last[0])
            away = v * e > 0 and abs(v) >= self.min_speed_m_s
            towards = math.isfinite(f) and f * e < 0
            n, travel, e0, v_max = self._run.get(j, (0, 0.0, 0.0, 0.0))
            if away and towards:
                t3, x3 = hist[0]
                v3 = abs(x - x3) / (t_s - t3)  # speed over up to three ticks
                if n == 0:
                    e0 = abs(last[1] - xd)
                n, travel, v_max = n + 1, travel + abs(x - last[1]), max(v_max, v3)
            else:
                n, travel, e0, v_max = 0, 0.0, 0.0, 0.0
            self._run[j] = (n, travel, e0, v_max)
            if (n >= self.min_ticks and travel >= self.min_travel_m
                    and abs(e) >= max(self.min_error_m, e0 + self.coast_s * v_max)):
                return (f"runaway: marble {j} moved {travel * 1e3:.1f} mm away from its set-point "
                        f"in {n} ticks while pushed towards it ({abs(e) * 1e3:.1f} mm off); "
                        "check the camera calibration's sign and the coil wiring")
        return ""
