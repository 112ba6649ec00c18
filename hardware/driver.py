"""Host driver for the rig firmware (protocol in ``hardware/PROTOCOL.md``).

The port is passed in, so the same driver runs on a real serial port, a pseudo-terminal,
``loop://``, ``socket://host:port`` (an emulator as a TCP server) or ``spy://`` (hex trace)::

    with RigDriver(open_port("/dev/ttyACM0")) as rig:
        rig.wait_banner()
        rig.enable()
        rig.set_all(0.5, (90.0, 45.0))
    # leaving the block sends ZERO then DISABLE, whatever happened inside

Limits are checked on the host before anything is sent (:class:`ParameterError`); every
failure of the rig or its port is a one-line :class:`HardwareError`. The firmware keeps its
own limits and its 250 ms command watchdog, so a dead host leaves the coils off.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, TextIO

import serial

from hardware.commands import LIMIT_DEFAULTS, REPLIES, Flag, command
from hardware.line_protocol import (
    PROTOCOL_VERSION,
    Banner,
    Command,
    Err,
    ErrorCode,
    Event,
    LineParser,
    Message,
    Ok,
    encode_command,
    next_seq,
)
from sandbox.errors import HardwareError, ParameterError, check_range

TraceFn = Callable[[float, str, str], None]

try:  # pyserial's POSIX flush() calls tcdrain, whose error is not an OSError
    import termios

    _PORT_ERRORS: tuple[type[BaseException], ...] = (
        serial.SerialException, OSError, termios.error)
except ImportError:  # pragma: no cover - Windows
    _PORT_ERRORS = (serial.SerialException, OSError)



#: Attempts for the safety commands (ZERO, DISABLE): the safe stop must be confirmed on a noisy
#: link too. Each is one reply timeout (0.05 s by default), so a lost port gives up after
#: 0.4 s; the firmware's watchdog (0.25 s) zeroes the coil meanwhile anyway.
SAFE_ATTEMPTS = 8

#: Per-attempt reply timeout of the commands sent before the first ENABLE is acknowledged
#: (HELLO, CAPS, STATUS, the start's ZERO, ENABLE itself), s, when the driver's own is
#: shorter: nothing is driven yet and no control tick waits on them, so a slow answer (a
#: loaded host, a board still settling) is worth waiting for rather than failing the run.
#: A firmware answers within a few ms; a dead or wrong device still fails within seconds.
PREFLIGHT_REPLY_TIMEOUT_S = 0.5

class LinkError(HardwareError):
    """The link failed a command: no reply after every retry, or acknowledgements that did
    not match what was sent (a line damaged in a way its checksum did not show). The caller's
    policy decides (RigPlant tolerates a few in a row, then ends the run)."""


class RigError(HardwareError):
    """The firmware answered ``ERR``: ``code`` is the :class:`ErrorCode`, ``verb`` the command."""

    def __init__(self, message: str, code: int, verb: str):
        self.code, self.verb = code, verb
        super().__init__(message)


@dataclass(frozen=True)
class Ack:
    """Outputs the firmware reported when it accepted an actuation command.

    ``current_a`` is the current applied at that moment (the slew limiter moves it towards
    ``target_current_a`` afterwards); ``t_s`` is the host clock when the reply arrived. The
    driver has checked the target and the angles against the command it sent.
    """

    current_a: float
    angle1_deg: float
    angle2_deg: float
    t_s: float
    target_current_a: float = 0.0


@dataclass(frozen=True)
class ChannelAck:
    """Outputs of every channel the firmware reported for one :meth:`RigDriver.set_channels`
    (issue 29): coil channels 1..n and servos 1..m, as the acks of its lines said.

    ``currents_a`` are the currents applied at those moments, ``target_currents_a`` the
    set-points (checked against the command), ``angles_deg`` the servo angles; ``t_s`` the
    host clock when the last reply arrived.
    """

    currents_a: tuple[float, ...]
    target_currents_a: tuple[float, ...]
    angles_deg: tuple[float, ...]
    t_s: float

    @property
    def current_a(self) -> float:
        """Coil channel 1's applied current, A (as :class:`Ack`)."""
        return self.currents_a[0]

    @property
    def target_current_a(self) -> float:
        return self.target_currents_a[0]

    @property
    def angle1_deg(self) -> float:
        return self.angles_deg[0]

    @property
    def angle2_deg(self) -> float:
        return self.angles_deg[1]


