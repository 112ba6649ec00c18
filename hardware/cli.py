"""``sandbox hw ...``: run a scenario on the rig, emulate the rig, calibrate camera and coil.

Argument parsing, pre-flight checks and output files only; the work is done by
:mod:`hardware.rig`, :mod:`hardware.emulator`, :mod:`hardware.tracker` and
:mod:`hardware.calibration`. Every error the user can cause is one line (exit status 2, from
``sandbox.cli.main``); a rig failure during a run is one line and exit status 1; Ctrl-C 130.

``sandbox hw run`` opens everything that can fail *before* the coils are enabled: the
calibration file, the port (exclusive), the boot banner, the firmware's protocol version,
the camera and its first frame. Only then ENABLE; whatever happens next, the coils are zeroed
and disabled on the way out.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shutil
import signal
import sys
from pathlib import Path
from typing import Any

import numpy as np

from hardware.session import (
    DEFAULT_CALIBRATION,
    LIGHT_MARBLES,
    check_calibration,
    initial_positions,
    make_trackers,
)
from sandbox.errors import ConfigError, HardwareError

# ----------------------------------------------------------------------------- parser


def add_hw_parser(sub: Any) -> None:
    """Add ``hw`` with its subcommands to the ``sandbox`` command's subparsers.

    Their usage errors are one line, exit 2 (the parser class of ``sub``:
    :class:`sandbox.argtypes.OneLineParser`); whole numbers are bounded when parsed."""
    from sandbox.argtypes import SEED_MAX, whole

    hw = sub.add_parser("hw", help="hardware mode: run on the rig, emulate it, calibrate")
    hsub = hw.add_subparsers(dest="hw_command", required=True, metavar="HWCOMMAND")

    s = hsub.add_parser("run", help="run a scenario on the rig (same outputs as `sandbox run`)")
    s.add_argument("name", nargs="?", help="scenario name (see `sandbox list`)")
    s.add_argument("--protocol", metavar="FILE", help="run this protocol (docs/protocols.md) "
                   "instead of a scenario; it must pass `sandbox protocol check`")
    s.add_argument("--port", required=True,
                   help="serial port or pyserial URL: /dev/ttyACM0, COM3, socket://HOST:PORT")
    s.add_argument("--camera", required=True,
                   help="camera: device number, /dev/videoN, file:VIDEO, rtsp://..., tcp://HOST:PORT")
    s.add_argument("--calib", default=None,
                   help=f"camera calibration JSON (default ./{DEFAULT_CALIBRATION})")
    s.add_argument("--rig", default=None, metavar="FILE",
                   help="the rig's calibration file (TOML): each actuator's channel, limits "
                   "and calibration, the board (default: the layout's actuators on servo "
                   "channels 1.. and coil channel 1; docs/arrays.md, 'The rig')")
    s.add_argument("--duration", type=float, help="run length in s (default: the scenario's)")
    s.add_argument("--out", help="output folder (default runs/NAME-<timestamp>/)")
    s.add_argument("--overwrite", action="store_true",
                   help="clear an existing run folder given as --out (refused otherwise)")
    s.add_argument("--seed", type=whole(0, SEED_MAX),
                   help="seed (recorded; the rig itself is not seeded)")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one parameter (repeatable); see `sandbox params`")
    s.add_argument("--config", help="TOML or JSON file of parameters (e.g. a run's params.json)")
    s.add_argument("--trace", help="write every serial line in and out to this file")
    s.add_argument("--light-marbles", type=int, default=None, metavar="N",
                   help="light marbles tracked by a second tracker (default: 1 for carry, else 0)")
    s.add_argument("--banner-timeout", type=float, default=3.0, metavar="S",
                   help="wait this long for the READY banner after opening the port (s)")
    s.add_argument("--camera-timeout", type=float, default=3.0, metavar="S",
                   help="wait this long for the camera's first frame (s)")
    s.add_argument("--baud", type=whole(50, 10_000_000, "baud"), default=115200,
                   help="serial line speed in baud (default 115200)")
    s.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    s.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    from sandbox.control.policy_args import add_policy_arguments

    add_policy_arguments(s)  # --policy: a callable obs -> action as the controller
    from sandbox.cli.view import add_live_arguments  # --live: the browser viewer

    add_live_arguments(s, pace=False)
    s.set_defaults(func=_cmd_run)

    s = hsub.add_parser("emulate", help="a rig emulator (firmware + simulated pool + camera)")
    s.add_argument("--scenario", default="setup1", help="scenario whose world is simulated")
    s.add_argument("--tcp", type=whole(0, 65535, "(TCP port)"), default=None, metavar="PORT",
                   help="serve the link on socket://127.0.0.1:PORT (0: any) instead of a pty")
    s.add_argument("--log", help="CSV of every command received and the outputs applied")
    s.add_argument("--calib-out", help="where to write the camera calibration JSON")
    s.add_argument("--seed", type=whole(0, SEED_MAX),
                   help="seed of the world, camera noise and faults")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    s.add_argument("--config", help="TOML or JSON file of parameters")
    s.add_argument("--drop-bytes", type=float, default=0.0, metavar="P",
                   help="probability that a byte is lost (both directions, after ENABLE)")
    s.add_argument("--corrupt-bytes", type=float, default=0.0, metavar="P",
                   help="probability that a byte has a bit flipped (both directions)")
    s.add_argument("--delay-ms", type=float, default=0.0, metavar="MS",
                   help="extra delay of every reply, ms")
    s.add_argument("--stall-at", type=float, default=None, metavar="S",
                   help="camera stops delivering frames S s after ENABLE")
    s.add_argument("--freeze-at", type=float, default=None, metavar="S",
                   help="camera repeats the image of S s after ENABLE from then on")
    s.add_argument("--disconnect-at", type=float, default=None, metavar="S",
                   help="close the port (USB unplug) S s after ENABLE, then exit")
    s.add_argument("--drop-frames", type=float, default=0.0, metavar="P",
                   help="probability that a frame is dropped (after ENABLE; 1: no frames)")
    s.add_argument("--speed", type=float, default=1.0, help="world time per real second")
    s.add_argument("--rig", default=None, metavar="FILE",
                   help="the rig's calibration file the emulated rig is wired by (as for "
                   "`hw run --rig`: channels, servo offsets, coil constants)")
    s.add_argument("--protocol-file", metavar="FILE", default=None,
                   help="simulate this protocol's world (its marbles, needle) instead of a "
                   "scenario's")
    s.add_argument("--protocol", default=None, help=argparse.SUPPRESS)  # tests: any text
    s.set_defaults(func=_cmd_emulate)

    s = hsub.add_parser("calibrate-camera",
                        help="pixels to metres from marks at a known spacing")
    s.add_argument("--camera", required=True, help="camera spec, as for `hw run`")
    s.add_argument("--spacing-m", type=float, required=True, help="distance between marks, m")
    s.add_argument("--out", default=DEFAULT_CALIBRATION, help="JSON file to write")
    s.add_argument("--polarity", choices=("dark", "light"), default="dark")
    s.add_argument("--strip", default=None, metavar="Y0,Y1", help="rows to search")
    s.add_argument("--min-area", type=float, default=3.0, help="smallest mark, px^2")
    s.add_argument("--max-area", type=float, default=500.0, help="largest mark, px^2")
    s.add_argument("--timeout", type=float, default=5.0, help="wait for a frame, s")
    s.set_defaults(func=_cmd_calibrate_camera)

    s = hsub.add_parser("calibrate-coil", help="fit B = k I to Hall-probe readings (Eq 13)")
    s.add_argument("data", help="CSV with header current_a,field_t or current_a,field_mt")
    s.add_argument("--offset", action="store_true", help="fit B = k I + B0 instead")
    s.set_defaults(func=_cmd_calibrate_coil)


# ----------------------------------------------------------------------------- hw run


def _where(port: str, exc: HardwareError) -> HardwareError:
    msg = " ".join(str(exc).split())
    return exc if port in msg else HardwareError(f"rig on {port}: {msg}")


def guard_force_map(amap: Any) -> Any:
    """The map whose force the runaway guard judges a command by: the scenario's map with
    the full on-axis model (``model = "axis"``: the magnets' own fields, which the paper's
    Setup 2/3 and two-marble maps leave out, included) when it is a paper map, else the map
    itself. Near a magnet the paper's force can have the wrong sign (+100 against -80 nN
    for marble 0 of the two-marble start), which the guard would take for a push back."""
    if dataclasses.is_dataclass(amap) and not isinstance(amap, type):
        if getattr(amap, "model", None) == "paper":
            return dataclasses.replace(amap, model="axis")
    return amap


class _RigScenario:
    """The scenario module, with a stop hook that zeroes the rig right after the last tick
    (before metrics and plots are written) instead of leaving it to the watchdog, and that
    makes a safe stop when the :class:`~hardware.rig.RunawayGuard` sees a runaway (judging
    each command by :func:`guard_force_map`'s force)."""

    def __init__(self, module: Any, rig: Any, period_s: float, guard: Any = None):
        self._module, self._rig, self._period = module, rig, period_s
        self._guard = guard  # None: made in build, for the run's marble
        self.NAME = module.NAME

    def __getattr__(self, name: str) -> Any:
        return getattr(self._module, name)

    def build(self, params: Any) -> Any:
        if self._guard is None:
            from hardware.rig import RunawayGuard

            # the nominal marble's m / c: how far an overshoot may coast against the force
            mk = params.marble
            self._guard = RunawayGuard(coast_s=mk.mass_kg / mk.drag_n_s_per_m,
                                       drag_n_s_per_m=mk.drag_n_s_per_m)
        sc = self._module.build(params)
        task_sup = sc.supervisor
        took_over = {"k": -1}  # the last tick task logic drove (a press, a dispense)
        if task_sup is not None:
            def supervisor(tick: Any) -> Any:
                res = task_sup(tick)
                if res is not None:
                    took_over["k"] = tick.k
                return res

            sc.supervisor = supervisor
        n_ticks = int(round(sc.duration_s / self._period))
        inner = sc.stop
        judge = guard_force_map(sc.actuation_map)

        ctl = list(sc.controlled)

        def stop(tick: Any) -> str:
            meas = tick.measurement
            if meas.valid:
                x = np.asarray(meas.x_m, float)[ctl]
                try:
                    force = np.asarray(judge.force(tick.result.command, x), float).reshape(-1)
                except Exception:  # noqa: BLE001 - e.g. at a magnet: the map's own figure
                    force = np.asarray(tick.result.force_n, float).reshape(-1)
                if force.size != len(ctl):
                    force = np.asarray(tick.f_des_n, float).reshape(-1)
                runaway = self._guard.update(float(tick.t_s), x, tick.x_d_m, force,
                                             supervised=took_over["k"] == tick.k)
                if runaway:
                    self._rig.zero_now(f"safe stop: {runaway}")
                    return f"safe stop: {runaway}"
            why = inner(tick) if inner is not None else ""
            if why or tick.k >= n_ticks:
                self._rig.zero_now(f"stopped: {why}" if why else "completed")
            return why

        sc.stop = stop
        return sc


def _write_hardware(out: Path, section: dict[str, Any], base: dict[str, Any],
                    top: dict[str, Any]) -> None:
    """Add the ``hardware`` section to metrics.json (or write a minimal one); ``top`` (status,
    interrupted, error) overrides the runner's values, which cannot know how the rig ended."""
    from sandbox.tasks.runner import jsonable

    p = out / "metrics.json"
    try:
        metrics = json.loads(p.read_text())
    except (OSError, ValueError):
        metrics = dict(base)
    metrics.update(top)
    metrics["hardware"] = section
    out.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(jsonable(metrics), indent=2))


