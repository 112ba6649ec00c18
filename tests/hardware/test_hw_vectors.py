"""The Python emulator and the C++ firmware core on the same vectors, and against each other."""

from __future__ import annotations

import dataclasses
import json
import random
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hardware.commands import COMMANDS
from hardware.emulator_core import FaultyLink, FirmwareConfig, FirmwareEmulator
from hardware.line_protocol import VERBS, LineParser, Ok, encode_command, encode_line
from sandbox.errors import ParameterError

ROOT = Path(__file__).resolve().parents[2]
FW = ROOT / "hardware" / "firmware"
VECTORS = ROOT / "hardware" / "testvectors" / "protocol_vectors.json"
CASES = json.loads(VECTORS.read_text())
# The vectors and the replays were written for a 1.2 A continuous rating, which trips sooner
# (the C runner pins the same value in both modes); the defaults are 1.6 A.
VECTOR_CONFIG = FirmwareConfig(current_cont_a=1.2)
GXX = shutil.which("g++")
needs_gxx = pytest.mark.skipif(GXX is None, reason="g++ not installed: C++ core not tested")
# one worker: the module's core_exe is built once (into a temporary folder, so that two suites
# run in one checkout do not build into the one hardware/firmware/build at once)
pytestmark = pytest.mark.xdist_group("hw_vectors")


def run_python_case(case: dict) -> list[str]:
    """Run one case on FirmwareEmulator; return a list of mismatch descriptions."""
    config = dataclasses.replace(VECTOR_CONFIG, n_servos=case.get("n_servos", 2),
                                 n_coils=case.get("n_coils", 1))  # issue 29's cases
    emu = FirmwareEmulator(config, reset_cause=case.get("reset", "power"),
                           now_ms=case.get("boot_ms", 0))
    problems = []
    for k, step in enumerate(case["steps"]):
        out = b""
        if "reboot" in step:
            rb = step["reboot"]
            emu.reset(now_ms=step["t_ms"], reset_cause=rb["cause"],
                      thermal=rb.get("thermal", "retained"))
        out += emu.tick_ms(step["t_ms"])
        if "rx" in step:
            out += emu.feed(step["rx"].encode("latin-1"))
        got = out.decode("latin-1").splitlines()
        if got != step["expect"]:
            problems.append(f"step {k} t={step['t_ms']}: got {got}, expected {step['expect']}")
        state = emu.state()
        for key, want in step.get("state", {}).items():
            if state[key] != want:
                problems.append(f"step {k}: {key} = {state[key]}, expected {want}")
    return problems


def test_vectors_cover_the_required_behaviours():
    text = VECTORS.read_text()
    for needle in (
        "READY fmrig",
        "OK fmrig 3.0.0 proto=3",
        "1 ENABLE*",
        "ERR 4 OUT_OF_RANGE",
        "ERR 1 BAD_CHECKSUM",
        "ERR 2 UNKNOWN_COMMAND",
        "! WDT",
        "! THERMAL",
        "ZERO*",
        "reset=watchdog",
    ):
        assert needle in text, needle
    names = {c["name"] for c in CASES}
    assert {
        "watchdog_trip_at_250_ms",
        "slew_limit_20_a_per_s",
        "thermal_trip_and_cool_down",
        "thermal_budget_survives_a_reset",
        "thermal_state_lost_at_power_on_cools_down_first",
    } <= names


@pytest.mark.parametrize("case", CASES, ids=[c["name"] for c in CASES])
def test_python_emulator_matches_vectors(case):
    assert run_python_case(case) == []


def test_python_runner_detects_a_wrong_vector():
    case = json.loads(json.dumps(CASES[0]))
    case["steps"][0]["expect"] = ["READY something else*00"]
    case["steps"][0]["state"] = {"enabled": True}
    assert len(run_python_case(case)) == 2


def _build(vectors: Path, build: Path) -> Path:
    build.mkdir(parents=True, exist_ok=True)
    subprocess.run(
        [sys.executable, str(FW / "gen_vectors.py"), str(vectors), str(build / "vectors.inc")],
        check=True,
    )
    exe = build / "test_core"
    cmd = [GXX, "-std=c++17", "-O1", "-Wall", "-Wextra", "-Wpedantic", "-Werror",
           "-fno-exceptions", f"-I{build}", f"-I{FW}",
           str(FW / "rig_core.cpp"), str(FW / "test_core.cpp"), "-o", str(exe)]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    return exe


