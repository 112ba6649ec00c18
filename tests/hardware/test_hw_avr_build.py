"""The firmware builds for the real target (ATmega328P, Arduino Uno) and fits it.

Needs avr-gcc and the Arduino AVR core (Debian: gcc-avr avr-libc arduino-core-avr); skipped
without them. The Servo library is not packaged there, so a stub with its interface stands in
(it adds about 1 kB of flash and 50 bytes of RAM on the real board). The build: tests/hardware/
_avr.py, the core's objects shared with test_hw_channels_avr.py (one worker builds them once).
"""

import pytest
from _avr import NEEDS_AVR, build_firmware

pytestmark = [NEEDS_AVR, pytest.mark.xdist_group("avr")]


def test_firmware_compiles_without_warnings_and_fits_the_uno(arduino_core, tmp_path):
    r, flash, ram = build_firmware(arduino_core("uno"), "uno", tmp_path)  # the paper's layout
    assert r.returncode == 0, r.stderr[-2000:]
    print(f"firmware for the Uno: {flash} bytes of flash, {ram} bytes of RAM")
    assert 0 < flash < 32256 - 2048  # Uno flash less the Optiboot bootloader, with margin
    assert 0 < ram < 2048 - 512  # leave the stack at least 512 bytes of the 2 kB
