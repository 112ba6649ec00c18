"""Line protocol between the host and the rig firmware (see ``hardware/PROTOCOL.md``).

Every line is ASCII, ``\\n`` terminated, and ends in ``*LLXXXX``: ``LL`` two uppercase hex
digits of the number of bytes before the ``*`` (the body's length), ``XXXX`` four uppercase
hex digits of a CRC-16/CCITT-FALSE (polynomial 0x1021, init 0xFFFF, no reflection, no final
xor) over every byte before them (the body, ``*`` and ``LL``). The CRC detects every error
burst up to 16 bits (so every single-byte substitution); the length catches every deletion
or insertion of a byte, which the CRC alone let through with a probability of about 2^-16
(protocol 2: 3 of 184,383 single-byte deletions of frames recorded from real runs passed,
and the firmware applied them until the host's ack check resent). What else slips through
is caught by the host comparing each acknowledgement with its command
(:mod:`hardware.driver`). This module only frames and parses; it has no I/O and no clock.

Examples
--------
>>> encode_command(7, "SETI", "-0.350")
b'7 SETI -0.350*0D2D32\\n'
>>> decode_line(b"7 OK 0.000 -0.350 90.0 90.0*1B2DEC")
Ok(seq=7, values=('0.000', '-0.350', '90.0', '90.0'))
>>> parser = LineParser()
>>> parser.feed(b"garbage\\n7 OK*04B")
[]
>>> parser.feed(b"258\\n")
[Ok(seq=7, values=())]
>>> parser.bad_frame
1
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

# the commands and their error codes are declared in hardware.commands (re-exported here);
# this module only frames and parses lines
from hardware.commands import VERBS as VERBS
from hardware.commands import ErrorCode as ErrorCode

PROTOCOL_VERSION = 3
"""Protocol version the host speaks; the banner and HELLO report the firmware's.

2: CRC-16 (``*XXXX``) instead of CRC-8, and actuation acks carry the target current too
(``<seq> OK <applied_a> <target_a> <angle1_deg> <angle2_deg>``) so the host can check that
the values applied are the values it sent. 3: the body's length before the CRC
(``*LLXXXX``), so that no deleted or inserted byte passes."""

LEN_DIGITS = 2
"""Hex digits of the body's length after ``*``."""

CRC_DIGITS = 4
"""Hex digits of the checksum after the length."""

TRAILER = 1 + LEN_DIGITS + CRC_DIGITS
"""Bytes of ``*LLXXXX`` at the end of every line."""

SEQ_MODULO = 65536
"""Sequence numbers are decimal 0..65535 and wrap to 0."""

DEVICE_MAX_LINE = 64
"""Longest line (bytes, without the ``\\n``) the firmware accepts; longer ones get ERR 7."""

HOST_MAX_LINE = 160
"""Longest line the host parser keeps; the longest firmware reply (STATUS) is about 90."""

RESET_CAUSES = ("power", "external", "watchdog", "brownout", "software")
"""Values of ``reset=`` in the boot banner."""

class ProtocolError(ValueError):
    """A line that cannot be decoded (the parser counts and drops these; never user-facing)."""

    def __init__(self, kind: str, line: bytes):
        self.kind = kind
        super().__init__(f"{kind}: {line[:80]!r}")


def _crc16_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
        table.append(crc)
    return tuple(table)


