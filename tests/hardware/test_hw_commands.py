"""The command table (hardware/commands.py) against every place that speaks the commands.

The driver and the emulator derive from the table at run time; the firmware's table
(rig_commands.h) and PROTOCOL.md's tables are generated from it and must equal a fresh
generation; the firmware's and the emulator's per-verb handlers must cover it; the protocol
test vectors are checked against it. Each check is shown to fail on a table changed in a copy.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
from pathlib import Path

import pytest
from firmware_port import FirmwarePort  # tests/ is on sys.path (tests/conftest.py)

import hardware.commands as commands
import hardware.emulator_core as core
from hardware.commands import (
    COMMANDS,
    LIMITS,
    REPLIES,
    VERBS,
    Command,
    ErrorCode,
    cpp_header,
    protocol_tables,
    splice,
)
from hardware.driver import RigDriver
from hardware.emulator_core import FirmwareConfig, FirmwareEmulator, _parse_fixed, _parse_uint
from hardware.line_protocol import Command as CommandLine
from hardware.line_protocol import Err, Ok, ProtocolError, decode_line
from sandbox.errors import ParameterError

ROOT = Path(__file__).resolve().parents[2]
FW = ROOT / "hardware" / "firmware"
VECTORS = json.loads((ROOT / "hardware" / "testvectors" / "protocol_vectors.json").read_text())


def _with_arg(cmds: tuple[Command, ...], verb: str, arg: str, **change) -> tuple[Command, ...]:
    """A copy of the table with one argument of one command changed."""
    out = []
    for c in cmds:
        if c.verb == verb:
            args = tuple(dataclasses.replace(a, **change) if a.name == arg else a
                         for a in c.args)
            c = dataclasses.replace(c, args=args)
        out.append(c)
    return tuple(out)


# a range changed in a copy of the table: |I| <= 2.5 A instead of the current limit
WIDER = _with_arg(COMMANDS, "SETI", "current_a", lo=-2.5, hi=2.5)


# ------------------------------------------------------------------ generated files
def test_generated_firmware_table_and_protocol_tables_are_fresh():
    assert commands.HEADER.read_text() == cpp_header()
    doc = commands.PROTOCOL_MD.read_text()
    assert splice(doc, protocol_tables()) == doc
    assert commands.main(["--check"]) == 0


def test_a_changed_table_makes_the_generated_files_stale(tmp_path, monkeypatch, capsys):
    assert cpp_header(WIDER) != commands.HEADER.read_text()
    assert "{LIM_NONE, 1, 2500}" in cpp_header(WIDER)  # the range is in the firmware's table
    doc = commands.PROTOCOL_MD.read_text()
    assert splice(doc, protocol_tables(WIDER)) != doc
    assert "[-2.5, 2.5] A" in protocol_tables(WIDER)
    # --check reports a checked-in file edited by hand (here: a range in the header)
    header = tmp_path / "rig_commands.h"
    header.write_text(commands.HEADER.read_text().replace(
        "{LIM_N_SERVOS, 1, 0}}", "{LIM_N_SERVOS, 1, 1}}"))  # SETA idx <= n_servos
    monkeypatch.setattr(commands, "HEADER", header)
    assert commands.main(["--check"]) == 1
    assert "differs from hardware/commands.py" in capsys.readouterr().out


def test_firmware_defaults_come_from_the_table():
    header = (FW / "rig_core.h").read_text()
    for lim in LIMITS:
        assert f"{lim.cpp} = DEFAULT_{lim.cpp.upper()};" in header
        assert f"DEFAULT_{lim.cpp.upper()} = {lim.default_fw};" in cpp_header()
    cfg = FirmwareConfig()
    assert {lim.name: getattr(cfg, lim.name) for lim in LIMITS} == commands.LIMIT_DEFAULTS


gxx = shutil.which("g++")


@pytest.mark.skipif(gxx is None, reason="g++ not installed")
def test_a_command_without_a_firmware_handler_does_not_compile(tmp_path):
    """rig_core.cpp's per-verb switch and its reply values cover the generated enums (no
    default case, -Werror): a verb or a reply value added to the table alone fails."""
    def compiles(header: str) -> subprocess.CompletedProcess:
        (tmp_path / "rig_commands.h").write_text(header)
        for name in ("rig_core.h", "rig_core.cpp"):
            shutil.copy(FW / name, tmp_path / name)
        return subprocess.run(
            [gxx, "-std=c++11", "-Wall", "-Wextra", "-Werror", "-fsyntax-only",
             str(tmp_path / "rig_core.cpp")], capture_output=True, text=True)

    assert compiles(cpp_header()).returncode == 0
    extra = (*COMMANDS, Command("FOO", "a new command"))
    res = compiles(cpp_header(extra))
    assert res.returncode != 0 and "VERB_FOO" in res.stderr
    replies = dict(REPLIES)
    replies["status"] = dataclasses.replace(
        REPLIES["status"],
        fields=(*REPLIES["status"].fields, commands.Field("t", "temp", "int", "temp_c")))
    res = compiles(cpp_header(replies=replies))
    assert res.returncode != 0 and "SRC_TEMP_C" in res.stderr


# ------------------------------------------------------------------ emulator
def test_the_emulator_has_one_handler_per_command_and_every_reply_value():
    handlers = {name[4:].upper() for name in vars(FirmwareEmulator) if name.startswith("_on_")}
    assert handlers == set(VERBS)
    assert set(FirmwareEmulator()._sources()) == set(commands.sources())


def test_the_emulator_follows_the_table(monkeypatch):
    """The emulator's argument ranges are the table's: widen one in the table and 2.5 A is
    accepted, which the vectors' exact bytes then refuse."""
    emu = FirmwareEmulator()
    emu.tick_ms(0)
    emu.feed(b"1 ENABLE*08B556\n")
    assert b"ERR 4 OUT_OF_RANGE" in emu.feed(_line(2, "SETI", "2.5"))
    monkeypatch.setattr(core, "BY_VERB", {c.verb: c for c in WIDER})
    wide = FirmwareEmulator()
    wide.tick_ms(0)
    wide.feed(b"1 ENABLE*08B556\n")
    assert b"OK 0.000 2.500" in wide.feed(_line(2, "SETI", "2.5"))


