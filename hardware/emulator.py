"""The rig emulator process (``sandbox hw emulate``): firmware + simulated pool + camera.

One single-threaded real-time loop on the monotonic clock:

* **serial** -- a pseudo-terminal (the host opens the printed slave path like
  ``/dev/ttyACM0``) or a TCP server (``socket://127.0.0.1:N``). Bytes go through a
  :class:`~hardware.emulator_core.FaultyLink` into a
  :class:`~hardware.emulator_core.FirmwareEmulator`: banner, watchdog, clamps, slew, error
  replies, exactly the firmware's state machine. Like an Arduino, the device reboots (and sends
  its ``READY`` banner again) when a host opens the port, keeping only its I^2 t budget (as
  the firmware's checksummed .noinit copy does); a host that disappears (pty closed, EOF)
  leaves it running, and its watchdog zeroes the current.
* **world** -- the scenario's ``make_world(params)``, made afresh for every host connection
  and frozen until its first ``ENABLE`` (the marble is "placed" when the run starts), then
  advanced in real time (times ``--speed``) on
  its step grid, with ``world.apply(ActuatorCommand(current_a, angles))`` from the firmware's
  *applied* outputs after slew, clamps and watchdog. The servo angles reach the world once
  the host has commanded them (until then the world keeps its own start angles).
* **camera** -- frames rendered from the world (:func:`sandbox.world.render.render`, grey)
  through :class:`~hardware.camera.SyntheticCamera` (blur, lighting gradient, noise) and sent
  by a :class:`~hardware.camera.TcpFrameServer` at ``camera.fps``, stamped with
  ``time.monotonic()`` (the host's clock too) when sent. The camera's latency is the
  simulated camera's (``camera.latency_frames``, :mod:`sandbox.world.camera`): the frame sent
  at a frame time is the one exposed ``latency_frames`` frames earlier (before that many
  exposures exist, the first one), on top of the emulator's own delay (the render, ~10 ms,
  and the links). The camera calibration that matches the render's pixel
  mapping is written to a JSON file.

Faults (``--drop-bytes``, ``--corrupt-bytes``, ``--delay-ms``, ``--drop-frames``,
``--stall-at``, ``--freeze-at``, ``--disconnect-at``) act from the first ``ENABLE`` on, so the
host's pre-flight handshake is clean; times are seconds after that ``ENABLE``; a new host
connection starts clean again. ``--stall-at S``: the camera stops delivering frames at S.
``--freeze-at S``: it goes on delivering, on time, the image it exposed at S (a camera stuck
on one buffer). ``--disconnect-at S``: the port is closed (a USB unplug); the firmware side
goes on until its watchdog has zeroed
the coil (logged), then the emulator exits.

When ready it prints, flushed::

    PORT /dev/pts/7            (or socket://127.0.0.1:N)
    CAMERA tcp://127.0.0.1:M
    CALIB /tmp/.../camera_calibration.json

``--log FILE``: a CSV row for every line the firmware received (``rx``: after the fault
injection, the bytes as the firmware saw them) and every change of the applied outputs
(``state``), with boots and host connections, flushed per row.
"""

from __future__ import annotations

import csv
import fcntl
import math
import os
import select
import signal
import socket
import struct
import sys
import tempfile
import termios
import time
import tty
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import cv2
import numpy as np

from hardware.camera import Frame, SyntheticCamera, TcpFrameServer
from hardware.commands import BY_VERB
from hardware.emulator_core import FaultyLink, FirmwareConfig, FirmwareEmulator
from hardware.line_protocol import PROTOCOL_VERSION, TRAILER, ProtocolError, decode_line, frame
from hardware.tracker import CameraCalibration
from sandbox.errors import HardwareError, check_range
from sandbox.magnetics.plant_io import ActuatorCommand

BOOT_DELAY_S = 0.2
"""Time from a host opening the port to the banner (an Arduino bootloader takes 1-2 s)."""

IMAGE_SIZE_PX = (1024, 128)
"""Width and height of the emulated camera's frames."""


