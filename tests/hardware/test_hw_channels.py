"""Issue 29, item 6: the rig drives up to 8 servos and 8 coil channels.

Exact bytes of the N-channel commands (CAPS, SETC, SETV, STATC) on the emulator; the C++ core
against the Python emulator on random N-channel traffic and its own per-channel unit tests
(each coil's I^2 t budget, the watchdog zeroing every channel); the driver's lines for one
tick; the rig's calibration file refused in one line (exit 2) before the port is opened, or
before ENABLE when the firmware drives fewer channels; the runaway guard per marble; and
``sandbox hw run three-marbles`` on the emulator over a pseudo-terminal.
"""

from __future__ import annotations

import json
import random
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from firmware_port import FirmwarePort  # tests/ is on sys.path (tests/conftest.py)

import hardware.emulator_core as core
from hardware.commands import BY_VERB, COMMANDS, LIMIT_DEFAULTS
from hardware.driver import RigDriver, servo_groups
from hardware.emulator_core import FirmwareConfig, FirmwareEmulator
from hardware.line_protocol import encode_command
from hardware.rig import RunawayGuard
from hardware.rig_layout import build_rig_layout, default_rig_layout, scenario_actuators
from sandbox.errors import ConfigError, ParameterError

ROOT = Path(__file__).resolve().parents[2]
FW = ROOT / "hardware" / "firmware"
GXX = shutil.which("g++")
needs_gxx = pytest.mark.skipif(GXX is None, reason="g++ not installed")


def _emu(n_servos: int = 5, n_coils: int = 3) -> FirmwareEmulator:
    emu = FirmwareEmulator(FirmwareConfig(n_servos=n_servos, n_coils=n_coils, board="uno"))
    emu.tick_ms(0)
    return emu


# ------------------------------------------------------------------ exact bytes
def test_the_n_channel_commands_exact_bytes():
    emu = _emu()
    pairs = [
        (b"7 CAPS*06E5BF\n", b"7 OK board=uno servos=5 coils=3 maxs=8 maxc=4*2D967C\n"),
        (b"7 ENABLE*0844A2\n", b"7 OK*04B258\n"),
        (b"7 SETC 2 -0.350*0F3674\n", b"7 OK 2 0.000 -0.350*1335BF\n"),
        (b"7 SETV 3 10.5 20.0 170.0*18DEFE\n", b"7 OK 3 10.5 20.0 170.0*162566\n"),
        (b"7 SET 1.500 30.0 40.0*157A28\n", b"7 OK 0.000 1.500 30.0 40.0*1A98A6\n"),
        (b"7 STATC 2*09ACCC\n", b"7 OK c=2 i=0.000 it=-0.350 therm=0.000 trip=0*2DCEFC\n"),
        (b"7 SETC 4 0.100*0E6BCC\n", b"7 ERR 4 OUT_OF_RANGE*14D6D4\n"),  # 3 coils
        (b"7 SETV 4 1.0 1.0 1.0*1442D3\n", b"7 ERR 4 OUT_OF_RANGE*14D6D4\n"),  # servo 6 of 5
        (b"7 ZERO*06EFBF\n", b"7 OK 0.000 0.000 30.0 40.0*1A4061\n"),
    ]
    for sent, want in pairs:
        assert encode_command(7, *sent[2:].split(b"*")[0].decode().split()) == sent
        assert emu.feed(sent) == want, sent
    assert emu.angles_deg == (30.0, 40.0, 10.5, 20.0, 170.0)
    assert emu.currents_a == (0.0, 0.0, 0.0)  # ZERO: every channel