@pytest.fixture(scope="module")
def core_exe(tmp_path_factory) -> Path:
    if GXX is None:
        pytest.skip("g++ not installed: C++ core not tested")
    return _build(VECTORS, tmp_path_factory.mktemp("fw_build"))


@needs_gxx
def test_cpp_core_matches_vectors(core_exe):
    res = subprocess.run([str(core_exe)], capture_output=True, text=True, timeout=30)
    assert res.returncode == 0, res.stdout
    assert f"OK: {len(CASES)} cases" in res.stdout


@needs_gxx
def test_cpp_runner_fails_on_a_wrong_vector(tmp_path):
    bad = json.loads(VECTORS.read_text())
    bad[0]["steps"][0]["expect"] = ["READY wrong"]
    bad[3]["steps"][3]["state"]["current_a"] = 0.3
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    exe = _build(tmp_path / "bad.json", tmp_path / "build")
    res = subprocess.run([str(exe)], capture_output=True, text=True, timeout=30)
    assert res.returncode == 1
    assert "2 failures" in res.stdout


def _random_script(seed: int, n: int) -> list[tuple[int, bytes]]:
    """Random traffic: good and bad commands, garbage, split lines, time jumps."""
    rng = random.Random(seed)
    t = 0
    seq = 0
    steps = []
    nums = ["0", "1", "-1", "2.0", "2.001", "-2", "0.0005", "179.96", "180", "45.25", "-0.04",
            "1e3", "abc", "", ".5", "7.", "99999999999", "1.2.3", "+0.3"]  # fmt: skip
    nargs = {c.verb: len(c.args) for c in COMMANDS}
    for i in range(n):
        if i == n // 2:  # a sustained 2 A burst, so the I^2 t trip is compared as well
            steps.append((t, encode_command(60000, "ENABLE") + encode_command(60001, "SETI", "2")))
            for k in range(20):
                t += 100
                steps.append((t, encode_command(60002 + k, "SETI", "2")))
        t += rng.choice([0, 0, 1, 3, 10, 30, 50, 120, 249, 250, 400, 2000])
        r = rng.random()
        seq = (seq + 1) % 65536
        if r < 0.7:
            # protocol 3's verbs (the N-channel ones of issue 29 are in test_hw_channels.py),
            # so each seed's script stays the one whose coverage is asserted below
            verb = rng.choice(VERBS[: VERBS.index("CAPS")]
                              + ("ENABLE", "SETI", "SETI", "SET", "SET", "FOO"))
            k = nargs.get(verb, 0) if rng.random() < 0.85 else rng.randrange(5)
            pool = nums if rng.random() < 0.3 else ["2.0", "-2", "1.5", "90", "0", "1"]
            args = [rng.choice(pool) for _ in range(k)]
            if verb == "SETA" and args:
                args[0] = rng.choice(["1", "2", "2", "3", "x"])
            data = encode_command(seq, verb, *[a for a in args if a])
        elif r < 0.8:
            data = bytearray(encode_command(seq, "SETI", rng.choice(nums) or "1"))
            data[rng.randrange(len(data) - 1)] ^= 1 << rng.randrange(8)
            data = bytes(data)
        elif r < 0.9:
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 90)))
        else:
            data = encode_command(seq, "PING")[: rng.randrange(1, 8)]  # a partial line
        steps.append((t, data))
    return steps


@needs_gxx
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_cpp_core_equals_python_emulator_on_random_traffic(core_exe, seed):
    steps = _random_script(seed, 1500)
    script = "".join(f"{t} {d.hex() or '-'}\n" for t, d in steps)
    res = subprocess.run(
        [str(core_exe), "--replay"], input=script, capture_output=True, text=True, timeout=30
    )
    assert res.returncode == 0
    cpp = res.stdout.splitlines()
    emu = FirmwareEmulator(VECTOR_CONFIG)
    py = []
    for t, data in steps:
        out = emu.tick_ms(t) + emu.feed(data)
        state = (
            f"{round(emu.current_a * 1000)} {round(emu.target_current_a * 1000)} "
            f"{round(emu.angles_deg[0] * 10)} {round(emu.angles_deg[1] * 10)} "
            f"{int(emu.enabled)} {int(emu.watchdog_tripped)} {int(emu.thermal_tripped)} "
            f"{emu._used}"
        )
        py.append(f"{out.hex() or '-'} {state}")
    assert len(cpp) == len(py)
    first_diff = next((k for k, (a, b) in enumerate(zip(cpp, py, strict=True)) if a != b), None)
    assert first_diff is None, (steps[first_diff], cpp[first_diff], py[first_diff])
    # The script must exercise the machine, not just produce errors.
    text = b"".join(bytes.fromhex(line.split()[0]) for line in py if line[0] != "-")
    assert text.count(b" OK") > 300
    assert b"! WDT" in text and b"ERR 6 THERMAL_LIMIT" in text and b"ERR 1 BAD_CHECKSUM" in text