@dataclass(frozen=True)
class EmulatorOptions:
    """What ``sandbox hw emulate`` was asked (SI units; probabilities per byte/frame)."""

    tcp_port: int | None = None
    log: str | None = None
    calib_out: str | None = None
    drop_bytes: float = 0.0
    corrupt_bytes: float = 0.0
    delay_s: float = 0.0
    stall_at_s: float | None = None
    freeze_at_s: float | None = None
    disconnect_at_s: float | None = None
    drop_frames: float = 0.0
    speed: float = 1.0
    protocol: int | str = PROTOCOL_VERSION
    seed: int = 0
    rig: str | None = None
    noise_std: float = 2.0
    blur_px: float = 0.7
    lighting_gradient: float = 0.05

    def __post_init__(self) -> None:
        check_range("--drop-bytes", self.drop_bytes, "1", 0, 1)
        check_range("--corrupt-bytes", self.corrupt_bytes, "1", 0, 1)
        check_range("--delay-ms", self.delay_s * 1e3, "ms", 0, 10_000)
        check_range("--drop-frames", self.drop_frames, "1", 0, 1)
        check_range("--speed", self.speed, "1", 0, 100, lo_open=True)
        for name, v in (("--stall-at", self.stall_at_s), ("--freeze-at", self.freeze_at_s),
                        ("--disconnect-at", self.disconnect_at_s)):
            if v is not None:
                check_range(name, v, "s", 0, None)


# ----------------------------------------------------------------------------- serial links


OPENED = b"\x00OPEN"
"""Marker at the start of :meth:`PtyLink.poll`'s bytes: a host opened the port (again)."""

_TIOCPKT = getattr(termios, "TIOCPKT", 0x5420)  # Linux's value where termios lacks it
_TIOCPKT_FLUSHREAD = 0x01


class PtyLink:
    """The master side of a pseudo-terminal; the host opens :attr:`path`.

    A host's presence is the absence of POLLHUP on the master. A host that closes the port
    and opens it again between two looks of the emulator (no gap: 1 in 6 under load) leaves
    no POLLHUP to see, so the master runs in packet mode (``TIOCPKT``): every open by
    pyserial flushes the port's input (``tcflush``), which the master reads as a
    ``TIOCPKT_FLUSHREAD`` status byte; :meth:`poll` reports it as :data:`OPENED`.
    """

    def __init__(self) -> None:
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        os.close(slave)  # POLLHUP on the master means "no host"; the host's open clears it
        try:
            fcntl.ioctl(self.master, _TIOCPKT, struct.pack("i", 1))
            self.packet_mode = True
        except OSError:  # not a Linux-like pty: presence from POLLHUP alone
            self.packet_mode = False
        os.set_blocking(self.master, False)
        self._poll = select.poll()
        self._poll.register(self.master, select.POLLIN)
        self.url = self.path

    def fileno(self) -> int:
        return self.master

    def poll(self) -> tuple[bool, bytes]:
        """(host present, bytes received)."""
        if self.master < 0:
            return False, b""
        ev = self._poll.poll(0)
        flags = ev[0][1] if ev else 0
        if flags & select.POLLHUP:
            return False, b""
        data = b""
        if flags & select.POLLIN:
            try:
                data = os.read(self.master, 4096 + self.packet_mode)
            except (BlockingIOError, InterruptedError):
                data = b""
            except OSError:
                return False, b""
            if self.packet_mode and data:  # one status byte: 0 and data, or control bits
                if data[0] == 0:
                    data = data[1:]
                else:
                    return True, OPENED if data[0] & _TIOCPKT_FLUSHREAD else b""
        return True, data

    def write(self, data: bytes) -> None:
        if self.master < 0 or not data:
            return
        try:
            os.write(self.master, data)
        except OSError:  # nobody reading (buffer full) or no host: the bytes are lost
            pass

    def close(self) -> None:
        if self.master >= 0:
            os.close(self.master)
            self.master = -1