def test_the_vectors_hold_the_n_channel_cases():
    """Both runners (test_hw_vectors.py, test_core.cpp) run them; here: they are there and
    show what they are for."""
    cases = {c["name"]: c for c in json.loads(
        (ROOT / "hardware" / "testvectors" / "protocol_vectors.json").read_text())}
    text = json.dumps([c for n, c in cases.items() if n.startswith("n_channels_")])
    for needle in ("OK board=host servos=5 coils=3", "! THERMAL 2*", "ERR 6 THERMAL_LIMIT",
                   "c=4 i=0.000 it=0.000", "reset=external therm=0.954", "SETV 6 10.0 20.0"):
        assert needle in text, needle
    assert (cases["n_channels_watchdog_zeroes_every_coil"]["n_servos"],
            cases["n_channels_watchdog_zeroes_every_coil"]["n_coils"]) == (8, 4)


def test_protocol_3_bytes_are_unchanged_on_an_n_channel_firmware():
    """The paper's commands answer the same bytes whatever the channel counts (old hosts and
    logs work); with protocol 3's counts the new commands' channels are out of range."""
    one, many = _emu(2, 1), _emu(8, 4)
    for line in (b"1 ENABLE*08B556\n", b"2 SETI 1.000*0CC3E3\n", encode_command(3, "SET", "0.2",
                 "10.5", "170.0"), encode_command(4, "STATUS"), encode_command(5, "HELLO")):
        assert one.feed(line) == many.feed(line)
    assert b"ERR 4" in one.feed(encode_command(6, "SETC", "2", "0.1"))
    assert b"ERR 4" in one.feed(encode_command(7, "SETV", "1", "1", "1", "1"))
    assert b"ERR 4" in one.feed(encode_command(8, "SETA", "3", "1"))
    assert b"OK" in many.feed(encode_command(8, "SETA", "8", "1"))


def test_each_coil_channel_has_its_own_thermal_budget_and_the_watchdog_zeroes_all():
    emu = _emu(5, 3)
    emu.feed(encode_command(1, "ENABLE") + encode_command(2, "SETC", "2", "2.0")
             + encode_command(3, "SETI", "1.0") + encode_command(4, "SETC", "3", "0.5"))
    out = b""
    for k in range(1, 300):  # 2 A on coil 2: 4 / (4 - 2.56) = 2.78 s of budget
        out += emu.tick_ms(10 * k) + emu.feed(encode_command(10 + k, "PING"))
    assert b"! THERMAL 2*" in out and b"! THERMAL*" not in out  # coil 2's event names it
    assert emu.channel_thermal_tripped(2) and not emu.channel_thermal_tripped(1)
    assert emu.currents_a == (1.0, 0.0, 0.5)  # only coil 2 dropped
    assert b"ERR 6 THERMAL_LIMIT" in emu.feed(encode_command(400, "SETC", "2", "0.1"))
    assert b"OK" in emu.feed(encode_command(401, "SETC", "3", "0.6"))
    assert b"! WDT" in emu.tick_ms(3000 + 250)
    assert emu.currents_a == (0.0, 0.0, 0.0) and not emu.enabled


def test_the_firmware_config_refuses_a_count_its_board_cannot_drive():
    with pytest.raises(ParameterError, match=r"^n_coils = 5 is invalid: allowed an integer "
                                             r"in \[1, 4\] \(board uno\)$"):
        FirmwareConfig(n_coils=5, board="uno")
    with pytest.raises(ParameterError, match=r"^n_servos = 9 is invalid"):
        FirmwareConfig(n_servos=9, board="mega2560")
    assert FirmwareConfig(n_servos=8, n_coils=8, board="mega2560").n_coils == 8


