"""The firmware state machine in Python, for emulators and tests.

:class:`FirmwareEmulator` behaves line for line like ``hardware/firmware/rig_core.cpp`` (both
are run on ``hardware/testvectors/protocol_vectors.json``). It works in the firmware's integer
units (mA, 0.1 deg, ms, mA^2 ms) so that both implementations round identically, and exposes
the applied outputs in SI (``current_a``, ``angles_deg``) for a simulated world to use.

Time is passed in: ``tick(now_s)`` / ``tick_ms(now_ms)``; bytes go in with ``feed`` and the
reply bytes come out of both calls. Nothing here reads a clock or sleeps.

Examples
--------
>>> emu = FirmwareEmulator()
>>> emu.tick(0.0)
b'READY fmrig 3.0.0 proto=3 reset=power therm=0.000*311CAC\\n'
>>> emu.feed(b"1 ENABLE*08B556\\n") + emu.feed(b"2 SETI 1.000*0CC3E3\\n")
b'1 OK*04137D\\n2 OK 0.000 1.000 90.0 90.0*1A4405\\n'
>>> _ = emu.tick(0.010)  # 20 A/s slew limit: 0.2 A after 10 ms
>>> emu.current_a
0.2
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from hardware.commands import (
    BY_BOARD,
    BY_VERB,
    LIMIT_DEFAULTS,
    MAX_COILS,
    MAX_SERVOS,
    Command,
    Flag,
    format_fixed,
)
from hardware.line_protocol import (
    CRC_DIGITS,
    PROTOCOL_VERSION,
    RESET_CAUSES,
    TRAILER,
    ErrorCode,
    crc16,
    frame,
)
from sandbox.errors import ParameterError, check_range

FW_NAME = "fmrig"
FW_VERSION = "3.0.0"
RX_MAX = 64  # bytes of a line without '\n'; mirrors rig::RX_MAX
TX_CAP = 256  # bytes of queued output; mirrors rig::TX_CAP
RX_PER_LOOP = 64  # received bytes handled per firmware loop() iteration; mirrors rig::RX_PER_LOOP
FRAME_ERRORS_PER_TICK = 2  # replies about damaged lines between ticks; mirrors rig::
_FRAME_ERRORS = (ErrorCode.BAD_CHECKSUM, ErrorCode.LINE_TOO_LONG, ErrorCode.BAD_FRAME)
THERMAL_AT_RESET = ("retained", "lost", "cold")
"""What a reset does to the I^2 t state: ``retained`` (the firmware's .noinit copy was valid:
external, watchdog or software reset), ``lost`` (its checksum failed, as after power-on: the
budget is taken as used up and the coil cools down first), ``cold`` (a known-cold coil: a
fresh emulator, the host tests)."""
U32 = 0xFFFFFFFF
SAT = 999_999_999  # fixed-point magnitudes saturate here (always out of range)

FLAG_WDT = Flag.WDT
FLAG_THERMAL = Flag.THERMAL
FLAG_RX_ERROR = Flag.RX_ERROR
FLAG_TX_OVERFLOW = Flag.TX_OVERFLOW


@dataclass(frozen=True)
class FirmwareConfig:
    """Firmware limits, in SI (converted to the firmware's integer units on use).

    Attributes
    ----------
    current_limit_a : float
        Largest |current| accepted, A (requests beyond it get ERR 4).
    slew_a_per_s : float
        Largest rate of change of the applied current, A/s; must be a whole number
        (the firmware steps in mA per ms).
    angle_min_deg, angle_max_deg : float
        Accepted servo angle range, degrees.
    angle_init_deg : float
        Servo angle at boot, degrees (the Servo library's 1500 us centre).
    watchdog_s : float
        Command watchdog: this long without an OK-answered command trips it, s.
    current_cont_a : float
        Continuous current rating of the coils, A (I^2 t leaks below it). 1.6 A: above the
        1.5 A that Setups 2 and 3 hold for a whole run; set it to your coil's rating.
    thermal_budget_a2s : float
        I^2 t budget above the continuous rating, A^2 s.
    thermal_release_frac : float
        A thermal trip clears when the used budget falls to this fraction.
    n_servos : int
        Servo channels driven (``SETA``/``SETV`` indices 1..n_servos), at most the board's.
    n_coils : int
        Coil channels driven (``SETC``/``STATC`` channels 1..n_coils), each with its own
        set-point, slew limiter and I^2 t budget (the thermal settings above, per channel);
        at least 1, at most the board's.
    board : str
        The board the firmware is built for (:data:`hardware.commands.BOARDS`: its pins bound
        the counts); ``host`` (the unit tests' build) drives up to the protocol's 8 and 8.
    """

    current_limit_a: float = LIMIT_DEFAULTS["current_limit_a"]
    slew_a_per_s: float = 20.0
    angle_min_deg: float = LIMIT_DEFAULTS["angle_min_deg"]
    angle_max_deg: float = LIMIT_DEFAULTS["angle_max_deg"]
    angle_init_deg: float = 90.0
    watchdog_s: float = 0.25
    current_cont_a: float = 1.6
    thermal_budget_a2s: float = 4.0
    thermal_release_frac: float = 0.5
    n_servos: int = int(LIMIT_DEFAULTS["n_servos"])
    n_coils: int = int(LIMIT_DEFAULTS["n_coils"])
    board: str = "host"

    def __post_init__(self) -> None:
        if self.board not in BY_BOARD:
            raise ParameterError("board", self.board, "", ", ".join(BY_BOARD))
        b = BY_BOARD[self.board]
        for name, n, top in (("n_servos", self.n_servos, min(b.max_servos, MAX_SERVOS)),
                             ("n_coils", self.n_coils, min(b.max_coils, MAX_COILS))):
            lo = 0 if name == "n_servos" else 1
            if not isinstance(n, int) or isinstance(n, bool) or not lo <= n <= top:
                raise ParameterError(name, n, "", f"an integer in [{lo}, {top}] "
                                     f"(board {self.board})")
        check_range("current_limit_a", self.current_limit_a, "A", 0, 100, lo_open=True)
        check_range("slew_a_per_s", self.slew_a_per_s, "A/s", 1, 10_000)
        if self.slew_a_per_s != int(self.slew_a_per_s):
            raise ParameterError("slew_a_per_s", self.slew_a_per_s, "A/s", "a whole number")
        check_range("angle_min_deg", self.angle_min_deg, "deg", 0, 360)
        check_range("angle_max_deg", self.angle_max_deg, "deg", self.angle_min_deg, 360)
        check_range(
            "angle_init_deg", self.angle_init_deg, "deg", self.angle_min_deg, self.angle_max_deg
        )
        check_range("watchdog_s", self.watchdog_s, "s", 0.001, 60)
        check_range("current_cont_a", self.current_cont_a, "A", 0, 100)
        check_range("thermal_budget_a2s", self.thermal_budget_a2s, "A^2 s", 0, 1e6, lo_open=True)
        check_range("thermal_release_frac", self.thermal_release_frac, "1", 0, 1, hi_open=True)

    def trip_after_s(self, current_a: float | None = None) -> float:
        """How long a cold coil holds ``current_a`` (default: the current limit) before the
        I^2 t trip, s (inf at or below the continuous rating): the budget over
        ``I^2 - I_cont^2``."""
        i = self.current_limit_a if current_a is None else float(current_a)
        excess = i * i - self.current_cont_a**2
        return self.thermal_budget_a2s / excess if excess > 0 else math.inf

    def cool_s(self, used_frac: float = 1.0) -> float:
        """How long at 0 A the coil cools from ``used_frac`` of the budget until a trip
        releases (at ``thermal_release_frac``), s: the sum leaks ``I_cont^2`` A^2 s per s."""
        leak = self.current_cont_a**2
        if leak <= 0:
            return math.inf
        used = max(0.0, float(used_frac) - self.thermal_release_frac)
        return used * self.thermal_budget_a2s / leak


def ms_from_s(now_s: float) -> int:
    """Seconds to the firmware's ``millis()``: floor, wrapped to 32 bits.

    The tiny offset keeps ``0.249`` (stored as 0.24899999...) at 249 ms.
    """
    return math.floor(now_s * 1000.0 + 1e-6) & U32


def _parse_fixed(tok: str, decimals: int) -> int | None:
    """``[+-]digits[.digits]`` to an integer in units of 10^-decimals (mirrors C++).

    Rounds half away from zero on the first dropped digit; saturates at ``SAT``.
    Returns None if the token is not such a number.
    """
    i = 0
    neg = False
    if i < len(tok) and tok[i] in "+-":
        neg = tok[i] == "-"
        i += 1
    value = 0
    ndig = 0  # digits seen
    seen_dot = False
    nfrac = 0  # fractional digits kept
    dropped = 0  # fractional digits beyond the resolution
    round_up = False
    for c in tok[i:]:
        if c == ".":
            if seen_dot:
                return None
            seen_dot = True
        elif "0" <= c <= "9":
            d = ord(c) - 48
            ndig += 1
            if not seen_dot or nfrac < decimals:
                value = SAT if value >= SAT // 10 else value * 10 + d
                nfrac += 1 if seen_dot else 0
            else:
                if dropped == 0:
                    round_up = d >= 5
                dropped += 1
        else:
            return None
    if ndig == 0:
        return None
    while nfrac < decimals:
        value = SAT if value >= SAT // 10 else value * 10
        nfrac += 1
    if round_up:
        value = min(value + 1, SAT)
    return -value if neg else value


def _parse_uint(tok: str) -> int | None:
    """Plain decimal digits (1..5 of them) to int, else None."""
    if not 1 <= len(tok) <= 5 or any(not "0" <= c <= "9" for c in tok):
        return None
    return int(tok)


class FirmwareEmulator:
    """The rig firmware's protocol and safety state machine (a port of ``rig_core.cpp``).

    Parameters
    ----------
    config : FirmwareConfig, optional
        Limits; the defaults are the firmware's.
    reset_cause : str
        Reported in the boot banner: one of ``power, external, watchdog, brownout, software``.
    now_s : float
        Boot time on the caller's clock, s. The banner is queued and returned by the next
        ``tick`` or ``feed``.
    now_ms : int, optional
        Boot time as a raw 32-bit ``millis()`` value (overrides ``now_s``; test vectors).
    thermal : str
        The coil's I^2 t state at this first boot, one of :data:`THERMAL_AT_RESET`
        (default ``cold``: nothing has heated it yet).
    """

    def __init__(
        self,
        config: FirmwareConfig | None = None,
        *,
        reset_cause: str = "power",
        now_s: float = 0.0,
        now_ms: int | None = None,
        thermal: str = "cold",
    ):
        self.config = config or FirmwareConfig()
        self.on_rx_line: Callable[[bytes], None] | None = None
        """Called as ``on_rx_line(line_bytes)`` for every line the firmware received (after
        any fault injection in front of it), for the emulator's log."""
        c = self.config
        self._n_servos = int(c.n_servos)
        self._n_coils = int(c.n_coils)
        # per coil channel: I^2 t used (mA^2 ms) and trip; channel 1 first
        self._used_ch = [0] * self._n_coils
        self._thermal_ch = [False] * self._n_coils
        self._limit_ma = round(c.current_limit_a * 1000)
        self._slew = int(c.slew_a_per_s)  # mA per ms == A per s
        self._amin = round(c.angle_min_deg * 10)
        self._amax = round(c.angle_max_deg * 10)
        self._ainit = round(c.angle_init_deg * 10)
        self._wdt_ms = round(c.watchdog_s * 1000)
        self._cont_ma = round(c.current_cont_a * 1000)
        self._budget = round(c.thermal_budget_a2s * 1e9)  # mA^2 ms
        self._release = round(c.thermal_budget_a2s * c.thermal_release_frac * 1e9)
        limits_fw = {"current_limit_a": self._limit_ma, "angle_min_deg": self._amin,
                     "angle_max_deg": self._amax, "n_servos": self._n_servos,
                     "n_coils": self._n_coils}
        # every argument's range in the firmware's units, from the command table
        self._bounds = {verb: [a.bounds_fw(limits_fw) for a in cmd.args]
                        for verb, cmd in BY_VERB.items()}
        self.reset(now_s=now_s, now_ms=now_ms, reset_cause=reset_cause, thermal=thermal)

    # ----------------------------------------------------------------- public API
    def reset(
        self,
        *,
        now_s: float = 0.0,
        now_ms: int | None = None,
        reset_cause: str = "software",
        thermal: str = "retained",
    ) -> None:
        """Reboot: every state back to its boot value except the I^2 t budget, banner queued.

        ``thermal`` (one of :data:`THERMAL_AT_RESET`): by default the budget survives the
        reset as in the firmware's checksummed .noinit copy.
        """
        if reset_cause not in RESET_CAUSES:
            raise ParameterError("reset_cause", reset_cause, "", ", ".join(RESET_CAUSES))
        if thermal not in THERMAL_AT_RESET:
            raise ParameterError("thermal", thermal, "", ", ".join(THERMAL_AT_RESET))
        ms = ms_from_s(now_s) if now_ms is None else now_ms & U32
        self.reset_cause = reset_cause
        self._boot_ms = self._now_ms = self._last_tick_ms = self._last_ok_ms = ms
        self._enabled = False
        self._wdt = False
        self._rx_error = False
        self._tx_overflow = False
        self._target_ch = [0] * self._n_coils
        self._actual_ch = [0] * self._n_coils
        self._angle = [self._ainit] * max(self._n_servos, 2)  # SET/ack address servos 1, 2
        self._sel_coil = self._sel_servo = 1
        if thermal == "cold":
            self._used_ch = [0] * self._n_coils
            self._thermal_ch = [False] * self._n_coils
        elif thermal == "lost":  # unknown: assume a hot coil, let it cool down
            self._used_ch = [self._budget] * self._n_coils
            self._thermal_ch = [True] * self._n_coils
        # "retained": every channel's sum and trip as they were
        self._rx = bytearray()
        self._rx_overflow = False
        self._rx_bad_char = False
        self._frame_errors = 0
        self._tx = bytearray()
        self._emit(
            f"READY {FW_NAME} {FW_VERSION} proto={PROTOCOL_VERSION} reset={reset_cause} "
            f"therm={format_fixed(max(self._used_ch) * 1000 // self._budget, 3)}"
        )  # the hottest coil's

    def tick(self, now_s: float) -> bytes:
        """Advance to ``now_s`` (the caller's monotonic clock, s); return output bytes."""
        return self.tick_ms(ms_from_s(now_s))

    def tick_ms(self, now_ms: int) -> bytes:
        """Advance to a raw 32-bit ``millis()`` value; return output bytes."""
        self._tick(now_ms & U32)
        return self._take()

    def feed(self, data: bytes) -> bytes:
        """Bytes from the host, processed at the time of the last tick; return output bytes.

        The output is taken after every byte, as the firmware flushes it, so the 256-byte
        output limit applies to what one byte produces, never to a whole host write.
        """
        out = bytearray()
        for b in data:
            self._feed_byte(b)
            if self._tx:
                out += self._take()
        return bytes(out)

    # coil channel 1 (the paper's coil pair) under the names protocol 3 had for the one coil
    @property
    def _actual_ma(self) -> int:
        return self._actual_ch[0]

    @property
    def _target_ma(self) -> int:
        return self._target_ch[0]

    @property
    def _used(self) -> int:
        return self._used_ch[0]

    @property
    def _thermal(self) -> bool:  # any channel (flag 2)
        return any(self._thermal_ch)

    @property
    def current_a(self) -> float:
        """Current applied to coil channel 1 now (after slew, clamps, watchdog, thermal), A."""
        return self._actual_ch[0] / 1000.0

    @property
    def target_current_a(self) -> float:
        """Coil channel 1's set-point the slew limiter is moving towards, A."""
        return self._target_ch[0] / 1000.0

    @property
    def currents_a(self) -> tuple[float, ...]:
        """Current applied to every coil channel (1..n_coils), A."""
        return tuple(ma / 1000.0 for ma in self._actual_ch)

    @property
    def angles_deg(self) -> tuple[float, ...]:
        """Servo angles of servos 1..n_servos (at least 1 and 2), degrees."""
        return tuple(a / 10.0 for a in self._angle)

    @property
    def n_servos(self) -> int:
        """Servo channels this firmware drives."""
        return self._n_servos

    @property
    def n_coils(self) -> int:
        """Coil channels this firmware drives."""
        return self._n_coils

    def channel_thermal_tripped(self, channel: int) -> bool:
        """True while coil ``channel``'s I^2 t budget is exhausted."""
        return self._thermal_ch[channel - 1]

    @property
    def enabled(self) -> bool:
        """True between ENABLE and DISABLE / a watchdog trip."""
        return self._enabled

    @property
    def watchdog_tripped(self) -> bool:
        """Latched by a command-watchdog trip, cleared by ENABLE."""
        return self._wdt

    @property
    def thermal_tripped(self) -> bool:
        """True while coil 1's I^2 t budget is exhausted (until it cools to the release
        level), as ``rig::Core::thermal_tripped()``; STATUS flag 2 is any channel's."""
        return self._thermal_ch[0]

    @property
    def thermal_used(self) -> float:
        """Fraction of the I^2 t budget in use, 0..1."""
        return self._used / self._budget

    @property
    def flags(self) -> int:
        """Error flag bits as STATUS reports them (1 WDT, 2 THERMAL, 4 RX_ERROR, 8 TX)."""
        return (
            (FLAG_WDT if self._wdt else 0)
            | (FLAG_THERMAL if self._thermal else 0)
            | (FLAG_RX_ERROR if self._rx_error else 0)
            | (FLAG_TX_OVERFLOW if self._tx_overflow else 0)
        )

    @property
    def uptime_s(self) -> float:
        """Time since boot at the last tick, s."""
        return ((self._now_ms - self._boot_ms) & U32) / 1000.0

    def state(self) -> dict[str, float | bool | int]:
        """Snapshot of the applied outputs and safety state (SI units)."""
        a1, a2 = self.angles_deg[:2]
        return {
            "current_a": self.current_a,
            "target_current_a": self.target_current_a,
            "angle1_deg": a1,
            "angle2_deg": a2,
            "enabled": self._enabled,
            "wdt": self._wdt,
            "thermal_tripped": self._thermal_ch[0],
            "thermal_used": self.thermal_used,
            "flags": self.flags,
            "uptime_s": self.uptime_s,
        }

    # ------------------------------------------------------------ state machine
    def _force_zero(self) -> None:  # every coil channel
        self._target_ch = [0] * self._n_coils
        self._actual_ch = [0] * self._n_coils

    def _tick(self, now: int) -> None:
        dt = (now - self._last_tick_ms) & U32
        self._last_tick_ms = now
        self._now_ms = now
        self._frame_errors = 0
        # Watchdog first, so a long gap never slews the coil up before it trips.
        if self._enabled and ((now - self._last_ok_ms) & U32) >= self._wdt_ms:
            self._enabled = False
            self._wdt = True
            self._force_zero()
            self._emit("! WDT")
        if not self._enabled:
            self._force_zero()
        for k in range(self._n_coils):
            self._tick_coil(k, dt)

    def _tick_coil(self, k: int, dt: int) -> None:
        """Coil channel ``k + 1``'s slew limiter and I^2 t budget (each channel its own)."""
        step = self._slew * dt
        actual, target = self._actual_ch[k], self._target_ch[k]
        if actual < target:
            actual = min(target, actual + step)
        elif actual > target:
            actual = max(target, actual - step)
        self._actual_ch[k] = actual
        # I^2 t with the value at the end of the interval (overestimates while ramping up).
        used = max(self._used_ch[k] + (actual**2 - self._cont_ma**2) * dt, 0)
        if not self._thermal_ch[k] and used >= self._budget:
            used = self._budget
            self._thermal_ch[k] = True
            self._actual_ch[k] = self._target_ch[k] = 0  # this channel only
            self._emit("! THERMAL" if k == 0 else f"! THERMAL {k + 1}")
        elif self._thermal_ch[k]:
            used = min(used, self._budget)
            if used <= self._release:
                self._thermal_ch[k] = False
        self._used_ch[k] = used

    def _feed_byte(self, b: int) -> None:
        if b == 0x0D:  # '\r' is ignored anywhere so CRLF terminals work
            return
        if b == 0x0A:
            if self._rx_overflow:
                self._rx_error = True
                self._emit_err(None, ErrorCode.LINE_TOO_LONG)
            elif self._rx:
                if self.on_rx_line is not None:
                    self.on_rx_line(bytes(self._rx))
                self._handle_line(bytes(self._rx), self._rx_bad_char)
            self._rx.clear()
            self._rx_overflow = False
            self._rx_bad_char = False
            return
        if self._rx_overflow:
            return
        if len(self._rx) >= RX_MAX:
            self._rx_overflow = True
            return
        if b < 0x20 or b > 0x7E:
            self._rx_bad_char = True
        self._rx.append(b)

    def _handle_line(self, line: bytes, bad_char: bool) -> None:
        # The seq is echoed whenever the line starts with one, even if the rest is bad, so
        # the host can retry at once instead of waiting for its timeout.
        seq: int | None = None
        sp = line.find(b" ")
        if sp > 0:
            v = _parse_uint(line[:sp].decode("latin-1"))
            if v is not None and v <= 65535:
                seq = v
        n = len(line)
        k = TRAILER
        if (
            bad_char
            or n < k
            or line[n - k] != 0x2A
            or any(c not in b"0123456789ABCDEF" for c in line[n - k + 1 :])
        ):
            self._rx_error = True
            self._emit_err(seq, ErrorCode.BAD_FRAME)
            return
        body = line[: n - k]
        # the length first: a deleted or inserted byte is always caught, before the CRC
        if (int(line[n - k + 1 : n - CRC_DIGITS], 16) != len(body)
                or crc16(line[: n - CRC_DIGITS]) != int(line[n - CRC_DIGITS :], 16)):
            self._rx_error = True
            self._emit_err(seq, ErrorCode.BAD_CHECKSUM)
            return
        if seq is None:
            self._rx_error = True
            self._emit_err(None, ErrorCode.BAD_FRAME)
            return
        tokens = [t for t in body.decode("ascii").split(" ") if t]
        if len(tokens) < 2:
            self._emit_err(seq, ErrorCode.UNKNOWN_COMMAND)
            return
        self._dispatch(seq, tokens[1], tokens[2:])

    def _ok(self, seq: int, values: str = "") -> bool:
        self._last_ok_ms = self._now_ms  # only executed commands feed the watchdog
        return self._emit(f"{seq} OK {values}" if values else f"{seq} OK")

    def _sources(self) -> dict[str, int | str]:
        """Every value a reply reports (the table's ``Field.source``), in firmware units."""
        c, sv = self._sel_coil, self._sel_servo
        return {
            "fw_name": FW_NAME,
            "fw_version": FW_VERSION,
            "protocol": PROTOCOL_VERSION,
            "current_limit_ma": self._limit_ma,
            "slew_ma_per_s": self._slew * 1000,
            "watchdog_ms": self._wdt_ms,
            "actual_ma": self._actual_ch[0],
            "target_ma": self._target_ch[0],
            "angle1_ddeg": self._angle[0],
            "angle2_ddeg": self._angle[1],
            "enabled": int(self._enabled),
            "wdt": int(self._wdt),
            "therm_permille": self._used_ch[0] * 1000 // self._budget,
            "flags": self.flags,
            "uptime_ms": (self._now_ms - self._boot_ms) & U32,
            # the channel / first servo the last N-channel command addressed
            "sel_coil": c,
            "coil_actual_ma": self._actual_ch[c - 1],
            "coil_target_ma": self._target_ch[c - 1],
            "coil_therm_permille": self._used_ch[c - 1] * 1000 // self._budget,
            "coil_thermal": int(self._thermal_ch[c - 1]),
            "sel_servo": sv,
            "servo_a_ddeg": self._angle[sv - 1],
            "servo_b_ddeg": self._angle[sv] if sv < len(self._angle) else self._angle[0],
            "servo_c_ddeg": self._angle[sv + 1] if sv + 1 < len(self._angle) else self._angle[0],
            "board": self.config.board,
            "n_servos": self._n_servos,
            "n_coils": self._n_coils,
            "board_max_servos": BY_BOARD[self.config.board].max_servos,
            "board_max_coils": BY_BOARD[self.config.board].max_coils,
        }

    def _reply(self, seq: int, cmd: Command) -> bool:
        """``<seq> OK`` with the command's reply fields; False if the line was dropped."""
        return self._ok(seq, cmd.reply_layout.format(self._sources()))

    def _dispatch(self, seq: int, verb: str, args: list[str]) -> None:
        # look-up, argument count, parsing and ranges come from the command table
        cmd = BY_VERB.get(verb)
        if cmd is None:
            self._emit_err(seq, ErrorCode.UNKNOWN_COMMAND)
            return
        if len(args) != len(cmd.args):
            self._emit_err(seq, ErrorCode.BAD_ARGUMENT)
            return
        values: dict[str, int] = {}
        for spec, tok in zip(cmd.args, args, strict=True):
            v = _parse_uint(tok) if spec.decimals is None else _parse_fixed(tok, spec.decimals)
            if v is None:
                self._emit_err(seq, ErrorCode.BAD_ARGUMENT)
                return
            values[spec.name] = v
        for spec, (lo, hi) in zip(cmd.args, self._bounds[verb], strict=True):
            if not lo <= values[spec.name] <= hi:
                self._emit_err(seq, ErrorCode.OUT_OF_RANGE)
                return
        channel = values.get(cmd.channel_arg, 1)
        if cmd.needs_enable and not self._may_drive(seq, channel,
                                                    values.get(cmd.current_arg, 0)):
            return
        getattr(self, f"_on_{verb.lower()}")(seq, cmd, values)

    # one handler per command of the table: arguments parsed and checked, firmware units
    def _on_hello(self, seq: int, cmd: Command, v: dict[str, int]) -> None:
        self._reply(seq, cmd)

    def _on_ping(self, seq: int, cmd: Command, v: dict[str, int]) -> None:
        self._reply(seq, cmd)

    def _on_status(self, seq: int, cmd: Command, v: dict[str, int]) -> None:
        if self._reply(seq, cmd):  # reported once, then cleared; a dropped STATUS reported nothing
            self._rx_error = False
            self._tx_overflow = False

    def _on_enable(self, seq: int, cmd: Command, v: dict[str, int]) -> None:
        self._enabled = True
        self._wdt = False
        self._reply(seq, cmd)

    def _on_disable(self, seq: int, cmd: Command, v: dict[str, int]) -> None:
        self._enabled = False
        self._force_zero()
        self._reply(seq, cmd)

    def _on_zero(self, seq: int, cmd: Command, v: dict[str, int]) -> None:
        self._force_zero()
        self._reply(seq, cmd)

    def _on_seti(self, seq: int, cmd: Command, v: dict[str, int]) -> None:
        self._target_ch[0] = v["current_a"]
        self._reply(seq, cmd)

    def _on_seta(self, seq: int, cmd: Command, v: dict[str, int]) -> None:
        self._angle[v["idx"] - 1] = v["angle_deg"]
        self._reply(seq, cmd)

    def _on_set(self, seq: int, cmd: Command, v: dict[str, int]) -> None:
        self._target_ch[0] = v["current_a"]
        self._angle[0], self._angle[1] = v["angle1_deg"], v["angle2_deg"]
        self._reply(seq, cmd)

    def _on_caps(self, seq: int, cmd: Command, v: dict[str, int]) -> None:
        self._reply(seq, cmd)

    def _on_setc(self, seq: int, cmd: Command, v: dict[str, int]) -> None:
        self._sel_coil = v["channel"]
        self._target_ch[self._sel_coil - 1] = v["current_a"]
        self._reply(seq, cmd)

    def _on_setv(self, seq: int, cmd: Command, v: dict[str, int]) -> None:
        k = self._sel_servo = v["first"]
        self._angle[k - 1 : k + 2] = [v["angle_a_deg"], v["angle_b_deg"], v["angle_c_deg"]]
        self._reply(seq, cmd)

    def _on_statc(self, seq: int, cmd: Command, v: dict[str, int]) -> None:
        self._sel_coil = v["channel"]
        self._reply(seq, cmd)

    def _may_drive(self, seq: int, channel: int, ma: int) -> bool:
        if not self._enabled:
            self._emit_err(seq, ErrorCode.NOT_ENABLED)
            return False
        if self._thermal_ch[channel - 1] and ma:
            self._emit_err(seq, ErrorCode.THERMAL_LIMIT)
            return False
        return True

    # ------------------------------------------------------------------ output
    def _emit(self, body: str) -> bool:
        line = frame(body.encode("ascii")) + b"\n"
        if len(self._tx) + len(line) > TX_CAP:
            self._tx_overflow = True  # drop the whole line, never half of one
            return False
        self._tx += line
        return True

    def _emit_err(self, seq: int | None, code: ErrorCode) -> None:
        if code in _FRAME_ERRORS:  # a flood of garbage: stay quiet until the next tick
            if self._frame_errors >= FRAME_ERRORS_PER_TICK:
                return
            self._frame_errors += 1
        self._emit(f"{'!' if seq is None else seq} ERR {int(code)} {code.name}")

    def _take(self) -> bytes:
        out = bytes(self._tx)
        self._tx.clear()
        return out


class FaultyLink:
    """Fault injection around a :class:`FirmwareEmulator` (lossy cable, slow replies).

    Parameters
    ----------
    emulator : FirmwareEmulator
        The device behind the link.
    rx_drop_prob, rx_corrupt_prob : float
        Per-byte probability that a host-to-device byte is lost / has one bit flipped.
    tx_drop_prob, tx_corrupt_prob : float
        The same for device-to-host bytes.
    reply_delay_s : float
        Output is held back this long (on the caller's clock) before it is returned.
    seed : int
        Seed of the link's own random generator (never the global one).
    """

    def __init__(
        self,
        emulator: FirmwareEmulator,
        *,
        rx_drop_prob: float = 0.0,
        rx_corrupt_prob: float = 0.0,
        tx_drop_prob: float = 0.0,
        tx_corrupt_prob: float = 0.0,
        reply_delay_s: float = 0.0,
        seed: int = 0,
    ):
        for name, p in (
            ("rx_drop_prob", rx_drop_prob),
            ("rx_corrupt_prob", rx_corrupt_prob),
            ("tx_drop_prob", tx_drop_prob),
            ("tx_corrupt_prob", tx_corrupt_prob),
        ):
            check_range(name, p, "1", 0, 1)
        self.emulator = emulator
        self.rx_drop_prob, self.rx_corrupt_prob = rx_drop_prob, rx_corrupt_prob
        self.tx_drop_prob, self.tx_corrupt_prob = tx_drop_prob, tx_corrupt_prob
        self.reply_delay_s = check_range("reply_delay_s", reply_delay_s, "s", 0, 10)
        self._rng = random.Random(seed)
        self._now_s = 0.0
        self._pending: deque[tuple[float, bytes]] = deque()

    def _mangle(self, data: bytes, drop: float, corrupt: float) -> bytes:
        if not drop and not corrupt:
            return data
        out = bytearray()
        for b in data:
            if self._rng.random() < drop:
                continue
            if self._rng.random() < corrupt:
                b ^= 1 << self._rng.randrange(8)
            out.append(b)
        return bytes(out)

    def _release(self, produced: bytes) -> bytes:
        produced = self._mangle(produced, self.tx_drop_prob, self.tx_corrupt_prob)
        if produced:
            self._pending.append((self._now_s + self.reply_delay_s, produced))
        out = bytearray()
        while self._pending and self._pending[0][0] <= self._now_s + 1e-12:
            out += self._pending.popleft()[1]
        return bytes(out)

    def tick(self, now_s: float) -> bytes:
        """Advance the emulator and return the output that is due by ``now_s``."""
        self._now_s = now_s
        return self._release(self.emulator.tick(now_s))

    def feed(self, data: bytes) -> bytes:
        """Pass (possibly mangled) host bytes to the emulator; return output that is due."""
        data = self._mangle(data, self.rx_drop_prob, self.rx_corrupt_prob)
        return self._release(self.emulator.feed(data))
