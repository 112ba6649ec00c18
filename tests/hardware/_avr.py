"""Building the rig's firmware for the real targets with avr-gcc (test_hw_avr_build.py,
test_hw_channels_avr.py): the Arduino core's objects once per board (the ``arduino_core``
fixture of tests/hardware/conftest.py), then the sketch for a number of channels, linked and
sized.

Needs avr-gcc and the Arduino AVR core (Debian: gcc-avr avr-libc arduino-core-avr); the tests
skip without them (:data:`NEEDS_AVR`). The Servo library is not packaged there, so a stub with
its interface stands in (it adds about 1 kB of flash and 50 bytes of RAM on the real board).
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

FW = Path(__file__).resolve().parents[2] / "hardware" / "firmware"
CORE = Path("/usr/share/arduino/hardware/arduino/avr")
SERVO_STUB = """#pragma once
#include <stdint.h>
class Servo {
 public:
  uint8_t attach(int) { return 0; }
  uint8_t attach(int, int, int) { return 0; }
  void write(int) {}
  void writeMicroseconds(int) {}
  int read() { return 90; }
  bool attached() { return true; }
  void detach() {}
};
"""

NEEDS_AVR = pytest.mark.skipif(
    shutil.which("avr-g++") is None or not (CORE / "cores" / "arduino" / "Arduino.h").exists(),
    reason="AVR toolchain or Arduino AVR core not installed (apt: gcc-avr avr-libc "
    "arduino-core-avr)",
)

MCUS = {"uno": ("atmega328p", "standard", "ARDUINO_AVR_UNO"),
        "mega2560": ("atmega2560", "mega", "ARDUINO_AVR_MEGA2560")}


def _run(cmd: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)


def flags(board: str) -> list[str]:
    """The compiler flags of ``board`` (as the Arduino IDE sets them)."""
    mcu, variant, macro = MCUS[board]
    return [f"-mmcu={mcu}", "-DF_CPU=16000000L", "-DARDUINO=10819", f"-D{macro}", "-Os",
            "-ffunction-sections", "-fdata-sections", f"-I{CORE / 'cores' / 'arduino'}",
            f"-I{CORE / 'variants' / variant}"]


def build_core(board: str, d: Path) -> tuple[Path, list[str]]:
    """The Arduino core compiled for ``board`` in ``d`` (they do not depend on the channels),
    with the Servo stub in ``d/stub``: ``(d, object files)``."""
    fl = flags(board)
    cxx = ["avr-g++", *fl, "-std=gnu++11", "-fno-exceptions"]
    objs = []
    for src in sorted((CORE / "cores" / "arduino").iterdir()):
        if src.name == "WString.cpp":
            continue  # the String class is unused, and this packaging's copy needs C++17
        obj = d / f"ard_{src.name}.o"
        if src.suffix == ".c":
            cmd = ["avr-gcc", *fl, "-c", str(src), "-o", str(obj)]
        elif src.suffix == ".cpp":
            cmd = [*cxx, "-c", str(src), "-o", str(obj)]
        elif src.suffix == ".S":
            cmd = ["avr-gcc", *fl, "-x", "assembler-with-cpp", "-c", str(src), "-o", str(obj)]
        else:
            continue
        r = _run(cmd, d)
        assert r.returncode == 0, r.stderr[-2000:]
        objs.append(str(obj))
    (d / "stub").mkdir()
    (d / "stub" / "Servo.h").write_text(SERVO_STUB)
    return d, objs


def build_firmware(core: tuple[Path, list[str]], board: str, tmp: Path,
                   n_servos: int | None = None, n_coils: int | None = None
                   ) -> tuple[subprocess.CompletedProcess, int, int]:
    """The sketch for ``board`` with ``n_servos`` and ``n_coils`` (the firmware's defaults,
    the paper's layout, where None), compiled with -Wall (-Wextra for the core) and linked
    with ``core`` (:func:`build_core`) in ``tmp``: the failed step's result, or the link's
    with the flash and RAM it takes (bytes). A warning fails the test."""
    d, objs = core
    mcu = MCUS[board][0]
    defs = [] if n_servos is None else [f"-DRIG_N_SERVOS={n_servos}"]
    defs += [] if n_coils is None else [f"-DRIG_N_COILS={n_coils}"]
    cxx = ["avr-g++", *flags(board), *defs, "-std=gnu++11", "-fno-exceptions", "-Wall"]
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