class _Signalled(KeyboardInterrupt):
    """SIGTERM or SIGHUP: ends a run exactly like Ctrl-C (zero, metrics, partial log)."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(signal.Signals(signum).name)


_STOP_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name)
)


_received: list[str] = []  # names of the stop signals received during this run


def _on_signal(signum, frame):  # noqa: ARG001 - signal handler signature
    _received.append(signal.Signals(signum).name)
    raise _Signalled(signum)


def _say(line: str) -> None:
    """One line on stderr; a terminal that is gone (SIGHUP) is not an error any more."""
    try:
        print(line, file=sys.stderr, flush=True)
    except OSError:
        pass


def _rig_layout(module: Any, params: Any, n_angles: int, path: str | None) -> Any:
    """The rig's channels for the scenario: the ``--rig`` file's, else the default wiring
    (:mod:`hardware.rig_layout`); ParameterError/ConfigError (exit 2) on bad input."""
    from hardware.rig_layout import default_rig_layout, load_rig_layout, scenario_actuators

    acts = scenario_actuators(module, params, n_angles)
    return load_rig_layout(path, acts) if path else default_rig_layout(acts)


def _check_channels(driver: Any, rig_layout: Any, port: str) -> None:
    """Ask the firmware its channels (CAPS) and refuse, before ENABLE, a layout it cannot
    drive (one line naming the actuator and the key, exit 2)."""
    from hardware.driver import RigError
    from hardware.line_protocol import ErrorCode

    try:
        driver.caps()
    except RigError as exc:
        if exc.code != ErrorCode.UNKNOWN_COMMAND:
            raise
        raise ConfigError(
            f"rig on {port}: its firmware drives protocol 3's 2 servos and 1 coil only (no "
            f"CAPS); this layout needs {rig_layout.n_servo_channels} servo and "
            f"{rig_layout.n_coil_channels} coil channels: flash this version's firmware built "
            f"with -DRIG_N_SERVOS={rig_layout.n_servo_channels} "
            f"-DRIG_N_COILS={rig_layout.n_coil_channels}") from None
    rig_layout.check_firmware(driver.n_servos, driver.n_coils, port)


def _hottest_coil(driver: Any, status: dict[str, Any]) -> dict[str, Any]:
    """STATUS with ``thermal_budget_used`` of the hottest coil channel (STATC for channels
    2.. when the firmware drives more than one): a run waits for every coil to cool."""
    n = int(getattr(driver, "n_coils", 1))
    if n <= 1:
        return status
    used = [float(status.get("thermal_budget_used", 0.0))]
    used += [float(driver.coil_status(ch)["thermal_budget_used"]) for ch in range(2, n + 1)]
    return {**status, "thermal_budget_used": max(used)}


def _check_cool(status: dict[str, Any]) -> None:
    """Refuse to start while the coil's I^2 t trip is active (it survives resets): the run
    would be refused its first non-zero current."""
    if status.get("thermal_tripped"):
        from hardware.emulator_core import FirmwareConfig

        used = float(status.get("thermal_budget_used", 1.0))
        # the firmware's defaults (rig::Config, mirrored by FirmwareConfig): from the budget
        # in use down to the release level, leaking I_cont^2 per second at 0 A
        wait = FirmwareConfig().cool_s(used)
        raise HardwareError(f"coil still cooling down (thermal budget {used:.0%} used, trip "
                            f"active); try again in {wait + 0.5:.0f} s")


def untracked(rows: list[dict[str, Any]], controlled: Any, metrics: dict[str, Any]) -> str:
    """Why a rig run that ran to its end has no tracking figure ("" when it has one): a
    controlled marble the tracker never found on a frame (every measured position NaN: a
    calibration that maps the channel elsewhere, the wrong lighting or polarity), or an MAE
    that could not be computed. Such a run is ``no_tracking``, not ``completed``."""
    frames = sum(1 for r in rows if int(r.get("frame_valid", 1) or 0))
    for i in controlled:
        seen = sum(1 for r in rows
                   if isinstance(r.get(f"x{i}_meas_m"), float) and math.isfinite(r[f"x{i}_meas_m"]))
        if seen == 0:
            return (f"no tracking: the tracker never found marble {i} in {frames} frame(s) "
                    "(check the camera calibration, the lighting and --light-marbles)")
    mae = metrics.get("mae_mm")
    if not (isinstance(mae, (int, float)) and math.isfinite(mae)):
        return ("no tracking: no tick had a valid tracking error, the MAE could not be "
                "computed (check the camera calibration and the lighting)")
    return ""


def _count_rows(log: Path) -> int:
    """Data rows in a log.csv (0 if missing or empty)."""
    try:
        with log.open() as fh:
            return max(sum(1 for _ in fh) - 1, 0)
    except OSError:
        return 0


def _refuse_used_out(out: Path, overwrite: bool = False) -> None:
    """ConfigError when ``out`` is a non-empty folder (the same rule as ``sandbox run``), or,
    with ``overwrite`` too, one whose lock a live run holds (:func:`sandbox.checks.fresh_run_dir`
    checks both again when it takes the folder, after the pre-flight)."""
    from sandbox.checks import lock_holder, path_stat

    st = path_stat(out, "--out")
    if st is None or not out.is_dir():
        return
    pid = lock_holder(out)
    if pid is not None:
        raise ConfigError(f"--out {str(out)!r}: a live run (pid {pid}) is writing in this "
                          "folder; it is not cleared (wait for that run to end, or give "
                          "another --out)")
    if not overwrite and any(out.iterdir()):
        raise ConfigError(f"--out {str(out)!r}: folder exists and is not empty (a run folder "
                          "holds one run): give a new --out, or --overwrite to clear it")


def _cmd_run(args: argparse.Namespace) -> int:
    from hardware.camera import open_source
    from hardware.driver import RigDriver
    from hardware.rig import RigPlant, compute_summary_us, scenario_n_angles
    from hardware.tracker import CameraCalibration
    from sandbox.checks import fresh_run_dir, release_run_dir
    from sandbox.control.policy import with_policy
    from sandbox.tasks import get
    from sandbox.tasks.runner import default_out_dir, resolve_params, run_scenario

    if args.protocol is not None:  # issue 28: checked (schema and physics) before the port
        if args.name or args.config or args.duration is not None or args.policy:
            raise ConfigError("hw run --protocol FILE: no scenario NAME, --config, --duration "
                              "or --policy with it (the protocol says them)")
        from sandbox.protocol.runtime import rig_module

        module: Any
        module, params = rig_module(args.protocol, args.set, args.seed)
    elif not args.name:
        raise ConfigError("hw run: give a scenario NAME (see `sandbox list`) or --protocol FILE")
    else:
        module = with_policy(get(args.name), args.policy, args.policy_action, args.policy_obs,
                             args.policy_pixels)
        params = resolve_params(module, args.config, args.set, args.seed, args.duration)
    scenario = module.build(params)  # never touches the plant
    n_light = args.light_marbles
    if n_light is None:
        n_light = getattr(module, "N_LIGHT", LIGHT_MARBLES.get(module.NAME, 0))
    if not 0 <= n_light < scenario.n_marbles:
        raise ConfigError(f"--light-marbles {n_light}: allowed 0..{scenario.n_marbles - 1} "
                          f"for {module.NAME}")
    n_angles = scenario_n_angles(scenario)
    # issue 29: each actuator's channel, limits and calibration; refused in one line (exit 2)
    # before the port is opened
    rig_layout = _rig_layout(module, params, n_angles, args.rig)
    calib_path = Path(args.calib or DEFAULT_CALIBRATION)
    calibration = CameraCalibration.load(calib_path)  # ConfigError names the file
    if args.out:  # before the port is opened: a run folder holds one run
        _refuse_used_out(Path(args.out), args.overwrite)

    # ---- pre-flight: everything that can fail, before the coils are enabled
    trace_fh = None
    driver = camera = session = None
    try:
        if args.trace:
            try:
                trace_fh = open(args.trace, "w")  # noqa: SIM115 - closed in finally
            except OSError as exc:
                raise ConfigError(f"--trace {args.trace}: {exc.strerror}") from None
        driver = RigDriver.open(args.port, args.baud, banner_timeout_s=args.banner_timeout,
                                reply_timeout_s=0.05, retries=2, trace=trace_fh,
                                current_limit_a=params.coil.max_current_a)
        try:
            driver.wait_banner()
            info = driver.hello()
            if rig_layout.needs_caps:  # more than protocol 3's two servos and one coil
                _check_channels(driver, rig_layout, args.port)
            _check_cool(_hottest_coil(driver, driver.status()))
        except HardwareError as exc:
            raise _where(args.port, exc) from None
        try:
            camera = open_source(args.camera)
        except HardwareError as exc:
            msg = " ".join(str(exc).split())
            raise exc if args.camera in msg else HardwareError(
                f"camera {args.camera}: {msg}") from None
        frame = camera.read(args.camera_timeout)
        if frame is None:
            raise HardwareError(f"camera {args.camera}: no frame within {args.camera_timeout:g} s")
        check_calibration(calibration, frame.image.shape, params, scenario, n_light,
                          str(calib_path))
        trackers = make_trackers(params, calibration, frame.image.shape,
                                 scenario.n_marbles - n_light, n_light)
        if args.live:  # the page shows the frames the rig reads
            from sandbox.view.live import CameraTap

            camera = CameraTap(camera)
        if args.policy is not None and args.policy_obs == "pixels":  # issue 13: the policy
            from sandbox.control.policy import CameraFrames, KeepLast  # sees the camera frame
            from sandbox.world.render import default_view_m

            keep = KeepLast(camera)
            keep.last = frame  # the primed frame is the first tick's
            camera = keep
            view = default_view_m(get(args.name).make_world(params))  # the simulator's view
            module.bind_frames(CameraFrames(keep, calibration, view, params.channel.width_m))
        rig = RigPlant(driver, camera, trackers, calibration, n_marbles=scenario.n_marbles,
                       n_angles=n_angles, frame_timeout_s=1.5 / params.camera.fps,
                       initial_x_m=initial_positions(scenario),
                       period_s=1.0 / params.camera.fps,
                       # protocol 3's path (one SET, host clamps) unless a file or the
                       # layout's channel count asks for the per-actuator one
                       rig_layout=rig_layout if args.rig or rig_layout.needs_caps else None)
        rig.prime(frame)
        from sandbox.cli.view import start_rig_live  # --live (None without)

        session = start_rig_live(args, module.NAME, rig, camera, calibration, scenario)
    except BaseException:
        for obj in (camera, driver, trace_fh):
            if obj is not None:
                try:
                    obj.close()
                except Exception:  # noqa: S110 - releasing after a failed pre-flight
                    pass
        raise

    out = (fresh_run_dir(args.out, args.overwrite) if args.out
           else default_out_dir(module.NAME))
    if session is not None:  # --live: the camera frames (tracker overlay) in out/frames/
        session.record_to(out)
    _received.clear()
    old_handlers = {sig: signal.signal(sig, _on_signal) for sig in _STOP_SIGNALS}
    status, error, result, signame = 0, None, None, "SIGINT"
    crash: BaseException | None = None  # an exception of the run's own code: failed
    no_tracking = ""
    try:
        with rig:
            # phase-locks time zero to the camera (may wait a frame); ENABLE goes out at the
            # first tick, so neither that wait nor the runner's set-up meets the watchdog
            rig.start(enable=driver.enable)  # (PREFLIGHT_REPLY_TIMEOUT_S: nothing driven yet)
            try:
                result = run_scenario(_RigScenario(module, rig, 1.0 / params.camera.fps),
                                      params, out, plant=rig, plots=not args.no_plots,
                                      quiet=args.quiet, live=session and session.hook)
            except KeyboardInterrupt:
                status = 130
                rig.zero_now("interrupted")
    except HardwareError as exc:
        status, error = 1, " ".join(str(exc).split())
    except KeyboardInterrupt:
        status = 130
    except Exception as exc:  # noqa: BLE001 - a policy or task bug: the run failed, recorded
        from sandbox.tasks.runner import error_line

        status, error, crash = 1, error_line(exc), exc
    finally:
        signame = _received[0] if _received else "SIGINT"
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)
        if trace_fh is not None:
            trace_fh.close()
        try:
            shutil.copyfile(calib_path, out / "camera_calibration.json")
        except OSError:
            pass
        s = rig.safe_stop
        safe_stopped = status == 0 and rig.exit_reason.startswith("safe stop")
        if safe_stopped:
            status, error = 1, rig.exit_reason
        if status == 0 and result is not None:
            no_tracking = untracked(result.rows, scenario.controlled, result.metrics)
            if no_tracking:
                status, error = 1, no_tracking
        proto = (result.metrics.get("protocol") if result is not None else None) or {}
        if status == 0 and result is not None and proto.get("status") not in (None,
                                                                               "completed"):
            status, error = 1, result.metrics.get("error")  # a protocol's step failed
        run_status = ("interrupted" if status == 130 else "safe_stop" if safe_stopped
                      else "no_tracking" if no_tracking
                      else "failed" if status == 1 else "completed")
        section = {
            "port": args.port,
            "camera": args.camera,
            "calibration_file": str(calib_path),
            "firmware": {"name": info.fw_name, "version": info.fw_version,
                         "protocol": info.protocol, "current_limit_a": info.current_limit_a,
                         "watchdog_s": info.watchdog_s,
                         "reset_cause": driver.banner.reset_cause if driver.banner else None},
            # issue 29: the channels it drives (CAPS; protocol 3's 2 and 1 when not asked)
            "channels": {"board": driver.board, "n_servos": driver.n_servos,
                         "n_coils": driver.n_coils, "rig_file": args.rig,
                         "servos": {sv.actuator: sv.channel for sv in rig_layout.servos},
                         "coils": {c.actuator: c.channel for c in rig_layout.coils}},
            **rig.counters(),
            "host_tick_us": compute_summary_us(rig.compute_s),  # measurement to command
            # the loop's own count when it finished (the plant's misses a last skip)
            **({"skipped_ticks": int(result.metrics.get("skipped_ticks", 0))}
               if result is not None else {}),
            "zero_sent": bool(s.get("zero_sent")),
            "zero_attempted": bool(s.get("zero_attempted")),
            "exit_reason": rig.exit_reason or ("interrupted" if status == 130 else "normal"),
            "safe_stop": dict(s),
            "error": error,
            "signal": signame if status == 130 else None,
        }
        if session is not None:  # a Stop from the page: recorded as such
            session.rig_exit(section)
        top = {"status": run_status, "interrupted": status == 130, "error": error}
        if (result is None and status != 130  # Ctrl-C: the runner wrote the steps already
                and getattr(module, "sequencer", None) is not None):
            from sandbox.protocol.runtime import steps_record  # a protocol: the step it was in

            top["protocol"] = steps_record(module)
        _write_hardware(out, section, {"scenario": module.NAME, "seed": params.sim.seed, **top},
                        top)
        if session is not None:
            session.close("stopped" if status else "finished", section)
        release_run_dir(out)  # the folder's lock, held since fresh_run_dir
    zero = "coils zeroed" if s.get("zero_sent") else "zeroing tried, not confirmed"
    log = out / "log.csv"
    rows = _count_rows(log)
    where = (f"partial log ({rows} ticks) and metrics in {out}" if rows
             else f"no tick was logged; metrics in {out}")
    if crash is not None:
        from sandbox.errors import SandboxError

        if isinstance(crash, SandboxError):  # bad input met mid-run (a NaN policy action):
            _say(f"sandbox: error: {error} ({zero}; {where})")  # one line, exit 2, as
            return 2  # `sandbox run` ends for it
        import traceback  # a bug in a policy or a task: its traceback, then the summary

        traceback.print_exception(crash, file=sys.stderr)
        _say(f"sandbox: error: {error} ({zero}; {where})")
        return 1
    if status == 1:
        _say(f"sandbox: error: {error} ({zero}; {where})")
        return 1
    if status == 130:
        _say(f"interrupted by {signame}: {zero}; {where}")  # after SIGHUP there may be no tty
        return 130
    if not args.quiet and result is not None:
        m = result.metrics
        print(f"{module.NAME} on the rig: MAE {m['mae_mm']:.3f} mm, RMSE {m['rmse_mm']:.3f} mm, "
              f"max {m['max_error_mm']:.3f} mm, overruns {rig.overruns}, missed frames "
              f"{rig.missed_frames}, link errors {rig.link_errors}; {zero}")
        plots = "" if args.no_plots else ", plots"
        print(f"wrote {out}/ (log.csv, metrics.json, params.json, camera_calibration.json{plots})")
    return 0


# ----------------------------------------------------------------------------- emulate


def _cmd_emulate(args: argparse.Namespace) -> int:
    from hardware.emulator import EmulatorOptions, run_emulator
    from hardware.line_protocol import PROTOCOL_VERSION
    from sandbox.checks import output_file
    from sandbox.tasks import get
    from sandbox.tasks.runner import resolve_params

    if args.protocol_file is not None:
        from sandbox.protocol.runtime import rig_module

        module: Any
        module, params = rig_module(args.protocol_file, args.set, args.seed, check=False)
    else:
        module = get(args.scenario)
        params = resolve_params(module, args.config, args.set, args.seed)
    for path, option in ((args.log, "--log"), (args.calib_out, "--calib-out")):
        if path:  # a folder, or a path under a file: one line, exit 2, before serving
            output_file(path, option)
    opt = EmulatorOptions(
        tcp_port=args.tcp, log=args.log, calib_out=args.calib_out,
        drop_bytes=args.drop_bytes, corrupt_bytes=args.corrupt_bytes,
        delay_s=args.delay_ms / 1000.0, stall_at_s=args.stall_at, freeze_at_s=args.freeze_at,
        disconnect_at_s=args.disconnect_at, drop_frames=args.drop_frames, speed=args.speed,
        protocol=PROTOCOL_VERSION if args.protocol is None else args.protocol,
        seed=int(params.sim.seed), rig=args.rig,
    )
    return run_emulator(module, params, opt)


# ----------------------------------------------------------------------------- calibration


def _cmd_calibrate_camera(args: argparse.Namespace) -> int:
    from hardware.camera import open_source
    from hardware.tracker import find_marks, fit_marks
    from sandbox.errors import check_range

    spacing = check_range("--spacing-m", args.spacing_m, "m", 0.0, 1.0, lo_open=True)
    strip: tuple[int, int] | None = None
    if args.strip:
        try:
            y0, y1 = (int(s) for s in args.strip.split(","))
            strip = (y0, y1)
        except ValueError:
            raise ConfigError(f"--strip {args.strip!r}: expected Y0,Y1 (rows)") from None
    with open_source(args.camera) as cam:
        frame = cam.read(args.timeout)
    if frame is None:
        raise HardwareError(f"camera {args.camera}: no frame within {args.timeout:g} s")
    marks = find_marks(frame.image, strip=strip, polarity=args.polarity,
                       min_area_px=args.min_area, max_area_px=args.max_area)
    if len(marks) < 2:
        raise HardwareError(f"camera {args.camera}: found {len(marks)} mark(s), need >= 2 "
                            "(check --polarity, --strip and the area gate)")
    k = len(marks)
    positions = (np.arange(k) - (k - 1) / 2.0) * spacing  # x = 0 at the middle mark
    cal = fit_marks(marks, positions)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cal.save(out)
    print(f"{k} marks at {spacing * 1e3:g} mm: {abs(cal.ax_m_per_px) * 1e6:.3f} um/px "
          f"({1e-3 / abs(cal.ax_m_per_px):.3f} px/mm), x = {cal.ax_m_per_px:.6e} u "
          f"{cal.bx_m:+.6e} m, residual RMS {cal.residual_rms_m * 1e6:.2f} um")
    print(f"wrote {out}")
    return 0


def _cmd_calibrate_coil(args: argparse.Namespace) -> int:
    from hardware.calibration import check_coil_constant, fit_coil, load_coil_csv

    current, field = load_coil_csv(args.data)
    fit = fit_coil(current, field, through_origin=not args.offset)
    check_coil_constant(fit.k_t_per_a)  # finite and in coil.k_t_per_a's range, or one line
    off = "" if fit.through_origin else f" + {fit.offset_t * 1e3:.4f} mT"
    print(f"B = {fit.k_t_per_a * 1e3:.4f} mT/A * I{off}  (Eq 13), R^2 = {fit.r2:.4f}, "
          f"RMS {fit.rms_t * 1e3:.4f} mT, {fit.n} points")
    print(f"set it with: --set coil.k_t_per_a={fit.k_t_per_a:.6g}")
    return 0