def _line(seq: int, verb: str, *args: str) -> bytes:
    from hardware.line_protocol import encode_command

    return encode_command(seq, verb, *args)


# ------------------------------------------------------------------ driver
def test_the_driver_sends_every_command_of_the_table():
    port = FirmwarePort()
    drv = RigDriver(port, clock=lambda: 0.0)
    drv.wait_banner()
    info = drv.hello()
    assert (info.fw_name, info.protocol, info.current_limit_a, info.watchdog_s) == (
        "fmrig", 3, 2.0, 0.25)
    drv.enable()
    assert drv.set_current(-0.35).target_current_a == -0.35
    assert drv.set_angle(2, 45.0).angle2_deg == 45.0
    assert drv.set_all(0.2, (10.5, 170.0)).angle1_deg == 10.5
    drv.ping()
    st = drv.status()
    assert st["target_current_a"] == 0.2 and st["enabled"] is True
    assert list(st) == ["current_a", "target_current_a", "angle1_deg", "angle2_deg",
                        "enabled", "watchdog_tripped", "thermal_tripped",
                        "thermal_budget_used", "flags", "uptime_s"]
    assert drv.zero().target_current_a == 0.0
    drv.disable()
    # the N-channel commands (issue 29), on a firmware with 5 servos and 3 coil channels
    many = FirmwarePort(FirmwareEmulator(FirmwareConfig(n_servos=5, n_coils=3)))
    drv5 = RigDriver(many, clock=lambda: 0.0)
    drv5.wait_banner()
    assert drv5.caps()["n_servos"] == 5 and (drv5.n_servos, drv5.n_coils) == (5, 3)
    drv5.enable()
    assert drv5.set_coil(3, 0.4)["target_current_a"] == 0.4
    assert drv5.set_servos(3, (10.0, 20.0, 30.0))["angle_c_deg"] == 30.0
    assert drv5.coil_status(3)["target_current_a"] == 0.4
    assert set(port.verbs()) | set(many.verbs()) == set(VERBS)  # a command added needs a method
    assert drv.ack_mismatches == 0 and drv.bad_lines_received == 0


def test_the_driver_checks_and_formats_arguments_from_the_table(monkeypatch):
    seti = commands.command("SETI")
    assert seti.encode({"current_a": 1.5}, commands.LIMIT_DEFAULTS) == ("1.500",)
    with pytest.raises(ParameterError) as info:
        seti.encode({"current_a": 2.5}, commands.LIMIT_DEFAULTS)
    assert str(info.value) == "current_a = 2.5 A is invalid: allowed [-2, 2] A"
    with pytest.raises(ParameterError, match=r"^idx = 3 is invalid: allowed an integer in "
                                             r"\[1, 2\]$"):
        commands.command("SETA").encode({"idx": 3, "angle_deg": 1.0}, commands.LIMIT_DEFAULTS)
    # the driver follows the table: with the wider range in the table the host lets 2.5 A
    # through to the firmware (whose own table still refuses it)
    monkeypatch.setattr(commands, "BY_VERB", {c.verb: c for c in WIDER})
    port = FirmwarePort()
    drv = RigDriver(port, clock=lambda: 0.0, retries=0)
    drv.wait_banner()
    drv.enable()
    from hardware.driver import RigError

    with pytest.raises(RigError, match="OUT_OF_RANGE"):
        drv.set_current(2.5)


