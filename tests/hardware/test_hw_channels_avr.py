"""Issue 29: the firmware builds for N channels on the real targets, within their pins.

The Uno (ATmega328P) with the paper's layout is test_hw_avr_build.py's; here: the Uno with
the three-marbles layout (5 servos, 1 coil) and at its pins' maxima (8 servos, 4 coils), the
Mega 2560 at 8 and 8, and a count beyond the Uno's pins refused at compile time by the
board limits of the generated command table. Needs avr-gcc and the Arduino AVR core (skipped
without them); the Servo library is a stub (test_hw_avr_build.SERVO_STUB).
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest
from test_hw_avr_build import CORE, FW, SERVO_STUB, pytestmark  # noqa: F401 - the skip mark

MCUS = {"uno": ("atmega328p", "standard", "ARDUINO_AVR_UNO"),
        "mega2560": ("atmega2560", "mega", "ARDUINO_AVR_MEGA2560")}


def _run(cmd: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)


def _flags(board: str) -> list[str]:
    mcu, variant, macro = MCUS[board]
    return [f"-mmcu={mcu}", "-DF_CPU=16000000L", "-DARDUINO=10819", f"-D{macro}", "-Os",
            "-ffunction-sections", "-fdata-sections", f"-I{CORE / 'cores' / 'arduino'}",
            f"-I{CORE / 'variants' / variant}"]


@pytest.fixture(scope="module")
def arduino_core(tmp_path_factory) -> dict[str, tuple[Path, list[str]]]:
    """The Arduino core's objects, once per board (they do not depend on the channels)."""
    out = {}
    for board in MCUS:
        d = tmp_path_factory.mktemp(board)
        flags = _flags(board)
        cxx = ["avr-g++", *flags, "-std=gnu++11", "-fno-exceptions"]
        objs = []
        for src in sorted((CORE / "cores" / "arduino").iterdir()):
            if src.name == "WString.cpp":
                continue  # unused, and this packaging's copy needs C++17
            obj = d / f"ard_{src.name}.o"
            if src.suffix == ".c":
                cmd = ["avr-gcc", *flags, "-c", str(src), "-o", str(obj)]
            elif src.suffix == ".cpp":
                cmd = [*cxx, "-c", str(src), "-o", str(obj)]
            elif src.suffix == ".S":
                cmd = ["avr-gcc", *flags, "-x", "assembler-with-cpp", "-c", str(src), "-o",
                       str(obj)]
            else:
                continue
            r = _run(cmd, d)
            assert r.returncode == 0, r.stderr[-2000:]
            objs.append(str(obj))
        (d / "stub").mkdir()
        (d / "stub" / "Servo.h").write_text(SERVO_STUB)
        out[board] = (d, objs)
    return out


def _build(arduino_core, board: str, n_servos: int, n_coils: int, tmp: Path
           ) -> tuple[subprocess.CompletedProcess, int, int]:
    d, objs = arduino_core[board]
    mcu = MCUS[board][0]
    defs = [f"-DRIG_N_SERVOS={n_servos}", f"-DRIG_N_COILS={n_coils}"]
    cxx = ["avr-g++", *_flags(board), *defs, "-std=gnu++11", "-fno-exceptions", "-Wall"]
    sketch = (FW / "rig_firmware.ino").read_text()
    (tmp / "sketch.cpp").write_text("#include <Arduino.h>\n" + sketch)
    r = _run([*cxx, "-Wextra", "-c", str(FW / "rig_core.cpp"), "-o", "core.o"], tmp)
    if r.returncode != 0:
        return r, 0, 0
    r2 = _run([*cxx, f"-I{d / 'stub'}", f"-I{FW}", "-c", "sketch.cpp", "-o", "sketch.o"], tmp)
    if r2.returncode != 0:
        return r2, 0, 0
    assert "warning" not in r.stderr + r2.stderr, r.stderr + r2.stderr
    r3 = _run(["avr-gcc", f"-mmcu={mcu}", "-Os", "-Wl,--gc-sections", "sketch.o", "core.o",
               *objs, "-o", "fw.elf"], tmp)
    assert r3.returncode == 0, r3.stderr[-2000:]
    size = _run(["avr-size", "-A", "fw.elf"], tmp).stdout
    sec = {m.group(1): int(m.group(2)) for m in re.finditer(r"^\.(\w+)\s+(\d+)", size, re.M)}
    flash = sec.get("text", 0) + sec.get("data", 0)
    ram = sec.get("data", 0) + sec.get("bss", 0)
    return r3, flash, ram


@pytest.mark.parametrize("board, n_servos, n_coils, flash_max, ram_max", [
    ("uno", 5, 1, 32256 - 2048, 2048 - 512),   # the three-marbles layout
    ("uno", 8, 4, 32256 - 2048, 2048 - 512),   # the Uno's pins' maxima
    ("mega2560", 8, 8, 253952 - 8192, 8192 - 1024),
])
def test_the_firmware_builds_for_n_channels_and_fits(arduino_core, tmp_path, board, n_servos,
                                                     n_coils, flash_max, ram_max):
    r, flash, ram = _build(arduino_core, board, n_servos, n_coils, tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    print(f"firmware for {board} with {n_servos} servos, {n_coils} coils: {flash} bytes of "
          f"flash, {ram} bytes of RAM")
    assert 0 < flash < flash_max and 0 < ram < ram_max


def test_more_coils_than_the_unos_pins_do_not_compile(arduino_core, tmp_path):
    r, _, _ = _build(arduino_core, "uno", 2, 5, tmp_path)
    assert r.returncode != 0
    assert "RIG_N_COILS: 1 .. the coil channels this board's pins allow" in r.stderr
    r, _, _ = _build(arduino_core, "uno", 9, 1, tmp_path)
    assert r.returncode != 0 and "RIG_N_SERVOS: more servos than this board's pins" in r.stderr