_CRC16_TABLE = _crc16_table()


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (poly 0x1021, init 0xFFFF, no reflection, no xor-out).

    Table-driven; the firmware computes the same bit by bit.

    >>> hex(crc16(b"123456789"))
    '0x29b1'
    """
    crc = 0xFFFF
    table = _CRC16_TABLE
    for byte in data:
        crc = ((crc << 8) & 0xFFFF) ^ table[(crc >> 8) ^ byte]
    return crc


def frame(raw: bytes) -> bytes:
    """``raw`` (a body's bytes) with its ``*LLXXXX``, without the ``\\n``."""
    if len(raw) > 0xFF:
        raise ValueError(f"body of {len(raw)} bytes: at most 255")
    head = raw + b"*%02X" % len(raw)
    return head + b"%04X" % crc16(head)


def encode_line(body: str) -> bytes:
    """Append ``*LLXXXX`` and ``\\n`` to a message body (ASCII, without terminator)."""
    return frame(body.encode("ascii")) + b"\n"


def next_seq(seq: int) -> int:
    """The sequence number after ``seq`` (wraps 65535 -> 0)."""
    return (seq + 1) % SEQ_MODULO


def encode_command(seq: int, verb: str, *args: str) -> bytes:
    """Encode a host command, e.g. ``encode_command(3, "SETA", "1", "90.0")``."""
    if not 0 <= seq < SEQ_MODULO:
        raise ValueError(f"seq {seq} outside 0..65535")
    return encode_line(" ".join((str(seq), verb, *args)))


@dataclass(frozen=True)
class Command:
    """A host-to-device command line ``<seq> <VERB> [args]``."""

    seq: int
    verb: str
    args: tuple[str, ...] = ()
    raw: str = field(default="", compare=False, repr=False)


@dataclass(frozen=True)
class Ok:
    """``<seq> OK [values]``: the command was executed."""

    seq: int
    values: tuple[str, ...] = ()
    raw: str = field(default="", compare=False, repr=False)


@dataclass(frozen=True)
class Err:
    """``<seq> ERR <code> <name>``; ``seq`` is None for ``! ERR`` (no readable seq)."""

    seq: int | None
    code: int
    name: str
    raw: str = field(default="", compare=False, repr=False)


@dataclass(frozen=True)
class Banner:
    """``READY <fw_name> <fw_version> proto=<n> reset=<cause>``, sent once after each boot."""

    fw_name: str
    fw_version: str
    protocol: int | str  # the text of ``proto=`` when it is not a number
    reset_cause: str
    raw: str = field(default="", compare=False, repr=False)


@dataclass(frozen=True)
class Event:
    """An unsolicited ``! <NAME> [args]`` line such as ``! WDT`` or ``! THERMAL``."""

    name: str
    args: tuple[str, ...] = ()
    raw: str = field(default="", compare=False, repr=False)


Message = Command | Ok | Err | Banner | Event


def _parse_seq(token: str) -> int | None:
    if not (1 <= len(token) <= 5 and token.isascii() and token.isdigit()):
        return None
    value = int(token)
    return value if value < SEQ_MODULO else None


def decode_line(line: bytes) -> Message:
    """Decode one line (without ``\\n``; a trailing ``\\r`` is ignored).

    Raises
    ------
    ProtocolError
        ``kind`` is ``"no_checksum"``, ``"bad_checksum"`` or ``"malformed"``.
    """
    if line.endswith(b"\r"):
        line = line[:-1]
    star = len(line) - TRAILER
    if star < 0 or line[star] != 0x2A:  # "*"
        raise ProtocolError("no_checksum", line)
    hex_digits = line[star + 1 :]
    if any(c not in b"0123456789ABCDEF" for c in hex_digits):
        raise ProtocolError("no_checksum", line)
    body = line[:star]
    if (int(hex_digits[:LEN_DIGITS], 16) != len(body)
            or crc16(line[: star + 1 + LEN_DIGITS]) != int(hex_digits[LEN_DIGITS:], 16)):
        raise ProtocolError("bad_checksum", line)
    if any(c < 0x20 or c > 0x7E for c in body):
        raise ProtocolError("malformed", line)
    text = body.decode("ascii")
    tokens = [t for t in text.split(" ") if t]
    try:
        return _decode_tokens(tokens, text)
    except (ValueError, IndexError):
        raise ProtocolError("malformed", line) from None


def _decode_tokens(tokens: list[str], text: str) -> Message:
    head = tokens[0]
    if head == "READY":
        kv = dict(t.split("=", 1) for t in tokens[3:] if "=" in t)
        # an unreadable version is still a banner (the host then names what it got)
        proto = kv.get("proto", "?")
        protocol: int | str = int(proto) if proto.isascii() and proto.isdigit() else proto
        return Banner(tokens[1], tokens[2], protocol, kv.get("reset", "?"), raw=text)
    if head == "!":
        if tokens[1] == "ERR":
            return Err(None, int(tokens[2]), tokens[3] if len(tokens) > 3 else "", raw=text)
        return Event(tokens[1], tuple(tokens[2:]), raw=text)
    seq = _parse_seq(head)
    if seq is None:
        raise ValueError("bad seq")
    kind = tokens[1]
    if kind == "OK":
        return Ok(seq, tuple(tokens[2:]), raw=text)
    if kind == "ERR":
        return Err(seq, int(tokens[2]), tokens[3] if len(tokens) > 3 else "", raw=text)
    if kind.isalpha() and kind.isupper():
        return Command(seq, kind, tuple(tokens[2:]), raw=text)
    raise ValueError("bad kind")


class LineParser:
    """Incremental splitter and decoder for a byte stream.

    Keeps its own buffer, so partial lines, lost bytes and garbage only cost the line they
    hit: the parser resynchronises at the next ``\\n``. Lines without a checksum, with a bad
    checksum, malformed or longer than ``max_line`` are counted and dropped; ``feed`` never
    raises.

    Parameters
    ----------
    max_line : int
        Longest line kept, in bytes; longer lines are discarded up to their ``\\n`` so the
        buffer stays bounded.
    on_line : callable, optional
        Called as ``on_line(raw_line, message_or_None)`` for every complete line, good or bad
        (used for traces).
    """

    def __init__(
        self,
        max_line: int = HOST_MAX_LINE,
        on_line: Callable[[bytes, Message | None], None] | None = None,
    ):
        self.max_line = max_line
        self.on_line = on_line
        self._buf = bytearray()
        self._skipping = False  # inside an over-long line: drop until the next '\n'
        self.lines_ok = 0
        self.no_checksum = 0
        self.bad_checksum = 0
        self.malformed = 0
        self.overlong = 0
        self.empty = 0

    @property
    def bad_frame(self) -> int:
        """Dropped lines of every kind except empty ones."""
        return self.no_checksum + self.bad_checksum + self.malformed + self.overlong

    @property
    def buffered(self) -> int:
        """Bytes of an unterminated line currently held."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget any partial line (after reopening a port)."""
        self._buf.clear()
        self._skipping = False

    def feed(self, data: bytes) -> list[Message]:
        """Add bytes; return the messages of every line completed by them, in order."""
        out: list[Message] = []
        start = 0
        while True:
            nl = data.find(b"\n", start)
            chunk = data[start:] if nl < 0 else data[start:nl]
            if not self._skipping:
                if len(self._buf) + len(chunk) > self.max_line:
                    self._skipping = True
                    self._buf.clear()
                    self.overlong += 1
                else:
                    self._buf += chunk
            if nl < 0:
                return out
            if self._skipping:
                self._skipping = False
                if self.on_line:
                    self.on_line(b"<overlong line dropped>", None)
            else:
                line = bytes(self._buf)
                self._buf.clear()
                msg = self._decode(line)
                if msg is not None:
                    out.append(msg)
            start = nl + 1

    def _decode(self, line: bytes) -> Message | None:
        if line in (b"", b"\r"):
            self.empty += 1
            return None
        try:
            msg = decode_line(line)
        except ProtocolError as exc:
            if exc.kind == "bad_checksum":
                self.bad_checksum += 1
            elif exc.kind == "no_checksum":
                self.no_checksum += 1
            else:
                self.malformed += 1
            msg = None
        else:
            self.lines_ok += 1
        if self.on_line:
            self.on_line(line, msg)
        return msg