# ---------------------------------------------------------------- emulator extras
def test_emulator_exposes_applied_outputs_in_si():
    emu = FirmwareEmulator(now_s=10.0)
    assert emu.tick(10.0).startswith(b"READY fmrig 3.0.0 proto=3 reset=power therm=0.000*")
    emu.feed(encode_command(1, "ENABLE"))
    emu.feed(encode_command(2, "SET", "-1.000", "12.5", "170.0"))
    emu.tick(10.025)
    assert emu.current_a == pytest.approx(-0.5)
    assert emu.target_current_a == -1.0
    assert emu.angles_deg == (12.5, 170.0)
    assert emu.uptime_s == pytest.approx(0.025)
    emu.tick(10.3)  # host silent for 275 ms
    assert (emu.enabled, emu.watchdog_tripped, emu.current_a) == (False, True, 0.0)


def test_emulator_config_is_validated_and_used():
    with pytest.raises(ParameterError, match="slew_a_per_s"):
        FirmwareConfig(slew_a_per_s=2.5)
    emu = FirmwareEmulator(FirmwareConfig(current_limit_a=1.0, slew_a_per_s=5, watchdog_s=1.0))
    emu.tick(0.0)
    assert emu.feed(encode_command(1, "HELLO")) == encode_line(
        "1 OK fmrig 3.0.0 proto=3 imax=1.000 slew=5.000 wdt_ms=1000"
    )
    emu.feed(encode_command(2, "ENABLE"))
    assert b"ERR 4" in emu.feed(encode_command(3, "SETI", "1.5"))
    emu.feed(encode_command(4, "SETI", "1.0"))
    emu.tick(0.1)
    assert emu.current_a == pytest.approx(0.5)
    assert emu.tick(0.999) == b""
    assert emu.tick(1.0) == encode_line("! WDT")


def test_faulty_link_delays_drops_and_corrupts():
    link = FaultyLink(FirmwareEmulator(), reply_delay_s=0.05)
    assert link.tick(0.0) == b""  # the banner is held back 50 ms
    assert link.tick(0.05).startswith(b"READY")
    assert link.feed(encode_command(1, "PING")) == b""
    assert link.tick(0.1) == encode_line("1 OK")

    lossy = FaultyLink(FirmwareEmulator(), rx_corrupt_prob=0.05, seed=3)
    lossy.tick(0.0)
    out = b"".join(lossy.feed(encode_command(k, "PING")) for k in range(40))
    assert 0 < out.count(b" OK") < 40
    assert b" ERR " in out

    deaf = FaultyLink(FirmwareEmulator(), tx_drop_prob=1.0)
    assert deaf.tick(0.0) == b""
    assert deaf.feed(encode_command(1, "PING")) == b""
    assert deaf.emulator.uptime_s == 0.0
    with pytest.raises(ParameterError):
        FaultyLink(FirmwareEmulator(), rx_drop_prob=1.5)


def test_emulator_output_parses_with_the_host_parser():
    emu = FirmwareEmulator()
    p = LineParser()
    msgs = p.feed(emu.tick(0) + emu.feed(encode_command(5, "PING") + b"garbage\n"))
    assert msgs[1] == Ok(5)
    assert p.bad_frame == 0 and len(msgs) == 3  # banner, OK, "! ERR 8 BAD_FRAME"