class TcpLink:
    """A TCP server for ``socket://127.0.0.1:N``; one host at a time (a new one replaces)."""

    def __init__(self, port: int = 0) -> None:
        try:
            self._srv = socket.create_server(("127.0.0.1", int(port)))
        except OSError as exc:
            raise HardwareError(f"cannot listen on 127.0.0.1:{port}: {exc.strerror}") from None
        self._srv.setblocking(False)
        self.port = self._srv.getsockname()[1]
        self.url = f"socket://127.0.0.1:{self.port}"
        self._conn: socket.socket | None = None

    def fileno(self) -> int:
        return self._conn.fileno() if self._conn is not None else self._srv.fileno()

    def poll(self) -> tuple[bool, bytes]:
        try:
            conn, _ = self._srv.accept()
        except (BlockingIOError, OSError):
            conn = None
        if conn is not None:
            if self._conn is not None:
                self._conn.close()
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._conn = conn
            return True, b"\x00NEW"  # marker: a new host (stripped by the caller)
        if self._conn is None:
            return False, b""
        try:
            data = self._conn.recv(4096)
        except BlockingIOError:
            return True, b""
        except OSError:
            data = b""
        if not data:
            self._conn.close()
            self._conn = None
            return False, b""
        return True, data

    def write(self, data: bytes) -> None:
        if self._conn is None or not data:
            return
        try:
            self._conn.sendall(data)
        except OSError:
            pass

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        self._srv.close()


# ----------------------------------------------------------------------------- firmware


class _ProtocolRewrite:
    """Wraps a FirmwareEmulator so that it announces another protocol version (tests)."""

    def __init__(self, emu: FirmwareEmulator, protocol: int | str):
        self.emu, self.protocol = emu, str(protocol)

    def _fix(self, out: bytes) -> bytes:
        if self.protocol == str(PROTOCOL_VERSION) or b"proto=" not in out:
            return out
        lines = []
        for line in out.split(b"\n"):
            k = TRAILER
            if b"proto=" in line and len(line) > k and line[-k:-k + 1] == b"*":
                body = line[:-k].replace(
                    b"proto=%d" % PROTOCOL_VERSION, b"proto=%s" % self.protocol.encode()
                )
                line = frame(body)
            lines.append(line)
        return b"\n".join(lines)

    def tick(self, now_s: float) -> bytes:
        return self._fix(self.emu.tick(now_s))

    def feed(self, data: bytes) -> bytes:
        return self._fix(self.emu.feed(data))


class _Log:
    """The ``--log`` CSV, flushed per row."""

    FIELDS = ("t_s", "event", "line", "current_a", "target_current_a", "angle1_deg",
              "angle2_deg", "enabled", "wdt", "world_t_s", "currents_a", "angles_deg",
              "prev_look_t_s")
    """(``currents_a``, ``angles_deg``: every coil channel's and servo's, space-separated,
    issue 29; the columns before them are coil 1's and servos 1 and 2's. ``prev_look_t_s``:
    the loop's pass before the one that logged the row, s; what the row records happened
    after it: a loaded machine's late loop shows as a gap between the two, which tells the
    firmware's timing from the emulator's lateness)"""

    def __init__(self, path: str | None):
        self.fh = open(path, "w", newline="") if path else None  # noqa: SIM115 - long-lived
        self.w = csv.writer(self.fh, lineterminator="\n") if self.fh else None
        if self.w:
            self.w.writerow(self.FIELDS)
            self.flush()

    def row(self, t_s: float, event: str, line: str, emu: FirmwareEmulator,
            world_t_s: float, prev_look_t_s: float = 0.0) -> None:
        if self.w is None:
            return
        s = emu.state()
        self.w.writerow([f"{t_s:.6f}", event, line, f"{s['current_a']:.3f}",
                         f"{s['target_current_a']:.3f}", f"{s['angle1_deg']:.1f}",
                         f"{s['angle2_deg']:.1f}", int(s["enabled"]), int(s["wdt"]),
                         f"{world_t_s:.6f}", " ".join(f"{i:.3f}" for i in emu.currents_a),
                         " ".join(f"{a:.1f}" for a in emu.angles_deg),
                         f"{prev_look_t_s:.6f}"])
        self.flush()

    def flush(self) -> None:
        if self.fh is not None:
            self.fh.flush()

    def close(self) -> None:
        if self.fh:
            self.fh.close()
            self.fh = None


def calibration_for(width_px: int, height_px: int, view_m: tuple[float, float]
                    ) -> CameraCalibration:
    """The camera calibration that inverts the render's pixel mapping (exact)."""
    from sandbox.world.render import pixel_mapping

    a, b = pixel_mapping(width_px, height_px, view_m)
    return CameraCalibration(1.0 / a, -b / a, -1.0 / a, (height_px - 1) / 2.0 / a,
                             residual_rms_m=0.0, n_marks=0)