# ------------------------------------------------------------------ C++ core
def _build(tmp: Path) -> Path:
    exe = tmp / "test_core"
    subprocess.run(["python3", str(FW / "gen_vectors.py"),
                    str(ROOT / "hardware" / "testvectors" / "protocol_vectors.json"),
                    str(tmp / "vectors.inc")], check=True, capture_output=True)
    res = subprocess.run([GXX, "-std=c++17", "-O1", "-Wall", "-Wextra", "-Werror", f"-I{tmp}",
                          f"-I{FW}", str(FW / "rig_core.cpp"), str(FW / "test_core.cpp"),
                          "-o", str(exe)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    return exe


@pytest.fixture(scope="module")
def core_exe(tmp_path_factory) -> Path:
    if GXX is None:
        pytest.skip("g++ not installed")
    return _build(tmp_path_factory.mktemp("fw"))


@needs_gxx
def test_the_cpp_core_per_channel_unit_tests_pass(core_exe):
    res = subprocess.run([str(core_exe)], capture_output=True, text=True, timeout=30)
    assert res.returncode == 0, res.stdout
    assert "OK: per-channel tests, 0 failures" in res.stdout


def _channel_script(seed: int, n: int) -> list[tuple[int, bytes]]:
    rng = random.Random(seed)
    t, steps = 0, []
    nums = ["0", "1", "-1", "2.0", "2.001", "-2", "0.0005", "179.96", "180", "45.25", "x"]
    verbs = ("SETC", "SETC", "SETC", "SETV", "SETV", "STATC", "CAPS", "SET", "SETA", "ZERO",
             "PING", "ENABLE", "DISABLE", "STATUS")
    for i in range(n):
        if i == n // 3:  # a sustained 2 A on coil 3: its own I^2 t trip is compared too
            steps.append((t, encode_command(60000, "ENABLE")))
            for k in range(35):
                t += 100
                steps.append((t, encode_command(60001 + k, "SETC", "3", "2")))
        t += rng.choice([0, 1, 3, 10, 30, 50, 120, 249, 250, 400])
        verb = rng.choice(verbs)
        nargs = len(BY_VERB[verb].args)
        args = [rng.choice(nums if rng.random() < 0.2 else ["1.5", "90", "0", "2"])
                for _ in range(nargs)]
        if args and verb in ("SETC", "STATC", "SETA", "SETV"):
            args[0] = rng.choice(["1", "2", "3", "4", "5", "6"])
        steps.append((t, encode_command(i % 60000, verb, *args)))
    return steps


@needs_gxx
@pytest.mark.parametrize("seed", [0, 1])
def test_cpp_core_equals_python_emulator_with_n_channels(core_exe, seed):
    steps = _channel_script(seed, 600)
    script = "".join(f"{t} {data.hex() or '-'}\n" for t, data in steps)
    res = subprocess.run([str(core_exe), "--replay", "5", "3"], input=script,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    cpp = res.stdout.splitlines()
    emu = FirmwareEmulator(FirmwareConfig(current_cont_a=1.2, n_servos=5, n_coils=3))
    py = []
    for t, data in steps:
        out = emu.tick_ms(t) + emu.feed(data)
        chans = "".join(f" c{k + 1}:{emu._actual_ch[k]}/{emu._target_ch[k]}/"
                        f"{int(emu._thermal_ch[k])}/{emu._used_ch[k]}" for k in range(3))
        servos = "".join(f" s{k + 1}:{a}" for k, a in enumerate(emu._angle))
        py.append(f"{out.hex() or '-'} {emu._actual_ma} {emu._target_ma} {emu._angle[0]} "
                  f"{emu._angle[1]} {int(emu.enabled)} {int(emu.watchdog_tripped)} "
                  f"{int(emu.channel_thermal_tripped(1))} {emu._used}{chans}{servos}")
    assert len(cpp) == len(py)
    diff = next((k for k, (a, b) in enumerate(zip(cpp, py, strict=True)) if a != b), None)
    assert diff is None, (steps[diff], cpp[diff], py[diff])
    text = b"".join(bytes.fromhex(line.split()[0]) for line in py if line[0] != "-")
    assert text.count(b" OK 3 ") > 10 and b"! THERMAL 3" in text and b"ERR 6" in text


# ------------------------------------------------------------------ driver
def test_servo_groups_cover_every_servo_after_set():
    for n in range(0, 9):
        covered = {1, 2}
        for k in servo_groups(n):
            assert 1 <= k and k + 2 <= n
            covered |= {k, k + 1, k + 2}
        assert covered >= set(range(1, n + 1))


def test_the_driver_sends_one_set_and_setv_and_setc_lines_per_tick():
    port = FirmwarePort(FirmwareEmulator(FirmwareConfig(n_servos=5, n_coils=2)))
    drv = RigDriver(port, clock=lambda: 0.0)
    drv.wait_banner()
    drv.caps()
    drv.enable()
    port.lines.clear()
    ack = drv.set_channels([1.5, -0.25], [0.0, 10.0, 20.0, 30.0, 40.0])
    assert port.lines == [b"3 SET 1.500 0.0 10.0*14A36D\n", b"4 SETV 3 20.0 30.0 40.0*17AD28\n",
                          b"5 SETC 2 -0.250*0F8397\n"]
    assert ack.angles_deg == (0.0, 10.0, 20.0, 30.0, 40.0)
    assert ack.target_currents_a == (1.5, -0.25)
    # protocol 3's counts: exactly the one SET of set_all
    port3 = FirmwarePort(FirmwareEmulator())
    drv3 = RigDriver(port3, clock=lambda: 0.0)
    drv3.wait_banner()
    drv3.enable()
    port3.lines.clear()
    drv3.set_channels([0.2], [10.5, 170.0])
    drv3.set_all(0.2, (10.5, 170.0))
    body = [ln.split(b"*")[0].split(b" ", 1)[1] for ln in port3.lines]
    assert body == [b"SET 0.200 10.5 170.0"] * 2
    with pytest.raises(ParameterError, match="^angles_deg = 3 servos is invalid"):
        drv3.set_channels([0.2], [1.0, 2.0, 3.0])


# ------------------------------------------------------------------ the rig file
def _acts():
    from sandbox.tasks import get
    from sandbox.tasks.runner import resolve_params

    module = get("three-marbles")
    return module, scenario_actuators(module, resolve_params(module, None, [], 0, None), 5)


def _file(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "rig.toml"
    p.write_text(text)
    return p


SERVOS = "".join(f'[[servo]]\nactuator = "{n}"\nchannel = {k + 1}\n'
                 for k, n in enumerate(("left", "right", "side1", "side2", "side3")))
COIL = '[[coil]]\nactuator = "coil"\nchannel = 1\n'


def test_the_default_wiring_of_three_marbles():
    _, acts = _acts()
    lay = default_rig_layout(acts)
    assert [(s.actuator, s.channel) for s in lay.servos] == [
        ("left", 1), ("right", 2), ("side1", 3), ("side2", 4), ("side3", 5)]
    assert (lay.n_servo_channels, lay.n_coil_channels, lay.needs_caps) == (5, 1, True)


def test_calibration_maps_each_actuator_both_ways():
    from sandbox.magnetics.plant_io import ActuatorCommand

    _, acts = _acts()
    text = SERVOS.replace('channel = 3\n', 'channel = 7\noffset_deg = 180.0\nscale = -0.5\n'
                          'angle_min_deg = 10.0\nangle_max_deg = 170.0\n', 1)
    text += COIL + "k_t_per_a = 0.003634\ncurrent_max_a = 1.0\n"
    import tomllib

    lay = build_rig_layout(tomllib.loads('board = "uno"\n' + text), acts)
    with pytest.raises(ParameterError, match=r"^rig\.servo\.side1\.channel = 7 is invalid"):
        lay.check_firmware(5, 1)  # side1 on channel 7 of a 5-servo firmware
    cur, ang = lay.channel_values(ActuatorCommand(1.5, (1.0, 2.0, 200.0, 4.0, 5.0)), [], 8, 1)
    assert cur == [0.75]  # half the constant: half the amperes for the same field
    assert ang[6] == 180.0 - 0.5 * 170.0 and ang[2] == 90.0  # clamped to 170 deg; unused: 90
    st = lay.actuator_state(cur, ang, ())
    assert st["magnet3_angle_deg"] == 170.0 and st["coil_current_a"] == 1.5


@pytest.mark.parametrize("text, message", [
    (SERVOS.replace("channel = 4", "channel = 3") + COIL,
     r"^rig\.servo\.side2\.channel = 3 is invalid: allowed a channel no other actuator uses "
     r"\(side1 is on servo channel 3\)$"),
    (SERVOS + COIL * 5,
     r"^rig\.coil = '5 coils' is invalid: allowed at most 4 \(board uno's pins: "),
    (SERVOS.replace("channel = 5", "channel = 5\nangle_max_deg = 200.0") + COIL,
     r"^rig\.servo\.side3\.angle_max_deg = 200\.0 deg is invalid: allowed an angle whose "
     r"servo angle offset_deg \+ scale \* angle is within \[0, 180\] deg \(the firmware's "
     r"range; this one gives 200 deg\)$"),
    (SERVOS + COIL + "current_max_a = 3.0\n",
     r"^rig\.coil\.coil\.current_max_a = 3\.0 A is invalid: allowed \(0, 2\] A$"),
    (SERVOS.replace("channel = 5", "channel = 9") + COIL,
     r"^rig\.servo\.side3\.channel = 9 is invalid: allowed an integer in \[1, 8\]"),
    (SERVOS.replace('"side3"', '"side4"') + COIL,
     r"^rig\.servo\.side4\.actuator = 'side4' is invalid: allowed a magnet of the layout"),
    (SERVOS.rsplit("[[servo]]", 1)[0] + COIL,
     r"^rig\.servo\.side3 = 'missing' is invalid: allowed a \[\[servo\]\] for every"),
])
def test_a_bad_rig_file_is_one_line_exit_2_before_the_port_opens(tmp_path, capsys, text,
                                                                  message):
    """Overlapping channels, a count the board cannot drive, a limit out of range: one line
    naming the actuator and the key, exit 2; the port (which does not exist) is never
    opened, nor the camera calibration (which does not exist either) read."""
    import re

    from sandbox.cli import main

    rig = _file(tmp_path, text)
    code = main(["hw", "run", "three-marbles", "--rig", str(rig),
                 "--port", str(tmp_path / "no-such-port"), "--camera", "tcp://127.0.0.1:9",
                 "--calib", str(tmp_path / "none.json"), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2, err
    line = err.strip()
    assert "\n" not in line and line.startswith("sandbox: error: "), err
    assert re.search(message, line.removeprefix("sandbox: error: ")), line
    assert not (tmp_path / "out").exists()


def test_a_firmware_with_fewer_channels_is_refused_before_enable(monkeypatch):
    """CAPS says 2 servos: the three-marbles layout (5) is refused, nothing enabled; a
    protocol-3 firmware without CAPS is refused by name too."""
    from hardware.cli import _check_channels

    _, acts = _acts()
    lay = default_rig_layout(acts)
    port = FirmwarePort(FirmwareEmulator())
    drv = RigDriver(port, clock=lambda: 0.0)
    drv.wait_banner()
    with pytest.raises(ParameterError, match=r"^rig\.servo\.side1\.channel = 3 is invalid: "
                                             r"allowed <= 2 \(the firmware on P drives 2 "
                                             r"servos: build it with -DRIG_N_SERVOS=5\)$"):
        _check_channels(drv, lay, "P")
    monkeypatch.setattr(core, "BY_VERB", {c.verb: c for c in COMMANDS if c.verb != "CAPS"})
    old = FirmwarePort(FirmwareEmulator())
    drv_old = RigDriver(old, clock=lambda: 0.0)
    drv_old.wait_banner()
    with pytest.raises(ConfigError, match="no CAPS"):
        _check_channels(drv_old, lay, "P")
    assert not any(b"ENABLE" in ln for ln in port.lines + old.lines)


def test_a_run_waits_for_every_coil_to_cool():
    """Coil 3 tripped, coil 1 cold: the pre-flight reads the hottest coil (STATC) and refuses
    to start, naming the wait."""
    from hardware.cli import _check_cool, _hottest_coil
    from sandbox.errors import HardwareError

    emu = FirmwareEmulator(FirmwareConfig(n_servos=5, n_coils=3))
    port = FirmwarePort(emu)
    drv = RigDriver(port, clock=lambda: 0.0)
    drv.wait_banner()
    drv.caps()
    drv.enable()
    drv.set_coil(3, 2.0)
    for k in range(1, 300):
        port._out += emu.tick_ms(10 * k)
        drv.ping()
    status = drv.status()
    assert status["thermal_tripped"] and status["thermal_budget_used"] == 0.0  # coil 1's
    hot = _hottest_coil(drv, status)
    assert hot["thermal_budget_used"] > 0.5
    with pytest.raises(HardwareError, match="coil still cooling down"):
        _check_cool(hot)


def test_the_runaway_guard_judges_each_marble():
    """Marble 2 of three runs away while pushed back (a sign error on its actuators); the
    others track: the guard names marble 2."""
    guard = RunawayGuard()
    why = ""
    for k in range(40):
        t = k / 30.0
        x = [-0.04, 0.0, 0.04 + 0.004 * k * (k + 1) / 60.0]
        why = why or guard.update(t, x, [-0.04, 0.0, 0.04], [0.0, 0.0, -1e-7])
    assert why.startswith("runaway: marble 2 moved"), why


# ------------------------------------------------------------------ end to end
def test_hw_run_three_marbles_on_the_emulator(emulators, tmp_path):
    """``sandbox hw run three-marbles`` against ``sandbox hw emulate --scenario three-marbles``
    over a pseudo-terminal, briefly: five servos on one firmware, each tick one SET and one
    SETV, every marble tracked, the run ends zeroed."""
    from emulated_rig import ENV

    emu = emulators("--scenario", "three-marbles", seed=0)
    out, trace = tmp_path / "hw", tmp_path / "trace.txt"
    r = subprocess.run([sys.executable, "-m", "sandbox", "hw", "run", "three-marbles",
                        "--port", emu.info["PORT"], "--camera", emu.info["CAMERA"],
                        "--calib", emu.info["CALIB"], "--duration", "2", "--out", str(out),
                        "--quiet", "--no-plots", "--trace", str(trace)],
                       capture_output=True, text=True, env=ENV, timeout=90)
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "completed" and not m["captured"]
    assert all(m["marbles"][str(k)]["mae_mm"] < 2.0 for k in range(3)), m["marbles"]
    tx = [ln.split(" tx ", 1)[1] for ln in trace.read_text().splitlines() if " tx " in ln]
    assert any(" CAPS*" in ln for ln in tx)
    assert sum(" SETV 3 " in ln for ln in tx) >= 30  # 2 s at 30 Hz
    assert " ZERO*" in tx[-1]
    assert m["hardware"]["safe_stop"]["zero_sent"] is True
    ch = m["hardware"]["channels"]
    assert (ch["board"], ch["n_servos"], ch["n_coils"]) == ("uno", 5, 1)
    assert ch["servos"] == {"left": 1, "right": 2, "side1": 3, "side2": 4, "side3": 5}
    # the emulated world moved its three side magnets (servos 3-5), not only 1 and 2
    rows = (out / "log.csv").read_text().splitlines()
    head = rows[0].split(",")
    last = dict(zip(head, rows[-1].split(","), strict=True))
    assert any(abs(float(last[f"act_magnet{k}_angle_deg"])) > 1.0 for k in (3, 4, 5))
    applied = [r["angles_deg"].split() for r in emu.rows() if r["event"] == "state"]
    assert {len(a) for a in applied} == {5}
    assert len({tuple(a[2:]) for a in applied}) > 10  # servos 3-5 as the firmware applied them
    assert LIMIT_DEFAULTS["n_servos"] == 2  # the paper's layout stays the firmware default
