"""Framing, checksum and the incremental line parser (with hypothesis fuzzing)."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware.line_protocol import (
    HOST_MAX_LINE,
    VERBS,
    Banner,
    Command,
    Err,
    Event,
    LineParser,
    Ok,
    ProtocolError,
    crc16,
    decode_line,
    encode_command,
    encode_line,
    next_seq,
)


def test_crc16_check_value_and_known_lines():
    # 0x29B1 is the published check value of CRC-16/CCITT-FALSE over "123456789".
    assert crc16(b"123456789") == 0x29B1
    assert crc16(b"") == 0xFFFF
    assert encode_command(7, "SETI", "-0.350") == b"7 SETI -0.350*0D2D32\n"
    # the length (5 bytes before "*") in two hex digits, then the CRC over all before it
    assert encode_line("! WDT") == b"! WDT*05%04X\n" % crc16(b"! WDT*05")


def test_seq_wraps_and_is_range_checked():
    assert next_seq(65535) == 0
    assert next_seq(41) == 42
    with pytest.raises(ValueError):
        encode_command(65536, "PING")


@pytest.mark.parametrize(
    ("body", "expected"),
    [
        ("12 OK", Ok(12, ())),
        ("12 OK 0.000 90.0 45.5", Ok(12, ("0.000", "90.0", "45.5"))),
        ("3 ERR 4 OUT_OF_RANGE", Err(3, 4, "OUT_OF_RANGE")),
        ("! ERR 8 BAD_FRAME", Err(None, 8, "BAD_FRAME")),
        ("! WDT", Event("WDT")),
        ("READY fmrig 3.0.0 proto=3 reset=watchdog therm=0.000",
         Banner("fmrig", "3.0.0", 3, "watchdog")),
        ("READY fmrig 2.0.0 proto=x reset=power", Banner("fmrig", "2.0.0", "x", "power")),
        ("65535 SET 1.000 90.0 0.0", Command(65535, "SET", ("1.000", "90.0", "0.0"))),
    ],
)
def test_decode_each_kind(body, expected):
    msg = decode_line(encode_line(body).rstrip(b"\n"))
    assert msg == expected
    assert msg.raw == body


@pytest.mark.parametrize(
    ("line", "kind"),
    [
        (b"1 OK", "no_checksum"),
        (b"1 OK*bc06", "no_checksum"),  # lowercase hex is not the format
        (b"1 OK*BC0", "no_checksum"),
        (b"1 OK*E7", "no_checksum"),  # protocol 1's CRC-8 is not a frame any more
        (b"1 OK*04137C", "bad_checksum"),
        (encode_line("99999 OK").rstrip(b"\n"), "malformed"),  # seq > 65535
        (encode_line("1").rstrip(b"\n"), "malformed"),
        (encode_line("READY fmrig").rstrip(b"\n"), "malformed"),
    ],
)
def test_decode_rejects(line, kind):
    with pytest.raises(ProtocolError) as info:
        decode_line(line)
    assert info.value.kind == kind


def test_parser_partial_lines_crlf_and_counters():
    p = LineParser()
    line = encode_line("5 OK 1.000 90.0 90.0")
    assert p.feed(line[:4]) == []
    assert p.buffered == 4
    assert p.feed(line[4:]) == [Ok(5, ("1.000", "90.0", "90.0"))]
    assert p.feed(encode_line("6 OK")[:-1] + b"\r\n") == [Ok(6)]
    assert p.feed(b"1 OK*04AF7B\nno star\n\n") == []
    assert (p.bad_checksum, p.no_checksum, p.empty, p.lines_ok) == (1, 1, 1, 2)


def test_parser_overlong_line_is_dropped_and_buffer_bounded():
    p = LineParser(max_line=40)
    assert p.feed(b"x" * 100) == []
    assert p.buffered == 0
    assert p.feed(b"y" * 100 + b"\n" + encode_line("7 OK")) == [Ok(7)]
    assert p.overlong == 1


def test_parser_trace_sees_every_line():
    seen = []
    p = LineParser(on_line=lambda raw, msg: seen.append((raw, msg)))
    p.feed(b"junk\n" + encode_line("! WDT"))
    assert seen[0] == (b"junk", None)
    assert seen[1][1] == Event("WDT")


# ---------------------------------------------------------------- fuzzing
@st.composite
def valid_lines(draw) -> tuple[bytes, object]:
    seq = draw(st.integers(0, 65535))
    kind = draw(st.sampled_from(["cmd", "ok", "err", "event", "banner"]))
    num = st.floats(-999, 999, allow_nan=False).map(lambda x: f"{x:.3f}")
    if kind == "cmd":
        verb = draw(st.sampled_from(VERBS))
        args = tuple(draw(st.lists(num, max_size=3)))
        return encode_command(seq, verb, *args), Command(seq, verb, args)
    if kind == "ok":
        vals = tuple(draw(st.lists(num, max_size=4)))
        return encode_line(" ".join((str(seq), "OK", *vals))), Ok(seq, vals)
    if kind == "err":
        code = draw(st.integers(1, 8))
        return encode_line(f"{seq} ERR {code} SOME_NAME"), Err(seq, code, "SOME_NAME")
    if kind == "event":
        return encode_line("! WDT"), Event("WDT")
    return encode_line("READY fmrig 3.0.0 proto=3 reset=power"), Banner(
        "fmrig", "3.0.0", 3, "power"
    )


garbage = st.binary(max_size=2 * HOST_MAX_LINE)


@settings(max_examples=150, deadline=None)
@given(
    segments=st.lists(st.one_of(valid_lines(), garbage), max_size=25),
    cuts=st.lists(st.integers(0, 10_000), max_size=20),
)
def test_fuzz_every_intact_line_is_recovered(segments, cuts):
    stream = bytearray()
    expected = []
    for seg in segments:
        if isinstance(seg, tuple):
            stream += seg[0]
            expected.append(seg[1])
        else:
            stream += seg + b"\n"  # garbage ends its own line, so the next valid one is intact
    data = bytes(stream)
    points = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    p = LineParser()
    got = []
    for a, b in zip(points, points[1:], strict=False):
        got += p.feed(data[a:b])
        assert p.buffered <= p.max_line
    # Garbage could in principle decode by chance, so ask for a subsequence, in order.
    it = iter(got)
    missing = [m for m in expected if not any(m == g for g in it)]
    assert missing == []
    assert p.buffered == 0


@settings(max_examples=100, deadline=None)
@given(chunks=st.lists(st.binary(max_size=300), max_size=20))
def test_fuzz_random_bytes_never_raise(chunks):
    p = LineParser()
    for c in chunks:
        for msg in p.feed(c):
            assert isinstance(msg, Command | Ok | Err | Event | Banner)
        assert p.buffered <= p.max_line
    # After any garbage, a newline resynchronises the next line.
    assert p.feed(b"\n" + encode_line("9 OK")) == [Ok(9)]


@settings(max_examples=100, deadline=None)
@given(line=valid_lines(), pos=st.integers(0, 200), bit=st.integers(0, 7))
def test_fuzz_single_bit_flip_is_detected(line, pos, bit):
    raw = bytearray(line[0])
    pos %= len(raw) - 1  # any byte but the '\n'
    raw[pos] ^= 1 << bit
    p = LineParser()
    out = p.feed(bytes(raw) + encode_line("1 OK"))
    # CRC-16 catches every single-bit error: the damaged line never decodes as anything.
    if raw.count(b"\n") == 1:
        assert out == [Ok(1)]
    else:  # the flip made a '\n': the halves are dropped, the next line still arrives
        assert out[-1] == Ok(1)
        assert line[1] not in out[:-1]


# ---------------------------------------------------------------- issue 18: deletions
def _recorded_frames() -> list[bytes]:
    """Every intact frame of the shared test vectors (commands the host sent, replies and
    banners the firmware sent), plus full-length actuation lines."""
    import json
    from pathlib import Path

    vectors = Path(__file__).resolve().parents[2] / "hardware" / "testvectors"
    cases = json.loads((vectors / "protocol_vectors.json").read_text())
    frames = set()
    for case in cases:
        for step in case["steps"]:
            lines = step["expect"] + step.get("rx", "").split("\n")
            for line in lines:
                raw = line.encode("latin-1").rstrip(b"\r")
                try:
                    decode_line(raw)
                except ProtocolError:
                    continue
                frames.add(raw)
    for seq, args in ((65535, ("-1.999", "179.9", "0.1")), (12, ("0.956", "12.7", "127.0"))):
        frames.add(encode_command(seq, "SET", *args).rstrip(b"\n"))
    return sorted(frames)


FRAMES = _recorded_frames()


def _accepted(raw: bytes) -> bool:
    try:
        decode_line(raw)
    except ProtocolError:
        return False
    return True


def test_no_single_byte_deletion_or_substitution_of_a_recorded_frame_is_accepted():
    """Protocol 1's CRC-8 let 0.28 % of deletions through (``12.7`` -> ``127.0`` deg). Every
    deletion and every substitution (all 255 other byte values, at every position) of every
    recorded frame must fail the host's check (substitutions on every 4th frame, for time)."""
    assert len(FRAMES) > 100
    n_del = n_sub = 0
    bad = []
    for k, raw in enumerate(FRAMES):
        for i in range(len(raw)):
            n_del += 1
            if _accepted(raw[:i] + raw[i + 1 :]):
                bad.append(("delete", raw, i))
            for b in range(256 if k % 4 == 0 else 0):
                if b == raw[i]:
                    continue
                n_sub += 1
                if _accepted(raw[:i] + bytes([b]) + raw[i + 1 :]):
                    bad.append(("substitute", raw, i, b))
    print(f"{len(FRAMES)} frames: {n_del} deletions, {n_sub} substitutions, {len(bad)} accepted")
    assert bad == []
    assert n_del > 2000 and n_sub > 250_000