class Emulator:
    """The emulator's state and loop (see the module docstring).

    Parameters
    ----------
    module : module
        The scenario (``make_world(params)``).
    params : Params
        Resolved parameters of the run.
    options : EmulatorOptions
    out : text stream
        Where the ``PORT``/``CAMERA``/``CALIB`` lines go.
    clock : callable
        Monotonic clock in s.
    """

    def __init__(self, module: Any, params: Any, options: EmulatorOptions, out=None,
                 clock=time.monotonic):
        from sandbox.world.render import default_view_m

        self.opt = options
        self.params = params
        self.clock = clock
        self.out = out or sys.stdout
        self.module = module
        self.world = module.make_world(params)
        from hardware.rig import scenario_n_angles

        # the world's magnet angles at start, through the plant interface (magnet1, magnet2...)
        act = self.world.actuator_state()
        self._world_angles0 = tuple(
            act[f"magnet{k + 1}_angle_deg"] for k in range(len(act) - 1)
        )
        self.n_magnets = len(self._world_angles0)
        # servos the host drives; the other magnets are fixed and keep the world's angles
        n_angles = scenario_n_angles(module.build(params))
        self.n_servos = min(n_angles, self.n_magnets)
        # issue 29: the emulated rig is wired as the rig file says (each actuator's channel
        # and calibration: the world gets each magnet's own angle, the coil its own current)
        self.rig_layout = None
        n_fw_servos, n_fw_coils = max(2, self.n_servos), 1
        if options.rig:
            from hardware.rig_layout import load_rig_layout, scenario_actuators

            self.rig_layout = load_rig_layout(options.rig,
                                              scenario_actuators(module, params, n_angles))
            n_fw_servos = max(n_fw_servos, self.rig_layout.n_servo_channels)
            n_fw_coils = self.rig_layout.n_coil_channels
        board = "uno" if n_fw_servos <= 8 and n_fw_coils <= 4 else "mega2560"
        self.firmware_config = FirmwareConfig(n_servos=n_fw_servos, n_coils=n_fw_coils,
                                              board=board)
        self.t_boot = clock()
        self.fw = FirmwareEmulator(self.firmware_config, now_s=0.0)
        self.fw.on_rx_line = self._on_rx_line
        rewrite = cast(FirmwareEmulator, _ProtocolRewrite(self.fw, options.protocol))  # duck-typed
        self.link_dev = FaultyLink(rewrite, seed=options.seed)
        self.serial = TcpLink(options.tcp_port) if options.tcp_port is not None else PtyLink()
        self.camera_server = TcpFrameServer("127.0.0.1", 0)
        w, h = IMAGE_SIZE_PX
        self.view = default_view_m(self.world)
        self.size = (w, h)
        self.calibration = calibration_for(w, h, self.view)
        rng = np.random.default_rng(options.seed + 1)
        self.camera = SyntheticCamera(self._render, fps=params.camera.fps, rng=rng,
                                      noise_std=options.noise_std, blur_px=options.blur_px,
                                      lighting_gradient=options.lighting_gradient)
        self._frame_rng = np.random.default_rng(options.seed + 2)
        # exposures not yet delivered: the camera's latency in frames (as the sim camera)
        self.latency_frames = int(params.camera.latency_frames)
        self._exposures: deque[np.ndarray] = deque(maxlen=self.latency_frames + 1)
        self._frozen: np.ndarray | None = None  # --freeze-at: the image sent from then on
        self.log = _Log(options.log)
        self.period_s = 1.0 / params.camera.fps
        self.frame_index = 0
        self.host_present = False
        self.reboot_at: float | None = None
        self.world_t0: float | None = None  # clock time of the first ENABLE
        self.angles_commanded = False
        self.faults_on = False
        self.stop = False
        self.disconnected = False
        self._stop_after: float | None = None
        self._last_state: tuple | None = None
        self._now = 0.0
        self._prev_look = 0.0  # the loop's pass before the current one (firmware time, s)

    # -------------------------------------------------------------- pieces
    def _render(self, t_s: float) -> np.ndarray:
        from sandbox.world.render import render

        img = render(self.world, self.size[0], self.size[1], self.view)
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)

    def write_calibration(self) -> Path:
        path = Path(self.opt.calib_out) if self.opt.calib_out else Path(
            tempfile.mkdtemp(prefix="fm-emulator-")) / "camera_calibration.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        self.calibration.save(path)
        return path

    def t(self) -> float:
        """Firmware time: seconds since the emulator started."""
        return self.clock() - self.t_boot

    def _log_state(self, now: float, event: str = "state", line: str = "") -> None:
        s = self.fw.state()
        key = (s["current_a"], s["target_current_a"], s["angle1_deg"], s["angle2_deg"],
               s["enabled"], s["wdt"], self.fw.currents_a, self.fw.angles_deg)
        if event != "state" or key != self._last_state:
            self._last_state = key
            self.log.row(now, event, line, self.fw, self.world.t_s, self._prev_look)

    def _enable_faults(self, on: bool = True) -> None:
        o = self.opt
        link = self.link_dev
        link.rx_drop_prob = link.tx_drop_prob = o.drop_bytes if on else 0.0
        link.rx_corrupt_prob = link.tx_corrupt_prob = o.corrupt_bytes if on else 0.0
        link.reply_delay_s = o.delay_s if on else 0.0
        self.faults_on = on

    def _on_rx_line(self, line: bytes) -> None:
        """A line as the firmware received it (after the link's faults)."""
        text = line.decode("latin-1")
        self._log_state(self._now, "rx", text)
        try:
            msg = decode_line(line)
        except ProtocolError:
            return
        cmd = BY_VERB.get(getattr(msg, "verb", ""))
        if cmd is not None and any(a.unit == "deg" for a in cmd.args):  # SET, SETA
            self.angles_commanded = True

    def _new_host(self, now: float) -> None:
        """A host opened the port: the board resets (after BOOT_DELAY_S) and the pool is set
        up afresh, as when a rig is re-armed for a run; the coil's heat stays."""
        self.reboot_at = now + BOOT_DELAY_S
        self._log_state(now, "host_connect")
        if self.world_t0 is not None:
            self.world = self.module.make_world(self.params)
            self._exposures.clear()
            self._frozen = None
            self.world_t0 = None
            self.angles_commanded = False
            self._enable_faults(False)

    # -------------------------------------------------------------- loop
    def step(self) -> float:
        """One pass of the loop; returns the time until the next frame, s."""
        self._prev_look = self._now
        now = self._now = self.t()
        if self._stop_after is not None and now >= self._stop_after:
            self._log_state(now, "exit_after_disconnect")
            self.stop = True
            return 0.0
        present, data = (False, b"") if self.disconnected else self.serial.poll()
        if data.startswith(b"\x00NEW"):
            data = data[4:]
            self.host_present = False  # a new TCP host: treat as a fresh connection
        elif data.startswith(OPENED):
            data = data[len(OPENED):]
            # a host opened the pty: the flush of the open already seen present (its board
            # still resetting) is that same open; otherwise a close and reopen with no gap
            if self.reboot_at is None:
                self.host_present = False
        if present and not self.host_present:
            self._new_host(now)
        elif not present and self.host_present:
            self._log_state(now, "host_gone")
        self.host_present = present
        out = b""
        booted = False
        if self.reboot_at is not None and now >= self.reboot_at:
            self.reboot_at = None
            self.fw.reset(now_s=now, reset_cause="external")
            self._log_state(now, "boot", "reset=external")
            booted = True
        if data and not booted and self.reboot_at is None and self._prev_look < now:
            # bytes that came while this loop was not running (a loaded machine) are taken
            # at its last look, before the firmware's clock moves on: a board's own loop
            # runs every millisecond and would have had them then, so the emulator's
            # lateness never trips the watchdog on a host that was on time (the gap is in
            # the log: prev_look_t_s)
            self._now = self._prev_look
            out += self.link_dev.tick(self._prev_look)
            out += self.link_dev.feed(data)  # rx rows are logged as the firmware gets them
            self._now, data = now, b""
        out += self.link_dev.tick(now)
        if data:
            out += self.link_dev.feed(data)
        if present and self.reboot_at is None:
            self.serial.write(out)
        # the world starts with the first ENABLE
        if self.world_t0 is None and self.fw.enabled:
            self.world_t0 = now
            self._enable_faults()
            self._log_state(now, "world_start")
        self._log_state(now)
        if self.world_t0 is not None:
            run_t = now - self.world_t0
            if (self.opt.disconnect_at_s is not None and not self.disconnected
                    and run_t >= self.opt.disconnect_at_s):
                # unplugged: the host side is gone, the firmware keeps running on until its
                # watchdog has zeroed the coil (logged), then the emulator exits
                self._log_state(now, "disconnect")
                self.serial.close()
                self.disconnected = True
                self._stop_after = now + max(4 * self.fw.config.watchdog_s, 0.5)
            angles = self._world_angles0
            current = self.fw.current_a
            if self.rig_layout is not None:
                st = self.rig_layout.actuator_state(self.fw.currents_a, self.fw.angles_deg,
                                                    angles)
                current = st["coil_current_a"]
                if self.angles_commanded:
                    angles = tuple(st[f"magnet{k + 1}_angle_deg"]
                                   for k in range(self.n_magnets))
            elif self.angles_commanded:
                k = self.n_servos
                angles = tuple(self.fw.angles_deg[:k]) + tuple(angles[k:])
            self.world.apply(ActuatorCommand(current, angles))
            dt = self.world.dt_s
            target = math.floor(self.opt.speed * run_t / dt + 1e-9) * dt
            if target > self.world.t_s:
                self.world.advance_to(target)
        # camera
        t_next = self.frame_index * self.period_s
        if now >= t_next:
            self.frame_index = int(now / self.period_s) + 1
            self._send_frame(now)
            t_next = self.frame_index * self.period_s
        return max(t_next - self.t(), 0.0)

    def _send_frame(self, now: float) -> None:
        # exposed now, delivered latency_frames frames later: the frame of this slot is the
        # exposure of latency_frames slots ago (the first one before that many exist), whether
        # or not it is then dropped. Rendered before the send, as without a latency, so the
        # loop is free right after the send for the command the host answers the frame with.
        self._exposures.append(self.camera.make_image(self.world.t_s))
        image = self._exposures[0]
        if self.world_t0 is not None:
            run_t = now - self.world_t0
            if self.opt.freeze_at_s is not None and run_t >= self.opt.freeze_at_s:
                if self._frozen is None:
                    self._frozen = image
                image = self._frozen  # the same image, frame after frame
            if self.opt.stall_at_s is not None and run_t >= self.opt.stall_at_s:
                return
            if self.opt.drop_frames > 0 and self._frame_rng.random() < self.opt.drop_frames:
                return
        self.camera_server.send(Frame(self.clock(), image, self.frame_index - 1))

    def run(self) -> int:
        """Announce the endpoints, then loop until stopped; returns the exit status."""
        calib = self.write_calibration()
        print(f"PORT {self.serial.url}", file=self.out, flush=True)
        print(f"CAMERA tcp://127.0.0.1:{self.camera_server.port}", file=self.out, flush=True)
        print(f"CALIB {calib}", file=self.out, flush=True)
        self._log_state(self.t(), "boot", "reset=power")
        try:
            while not self.stop:
                wait = self.step()
                fd = self.serial.fileno() if not self.disconnected else -1
                timeout = min(wait, 0.001)
                if fd >= 0 and self.host_present:
                    try:
                        select.select([fd], [], [], timeout)
                    except (OSError, ValueError):
                        time.sleep(timeout)
                else:
                    time.sleep(timeout)
        finally:
            self._log_state(self.t(), "exit")
            self.close()
        return 0

    def close(self) -> None:
        self.serial.close()
        self.camera_server.close()
        self.camera.close()
        self.log.close()


def run_emulator(module: Any, params: Any, options: EmulatorOptions) -> int:
    """``sandbox hw emulate``: run until SIGTERM/SIGINT or ``--disconnect-at``."""
    emu = Emulator(module, params, options)

    def _stop(signum, frame):  # noqa: ARG001 - signal handler signature
        emu.stop = True

    old = {s: signal.signal(s, _stop) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        return emu.run()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
