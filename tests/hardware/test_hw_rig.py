"""RigPlant with a fake driver, camera and clock: deadlines, frames, clamps, safe stop."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from hardware.camera import Frame
from hardware.driver import LinkError, RigDriver
from hardware.emulator_core import FirmwareEmulator
from hardware.rig import RigPlant, scenario_n_angles
from hardware.tracker import CameraCalibration, TrackResult
from sandbox.control.loop import run_loop
from sandbox.errors import HardwareError
from sandbox.magnetics.plant_io import ActuationResult, ActuatorCommand


class FakeClock:
    def __init__(self, t: float = 100.0):
        self.t = t

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        assert dt >= 0
        self.t += dt


class FakeDriver:
    """Records every command; ``fail`` makes calls raise like a lost port or a dead link."""

    def __init__(self):
        self.current_limit_a = 2.0
        self.angle_range_deg = (0.0, 180.0)
        self.sent: list[tuple] = []
        self.fail: str | None = None  # None, "lost", "noreply"
        self.fail_set_only = False
        self.closed = False

    @property
    def last_sent(self) -> str:
        return self.sent[-1][0] if self.sent else ""

    def _do(self, verb, *args):
        self.sent.append((verb, *args))
        if self.fail == "lost" and (verb == "SET" or not self.fail_set_only):
            raise HardwareError("lost port fake://: write failed: [Errno 5] Input/output error")
        if self.fail == "noreply" and verb == "SET":
            raise LinkError("no reply to SET from fake:// after 3 attempts of 0.05 s")

    def set_all(self, current_a, angles):
        self._do("SET", current_a, tuple(angles))
        return SimpleNamespace(current_a=current_a, angle1_deg=angles[0], angle2_deg=angles[1])

    def zero(self):
        self._do("ZERO")
        return SimpleNamespace(current_a=0.0, angle1_deg=90.0, angle2_deg=90.0)

    def disable(self):
        self._do("DISABLE")

    def close(self):
        self.closed = True


class FakeCamera:
    """Frames on demand: ``frames`` is a list of x positions in px (None: no frame)."""

    def __init__(self, clock: FakeClock, us=()):
        self.clock = clock
        self.us = list(us)
        self.reads = 0
        self.default_u: float | None = 50.0

    def read(self, timeout_s):
        self.reads += 1
        u = self.us.pop(0) if self.us else self.default_u
        if u is None:
            self.clock.t += timeout_s
            return None
        img = np.array([[u]])
        return Frame(self.clock() - 0.004, img, self.reads)

    def close(self):
        pass


class FakeTracker:
    n_marbles = 1

    def track(self, image, predicted_px=None):
        u = float(image[0, 0])
        pos = np.array([[u, 10.0]])
        return TrackResult(pos, np.array([True]), np.array([1.0]), np.array([False]), 1, 0.0)


CAL = CameraCalibration(1e-4, -0.005, -1e-4, 0.001)


def make(us=(), **kw):
    clock = FakeClock()
    drv = FakeDriver()
    cam = FakeCamera(clock, us)
    rig = RigPlant(drv, cam, FakeTracker(), CAL, n_marbles=1, clock=clock, sleep=clock.sleep,
                   **kw)
    return rig, drv, cam, clock


def test_absolute_deadlines_do_not_drift():
    rig, drv, cam, clock = make()
    rig.start()
    t0 = clock.t
    period = 1 / 30
    rng = np.random.default_rng(0)
    for k in range(20000):
        rig.advance_to(k * period)
        assert clock.t == pytest.approx(t0 + k * period, abs=1e-9)
        clock.t += float(rng.uniform(0, 0.9 * period))  # the tick's work
    assert rig.overruns == 0
    assert rig.t_s == pytest.approx(19999 * period, abs=0.9 * period)


def test_late_tick_is_an_overrun_without_catching_up():
    rig, drv, cam, clock = make()
    rig.start()
    t0 = clock.t
    rig.advance_to(0.0)
    clock.t += 0.1  # three periods of work
    rig.advance_to(1 / 30)  # already late: no sleep
    assert rig.overruns == 1 and clock.t == pytest.approx(t0 + 0.1)
    rig.advance_to(2 / 30)  # still late
    assert rig.overruns == 2
    rig.advance_to(4 / 30)  # in the future again: sleeps to exactly the deadline
    assert clock.t == pytest.approx(t0 + 4 / 30)
    assert rig.overruns == 2
    assert rig.max_late_s == pytest.approx(0.1 - 1 / 30)


def test_measure_maps_pixels_and_flags_missing_frames():
    rig, drv, cam, clock = make(us=[50.0, None, 60.0])
    rig.start()  # takes the first frame (u = 50) for tick 0
    m = rig.measure()  # nothing newer: the start frame
    assert m.valid and m.x_m[0] == pytest.approx(1e-4 * 50 - 0.005)
    assert m.y_m[0] == pytest.approx(-1e-4 * 10 + 0.001)
    assert m.t_s == pytest.approx(-0.004)  # the frame's exposure, relative to the start
    m = rig.measure()
    assert m.valid and m.x_m[0] == pytest.approx(1e-4 * 60 - 0.005)
    cam.us = [None, None]
    m = rig.measure()  # no new frame (it also waited frame_timeout_s)
    assert not m.valid and rig.missed_frames == 1
    assert m.x_m[0] == pytest.approx(1e-4 * 60 - 0.005)  # last known, flagged invalid


def test_camera_lost_raises_and_zeroes():
    rig, drv, cam, clock = make(camera_lost_s=0.5, frame_timeout_s=0.1)
    rig.start()
    rig.measure()
    cam.default_u = None
    with pytest.raises(HardwareError, match="camera lost"):
        for _ in range(20):
            rig.measure()
    assert drv.last_sent == "ZERO" and rig.safe_stop["zero_sent"]


def test_host_clamps_and_held_angles():
    rig, drv, cam, clock = make()
    rig.start()  # ZERO ack: servos at 90 deg
    rig.apply(ActuatorCommand(5.0, (200.0,)))
    assert drv.sent[-1] == ("SET", 2.0, (180.0, 90.0))
    rig.apply(ActuatorCommand(-7.0, (-5.0, 45.0)))
    assert drv.sent[-1] == ("SET", -2.0, (0.0, 45.0))
    rig.apply(ActuatorCommand(float("nan"), ()))
    assert drv.sent[-1] == ("SET", 0.0, (0.0, 45.0))
    st = rig.actuator_state()
    assert st == {"coil_current_a": 0.0, "magnet1_angle_deg": 0.0, "magnet2_angle_deg": 45.0}


def test_actuator_keys_follow_the_setup():
    rig, drv, cam, clock = make(n_angles=0)
    rig.start()
    rig.apply(ActuatorCommand(0.5, ()))
    assert rig.actuator_state() == {"coil_current_a": 0.5}


def test_missing_replies_are_tolerated_then_fatal():
    rig, drv, cam, clock = make(max_link_errors=3)
    rig.start()
    rig.apply(ActuatorCommand(0.5, ()))
    drv.fail = "noreply"
    rig.apply(ActuatorCommand(0.6, ()))
    rig.apply(ActuatorCommand(0.7, ()))
    assert rig.link_errors == 2
    assert rig.actuator_state()["coil_current_a"] == 0.5  # the last acknowledged state
    with pytest.raises(HardwareError, match="no reply"):
        rig.apply(ActuatorCommand(0.8, ()))
    assert drv.last_sent == "ZERO"


# ------------------------------------------------------------------ zero on every exit path


class ConstMap:
    def command(self, f, x):
        return ActuationResult(ActuatorCommand(0.8, (30.0, 60.0)), False, np.asarray(f, float))


class Ctl:
    def update(self, t, x, xd, vd, ad):
        return np.zeros(len(x))

    def saturation(self, a, b, saturated=True):
        pass


def loop(rig, duration=1.0):
    return run_loop(rig, Ctl(), ConstMap(), [lambda t: (0.0, 0.0, 0.0)], duration_s=duration,
                    period_s=1 / 30)


def _assert_zero_last(drv, rig, sent=True):
    assert drv.sent[-1][0] == "ZERO", drv.sent[-4:]
    assert rig.safe_stop["zero_attempted"]
    assert rig.safe_stop["zero_sent"] is sent


def test_zero_after_normal_end():
    rig, drv, cam, clock = make()
    with rig:
        rig.start()
        res = loop(rig)
    assert len(res.rows) == 31 and drv.sent[-4][0] == "SET"
    assert [s[0] for s in drv.sent[-3:]] == ["ZERO", "DISABLE", "ZERO"]
    _assert_zero_last(drv, rig)
    assert rig.exit_reason == "normal" and drv.closed


def test_zero_after_exception():
    rig, drv, cam, clock = make()
    with pytest.raises(RuntimeError), rig:
        rig.start()
        loop(rig, 0.3)
        raise RuntimeError("controller bug")
    _assert_zero_last(drv, rig)
    assert rig.exit_reason.startswith("exception: RuntimeError")


def test_zero_at_once_on_keyboard_interrupt():
    rig, drv, cam, clock = make()
    calls = {"n": 0}

    def sleep(dt):
        calls["n"] += 1
        if calls["n"] == 10:
            raise KeyboardInterrupt
        clock.sleep(dt)

    rig._dc.sleep = sleep
    with rig:
        rig.start()
        res = loop(rig)
        # the loop caught the interrupt; the rig was zeroed inside advance_to already
        assert res.interrupted
        _assert_zero_last(drv, rig)
        n = len(drv.sent)
    assert len(drv.sent) == n  # close() did not send anything after the zeroing
    assert rig.exit_reason == "interrupted"


def test_lost_port_records_the_zeroing_attempt():
    rig, drv, cam, clock = make()
    with pytest.raises(HardwareError, match="lost port"), rig:
        rig.start()
        loop(rig, 0.2)
        drv.fail = "lost"
        loop(rig, 0.2)
    _assert_zero_last(drv, rig, sent=False)
    assert [s[0] for s in drv.sent[-2:]] == ["SET", "ZERO"]  # no DISABLE after a failed ZERO
    assert "lost port" in rig.safe_stop["error"]
    assert rig.exit_reason.startswith("error: lost port")


# ------------------------------------------------------------------ every scenario's wiring


@pytest.mark.parametrize("name", ["setup1", "setup2", "setup3", "two-marbles", "mixing-a",
                                  "mixing-b", "carry", "extract"])
def test_every_scenario_runs_on_a_rig_plant(name, tmp_path, hw):
    """The real driver on an in-process firmware emulator, frames rendered from the
    scenario's world (static), the CLI's trackers: a short run with the runner."""
    from hardware.cli import _RigScenario
    from hardware.emulator import calibration_for
    from hardware.session import LIGHT_MARBLES, initial_positions, make_trackers
    from sandbox.tasks import get
    from sandbox.tasks.runner import resolve_params, run_scenario
    from sandbox.world.render import default_view_m, render

    module = get(name)
    params = resolve_params(module, duration_s=0.5)
    world = module.make_world(params)
    w, h = 1024, 128
    view = default_view_m(world)
    cal = calibration_for(w, h, view)
    import cv2

    img = cv2.cvtColor(render(world, w, h, view), cv2.COLOR_BGR2GRAY)
    clock = hw.FakeClock(10.0)
    port = hw.EmulatorPort(FirmwareEmulator(now_s=clock()), clock)
    drv = RigDriver(port, clock=clock, reply_timeout_s=0.05)
    drv.wait_banner()
    drv.hello()
    scenario = module.build(params)
    n_light = LIGHT_MARBLES.get(name, 0)
    trackers = make_trackers(params, cal, img.shape, scenario.n_marbles - n_light, n_light)

    class Cam:
        def read(self, timeout_s):
            return Frame(clock(), img, 0)

        def close(self):
            pass

    rig = RigPlant(drv, Cam(), trackers, cal, n_marbles=scenario.n_marbles,
                   n_angles=scenario_n_angles(scenario), clock=clock, sleep=clock.advance,
                   initial_x_m=initial_positions(scenario))
    with rig:
        drv.enable()
        rig.start()
        r = run_scenario(_RigScenario(module, rig, 1 / params.camera.fps), params, tmp_path,
                         plant=rig, plots=False)
    assert len(r.rows) == 16
    assert all(row["frame_valid"] for row in r.rows)
    true_x = world.true_x_m()
    for i in range(scenario.n_marbles):  # found where the world has them (light ones too)
        assert r.rows[0][f"x{i}_meas_m"] == pytest.approx(true_x[i], abs=1e-4)
    assert math.isfinite(r.metrics["mae_mm"])
    assert rig.safe_stop["zero_sent"] and rig.exit_reason == "completed"
    assert port.device.current_a == 0.0 and not port.device.enabled
    assert drv.last_sent.split()[1].startswith("ZERO*")


# ------------------------------------------------------------------ issue 18: the real-time loop


class FrameClockCamera:
    """A camera whose frames exist only at k / fps on the clock: reading waits for the next
    one (advancing the fake clock) up to the timeout, as a real camera blocks."""

    def __init__(self, clock, fps=30.0, offset_s=0.002):
        self.clock, self.fps, self.offset = clock, fps, offset_s
        self.last = None

    def _t(self, n):
        return n / self.fps + self.offset

    def read(self, timeout_s):
        now = self.clock()
        newest = math.floor((now - self.offset) * self.fps + 1e-9)
        if self.last is None or newest > self.last:
            self.last = newest
            return Frame(self._t(newest), np.array([[50.0]]), newest)
        t_next = self._t(self.last + 1)
        if t_next <= now + timeout_s:
            self.clock.t_s = max(now, t_next)
            self.last += 1
            return Frame(t_next, np.array([[50.0]]), self.last)
        self.clock.t_s = now + timeout_s
        return None

    def close(self):
        pass


def _rig_on_emulator(hw, reply_delay_s=0.0):
    from hardware.emulator_core import FaultyLink

    clock = hw.FakeClock(10.0)
    link = FaultyLink(FirmwareEmulator(now_s=clock()), reply_delay_s=reply_delay_s)
    port = hw.EmulatorPort(link, clock)
    drv = RigDriver(port, clock=clock, reply_timeout_s=0.05, retries=2)
    drv.wait_banner()
    drv.hello()
    cam = FrameClockCamera(clock)
    rig = RigPlant(drv, cam, FakeTracker(), CAL, n_marbles=1, n_angles=2, clock=clock,
                   sleep=clock.advance, frame_timeout_s=1.5 / 30, period_s=1 / 30)
    return rig, drv, link, clock


@pytest.mark.parametrize("delay_s", [0.035, 0.045])
def test_loop_recovers_within_a_second_after_a_delay_fault(hw, delay_s):
    """A reply delay longer than the 33 ms period from 1 s to 3 s (35 ms: the issue's case,
    which used to build up 9.5 s of lateness): the loop skips the ticks it cannot make
    instead of falling further and further behind, and once the fault ends the ticks are on
    time again (lateness under one period) within one second."""
    period = 1 / 30
    rig, drv, link, clock = _rig_on_emulator(hw)

    def fault(tick):
        link.reply_delay_s = delay_s if 1.0 <= tick.t_s < 3.0 else 0.0

    with rig:
        drv.enable()
        rig.start()
        res = run_loop(rig, Ctl(), ConstMap(), [lambda t: (0.0, 0.0, 0.0)], duration_s=6.0,
                       period_s=period, supervisor=fault)
    late = np.array(rig.lateness)
    # every tick of the fault takes the delay: (delay - period) of lateness per tick, a skip
    # each time it adds up to a period
    assert res.skipped_ticks >= int(2.0 / delay_s * (delay_s - period) / period)
    assert rig.skipped_ticks == res.skipped_ticks
    assert len(res.rows) + res.skipped_ticks == 181
    t_rows = np.array([r["t_s"] for r in res.rows])
    assert np.all(np.diff(t_rows) > 0)
    during = late[(late[:, 0] >= 1.0) & (late[:, 0] < 3.0), 1]
    assert during.max() > period  # the fault did make ticks late...
    assert late[:, 1].max() < 2 * period  # ...but lateness never accumulated
    bad_after = late[(late[:, 0] >= 3.0) & (late[:, 1] >= period), 0]
    recovery_s = (bad_after.max() - 3.0) if bad_after.size else 0.0
    print(f"skipped {res.skipped_ticks} ticks, max lateness {late[:, 1].max() * 1e3:.1f} ms, "
          f"back under one period {recovery_s:.3f} s after the fault ended")
    assert recovery_s < 1.0
    assert np.all(late[late[:, 0] >= 4.0, 1] < period)
    assert not link.emulator.watchdog_tripped  # the coil stayed driven throughout


def test_measure_never_waits_past_its_tick():
    rig, drv, cam, clock = make(frame_timeout_s=0.05, period_s=1 / 30)
    rig.start()
    rig.measure()
    cam.default_u = None  # no frames: every read uses its whole timeout
    for k in range(1, 6):
        rig.advance_to(k / 30)
        t_deadline = clock.t
        rig.measure()
        assert clock.t - t_deadline <= 0.75 / 30 + 1e-9  # never the whole 50 ms frame timeout


class PushPlant:
    """A marble on a line pushed by the commanded current (1 A -> 20 mm/s^2 along +x),
    measured through a camera whose scale may be sign-flipped."""

    def __init__(self, sign=1.0, x0=0.002):
        self.t, self.x, self.v, self.i, self.sign = 0.0, x0, 0.0, 0.0, sign

    @property
    def t_s(self):
        return self.t

    def advance_to(self, t):
        dt = t - self.t
        self.v += 0.02 * self.i * dt - 2.0 * self.v * dt  # drag
        self.x += self.v * dt
        self.t = t

    def measure(self):
        from sandbox.control.plant import Measurement

        return Measurement(self.t, np.array([self.sign * self.x]), True, np.zeros(1))

    def apply(self, cmd):
        self.i = float(cmd.coil_current_a)

    def actuator_state(self):
        return {"coil_current_a": self.i}

    def pop_events(self):
        return []

    @property
    def simulated(self):
        return None  # a stand-in for a rig: no truth to log


class PDMap:
    """Force = current (N per A, sign as in the plant); saturates at 2 A."""

    def command(self, f, x):
        i = float(np.clip(f[0], -2.0, 2.0))
        return ActuationResult(ActuatorCommand(i, ()), abs(f[0]) > 2.0, np.array([i]))


class PD:
    def __init__(self):
        self.last = None

    def update(self, t, x, xd, vd, ad):
        v = 0.0 if self.last is None else (x[0] - self.last[1]) / max(t - self.last[0], 1e-9)
        self.last = (t, x[0])
        return np.array([-400.0 * (x[0] - xd[0]) - 60.0 * v])

    def saturation(self, a, b, saturated=True):
        pass


def _guarded_run(sign):
    from hardware.rig import RunawayGuard

    plant, guard, seen = PushPlant(sign), RunawayGuard(), {}

    def stop(tick):
        why = guard.update(tick.t_s, np.asarray(tick.measurement.x_m), tick.x_d_m,
                           tick.result.force_n)
        if why:
            seen["t"] = tick.t_s
        return why

    res = run_loop(plant, PD(), PDMap(), [lambda t: (0.0, 0.0, 0.0)], duration_s=10.0,
                   period_s=1 / 30, stop=stop)
    return res, seen


def test_runaway_with_a_sign_flipped_calibration_is_stopped():
    """Same controller and plant; only the camera's sign differs. The correct one settles
    and never trips the guard; the flipped one pushes the marble away at full current and
    is stopped within a second, long before the 2.78 s of 2 A the thermal budget allows."""
    ok, seen_ok = _guarded_run(+1.0)
    assert ok.stopped_by == "" and len(ok.rows) == 301
    assert abs(ok.rows[-1]["x0_meas_m"]) < 2e-4  # it did settle on the set-point
    bad, seen = _guarded_run(-1.0)
    assert bad.stopped_by.startswith("runaway: marble 0 moved")
    assert seen["t"] < 1.0
    currents = [abs(r["cmd_coil_current_a"]) for r in bad.rows]
    assert max(currents) == 2.0  # it was a real runaway at the limit


def test_runaway_guard_stays_silent_on_simulated_scenario_runs(tmp_path):
    """Every scenario's own controller on the simulated world, with the guard in the loop as
    on the rig: overshoots and lags never look like a runaway."""
    from hardware.cli import _RigScenario
    from sandbox.tasks import SCENARIOS, get
    from sandbox.tasks.runner import resolve_params, run_scenario

    class NoRig:
        def zero_now(self, reason):
            self.reason = reason

    for name in SCENARIOS:
        module = get(name)
        params = resolve_params(module, duration_s=20.0)
        rig = NoRig()
        r = run_scenario(_RigScenario(module, rig, 1 / params.camera.fps), params,
                         tmp_path / name, plots=False)
        assert not r.metrics["stopped_by"].startswith("safe stop"), (name, r.metrics["stopped_by"])


def test_preflight_refuses_a_coil_still_in_its_thermal_trip():
    from hardware.cli import _check_cool

    _check_cool({"thermal_tripped": False, "thermal_budget_used": 0.9})  # hot but allowed
    with pytest.raises(HardwareError, match=r"coil still cooling down \(thermal budget 90% "
                                            r"used, trip active\); try again in 1 s"):
        _check_cool({"thermal_tripped": True, "thermal_budget_used": 0.9})


def _no_response_guard():
    from hardware.rig import RunawayGuard

    c = 2.827e-5  # the nominal marble: drag N s/m, m / c = 0.6 s
    return RunawayGuard(coast_s=0.6, drag_n_s_per_m=c), c


def test_guard_stops_a_position_that_does_not_respond_to_the_force():
    """A steady 0.5 uN (a free marble would move 9 mm in 1 s) while the measured position
    stays put: "no response" within the 1 s window, not before."""
    guard, _ = _no_response_guard()
    why = ""
    for k in range(60):
        t = k / 30
        why = guard.update(t, [0.01], [0.0], [-5e-7])
        if why:
            break
    assert why.startswith("no response: marble 0 moved 0.00 mm in 1.0 s"), why
    assert 0.99 <= t <= 1.05
    free = float(why.split("free marble ")[1].split(" mm")[0])
    assert 8.0 < free < 10.0  # (F/c)(T - tau (1 - exp(-T/tau))) = 9.1 mm


def test_guard_is_silent_when_the_marble_follows_the_force_or_task_logic_drives():
    """The same force on a marble that moves as a free one would (exactly the model), a
    force too small to matter, and a press by task logic (supervised): no stop."""
    import math

    guard, c = _no_response_guard()
    f, tau, x, v = -5e-7, 0.6, 0.01, 0.0
    for k in range(90):  # the marble integrates the same model: it responds
        assert guard.update(k / 30, [x], [0.0], [f]) == ""
        dt, vt = 1 / 30, f / c
        x += vt * dt + (v - vt) * tau * (1 - math.exp(-dt / tau))
        v = vt + (v - vt) * math.exp(-dt / tau)
    guard, _ = _no_response_guard()
    for k in range(90):  # 0.2 uN on a pinned marble: a free one would move 3.6 mm, < 5 mm
        assert guard.update(k / 30, [0.01], [0.0], [-2e-7]) == ""
    guard, _ = _no_response_guard()
    for k in range(90):  # pressing against the needle: supervised ticks are not judged
        assert guard.update(k / 30, [0.01], [0.0], [-5e-7], supervised=True) == ""


def test_the_first_tick_is_on_the_frame_grid_whatever_the_set_up_took():
    """Issue 27 item 6: the runner's set-up between ``start`` and the loop (58 ms in one traced
    run) no longer sets the ticks' phase on the frame grid: the first tick falls a tenth of a
    period after a frame time (the newest frame's, plus whole periods), the rest on the grid."""
    from sandbox.control.loop import TICK_AFTER_FRAME

    period = 1 / 30
    for setup_s in (0.0, 0.058, 0.0166, 0.1):
        rig, drv, cam, clock = make()
        rig.start()
        frame_t = rig.frame_phase_s
        assert frame_t == pytest.approx(-0.004)  # start reads a frame stamped 4 ms before zero
        clock.t += setup_s
        res = loop(rig, duration=0.5)
        ticks = [t for t, _late in rig.lateness]
        phase = [((t - frame_t) / period) % 1.0 for t in ticks]
        assert phase == pytest.approx([TICK_AFTER_FRAME] * len(ticks), abs=1e-6), setup_s
        assert setup_s <= ticks[0] < setup_s + period and res.skipped_ticks == 0


def test_a_plant_without_a_frame_grid_starts_where_it_is():
    from sandbox.control.loop import first_tick_s

    assert first_tick_s(SimpleNamespace(t_s=0.058), 1 / 30) == 0.058
    assert first_tick_s(SimpleNamespace(t_s=0.058, frame_phase_s=None), 1 / 30) == 0.058
    t = first_tick_s(SimpleNamespace(t_s=0.058, frame_phase_s=0.05), 1 / 30)
    assert t == pytest.approx(0.05 + 1.1 / 30)
