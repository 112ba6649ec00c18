"""The rig's commands, declared once (protocol in ``hardware/PROTOCOL.md``).

Every command the firmware understands is one :class:`Command` in :data:`COMMANDS`: its verb,
its arguments (wire format, SI unit, range), whether it needs ENABLE, and its reply with the
reply's fields. The rest is derived from this table, in the declarative style of
instrument-control libraries such as pymeasure:

* the host driver (:mod:`hardware.driver`) checks, formats and encodes arguments with
  :meth:`Command.encode` and reads replies with :meth:`Reply.parse`;
* the emulator (:mod:`hardware.emulator_core`) looks verbs up, counts, parses and
  range-checks arguments and formats replies from it;
* the firmware's table (``hardware/firmware/rig_commands.h``: verbs, argument layouts,
  ranges, reply fields, error codes and the default limits) and the command and error tables
  of ``hardware/PROTOCOL.md`` are generated from it: ``python -m hardware.commands --write``
  (``--check`` exits 1 when a checked-in copy differs; the tests run the check);
* the protocol test vectors are checked against it by ``tests/hardware/test_hw_commands.py``.

What a command *does* (the state machine) stays in ``emulator_core.py`` and ``rig_core.cpp``,
one handler per verb; the handlers get arguments already parsed and range-checked, in the
firmware's integer units.

Units: arguments and reply fields are SI on the host (A, deg, s) and integers in units of
10^-decimals on the wire's firmware side (mA for 3 decimals of A, 0.1 deg for 1 decimal).

Examples
--------
>>> SETI = command("SETI")
>>> SETI.encode({"current_a": -0.35}, LIMIT_DEFAULTS)
('-0.350',)
>>> SETI.encode({"current_a": 2.5}, LIMIT_DEFAULTS)
Traceback (most recent call last):
...
sandbox.errors.ParameterError: current_a = 2.5 A is invalid: allowed [-2, 2] A
>>> REPLIES["ack"].parse(("0.000", "-0.350", "90.0", "90.0"))["target_current_a"]
-0.35
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path
from typing import Any, Literal

from sandbox.errors import ParameterError, check_range


class ErrorCode(IntEnum):
    """Numbered error codes of ``ERR`` replies; the name is sent after the number."""

    BAD_CHECKSUM = 1
    UNKNOWN_COMMAND = 2
    BAD_ARGUMENT = 3
    OUT_OF_RANGE = 4
    NOT_ENABLED = 5
    THERMAL_LIMIT = 6
    LINE_TOO_LONG = 7
    BAD_FRAME = 8


ERROR_MEANINGS: dict[ErrorCode, str] = {
    ErrorCode.BAD_CHECKSUM: "length `LL` or CRC-16 mismatch",
    ErrorCode.UNKNOWN_COMMAND: "verb missing or not in the list below",
    ErrorCode.BAD_ARGUMENT: "wrong number of arguments, or not a number",
    ErrorCode.OUT_OF_RANGE: "an argument outside its range (nothing applied)",
    ErrorCode.NOT_ENABLED: "a command that needs ENABLE sent before it (or after DISABLE / WDT)",
    ErrorCode.THERMAL_LIMIT: "non-zero current requested while the I^2 t trip is active",
    ErrorCode.LINE_TOO_LONG: "line longer than 64 bytes",
    ErrorCode.BAD_FRAME: "no/invalid `*LLXXXX`, non-printable byte, or no valid seq",
}
"""What each error reply means (PROTOCOL.md's error table is generated from it)."""


class Flag(IntEnum):
    """Bits of STATUS ``flags=``."""

    WDT = 1
    THERMAL = 2
    RX_ERROR = 4
    TX_OVERFLOW = 8


FLAG_MEANINGS: dict[Flag, str] = {
    Flag.WDT: "command watchdog tripped (latched until ENABLE)",
    Flag.THERMAL: "I^2 t budget exhausted (until it cools to the release level)",
    Flag.RX_ERROR: "a framing/checksum error since the last STATUS",
    Flag.TX_OVERFLOW: "an output line was dropped since the last STATUS",
}


@dataclass(frozen=True)
class Limit:
    """A firmware limit that bounds an argument (a ``FirmwareConfig`` / ``rig::Config`` field).

    Attributes
    ----------
    name : str
        SI name, as in ``FirmwareConfig`` and the driver (``current_limit_a``).
    unit : str
        SI unit.
    default : float
        Default value, SI (the firmware's ``rig::Config`` default is generated from it).
    cpp : str
        The ``rig::Config`` member holding it in the firmware's units.
    per_si : int
        Firmware units per SI unit (1000 for mA per A).
    """

    name: str
    unit: str
    default: float
    cpp: str
    per_si: int

    @property
    def default_fw(self) -> int:
        """The default in the firmware's integer units."""
        return round(self.default * self.per_si)


LIMITS: tuple[Limit, ...] = (
    Limit("current_limit_a", "A", 2.0, "current_limit_ma", 1000),
    Limit("angle_min_deg", "deg", 0.0, "angle_min_ddeg", 10),
    Limit("angle_max_deg", "deg", 180.0, "angle_max_ddeg", 10),
    # the channels this firmware drives (the paper's layout by default: 2 servos, 1 coil);
    # a build sets them up to its board's maxima (BOARDS), the protocol's at most 8 each
    Limit("n_servos", "", 2, "n_servos", 1),
    Limit("n_coils", "", 1, "n_coils", 1),
)
"""Limits the argument ranges refer to."""

MAX_SERVOS = 8
"""Servo channels the protocol addresses at most (``SETA``/``SETV`` indices 1..8)."""

MAX_COILS = 8
"""Coil channels the protocol addresses at most (``SETC``/``STATC`` channels 1..8)."""


@dataclass(frozen=True)
class Board:
    """A board the firmware builds for, and the channels its pins can drive.

    Attributes
    ----------
    name : str
        Reported by ``CAPS`` (``board=``).
    macro : str
        The compiler's define for its MCU (``__AVR_ATmega328P__``); "" for the host build.
    max_servos, max_coils : int
        Servo and coil channels its pins allow: each coil channel takes a PWM pin off the
        Servo library's timer and a direction pin (one enable pin is shared), each servo one
        digital pin.
    pins : str
        Where the channels go (the firmware sketch's pin tables follow it).
    """

    name: str
    macro: str
    max_servos: int
    max_coils: int
    pins: str


BOARDS: tuple[Board, ...] = (
    Board("uno", "__AVR_ATmega328P__", 8, 4,
          "coil PWM 3, 5, 6, 11 (Timer2/Timer0; the Servo library takes Timer1, so 9 and 10 "
          "lose PWM), DIR 4, 2, 8, 12, EN 7; servos 9, 10, A0-A5"),
    Board("mega2560", "__AVR_ATmega2560__", 8, 8,
          "coil PWM 3, 5, 6, 2, 8, 9, 10, 11 (the Servo library takes Timer5), DIR 4, 22-28, "
          "EN 7; servos 30-37"),
    Board("host", "", MAX_SERVOS, MAX_COILS, "none (the host build of the unit tests)"),
)
"""The boards and their limits (the firmware's ``BOARD_MAX_SERVOS``/``BOARD_MAX_COILS``)."""

BY_BOARD: dict[str, Board] = {b.name: b for b in BOARDS}
"""The boards by name."""

LIMIT_DEFAULTS: dict[str, float] = {lim.name: lim.default for lim in LIMITS}
"""Default value of every limit, SI, by name."""

Bound = float | str
"""A range end: a number (SI), or a limit's name, ``-name`` for its negative, ``name-2`` for
the limit less a whole number."""


def bound_parts(bound: str) -> tuple[str, int, int]:
    """``-name``, ``name`` or ``name-K`` as (limit name, sign, offset)."""
    sign = -1 if bound.startswith("-") else 1
    name, _, off = bound.lstrip("-").partition("-")
    return name, sign, -int(off) if off else 0


@dataclass(frozen=True)
class Arg:
    """One argument of a command.

    Attributes
    ----------
    name : str
        SI name on the host (``current_a``); the driver's keyword.
    unit : str
        SI unit (``A``, ``deg``; ``""`` for an index).
    decimals : int or None
        Decimals on the wire (the firmware holds the value in units of 10^-decimals); None:
        plain decimal digits, an integer index.
    lo, hi : Bound
        Inclusive range, SI: a number or a :data:`LIMITS` name (``-name`` for its negative).
    label : str
        Name in host error messages, may use the other arguments (``angle{idx}_deg``).
    echo : str
        The ack field that must equal this argument once applied ("" for none), may use the
        other arguments like ``label``.
    """

    name: str
    unit: str
    decimals: int | None
    lo: Bound
    hi: Bound
    label: str = ""
    echo: str = ""

    @property
    def kind(self) -> Literal["fixed", "index"]:
        """``fixed`` (a decimal number) or ``index`` (plain digits)."""
        return "index" if self.decimals is None else "fixed"

    @property
    def per_unit(self) -> int:
        """Firmware units per SI unit (10^decimals; 1 for an index)."""
        return 1 if self.decimals is None else 10**self.decimals

    def bounds(self, limits: Mapping[str, float]) -> tuple[float, float]:
        """The range ``(lo, hi)`` in SI with the limits' values ``limits`` (by name)."""
        return _resolve(self.lo, limits), _resolve(self.hi, limits)

    def format(self, value: float) -> str:
        """``value`` (SI, already checked) as sent on the wire."""
        if self.decimals is None:
            return str(int(value))
        return f"{value + 0.0:.{self.decimals}f}"

    def to_fw(self, wire: str) -> int:
        """A wire number of this argument in the firmware's integer units."""
        return round(float(wire) * self.per_unit)

    def bounds_fw(self, limits_fw: Mapping[str, int]) -> tuple[int, int]:
        """The range in the firmware's integer units, ``limits_fw`` in those units too."""

        def one(b: Bound) -> int:
            if isinstance(b, str):
                name, sign, off = bound_parts(b)
                return sign * limits_fw[name] + off * self.per_unit
            return round(b * self.per_unit)

        return one(self.lo), one(self.hi)


def format_fixed(value: int, decimals: int) -> str:
    """An integer in units of 10^-decimals as the wire's ``[-]int.frac`` (as the firmware).

    >>> format_fixed(-350, 3), format_fixed(5, 1)
    ('-0.350', '0.5')
    """
    sign = "-" if value < 0 else ""
    mag = abs(value)
    scale = 10**decimals
    return f"{sign}{mag // scale}.{mag % scale:0{decimals}d}"


def _resolve(bound: Bound, limits: Mapping[str, float]) -> float:
    if isinstance(bound, str):
        name, sign, off = bound_parts(bound)
        return sign * float(limits[name]) + off
    return float(bound)


@dataclass(frozen=True)
class Field:
    """One value of a reply.

    Attributes
    ----------
    key : str
        ``key=value`` on the wire; ``""`` for a positional value.
    name : str
        SI name on the host (the driver's result key).
    kind : {"text", "int", "flag", "fixed"}
        A word, a decimal integer, ``0``/``1``, or a number with ``decimals`` decimals.
    source : str
        The firmware value it reports, in the firmware's units (an enum ``SRC_...`` in
        ``rig_commands.h``, a key of the emulator's ``_sources()``).
    decimals : int
        Decimals of a ``fixed`` field.
    unit : str
        SI unit of the parsed value.
    per_si : int
        The wire number per SI unit for ``int`` fields (``wdt_ms``: 1000 per s).
    """

    key: str
    name: str
    kind: Literal["text", "int", "flag", "fixed"]
    source: str
    decimals: int = 0
    unit: str = ""
    per_si: int = 1

    def format(self, value: int | str) -> str:
        """The firmware's value (integer units, or text) as sent on the wire."""
        if self.kind == "text":
            text = str(value)
        elif self.kind == "fixed":
            text = format_fixed(int(value), self.decimals)
        else:
            text = str(int(value))
        return f"{self.key}={text}" if self.key else text

    def parse(self, text: str) -> str | int | float | bool:
        """A wire value (without ``key=``) in SI: str, int, bool or float.

        Raises
        ------
        ValueError
            Not a value of this kind.
        """
        if self.kind == "text":
            return text
        if self.kind == "flag":
            if text not in ("0", "1"):
                raise ValueError(f"{self.key or self.name}: {text!r} is not 0 or 1")
            return text == "1"
        if self.kind == "int":
            n = int(text)
            return n if self.per_si == 1 else n / float(self.per_si)
        return float(text)

    def to_fw(self, wire: str) -> int:
        """A ``fixed`` wire value in the firmware's integer units (10^-decimals)."""
        return round(float(wire) * 10**self.decimals)


@dataclass(frozen=True)
class Reply:
    """What an ``OK`` reply carries after ``<seq> OK``: positional fields, then ``key=value``."""

    name: str
    fields: tuple[Field, ...] = ()
    doc: str = ""

    def format(self, values: Mapping[str, int | str]) -> str:
        """The reply's values (after ``OK``) from the firmware's ``source -> value``."""
        return " ".join(f.format(values[f.source]) for f in self.fields)

    def parse(self, tokens: tuple[str, ...]) -> dict[str, Any]:
        """The reply's tokens (after ``OK``) as ``{field name: SI value}``.

        Raises
        ------
        ValueError
            Wrong number of values, a missing or misplaced key, or a value of the wrong kind.
        """
        if len(tokens) != len(self.fields):
            raise ValueError(f"{len(tokens)} values, {self.name} has {len(self.fields)}")
        out: dict[str, Any] = {}
        for f, tok in zip(self.fields, tokens, strict=True):
            if f.key:
                key, sep, tok = tok.partition("=")
                if not sep or key != f.key:
                    raise ValueError(f"expected {f.key}=, got {key!r}")
            out[f.name] = f.parse(tok)
        return out

    def field(self, name: str) -> Field:
        """The field called ``name``."""
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(name)


_ACK = (
    Field("", "current_a", "fixed", "actual_ma", 3, "A"),
    Field("", "target_current_a", "fixed", "target_ma", 3, "A"),
    Field("", "angle1_deg", "fixed", "angle1_ddeg", 1, "deg"),
    Field("", "angle2_deg", "fixed", "angle2_ddeg", 1, "deg"),
)

REPLIES: dict[str, Reply] = {
    r.name: r
    for r in (
        Reply("none", (), "none"),
        Reply("ack", _ACK, "ack"),
        Reply(
            "hello",
            (
                Field("", "fw_name", "text", "fw_name"),
                Field("", "fw_version", "text", "fw_version"),
                Field("proto", "protocol", "int", "protocol"),
                Field("imax", "current_limit_a", "fixed", "current_limit_ma", 3, "A"),
                Field("slew", "slew_a_per_s", "fixed", "slew_ma_per_s", 3, "A/s"),
                Field("wdt_ms", "watchdog_s", "int", "watchdog_ms", 0, "s", 1000),
            ),
        ),
        Reply(
            "status",
            (
                Field("i", "current_a", "fixed", "actual_ma", 3, "A"),
                Field("it", "target_current_a", "fixed", "target_ma", 3, "A"),
                Field("a1", "angle1_deg", "fixed", "angle1_ddeg", 1, "deg"),
                Field("a2", "angle2_deg", "fixed", "angle2_ddeg", 1, "deg"),
                Field("en", "enabled", "flag", "enabled"),
                Field("wdt", "watchdog_tripped", "flag", "wdt"),
                Field("therm", "thermal_budget_used", "fixed", "therm_permille", 3, "1"),
                Field("flags", "flags", "int", "flags"),
                Field("up", "uptime_s", "int", "uptime_ms", 0, "s", 1000),
            ),
        ),
        # the N-channel commands (issue 29): the channel or first servo they addressed,
        # then its values
        Reply(
            "coil",
            (
                Field("", "channel", "int", "sel_coil"),
                Field("", "current_a", "fixed", "coil_actual_ma", 3, "A"),
                Field("", "target_current_a", "fixed", "coil_target_ma", 3, "A"),
            ),
        ),
        Reply(
            "servos",
            (
                Field("", "first", "int", "sel_servo"),
                Field("", "angle_a_deg", "fixed", "servo_a_ddeg", 1, "deg"),
                Field("", "angle_b_deg", "fixed", "servo_b_ddeg", 1, "deg"),
                Field("", "angle_c_deg", "fixed", "servo_c_ddeg", 1, "deg"),
            ),
        ),
        Reply(
            "coilstatus",
            (
                Field("c", "channel", "int", "sel_coil"),
                Field("i", "current_a", "fixed", "coil_actual_ma", 3, "A"),
                Field("it", "target_current_a", "fixed", "coil_target_ma", 3, "A"),
                Field("therm", "thermal_budget_used", "fixed", "coil_therm_permille", 3, "1"),
                Field("trip", "thermal_tripped", "flag", "coil_thermal"),
            ),
        ),
        Reply(
            "caps",
            (
                Field("board", "board", "text", "board"),
                Field("servos", "n_servos", "int", "n_servos"),
                Field("coils", "n_coils", "int", "n_coils"),
                Field("maxs", "board_max_servos", "int", "board_max_servos"),
                Field("maxc", "board_max_coils", "int", "board_max_coils"),
            ),
        ),
    )
}
"""Every reply layout, by name."""


@dataclass(frozen=True)
class Command:
    """One command ``<seq> <VERB> [args]`` and its ``OK`` reply.

    Attributes
    ----------
    verb : str
        Uppercase verb on the wire.
    doc : str
        What it does (PROTOCOL.md's command table).
    args : tuple of Arg
        Arguments in wire order.
    reply : str
        Name of its :data:`REPLIES` layout.
    needs_enable : bool
        Answered ``ERR 5 NOT_ENABLED`` while the outputs are off.
    current_arg : str
        The argument that sets the coil current ("" for none): refused with
        ``ERR 6 THERMAL_LIMIT`` when non-zero during that coil channel's thermal trip.
    channel_arg : str
        The argument naming the coil channel that ``current_arg`` drives ("" for channel 1).
    ack_fixed : tuple of (field name, SI value)
        Ack fields that must have this value once the command was applied (ZERO: 0 A).
    """

    verb: str
    doc: str
    args: tuple[Arg, ...] = ()
    reply: str = "none"
    needs_enable: bool = False
    current_arg: str = ""
    channel_arg: str = ""
    ack_fixed: tuple[tuple[str, float], ...] = ()

    @property
    def reply_layout(self) -> Reply:
        """The :class:`Reply` of this command."""
        return REPLIES[self.reply]

    @property
    def errors(self) -> tuple[ErrorCode, ...]:
        """The error replies specific to this command (besides 1, 2, 7, 8 about the line)."""
        out = [ErrorCode.BAD_ARGUMENT]
        if self.args:
            out.append(ErrorCode.OUT_OF_RANGE)
        if self.needs_enable:
            out.append(ErrorCode.NOT_ENABLED)
        if self.current_arg:
            out.append(ErrorCode.THERMAL_LIMIT)
        return tuple(out)

    def encode(self, values: Mapping[str, float], limits: Mapping[str, float]) -> tuple[str, ...]:
        """Check ``values`` (SI, by argument name) against their ranges and format them.

        ``limits`` gives the limits' values (the host's, which HELLO may have lowered).

        Raises
        ------
        ParameterError
            An argument missing, not a number, or outside its range (one line naming it, its
            unit and its range).
        """
        if set(values) != {a.name for a in self.args}:
            raise ParameterError(
                self.verb, sorted(values), "", ", ".join(a.name for a in self.args) or "none")
        out = []
        for a in self.args:
            v = values[a.name]
            label = (a.label or a.name).format(**values)
            lo, hi = a.bounds(limits)
            if a.decimals is None:
                if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
                    raise ParameterError(label, v, a.unit, f"an integer in [{lo:g}, {hi:g}]")
            else:
                v = check_range(label, v, a.unit, lo, hi)
            out.append(a.format(v))
        return tuple(out)

    def expected_ack(self, wire_args: tuple[str, ...]) -> dict[str, int]:
        """Ack fields (by name, in the firmware's units) the reply must carry once applied."""
        names = {a.name: int(w) for a, w in zip(self.args, wire_args, strict=True)
                 if a.decimals is None}
        ack = self.reply_layout
        want = {name: round(value * 10 ** ack.field(name).decimals)
                for name, value in self.ack_fixed}
        fields = {f.name for f in ack.fields}
        for a, w in zip(self.args, wire_args, strict=True):
            # (SETA 3..8: the ack carries servos 1 and 2 only; SETV's acks its three)
            if a.echo and a.echo.format(**names) in fields:
                want[a.echo.format(**names)] = a.to_fw(w)
        return want


def _current(name: str, echo: str) -> Arg:
    """A coil current argument: A with 3 decimals (mA), within the current limit."""
    return Arg(name, "A", 3, "-current_limit_a", "current_limit_a", echo=echo)


def _angle(name: str, label: str = "", echo: str = "") -> Arg:
    """A servo angle argument: deg with 1 decimal (0.1 deg), within the angle range."""
    return Arg(name, "deg", 1, "angle_min_deg", "angle_max_deg", label=label, echo=echo)


COMMANDS: tuple[Command, ...] = (
    Command("HELLO", "who the firmware is, its protocol and limits", reply="hello"),
    Command("ENABLE", "outputs on; clears a latched watchdog trip"),
    Command("DISABLE", "current to 0 at once, outputs off, servos hold"),
    Command(
        "SETI", "coil current set-point (slewed towards)",
        (_current("current_a", echo="target_current_a"),),
        reply="ack", needs_enable=True, current_arg="current_a",
    ),
    Command(
        "SETA", "magnet `idx` to an angle",
        (Arg("idx", "", None, 1, "n_servos"),
         _angle("angle_deg", label="angle{idx}_deg", echo="angle{idx}_deg")),
        reply="ack", needs_enable=True,
    ),
    Command(
        "SET", "current and both angles at once (one line per control tick); all-or-nothing",
        (_current("current_a", echo="target_current_a"),
         _angle("angle1_deg", echo="angle1_deg"),
         _angle("angle2_deg", echo="angle2_deg")),
        reply="ack", needs_enable=True, current_arg="current_a",
    ),
    Command(
        "ZERO", "the safe state: current 0 at once (not slewed), servos hold, stays enabled",
        reply="ack", ack_fixed=(("current_a", 0.0), ("target_current_a", 0.0)),
    ),
    Command("PING", "round trip; feeds the watchdog"),
    Command("STATUS", "telemetry", reply="status"),
    # issue 29: up to MAX_SERVOS servos and MAX_COILS coil channels, as many as the build
    # drives (n_servos, n_coils); the commands above address coil 1 and servos 1 and 2
    Command("CAPS", "the channels this firmware drives and its board's maxima", reply="caps"),
    Command(
        "SETC", "coil `channel`'s current set-point (slewed towards; its own I^2 t budget)",
        (Arg("channel", "", None, 1, "n_coils", echo="channel"),
         _current("current_a", echo="target_current_a")),
        reply="coil", needs_enable=True, current_arg="current_a", channel_arg="channel",
    ),
    Command(
        "SETV", "servos `first` .. `first` + 2 to three angles at once; all-or-nothing",
        (Arg("first", "", None, 1, "n_servos-2", echo="first"),
         _angle("angle_a_deg", echo="angle_a_deg"),
         _angle("angle_b_deg", echo="angle_b_deg"),
         _angle("angle_c_deg", echo="angle_c_deg")),
        reply="servos", needs_enable=True,
    ),
    Command("STATC", "coil `channel`'s telemetry (its thermal budget)",
            (Arg("channel", "", None, 1, "n_coils"),), reply="coilstatus"),
)
"""Every command the firmware understands, in the order of its table."""

BY_VERB: dict[str, Command] = {c.verb: c for c in COMMANDS}
"""The commands by verb."""

VERBS: tuple[str, ...] = tuple(c.verb for c in COMMANDS)
"""Verbs the firmware understands."""

MAX_ARGS = max(len(c.args) for c in COMMANDS)
"""Most arguments of any command."""


def command(verb: str) -> Command:
    """The command ``verb`` (KeyError if there is none)."""
    return BY_VERB[verb]


def sources() -> tuple[str, ...]:
    """Every firmware value a reply reports, in first-use order."""
    seen: dict[str, None] = {}
    for r in REPLIES.values():
        for f in r.fields:
            seen.setdefault(f.source)
    return tuple(seen)


# ----------------------------------------------------------------------------- generators
ROOT = Path(__file__).resolve().parent
HEADER = ROOT / "firmware" / "rig_commands.h"
PROTOCOL_MD = ROOT / "PROTOCOL.md"
BEGIN = "<!-- BEGIN generated by `python -m hardware.commands --write`: do not edit -->"
END = "<!-- END generated -->"


def _c_bound(b: Bound, per_unit: int) -> str:
    if isinstance(b, str):
        name, sign, off = bound_parts(b)
        return f"{{LIM_{name.upper()}, {sign}, {off * per_unit}}}"
    return f"{{LIM_NONE, 1, {round(b * per_unit)}}}"


def cpp_header(commands: tuple[Command, ...] = COMMANDS,
               replies: Mapping[str, Reply] = REPLIES,
               limits: tuple[Limit, ...] = LIMITS) -> str:
    """The firmware's command table (``rig_commands.h``), generated from the table."""
    srcs: dict[str, None] = {}
    for r in replies.values():
        for f in r.fields:
            srcs.setdefault(f.source)
    max_args = max(len(c.args) for c in commands)
    out = [
        "// rig_commands.h: the firmware's command table. GENERATED from hardware/commands.py by",
        "// `python -m hardware.commands --write`; do not edit (tests/hardware/test_hw_commands.py",
        "// checks that this file equals a fresh generation). C++11, no heap.",
        "#pragma once",
        "",
        "#include <stdint.h>",
        "",
        "// The tables live in flash on the AVR (RAM is 2 kB there): read them with rig::flash().",
        "#if defined(__AVR__)",
        "#include <avr/pgmspace.h>",
        "#include <string.h>",
        "#define RIG_FLASH PROGMEM",
        "#else",
        "#define RIG_FLASH",
        "#endif",
        "",
        "namespace rig {",
        "",
        "// A copy of a table entry (from flash on the AVR).",
        "template <class T>",
        "T flash(const T& entry) {",
        "#if defined(__AVR__)",
        "  T out;",
        "  memcpy_P(&out, &entry, sizeof out);",
        "  return out;",
        "#else",
        "  return entry;",
        "#endif",
        "}",
        "",
        "enum ErrorCode : uint8_t {",
        *[f"  ERR_{e.name} = {int(e)}," for e in ErrorCode],
        "};",
        "",
        "constexpr const char* ERROR_NAMES[] RIG_FLASH = {",
        '    "",',
        *[f'    "{e.name}",' for e in ErrorCode],
        "};",
        "",
        "enum Flag : uint8_t {",
        *[f"  FLAG_{b.name} = {int(b)},  // {FLAG_MEANINGS[b]}" for b in Flag],
        "};",
        "",
        "// Default limits, in the firmware's units (rig::Config starts from them).",
        *[f"constexpr int32_t DEFAULT_{lim.cpp.upper()} = {lim.default_fw};" for lim in limits],
        "",
        "// Channels the protocol addresses at most, and those the board's pins allow.",
        f"constexpr int PROTOCOL_MAX_SERVOS = {MAX_SERVOS};",
        f"constexpr int PROTOCOL_MAX_COILS = {MAX_COILS};",
        *_board_lines(),
        "",
        "enum Verb : uint8_t {",
        *[f"  VERB_{c.verb}," for c in commands],
        "  VERB_COUNT",
        "};",
        "enum Limit : uint8_t { LIM_NONE, "
        + ", ".join(f"LIM_{lim.name.upper()}" for lim in limits) + " };",
        "enum ArgKind : uint8_t { ARG_FIXED, ARG_INDEX };",
        "enum ReplyId : uint8_t { " + ", ".join(f"REPLY_{n.upper()}" for n in replies) + " };",
        "enum FieldKind : uint8_t { FIELD_TEXT, FIELD_INT, FIELD_FLAG, FIELD_FIXED };",
        "enum Source : uint8_t {",
        *[f"  SRC_{s.upper()}," for s in srcs],
        "};",
        "",
        "// A range end: sign * limit + value, or with LIM_NONE the value.",
        "struct Bound {",
        "  uint8_t limit;  // Limit",
        "  int8_t sign;",
        "  int16_t value;",
        "};",
        "struct ArgSpec {",
        "  uint8_t kind;      // ArgKind",
        "  uint8_t decimals;  // ARG_FIXED: held in units of 10^-decimals",
        "  Bound lo, hi;      // inclusive, in those units",
        "};",
        f"constexpr int MAX_ARGS = {max_args};",
        "struct CommandSpec {",
        "  const char* verb;",
        "  uint8_t first_arg;    // its arguments are ARGS[first_arg .. first_arg + nargs)",
        "  uint8_t nargs;",
        "  bool needs_enable;    // ERR 5 while disabled",
        "  int8_t current_arg;   // the argument setting the coil current (-1: none): ERR 6 if",
        "                        // non-zero during that coil's thermal trip",
        "  int8_t channel_arg;   // the argument naming that coil channel (-1: channel 1)",
        "  uint8_t reply;        // ReplyId",
        "};",
        "struct FieldSpec {",
        "  const char* key;  // \"key=\" before the value, \"\" for none",
        "  uint8_t kind;     // FieldKind",
        "  uint8_t decimals;",
        "  uint8_t source;   // Source",
        "};",
        "struct ReplySpec {",
        "  const FieldSpec* fields;",
        "  uint8_t n;",
        "};",
        "",
        "// A limit's value in the firmware's units (C: rig::Config).",
        "template <class C>",
        "int32_t limit_value(const C& cfg, uint8_t which) {",
        "  switch ((Limit)which) {",
        *[f"    case LIM_{lim.name.upper()}: return cfg.{lim.cpp};" for lim in limits],
        "    case LIM_NONE: break;",
        "  }",
        "  return 0;",
        "}",
        "",
        "// Index of each argument in its command's parsed values.",
    ]
    for c in commands:
        for i, a in enumerate(c.args):
            out.append(f"constexpr int {c.verb}_ARG_{a.name.upper()} = {i};")
    out += ["", "constexpr ArgSpec ARGS[] RIG_FLASH = {"]
    first: list[int] = []
    n = 0
    for c in commands:
        first.append(n)
        for a in c.args:
            kind = "ARG_INDEX" if a.decimals is None else "ARG_FIXED"
            out.append(f"    {{{kind}, {a.decimals or 0}, {_c_bound(a.lo, a.per_unit)}, "
                       f"{_c_bound(a.hi, a.per_unit)}}},  // {c.verb} {a.name}")
            n += 1
    out += ["};", "", "constexpr CommandSpec COMMANDS[VERB_COUNT] RIG_FLASH = {"]
    for c, k in zip(commands, first, strict=True):
        current = next((i for i, a in enumerate(c.args) if a.name == c.current_arg), -1)
        chan = next((i for i, a in enumerate(c.args) if a.name == c.channel_arg), -1)
        out.append(f"    {{\"{c.verb}\", {k}, {len(c.args)}, {str(c.needs_enable).lower()}, "
                   f"{current}, {chan}, REPLY_{c.reply.upper()}}},")
    out += ["};", ""]
    for r in replies.values():
        if not r.fields:
            continue
        out.append(f"constexpr FieldSpec {r.name.upper()}_FIELDS[] RIG_FLASH = {{")
        for f in r.fields:
            out.append(f"    {{\"{f.key}\", FIELD_{f.kind.upper()}, {f.decimals}, "
                       f"SRC_{f.source.upper()}}},")
        out.append("};")
    out.append("constexpr ReplySpec REPLIES[] RIG_FLASH = {")
    for r in replies.values():
        if r.fields:
            out.append(f"    {{{r.name.upper()}_FIELDS, {len(r.fields)}}},")
        else:
            out.append("    {nullptr, 0},")
    out += ["};", "", "}  // namespace rig", ""]
    return "\n".join(out)


def _board_lines(boards: tuple[Board, ...] = BOARDS) -> list[str]:
    out = []
    for k, b in enumerate(boards):
        cond = (f"#{'el' if k else ''}if defined({b.macro})" if b.macro else "#else")
        out += [cond,
                f"#define RIG_BOARD_NAME \"{b.name}\"  // {b.pins}",
                f"constexpr int BOARD_MAX_SERVOS = {b.max_servos};",
                f"constexpr int BOARD_MAX_COILS = {b.max_coils};"]
    return [*out, "#endif"]


def _range_text(a: Arg) -> str:
    lo, hi = a.bounds(LIMIT_DEFAULTS)
    if a.decimals is None and isinstance(a.hi, str):
        name, _, off = bound_parts(a.hi)
        top = f"`{name}`" + (f" {off:+d}".replace("+", "+ ").replace("-", "- ") if off else "")
        return f"{lo:g}..{top} ({lo:g}..{hi:g} by default), plain digits"
    if a.decimals is None:
        return f"`{lo:g}` or `{hi:g}`, plain digits" if hi == lo + 1 else f"{lo:g}..{hi:g}"
    return f"[{lo:g}, {hi:g}] {a.unit}, {a.decimals} decimal{'s' if a.decimals > 1 else ''}"


def protocol_tables(commands: tuple[Command, ...] = COMMANDS) -> str:
    """PROTOCOL.md's error and command tables (between its BEGIN/END markers)."""
    out = [
        BEGIN,
        "",
        "## Error codes",
        "",
        "| code | name            | meaning |",
        "|-----:|-----------------|---------|",
        *[f"| {int(e)}    | {e.name:<15} | {ERROR_MEANINGS[e]} |" for e in ErrorCode],
        "",
        "## Commands",
        "",
        "Ranges are the firmware's defaults (`rig::Config`, `FirmwareConfig`); the host driver",
        "checks the same ranges, with its own limits, before sending. ERR lists the errors a",
        "command itself can answer (besides 1, 2, 7 and 8, about the line).",
        "",
        "| command | needs ENABLE | arguments | reply | ERR | what it does |",
        "|---------|:---:|-----------|-------|-----|--------------|",
    ]
    for c in commands:
        usage = " ".join([c.verb, *[f"<{a.name}>" for a in c.args]])
        args = "; ".join(f"`{a.name}` {_range_text(a)}" for a in c.args) or "none"
        errs = ", ".join(str(int(e)) for e in c.errors)
        out.append(f"| `{usage}` | {'yes' if c.needs_enable else 'no'} | {args} | {c.reply} | "
                   f"{errs} | {c.doc} |")
    out += ["", "Replies, after `<seq> OK` (values in SI units on the host):", ""]
    for r in REPLIES.values():
        if not r.fields:
            out.append(f"* `{r.name}`: nothing.")
            continue
        parts = []
        for f in r.fields:
            what = f"<{f.name}>"
            parts.append(f"{f.key}={what}" if f.key else what)
        units = "; ".join(f"{f.name}: {_field_unit(f)}" for f in r.fields if _field_unit(f))
        out.append(f"* `{r.name}`: `{' '.join(parts)}`" + (f" ({units})." if units else "."))
    out += ["", END]
    return "\n".join(out)


def _field_unit(f: Field) -> str:
    if f.kind == "fixed":
        unit = "fraction" if f.unit == "1" else f.unit
        return f"{unit} with {f.decimals} decimal{'s' if f.decimals > 1 else ''}"
    if f.kind == "flag":
        return "0 or 1"
    if f.kind == "int" and f.per_si != 1:
        return f"integer in 1/{f.per_si} {f.unit}"
    return ""


def splice(text: str, tables: str) -> str:
    """``text`` (PROTOCOL.md) with the part between the markers replaced by ``tables``."""
    start, end = text.index(BEGIN), text.index(END) + len(END)
    return text[:start] + tables + text[end:]


def _shown(path: Path) -> str:
    return str(path.relative_to(ROOT.parent)) if path.is_relative_to(ROOT.parent) else str(path)


def main(argv: list[str] | None = None) -> int:
    """``--write`` regenerates ``rig_commands.h`` and PROTOCOL.md's tables; ``--check``
    exits 1 if either differs from a fresh generation."""
    ap = argparse.ArgumentParser(prog="python -m hardware.commands", description=main.__doc__)
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--write", action="store_true")
    mode.add_argument("--check", action="store_true")
    ns = ap.parse_args(argv)
    doc = PROTOCOL_MD.read_text(encoding="utf-8")
    want = {HEADER: cpp_header(), PROTOCOL_MD: splice(doc, protocol_tables())}
    stale = [p for p, text in want.items()
             if not p.exists() or p.read_text(encoding="utf-8") != text]
    if ns.write:
        for p in stale:
            p.write_text(want[p], encoding="utf-8")
            print(f"wrote {_shown(p)}")
        return 0
    for p in stale:
        print(f"{_shown(p)} differs from hardware/commands.py "
              "(run python -m hardware.commands --write)")
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