# ------------------------------------------------------------------ test vectors
def check_vectors(cases: list[dict], cmds: tuple[Command, ...] = COMMANDS) -> list[str]:
    """Every command line of the vectors against the table: an unknown verb must be answered
    ERR 2, a wrong count or a non-number ERR 3, a value outside the table's range (default
    limits) ERR 4, and an OK reply must have the command's reply layout; every ERR's name
    must be its code's. Returns the disagreements."""
    by_verb = {c.verb: c for c in cmds}
    problems: list[str] = []
    checked = 0
    for case in cases:
        limits_fw = {lim.name: lim.default_fw for lim in LIMITS}
        limits_fw["n_servos"] = case.get("n_servos", limits_fw["n_servos"])  # issue 29's cases
        limits_fw["n_coils"] = case.get("n_coils", limits_fw["n_coils"])
        for k, step in enumerate(case["steps"]):
            replies = []
            for text in step["expect"]:
                try:
                    msg = decode_line(text.encode("latin-1"))
                except ProtocolError:
                    continue
                if isinstance(msg, Err) and ErrorCode(msg.code).name != msg.name:
                    problems.append(f"{case['name']} step {k}: {text}: wrong error name")
                if isinstance(msg, Ok | Err) and msg.seq is not None:
                    replies.append(msg)
            for raw in step.get("rx", "").encode("latin-1").split(b"\n"):
                try:
                    sent = decode_line(raw)
                except ProtocolError:
                    continue
                if not isinstance(sent, CommandLine):
                    continue
                reply = next((r for r in replies if r.seq == sent.seq), None)
                if reply is None:
                    continue
                replies.remove(reply)
                checked += 1
                want = _table_outcome(sent, by_verb, limits_fw)
                got = reply.code if isinstance(reply, Err) else None
                if want is not None and got != want:
                    problems.append(f"{case['name']} step {k}: {sent.raw}: table says ERR "
                                    f"{int(want)}, vector has {reply.raw}")
                elif want is None and got in (2, 3, 4):
                    problems.append(f"{case['name']} step {k}: {sent.raw}: table accepts it, "
                                    f"vector has {reply.raw}")
                elif isinstance(reply, Ok):
                    try:
                        by_verb[sent.verb].reply_layout.parse(reply.values)
                    except (KeyError, ValueError) as exc:
                        problems.append(f"{case['name']} step {k}: {reply.raw}: {exc}")
    if checked < 100:
        problems.append(f"only {checked} command lines checked")
    return problems


def _table_outcome(sent: CommandLine, by_verb: dict[str, Command],
                   limits_fw: dict[str, int]) -> ErrorCode | None:
    cmd = by_verb.get(sent.verb)
    if cmd is None:
        return ErrorCode.UNKNOWN_COMMAND
    if len(sent.args) != len(cmd.args):
        return ErrorCode.BAD_ARGUMENT
    values = []
    for a, tok in zip(cmd.args, sent.args, strict=True):
        v = _parse_uint(tok) if a.decimals is None else _parse_fixed(tok, a.decimals)
        if v is None:
            return ErrorCode.BAD_ARGUMENT
        values.append(v)
    for a, v in zip(cmd.args, values, strict=True):
        lo, hi = a.bounds_fw(limits_fw)
        if not lo <= v <= hi:
            return ErrorCode.OUT_OF_RANGE
    return None


def test_the_protocol_vectors_agree_with_the_table():
    assert check_vectors(VECTORS) == []


def test_the_vector_check_fails_on_a_changed_table():
    problems = check_vectors(VECTORS, WIDER)
    assert any("SETI -2.5" in p and "table accepts it" in p for p in problems), problems
    fewer = tuple(c for c in COMMANDS if c.verb != "PING")
    assert any("table says ERR 2" in p for p in check_vectors(VECTORS, fewer))
    three = _with_arg(COMMANDS, "SETA", "idx", hi=3)
    assert any("SETA 3" in p for p in check_vectors(VECTORS, three))