def servo_groups(n_servos: int) -> list[int]:
    """The first servo of each ``SETV`` line that, after ``SET`` (servos 1 and 2), covers
    servos 3..n_servos: groups of three from 3, the last one moved back to end at n_servos
    (a servo in two groups gets the same angle twice).

    >>> servo_groups(2), servo_groups(3), servo_groups(5), servo_groups(8)
    ([], [1], [3], [3, 6])
    """
    if n_servos <= 2:
        return []
    return [min(k, n_servos - 2) for k in range(3, n_servos + 1, 3)]


@dataclass(frozen=True)
class FirmwareInfo:
    """What HELLO reports."""

    fw_name: str
    fw_version: str
    protocol: int
    current_limit_a: float
    slew_a_per_s: float
    watchdog_s: float


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def port_users(port: str) -> list[str]:
    """Other processes that have the device ``port`` open (Linux /proc; [] where the OS
    cannot tell, or for URLs). Programs that open a port without locking it are only found
    this way: the exclusive open succeeds, and their reads steal the rig's replies."""
    import os

    proc = "/proc"
    try:
        target = os.path.realpath(port)
        if not target.startswith("/dev/") or not os.path.isdir(proc):
            return []
        me = os.getpid()
        found = []
        for pid in os.listdir(proc):
            if not pid.isdigit() or int(pid) == me:
                continue
            fd_dir = f"{proc}/{pid}/fd"
            try:
                fds = os.listdir(fd_dir)
            except OSError:
                continue
            for fd in fds:
                try:
                    if os.path.realpath(f"{fd_dir}/{fd}") == target:
                        try:
                            with open(f"{proc}/{pid}/comm") as fh:
                                name = fh.read().strip()
                        except OSError:
                            name = "?"
                        found.append(f"pid {pid} ({name})")
                        break
                except OSError:
                    continue
        return found
    except OSError:
        return []


def lock_holders(port: str) -> list[str]:
    """Processes that hold a lock on the device ``port`` (Linux ``/proc/locks``: the flock
    pyserial's ``exclusive=True`` takes), as ``"pid N (name)"``; [] where the OS cannot tell.
    A lock whose pid the kernel does not report (an OFD lock, -1) falls back on
    :func:`port_users` (every process with the device open)."""
    import os

    try:
        st = os.stat(os.path.realpath(port))
        with open("/proc/locks") as fh:
            text = fh.read()
    except OSError:
        return []
    dev = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    found: list[str] = []
    for line in text.splitlines():
        parts = line.split()
        # "1: FLOCK  ADVISORY  WRITE 12345 00:19:5 0 EOF" (blocked waiters have "->")
        if "->" in parts or len(parts) < 6 or parts[5] != dev:
            continue
        pid = parts[4]
        if not pid.isdigit():
            return port_users(port)
        try:
            with open(f"/proc/{pid}/comm") as fh:
                name = fh.read().strip()
        except OSError:
            name = "?"
        who = f"pid {pid} ({name})"
        if who not in found:
            found.append(who)
    return found