# ---------------------------------------------------------------- issue 18: reset, flood
def _replay_cpp(core_exe, lines: list[str]) -> list[str]:
    res = subprocess.run([str(core_exe), "--replay"], input="".join(x + "\n" for x in lines),
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    return res.stdout.splitlines()


def _py_state(emu: FirmwareEmulator, out: bytes) -> str:
    return (f"{out.hex() or '-'} {round(emu.current_a * 1000)} "
            f"{round(emu.target_current_a * 1000)} {round(emu.angles_deg[0] * 10)} "
            f"{round(emu.angles_deg[1] * 10)} {int(emu.enabled)} {int(emu.watchdog_tripped)} "
            f"{int(emu.thermal_tripped)} {emu._used}")


def _reopening_host() -> list[tuple[str, int, bytes]]:
    """The issue's case: a host that reopens the port (DTR reset) every 1.2 s and drives
    2.0 A in between, for 7.8 s. ("R", t, b"") is a reset, ("T", t, data) a loop pass."""
    script: list[tuple[str, int, bytes]] = []
    for k in range(7):
        t0 = 100 + 1200 * k
        script.append(("R", t0, b""))
        script.append(("T", t0 + 5, encode_command(1, "ENABLE") + encode_command(2, "SETI", "2")))
        for j, t in enumerate(range(t0 + 55, t0 + 1200, 50)):
            script.append(("T", t, encode_command(3 + j, "SETI", "2")))
    return script


def _run_py(script, thermal="retained"):
    emu = FirmwareEmulator(VECTOR_CONFIG)
    lines = []
    for kind, t, data in script:
        if kind == "R":
            emu.reset(now_ms=t, reset_cause="external", thermal=thermal)
            out = emu.tick_ms(t)
        else:
            out = emu.tick_ms(t) + emu.feed(data)
        lines.append(_py_state(emu, out))
    return lines


def _driven_ms(lines, script) -> int:
    """ms at >= 1.9 A before the first "! THERMAL"."""
    total, t_prev = 0, None
    for (_, t, _), line in zip(script, lines, strict=True):
        out = bytes.fromhex(line.split()[0]) if line[0] != "-" else b""
        if b"! THERMAL" in out:
            return total
        if t_prev is not None and int(line.split()[1]) >= 1900:
            total += t - t_prev
        t_prev = t
    return -1


def test_thermal_budget_survives_resets():
    """6.2 s at 2.0 A within 7.8 s used to pass without a trip because every reset gave a
    fresh budget. Kept across resets, the trip comes after the budget's 1.56 s (plus the
    rectangle rule's overestimate), and no reset clears it."""
    script = _reopening_host()
    py = _run_py(script)
    driven = _driven_ms(py, script)
    print(f"2.0 A for {driven} ms before the first ! THERMAL, across resets every 1.2 s")
    assert 1400 <= driven <= 1600  # 4.0 / (4.0 - 1.2^2) = 1.5625 s (VECTOR_CONFIG)
    text = b"".join(bytes.fromhex(x.split()[0]) for x in py if x[0] != "-")
    import re

    therms = [float(x) for x in re.findall(rb"reset=external therm=([0-9.]+)", text)]
    assert len(therms) == 7 and therms[0] == 0.0 and max(therms) > 0.5  # banners tell
    assert b"ERR 6 THERMAL_LIMIT" in text
    # the old behaviour, for contrast: a budget that restarts at every boot never trips
    cold = _run_py(script, thermal="cold")
    assert _driven_ms(cold, script) == -1


@needs_gxx
def test_cpp_core_keeps_the_thermal_budget_across_resets_like_the_emulator(core_exe):
    script = _reopening_host()
    lines = [f"R {t} 1 0" if kind == "R" else f"{t} {data.hex()}" for kind, t, data in script]
    assert _replay_cpp(core_exe, lines) == _run_py(script)
    # a retained copy with a broken checksum (power-on garbage): hot, as the emulator's "lost"
    lost = [f"R {t} 1 1" if kind == "R" else f"{t} {data.hex()}" for kind, t, data in script]
    assert _replay_cpp(core_exe, lost) == _run_py(script, thermal="lost")


def _flood(seed: int, n_loops: int) -> list[tuple[int, bytes]]:
    """The firmware loop under a flood at the full 115200 baud: every pass ticks, then takes
    the RX_PER_LOOP = 64 bytes that arrived meanwhile (64 x 86.8 us = 5.6 ms). The host's
    ENABLE and SETI come first; then nothing but garbage, half of it newlines."""
    from hardware.emulator_core import RX_PER_LOOP

    rng = random.Random(seed)
    loops = [(0, encode_command(1, "ENABLE") + encode_command(2, "SETI", "1.5"))]
    t_us = 0
    for _ in range(n_loops):
        t_us += RX_PER_LOOP * 868 // 10
        data = bytes(rng.choice([10, 10, 10, 42, 48, 65, 32, rng.randrange(256)])
                     for _ in range(RX_PER_LOOP))
        loops.append((t_us // 1000, data))
    return loops


def _flood_out(loops) -> list[bytes]:
    emu = FirmwareEmulator()
    emu.tick_ms(0)
    return [emu.tick_ms(t) + emu.feed(data) for t, data in loops]


def test_the_core_under_a_flood_of_garbage(monkeypatch):
    """A flood must not keep the coil driven: the watchdog trips 250 ms after the last valid
    command as without it, and the output stays bounded (never more than the two error lines
    per pass the core allows), so writing it cannot stall the loop."""
    import hardware.emulator_core as core

    loops = _flood(1, 200)
    with monkeypatch.context() as m:  # without the limit, garbage is answered line by line
        m.setattr(core, "FRAME_ERRORS_PER_TICK", 10**6)
        assert max(len(o) for o in _flood_out(loops)) > 300
    emu = FirmwareEmulator()
    emu.tick_ms(0)
    outs = []
    t_trip = None
    for t, data in loops:
        out = emu.tick_ms(t) + emu.feed(data)
        outs.append(out)
        if t_trip is None and b"! WDT" in out:
            t_trip = t
    assert t_trip is not None and 250 <= t_trip < 256, t_trip
    assert not emu.enabled and emu.current_a == 0.0
    assert max(len(o) for o in outs) <= 2 * len("! ERR 7 LINE_TOO_LONG*XXXX\n") + 12
    assert sum(o.count(b"BAD_FRAME") for o in outs) > 100  # it was answering the flood
    # and a good command after the flood is understood at once
    emu.tick_ms(loops[-1][0] + 6)
    assert emu.feed(b"\n" + encode_command(9, "PING")).endswith(encode_line("9 OK"))


@needs_gxx
def test_cpp_core_equals_python_emulator_under_a_flood(core_exe):
    loops = _flood(2, 400)
    cpp = _replay_cpp(core_exe, [f"{t} {d.hex()}" for t, d in loops])
    emu = FirmwareEmulator(VECTOR_CONFIG)
    py = [_py_state(emu, emu.tick_ms(t) + emu.feed(d)) for t, d in loops]
    assert cpp == py


def test_flag_8_survives_a_dropped_status(monkeypatch):
    """When the STATUS reply is itself the line that does not fit, nothing was reported, so
    the overflow flag must still be set for the next STATUS."""
    import hardware.emulator_core as core

    emu = FirmwareEmulator()
    emu.tick_ms(0)
    monkeypatch.setattr(core, "TX_CAP", 40)  # too small for a STATUS reply
    assert emu.feed(encode_command(1, "STATUS")) == b""
    assert emu.flags & core.FLAG_TX_OVERFLOW
    monkeypatch.setattr(core, "TX_CAP", 256)
    assert b"flags=8 " in emu.feed(encode_command(2, "STATUS"))
    assert b"flags=0 " in emu.feed(encode_command(3, "STATUS"))  # reported once, then cleared


def test_output_limit_applies_per_byte_not_per_host_write():
    """The firmware flushes after every byte; one host write of many lines is answered whole."""
    emu = FirmwareEmulator()
    emu.tick_ms(0)
    burst = b"".join(encode_command(k, "STATUS") for k in range(1, 9))  # 8 x ~90 bytes out
    out = emu.feed(burst)
    assert out.count(b" OK i=") == 8 and not emu.flags & 8


def test_the_firmware_logs_what_it_received_not_what_was_sent():
    seen = []
    emu = FirmwareEmulator()
    emu.on_rx_line = seen.append
    link = FaultyLink(emu, rx_corrupt_prob=0.2, seed=5)
    link.tick(0.0)
    sent = [encode_command(k, "SETI", "0.500") for k in range(1, 30)]
    for line in sent:
        link.feed(line)
    assert seen and all(not s.endswith(b"\n") for s in seen)
    assert any(s + b"\n" not in sent for s in seen)  # damaged lines logged as they arrived


def test_default_rating_holds_setups_2_and_3_current_for_a_whole_run():
    """Setups 2 and 3 hold coil.fixed_current_a for the whole run: at the default rating that
    must never trip (a 1.2 A rating tripped a setup2 run on the emulator after about 5 s)."""
    from sandbox.params import default_params

    fixed = default_params().coil.fixed_current_a
    emu = FirmwareEmulator()
    emu.tick_ms(0)
    emu.feed(encode_command(1, "ENABLE"))
    out = b""
    for k in range(2, 2 + 100 * 20):  # 100 s of 20 Hz commands
        out += emu.tick_ms(50 * k) + emu.feed(encode_command(k, "SETI", f"{fixed:.3f}"))
    assert b"THERMAL" not in out and not emu.thermal_tripped
    assert abs(emu.current_a - fixed) < 1e-9
    # the same run at the vectors' 1.2 A rating trips, so this test can fail
    hot = FirmwareEmulator(VECTOR_CONFIG)
    hot.tick_ms(0)
    hot.feed(encode_command(1, "ENABLE"))
    hot_out = b""
    for k in range(2, 2 + 100 * 20):
        hot_out += hot.tick_ms(50 * k) + hot.feed(encode_command(k, "SETI", f"{fixed:.3f}"))
    assert b"! THERMAL" in hot_out
    # C and Python share the default (rig_core.h is the firmware's source of truth)
    header = (ROOT / "hardware" / "firmware" / "rig_core.h").read_text()
    import re

    ma = int(re.search(r"current_cont_ma = (\d+);", header).group(1))
    assert ma == round(FirmwareConfig().current_cont_a * 1000)


def test_thermal_figures_in_the_docs_are_the_firmwares_constants():
    """PROTOCOL.md, docs/hardware.md and rig_core.h quote the I^2 t figures of the current
    firmware constants (they once kept the 1.2 A rating's), and the emulated firmware trips
    and cools in those times; the host's "try again in N s" uses the same cooling rate."""
    import re

    from hardware.cli import _check_cool
    from sandbox.errors import HardwareError

    cfg = FirmwareConfig()
    header = (ROOT / "hardware" / "firmware" / "rig_core.h").read_text()
    assert int(re.search(r"current_cont_ma = (\d+);", header).group(1)) == round(
        cfg.current_cont_a * 1000)
    assert int(re.search(r"thermal_budget = (\d+)LL;", header).group(1)) == round(
        cfg.thermal_budget_a2s * 1e9)
    assert int(re.search(r"thermal_release = (\d+)LL;", header).group(1)) == round(
        cfg.thermal_budget_a2s * cfg.thermal_release_frac * 1e9)
    trip, cool = f"{cfg.trip_after_s():.2f}", f"{cfg.cool_s(1.0):.2f}"
    proto = (ROOT / "hardware" / "PROTOCOL.md").read_text()
    m = re.search(r"At 2\.0 A the budget lasts ([\d.]+) / \(([\d.]+) - ([\d.]+)\) = ([\d.]+) s",
                  proto)
    assert m and m.groups() == (f"{cfg.thermal_budget_a2s:.1f}", f"{cfg.current_limit_a**2:.1f}",
                                f"{cfg.current_cont_a**2:.2f}", trip), m and m.groups()
    m = re.search(r"from full to release takes ([\d.]+) / ([\d.]+) = ([\d.]+) s", proto)
    assert m and m.groups() == (f"{cfg.thermal_budget_a2s * cfg.thermal_release_frac:.1f}",
                                f"{cfg.current_cont_a**2:.2f}", cool), m and m.groups()
    assert re.findall(r"the coil cools for ([\d.]+) s", proto) == [cool]
    assert re.findall(r"the same ([\d.]+) s at 2 A", proto) == [trip]
    assert re.findall(r"\(([\d.]+) s at the defaults\)", header) == [cool]
    hw_doc = (ROOT / "docs" / "hardware.md").read_text()
    assert re.findall(r"the ([\d.]+) s of 2 A", hw_doc) == [trip]
    # the emulated firmware: a cold coil at 2.0 A trips after the budget (+ the 0.1 s ramp
    # of the slew limiter, the rectangle rule overestimating), then cools in cool_s
    emu = FirmwareEmulator(cfg)
    emu.tick_ms(0)
    emu.feed(encode_command(1, "ENABLE"))
    t_trip = t_free = None
    for k in range(2, 2000):
        t = 10 * k
        out = emu.tick_ms(t) + emu.feed(encode_command(k, "SETI", "2.000" if t_trip is None
                                                       else "0.000"))
        if t_trip is None and b"! THERMAL" in out:
            t_trip = t
        elif t_trip is not None and not emu.thermal_tripped:
            t_free = t
            break
    assert t_trip is not None and t_free is not None
    assert abs((t_trip - 20) / 1e3 - cfg.trip_after_s()) < 0.1
    assert abs((t_free - t_trip) / 1e3 - cfg.cool_s(1.0)) < 0.03
    with pytest.raises(HardwareError, match=rf"try again in {cfg.cool_s(0.9) + 0.5:.0f} s"):
        _check_cool({"thermal_tripped": True, "thermal_budget_used": 0.9})