def test_the_firmware_applies_no_damaged_command():
    """The same on the device side: a damaged command line is never answered OK."""
    from hardware.emulator_core import FirmwareEmulator

    cmds = [f for f in FRAMES if isinstance(decode_line(f), Command)]
    assert len(cmds) > 30
    emu = FirmwareEmulator()
    emu.tick_ms(0)
    emu.feed(encode_command(1, "ENABLE"))
    applied = 0
    for raw in cmds:
        for i in range(len(raw)):
            flipped = raw[:i] + bytes([raw[i] ^ 0x01]) + raw[i + 1 :]
            for damaged in (raw[:i] + raw[i + 1 :], flipped):
                out = emu.feed(damaged + b"\n")
                applied += b" OK" in out
        emu.feed(encode_command(2, "ENABLE"))  # feeds the watchdog (time stands still anyway)
    assert applied == 0


def test_the_deletion_test_would_catch_protocol_1():
    """The same deletions under protocol 1's CRC-8 framing (``*XX``): some pass, as the
    adversarial client found (0.28 %), so the test above can fail."""

    def crc8(data: bytes) -> int:  # CRC-8/SMBUS, protocol 1
        crc = 0
        for byte in data:
            crc ^= byte
            for _ in range(8):
                crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        return crc

    def accepted_v1(raw: bytes) -> bool:
        star = raw.rfind(b"*")
        if star != len(raw) - 3 or any(c not in b"0123456789ABCDEF" for c in raw[star + 1 :]):
            return False
        return crc8(raw[:star]) == int(raw[star + 1 :], 16)

    n = accepted = 0
    for raw in FRAMES:
        body = raw[: raw.rindex(b"*")]
        v1 = body + b"*%02X" % crc8(body)
        for i in range(len(v1)):
            n += 1
            accepted += accepted_v1(v1[:i] + v1[i + 1 :])
    print(f"protocol 1 framing: {accepted} of {n} single-byte deletions accepted")
    assert 0.001 < accepted / n < 0.01