def open_port(
    url_or_path: str, baudrate: int = 115200, *, timeout_s: float = 0.01
) -> serial.SerialBase:
    """Open a serial port or pyserial URL for :class:`RigDriver`.

    Uses ``serial.serial_for_url(..., exclusive=True)`` where the backend supports exclusive
    locks, so a second program cannot talk to the rig at the same time.

    Parameters
    ----------
    url_or_path : str
        ``/dev/ttyACM0``, ``COM3``, ``loop://``, ``socket://localhost:7777``, ``spy://...``.
    baudrate : int
        Bits per second (the firmware uses 115200).
    timeout_s : float
        Read timeout of the port, s; the driver polls, so keep it short.

    Returns
    -------
    serial.SerialBase

    Raises
    ------
    HardwareError
        The port does not exist, is busy, or cannot be opened (one line naming the port).
    """
    try:
        try:
            port = serial.serial_for_url(
                url_or_path, baudrate=baudrate, timeout=timeout_s, exclusive=True
            )
        except (TypeError, ValueError) as exc:
            if "exclusive" not in str(exc):
                raise
            # Backends without locking (Windows) reject the keyword: open without it.
            port = serial.serial_for_url(url_or_path, baudrate=baudrate, timeout=timeout_s)
        # the lock only keeps out programs that lock too: one that opened the device without
        # locking it would read the rig's replies; where the OS tells (/proc), say so now
        users = port_users(url_or_path)
        if users:
            port.close()
            raise HardwareError(
                f"cannot open port {url_or_path}: busy (also open in {', '.join(users)}, "
                "which does not lock it; close it there)"
            )
        return port
    except (serial.SerialException, OSError, ValueError) as exc:
        text = _one_line(exc)
        errno = getattr(exc, "errno", None)
        if errno == 2 or "No such file" in text or "FileNotFoundError" in text:
            why = "no such device"
        elif errno in (11, 16) or "exclusively lock" in text or "busy" in text.lower():
            who = lock_holders(url_or_path) or port_users(url_or_path)
            why = (f"busy (locked by {', '.join(who)}: another `hw run`? close it there)"
                   if who else "busy (another program has it open)")
        elif errno == 13 or "Permission denied" in text:
            why = "permission denied (is the user in the dialout group?)"
        else:
            why = text
        raise HardwareError(f"cannot open port {url_or_path}: {why}") from None


