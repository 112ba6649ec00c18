"""The firmware builds for the real target (ATmega328P, Arduino Uno) and fits it.

Needs avr-gcc and the Arduino AVR core (Debian: gcc-avr avr-libc arduino-core-avr); skipped
without them. The Servo library is not packaged there, so a stub with its interface stands in
(it adds about 1 kB of flash and 50 bytes of RAM on the real board).
"""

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

pytestmark = pytest.mark.skipif(
    shutil.which("avr-g++") is None or not (CORE / "cores" / "arduino" / "Arduino.h").exists(),
    reason="AVR toolchain or Arduino AVR core not installed (apt: gcc-avr avr-libc "
    "arduino-core-avr)",
)


def _run(cmd, cwd):
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout + r.stderr


def test_firmware_compiles_without_warnings_and_fits_the_uno(tmp_path):
    (tmp_path / "stub").mkdir()
    (tmp_path / "stub" / "Servo.h").write_text(SERVO_STUB)
    (tmp_path / "sketch.cpp").write_text("#include <Arduino.h>\n" +
                                         (FW / "rig_firmware.ino").read_text())
    flags = ["-mmcu=atmega328p", "-DF_CPU=16000000L", "-DARDUINO=10819", "-DARDUINO_AVR_UNO",
             "-Os", "-ffunction-sections", "-fdata-sections",
             f"-I{CORE / 'cores' / 'arduino'}", f"-I{CORE / 'variants' / 'standard'}"]
    cxx = ["avr-g++", *flags, "-std=gnu++11", "-fno-exceptions"]
    out = _run([*cxx, "-Wall", "-Wextra", "-c", str(FW / "rig_core.cpp"), "-o", "core.o"],
               tmp_path)
    out += _run([*cxx, "-Wall", "-Istub", f"-I{FW}", "-c", "sketch.cpp", "-o", "sketch.o"],
                tmp_path)
    assert "warning" not in out
    objs = []
    for src in sorted((CORE / "cores" / "arduino").iterdir()):
        if src.name == "WString.cpp":
            continue  # the String class is unused, and this packaging's copy needs C++17
        obj = f"ard_{src.name}.o"
        if src.suffix == ".c":
            _run(["avr-gcc", *flags, "-c", str(src), "-o", obj], tmp_path)
        elif src.suffix == ".cpp":
            _run([*cxx, "-c", str(src), "-o", obj], tmp_path)
        elif src.suffix == ".S":
            _run(["avr-gcc", *flags, "-x", "assembler-with-cpp", "-c", str(src), "-o", obj],
                 tmp_path)
        else:
            continue
        objs.append(obj)
    _run(["avr-gcc", "-mmcu=atmega328p", "-Os", "-Wl,--gc-sections", "sketch.o", "core.o",
          *objs, "-o", "fw.elf"], tmp_path)
    size = _run(["avr-size", "-A", "fw.elf"], tmp_path)
    sec = {m.group(1): int(m.group(2)) for m in re.finditer(r"^\.(\w+)\s+(\d+)", size, re.M)}
    flash = sec.get("text", 0) + sec.get("data", 0)
    ram = sec.get("data", 0) + sec.get("bss", 0)
    print(f"firmware for the Uno: {flash} bytes of flash, {ram} bytes of RAM")
    assert flash < 32256 - 2048  # Uno flash less the Optiboot bootloader, with margin
    assert ram < 2048 - 512  # leave the stack at least 512 bytes of the 2 kB