# ---------------------------------------------------------------- issue 24: the length field
def _deletions_passing_crc16_alone(limit: int) -> list[tuple[bytes, bytes]]:
    """SET lines (as the rig's control loop sends, seq and values varied) with a single-byte
    deletion whose CRC-16 still holds under protocol 2's framing (``*XXXX``): the 2^-16 that
    let 3 of 184,383 deletions of frames recorded from real runs through."""
    found = []
    for seq in range(1, 60000):
        body = b"%d SET %.3f %.1f %.1f" % (seq, (seq % 4001 - 2000) / 1000, seq % 1801 / 10,
                                           (seq * 7) % 1801 / 10)
        v2 = body + b"*%04X" % crc16(body)
        for i in range(len(body)):
            cut = v2[:i] + v2[i + 1 :]
            if crc16(cut[:-5]) == int(cut[-4:], 16):
                found.append((body, i))
        if len(found) >= limit:
            break
    return [(b, i) for b, i in found]


def test_a_deleted_byte_never_passes_the_frame_check():
    """Protocol 2's CRC-16 alone lets a deletion through now and then (found here by search:
    the line parses, with another value, and the firmware applied it until the ack check
    resent). With the length in the frame (``*LLXXXX``), the same deletions (and every
    deletion of every such line) fail on the host and are never answered OK by the
    firmware, before any command is applied."""
    from hardware.emulator_core import FirmwareEmulator
    from hardware.line_protocol import frame

    hits = _deletions_passing_crc16_alone(3)
    assert len(hits) == 3, "no deletion passing CRC-16 alone: the search cannot show the gap"
    emu = FirmwareEmulator()
    emu.tick_ms(0)
    emu.feed(encode_command(1, "ENABLE"))
    t = 0
    for body, i in hits:
        v3 = frame(body)
        for j in range(len(v3)):  # every deletion, the CRC-16 one included
            cut = v3[:j] + v3[j + 1 :]
            with pytest.raises(ProtocolError):
                decode_line(cut)
            t += 1  # a tick per line: the firmware answers two damaged lines per tick
            emu.tick_ms(t)
            out = emu.feed(cut + b"\n")
            assert b" OK" not in out and (b"ERR 1" in out or b"ERR 8" in out), (cut, out)
            emu.feed(encode_command(2, "PING"))  # feeds the command watchdog
        assert emu.current_a == 0.0 and emu.state()["target_current_a"] == 0.0
        print(f"{body!r}: deleting byte {i} passes CRC-16 alone; every deletion caught now")


def test_the_protocol_documents_examples_are_valid_version_3_frames():
    """Every example line of PROTOCOL.md (``-> `` sent, ``<- `` received) but the deliberate
    garbage is a valid frame of this protocol, length and CRC included."""
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "hardware" / "PROTOCOL.md").read_text()
    block = doc.split("## Examples", 1)[1].split("```")[1]
    lines = [ln[3:] for ln in block.splitlines() if ln[:3] in ("-> ", "<- ")]
    frames = [ln for ln in lines if ln != "hello world"]
    assert len(frames) >= 25
    for ln in frames:
        decode_line(ln.encode("ascii"))  # raises on a stale checksum or length