class RigDriver:
    """Talks to the rig firmware over a ready serial port.

    Parameters
    ----------
    port : serial.SerialBase
        An open port (anything with ``write``, ``read``, ``in_waiting``). The driver sets its
        ``timeout`` to ``poll_s`` because it frames lines itself.
    banner_timeout_s : float
        How long :meth:`wait_banner` waits for ``READY``, s (an Arduino resets on open and
        its bootloader takes 1-2 s).
    reply_timeout_s : float
        How long one attempt waits for its reply, s.
    retries : int
        Extra attempts after a timeout or a reply saying the line arrived damaged.
    expected_protocol : int
        Protocol version the host speaks.
    current_limit_a : float
        Host-side limit on |current|, A (lowered to the firmware's by :meth:`hello`).
    angle_range_deg : (float, float)
        Host-side servo angle range, degrees.
    trace : callable or text file, optional
        Every line in and out: called as ``trace(t_s, "tx"|"rx", line)``, or written to the
        file as ``"<t_s> tx|rx <line>"`` and flushed.
    clock : callable
        Monotonic clock in s (injected in tests).
    poll_s : float
        Read timeout used while waiting, s.
    """

    def __init__(
        self,
        port: Any,
        *,
        banner_timeout_s: float = 3.0,
        reply_timeout_s: float = 0.2,
        retries: int = 2,
        expected_protocol: int = PROTOCOL_VERSION,
        current_limit_a: float = LIMIT_DEFAULTS["current_limit_a"],
        angle_range_deg: tuple[float, float] = (
            LIMIT_DEFAULTS["angle_min_deg"], LIMIT_DEFAULTS["angle_max_deg"]),
        trace: TraceFn | TextIO | None = None,
        clock: Callable[[], float] = time.monotonic,
        poll_s: float = 0.005,
    ):
        self.port = port
        self.banner_timeout_s = check_range("banner_timeout_s", banner_timeout_s, "s", 0, 60)
        self.reply_timeout_s = check_range(
            "reply_timeout_s", reply_timeout_s, "s", 0, 10, lo_open=True
        )
        if not isinstance(retries, int) or retries < 0:
            raise ParameterError("retries", retries, "", "an integer >= 0")
        self.retries = retries
        self.expected_protocol = expected_protocol
        self.current_limit_a = check_range("current_limit_a", current_limit_a, "A", 0, 100)
        lo, hi = (float(a) for a in angle_range_deg)
        check_range("angle_range_deg[0]", lo, "deg", 0, 360)
        check_range("angle_range_deg[1]", hi, "deg", lo, 360)
        self.angle_range_deg = (lo, hi)
        self.n_servos = int(LIMIT_DEFAULTS["n_servos"])
        """Servo channels of the firmware (protocol 3's 2 until :meth:`caps` asks)."""
        self.n_coils = int(LIMIT_DEFAULTS["n_coils"])
        """Coil channels of the firmware (1 until :meth:`caps` asks)."""
        self.board: str | None = None
        self._clock = clock
        self._trace = trace
        self.port_name = str(
            getattr(port, "port", None) or getattr(port, "name", None) or type(port).__name__
        )
        try:
            port.timeout = poll_s
        except (AttributeError, ValueError, serial.SerialException):
            pass  # a fake port without a timeout; reads return at once anyway
        self._parser = LineParser(on_line=self._trace_rx)
        self._inbox: deque[Message] = deque()
        self._seq = 0
        self._owns_port = False
        self.last_sent: str = ""
        """Last command line written or attempted (without ``\\n``)."""
        self.zero_sent: bool = False
        """True once ZERO was written and no SETI/SET has been written since."""
        self.sent: deque[str] = deque(maxlen=64)
        """The most recent command lines written or attempted."""
        self.banner: Banner | None = None
        self.info: FirmwareInfo | None = None
        self.events: list[Event] = []
        """Unsolicited lines seen (``! WDT``, ``! THERMAL``, ``! ERR ...``)."""
        self.stale_replies = 0
        """Replies whose seq matched no waiting command (late answers to timed-out tries)."""
        self._foreign_banner: str | None = None
        self.damaged_replies = 0
        """Damaged lines that arrived while a reply was awaited (each resent at once)."""
        self.ack_mismatches = 0
        """Acknowledgements whose values differed from the command sent (each one resent)."""
        self.enabled_once = False
        """True once an ENABLE was acknowledged: from then on every command has
        :attr:`reply_timeout_s` (before, :data:`PREFLIGHT_REPLY_TIMEOUT_S` at least)."""

    # ------------------------------------------------------------ lifecycle
    @classmethod
    def open(cls, url_or_path: str, baudrate: int = 115200, **kwargs: Any) -> RigDriver:
        """Open the port with :func:`open_port` and own it (closed on exit / :meth:`close`)."""
        drv = cls(open_port(url_or_path, baudrate), **kwargs)
        drv._owns_port = True
        return drv

    def close(self) -> None:
        """Close the port if this driver opened it."""
        if self._owns_port:
            try:
                self.port.close()
            except (serial.SerialException, OSError):
                pass

    def __enter__(self) -> RigDriver:
        return self

    def __exit__(self, exc_type, exc, tb) -> Literal[False]:
        # Leave the rig safe whatever happened: ZERO then DISABLE, each tried even if the
        # other fails. The firmware watchdog covers the case where neither gets through.
        failures: list[BaseException] = []
        for step in (self.zero, self.disable):
            try:
                step()
            except Exception as err:  # cleanup must try every step, whatever failed
                failures.append(err)
        self.close()
        if failures and exc_type is None:
            raise HardwareError(
                f"could not leave the rig safe: {_one_line(failures[0])}"
            ) from failures[0]
        return False

    # ------------------------------------------------------------ commands
    @property
    def bad_lines_received(self) -> int:
        """Received lines dropped by the parser (bad checksum, malformed, over-long...)."""
        return int(self._parser.bad_frame)

    def wait_banner(self) -> Banner:
        """Read lines until the ``READY`` boot banner (no sleeping) and check the protocol.

        Raises
        ------
        HardwareError
            No banner within ``banner_timeout_s``, or the firmware speaks another protocol.
        """
        deadline = self._clock() + self.banner_timeout_s
        while True:
            if self._foreign_banner is not None:
                shown = self._foreign_banner
                shown = shown if shown.isdigit() else repr(shown)
                raise HardwareError(
                    f"firmware protocol {shown}, host needs {self.expected_protocol} "
                    "(its READY line is not in this protocol's framing: flash the firmware "
                    "from this version)"
                )
            while self._inbox:
                msg = self._inbox.popleft()
                if isinstance(msg, Banner):
                    self._check_protocol(msg.protocol)
                    self.banner = msg
                    return msg
                self._note(msg)
            if self._clock() >= deadline:
                users = port_users(self.port_name)
                if users:
                    raise HardwareError(
                        f"port {self.port_name} is busy: also open in {', '.join(users)} "
                        "(close it there; it does not lock the port)"
                    )
                raise HardwareError(
                    f"no READY banner from {self.port_name} within {self.banner_timeout_s:g} s "
                    "(wrong port, firmware not flashed, or the board did not reset on open)"
                )
            self._read_some()

    def call(self, verb: str, *, timeout_s: float | None = None, attempts: int | None = None,
             **values: float) -> dict[str, Any]:
        """Send the command ``verb`` of :data:`hardware.commands.COMMANDS` and read its reply.

        The arguments (SI, by the table's names) are checked against their ranges with the
        host's limits (``current_limit_a``, ``angle_range_deg``) and formatted as the table
        says; an actuation command's ack is checked against what was sent (the table's
        ``echo`` fields). Returns the reply's fields by name, in SI.

        Raises
        ------
        ParameterError
            An argument outside its range (nothing is sent).
        RigError, LinkError, HardwareError
            The firmware refused, the link failed, or the reply was unreadable.
        """
        cmd = command(verb)
        lo, hi = self.angle_range_deg
        limits = {"current_limit_a": self.current_limit_a, "angle_min_deg": lo,
                  "angle_max_deg": hi, "n_servos": self.n_servos, "n_coils": self.n_coils}
        args = cmd.encode(values, limits)
        expect = (cmd.expected_ack(args) if cmd.ack_fixed or any(a.echo for a in cmd.args)
                  else None)
        reply = self._command(verb, *args, expect=expect, timeout_s=timeout_s, attempts=attempts)
        try:
            return cmd.reply_layout.parse(reply.values)
        except ValueError:
            raise HardwareError(
                f"unreadable {verb} reply from {self.port_name}: {reply.values}") from None

    def hello(self) -> FirmwareInfo:
        """Ask the firmware who it is; lowers ``current_limit_a`` to the firmware's limit."""
        info = FirmwareInfo(**self.call("HELLO"))
        self._check_protocol(info.protocol)
        self.current_limit_a = min(self.current_limit_a, info.current_limit_a)
        self.info = info
        return info

    def enable(self, reply_timeout_s: float | None = None) -> None:
        """Turn the outputs on (also clears a latched watchdog trip).

        ``reply_timeout_s`` overrides the per-attempt timeout (by default, before the first
        ENABLE, :data:`PREFLIGHT_REPLY_TIMEOUT_S`: nothing is driven yet, so a slow first
        answer can be waited for).
        """
        self.call("ENABLE", timeout_s=reply_timeout_s)
        self.enabled_once = True

    def disable(self) -> None:
        """Current to 0 at once and outputs off; servos hold (a safety command: up to
        :data:`SAFE_ATTEMPTS` attempts)."""
        self.call("DISABLE", attempts=SAFE_ATTEMPTS)

    def ping(self) -> float:
        """Round trip; feeds the firmware watchdog. Returns the round-trip time, s."""
        t0 = self._clock()
        self.call("PING")
        return self._clock() - t0

    def zero(self) -> Ack:
        """The safe state: current to 0 at once (no slew), servos hold, outputs stay enabled
        (a safety command: up to :data:`SAFE_ATTEMPTS` attempts)."""
        return self._ack(self.call("ZERO", attempts=SAFE_ATTEMPTS))

    def set_current(self, current_a: float) -> Ack:
        """Coil current set-point, A (the firmware slews towards it at its slew limit)."""
        return self._ack(self.call("SETI", current_a=current_a))

    def set_angle(self, idx: int, angle_deg: float) -> Ack:
        """Servo angle of magnet ``idx`` (1 or 2), degrees."""
        return self._ack(self.call("SETA", idx=idx, angle_deg=angle_deg))

    def set_all(self, current_a: float, angles_deg: Sequence[float]) -> Ack:
        """Current (A) and both angles (deg) in one line (one call per control tick)."""
        if len(angles_deg) != 2:
            raise ParameterError("angles_deg", tuple(angles_deg), "deg", "two angles")
        return self._ack(self.call("SET", current_a=current_a, angle1_deg=angles_deg[0],
                                   angle2_deg=angles_deg[1]))

    def caps(self) -> dict[str, Any]:
        """The channels the firmware drives and its board's maxima (CAPS); sets
        :attr:`n_servos`, :attr:`n_coils` and :attr:`board`. Keys: ``board, n_servos,
        n_coils, board_max_servos, board_max_coils``."""
        fields = self.call("CAPS")
        self.n_servos, self.n_coils = int(fields["n_servos"]), int(fields["n_coils"])
        self.board = str(fields["board"])
        return fields

    def set_coil(self, channel: int, current_a: float) -> dict[str, Any]:
        """Coil ``channel``'s (1..n_coils) current set-point, A (SETC; slewed towards, its
        own I^2 t budget). Returns ``channel, current_a, target_current_a``."""
        return self.call("SETC", channel=channel, current_a=current_a)

    def set_servos(self, first: int, angles_deg: Sequence[float]) -> dict[str, Any]:
        """Servos ``first`` .. ``first + 2`` to three angles, deg (SETV, all-or-nothing).
        Returns ``first, angle_a_deg, angle_b_deg, angle_c_deg``."""
        if len(angles_deg) != 3:
            raise ParameterError("angles_deg", tuple(angles_deg), "deg", "three angles")
        a, b, c = (float(x) for x in angles_deg)
        return self.call("SETV", first=first, angle_a_deg=a, angle_b_deg=b, angle_c_deg=c)

    def coil_status(self, channel: int) -> dict[str, Any]:
        """Coil ``channel``'s telemetry (STATC): ``channel, current_a, target_current_a,
        thermal_budget_used`` (fraction), ``thermal_tripped``."""
        return self.call("STATC", channel=channel)

    def set_channels(self, currents_a: Sequence[float], angles_deg: Sequence[float]
                     ) -> ChannelAck:
        """Every channel's set-point for one control tick: ``currents_a`` one per coil
        channel (1..n_coils, A), ``angles_deg`` one per servo (1..n_servos, deg).

        One ``SET`` (coil 1, servos 1 and 2), then ``SETV`` for servos 3.. (:func:`servo_groups`)
        and ``SETC`` for coils 2..; each line's ack is checked against it. Coils first-class
        with the paper's single coil: with one coil and two servos it is exactly one ``SET``.
        """
        cur = [float(i) for i in currents_a]
        ang = [float(a) for a in angles_deg]
        if len(cur) != self.n_coils:
            raise ParameterError("currents_a", len(cur), "channels", f"{self.n_coils}")
        if len(ang) != self.n_servos:
            raise ParameterError("angles_deg", len(ang), "servos", f"{self.n_servos}")
        held = [*ang, *([90.0] * max(0, 2 - len(ang)))]  # SET carries two angles
        first = self.call("SET", current_a=cur[0], angle1_deg=held[0], angle2_deg=held[1])
        got_a = list(held)
        got_a[0], got_a[1] = first["angle1_deg"], first["angle2_deg"]
        for k in servo_groups(self.n_servos):
            r = self.set_servos(k, ang[k - 1 : k + 2])
            got_a[k - 1 : k + 2] = [r["angle_a_deg"], r["angle_b_deg"], r["angle_c_deg"]]
        got_i, got_t = [first["current_a"]], [first["target_current_a"]]
        for ch in range(2, self.n_coils + 1):
            r = self.set_coil(ch, cur[ch - 1])
            got_i.append(r["current_a"])
            got_t.append(r["target_current_a"])
        return ChannelAck(tuple(got_i), tuple(got_t), tuple(got_a[: len(ang)]), self._clock())

    def status(self) -> dict[str, Any]:
        """Telemetry: applied and target current (A), angles (deg), safety state.

        Keys: ``current_a, target_current_a, angle1_deg, angle2_deg, enabled,
        watchdog_tripped, thermal_tripped, thermal_budget_used`` (fraction 0..1), ``flags``,
        ``uptime_s`` (the STATUS fields of :mod:`hardware.commands`, plus ``thermal_tripped``
        from the flags).
        """
        fields = self.call("STATUS")
        out: dict[str, Any] = {}
        for name, value in fields.items():
            if name == "thermal_budget_used":
                out["thermal_tripped"] = bool(fields["flags"] & Flag.THERMAL)
            out[name] = value
        return out

    def read_events(self, timeout_s: float = 0.0) -> list[Event]:
        """Read what has arrived for up to ``timeout_s`` (returns early once an event came).

        Returns the unsolicited events (``! WDT``, ``! THERMAL``) seen in this call; they are
        also appended to :attr:`events`.
        """
        before = len(self.events)
        deadline = self._clock() + timeout_s
        while True:
            while self._inbox:
                self._note(self._inbox.popleft())
            if len(self.events) > before or self._clock() >= deadline:
                return self.events[before:]
            self._read_some()

    # ------------------------------------------------------------ internals
    def _check_protocol(self, proto: int | str) -> None:
        if proto != self.expected_protocol:
            shown = proto if isinstance(proto, int) else repr(proto)
            raise HardwareError(f"firmware protocol {shown}, host needs {self.expected_protocol}")

    def _ack(self, fields: dict[str, Any]) -> Ack:
        return Ack(fields["current_a"], fields["angle1_deg"], fields["angle2_deg"],
                   self._clock(), fields["target_current_a"])

    @staticmethod
    def _ack_matches(reply: Ok, expect: dict[str, int], layout: str = "ack") -> bool:
        """The ack has the table's fields (of its reply ``layout``) and each expected one
        matches, in the firmware's units (mA, 0.1 deg)."""
        ack = REPLIES[layout]
        if len(reply.values) != len(ack.fields):
            return False
        try:
            got = {f.name: f.to_fw(v) for f, v in zip(ack.fields, reply.values, strict=True)}
        except ValueError:
            return False
        return all(got[name] == want for name, want in expect.items())

    def _trace_rx(self, raw: bytes, msg: Message | None) -> None:
        if msg is None and raw.startswith(b"READY ") and self.banner is None:
            # a banner this host cannot check: another protocol's framing (protocol 1 had
            # a CRC-8, "*XX"), or a damaged line. Name the version if the line states one.
            token = next((t[6:] for t in raw.split() if t.startswith(b"proto=")), b"")
            proto = token.split(b"*")[0].decode("latin-1")
            if proto and proto != str(self.expected_protocol):
                self._foreign_banner = proto
        self._emit_trace("rx", raw.decode("latin-1").rstrip("\r"))

    def _emit_trace(self, direction: str, line: str) -> None:
        if self._trace is None:
            return
        t = self._clock()
        if callable(self._trace):
            self._trace(t, direction, line)
        else:
            self._trace.write(f"{t:.6f} {direction} {line}\n")
            self._trace.flush()

    def _lost(self, exc: BaseException | str) -> HardwareError:
        if not isinstance(exc, str | OSError) and len(exc.args) == 2:  # termios.error
            exc = f"[Errno {exc.args[0]}] {exc.args[1]}"
        text = exc if isinstance(exc, str) else _one_line(exc)
        return HardwareError(f"lost port {self.port_name}: {text}")

    def _write(self, line: bytes) -> None:
        self._emit_trace("tx", line.decode("ascii").rstrip("\n"))
        try:
            self.port.write(line)
            flush = getattr(self.port, "flush", None)
            if flush is not None:
                flush()
        except _PORT_ERRORS as exc:
            raise self._lost(exc) from None

    def _read_some(self) -> None:
        """One read (blocks at most the port timeout); complete lines go to the inbox."""
        try:
            waiting = self.port.in_waiting
            data = self.port.read(waiting if waiting > 0 else 1)
        except _PORT_ERRORS as exc:
            raise self._lost(exc) from None
        if waiting > 0 and not data:
            raise self._lost("port reports data waiting but read returned none (unplugged?)")
        if data:
            self._inbox.extend(self._parser.feed(data))

    def _read_waiting(self) -> None:
        """What the port holds already, without waiting (nothing when it holds nothing)."""
        try:
            waiting = self.port.in_waiting
        except _PORT_ERRORS as exc:
            raise self._lost(exc) from None
        if waiting > 0:
            self._read_some()

    def _note(self, msg: Message) -> None:
        """A message that is not the reply being waited for."""
        if isinstance(msg, Event) or (isinstance(msg, Err) and msg.seq is None):
            if isinstance(msg, Err):
                msg = Event("ERR", (str(msg.code), msg.name), raw=msg.raw)
            self.events.append(msg)
        elif isinstance(msg, Banner):
            self.banner = msg
            raise HardwareError(
                f"rig on {self.port_name} restarted during the session "
                f"(reset={msg.reset_cause}); outputs are off"
            )
        elif isinstance(msg, Ok | Err):
            self.stale_replies += 1
        # Command: our own line echoed back (loop://); ignore it.

    def _command(self, verb: str, *args: str, expect: dict[str, int] | None = None,
                 timeout_s: float | None = None, attempts: int | None = None) -> Ok:
        """Send with retries; ``expect`` (actuation): the ack's values must match it;
        ``attempts`` (the safety commands) overrides ``1 + retries`` when larger."""
        attempts = max(1 + self.retries, attempts or 0)
        timeout = self.reply_timeout_s if timeout_s is None else float(timeout_s)
        if timeout_s is None and not self.enabled_once:
            timeout = max(timeout, PREFLIGHT_REPLY_TIMEOUT_S)
        mismatched = 0
        for _ in range(attempts):
            self._seq = next_seq(self._seq)
            seq = self._seq
            line = encode_command(seq, verb, *args)
            self.last_sent = line.decode("ascii").rstrip("\n")
            self.sent.append(self.last_sent)
            if verb == "ZERO":
                self.zero_sent = True
            elif command(verb).current_arg:
                self.zero_sent = False
            self._write(line)
            reply = self._await(seq, self._clock() + timeout)
            if reply is None or (
                isinstance(reply, Err)
                and reply.code in (ErrorCode.BAD_CHECKSUM, ErrorCode.BAD_FRAME)
            ):
                continue  # lost or damaged on the way: send again with a new seq
            if isinstance(reply, Ok):
                if expect is not None and not self._ack_matches(reply, expect,
                                                                command(verb).reply):
                    # applied values differ from the command: damaged on the way in a way the
                    # checksum missed. Send again (a new seq sets the right values).
                    self.ack_mismatches += 1
                    mismatched += 1
                    continue
                return reply
            raise RigError(self._refusal(verb, args, reply), reply.code, verb)
        if mismatched:
            raise LinkError(
                f"acknowledgements of {verb} from {self.port_name} did not match the command "
                f"in {mismatched} of {attempts} attempts"
            )
        raise LinkError(
            f"no reply to {verb} from {self.port_name} after {attempts} attempts "
            f"of {timeout:g} s"
        )

    def _refusal(self, verb: str, args: tuple[str, ...], reply: Err) -> str:
        hints: dict[int, str] = {
            ErrorCode.NOT_ENABLED: " (send ENABLE; a watchdog trip disables the rig)",
            ErrorCode.THERMAL_LIMIT: " (coil I^2 t budget used up; wait for it to cool)",
        }
        hint = hints.get(reply.code, "")
        cmd = " ".join((verb, *args))
        return f"rig refused '{cmd}': ERR {reply.code} {reply.name}{hint}"

    def _await(self, seq: int, deadline: float) -> Ok | Err | None:
        """The reply to ``seq``, or None at the deadline or as soon as a damaged line arrives
        (most likely that reply: resending at once beats waiting out the timeout)."""
        damaged = self._parser.bad_checksum + self._parser.no_checksum + self._parser.malformed
        last_look = False
        while True:
            while self._inbox:
                msg = self._inbox.popleft()
                if isinstance(msg, Ok | Err) and msg.seq == seq:
                    return msg
                if isinstance(msg, Command):
                    continue
                self._note(msg)
            now_damaged = (self._parser.bad_checksum + self._parser.no_checksum
                           + self._parser.malformed)
            if now_damaged > damaged:
                self.damaged_replies += 1
                return None
            if self._clock() >= deadline:
                # one last look at what the port already holds: a host that was not
                # scheduled while its reply arrived (a loaded machine) finds it there, and
                # counts no timeout for an answer that came in time
                if last_look:
                    return None
                last_look = True
                self._read_waiting()
                continue
            self._read_some()
