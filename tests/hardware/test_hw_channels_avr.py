"""Issue 29: the firmware builds for N channels on the real targets, within their pins.

The Uno (ATmega328P) with the paper's layout is test_hw_avr_build.py's; here: the Uno with
the three-marbles layout (5 servos, 1 coil) and at its pins' maxima (8 servos, 4 coils), the
Mega 2560 at 8 and 8, and a count beyond the Uno's pins refused at compile time by the
board limits of the generated command table. Needs avr-gcc and the Arduino AVR core (skipped
without them); the Servo library is a stub (tests/hardware/_avr.py).
"""

from __future__ import annotations

import pytest
from _avr import NEEDS_AVR, build_firmware

# one worker: the Arduino core's objects are built once per board (tests/hardware/conftest.py)
pytestmark = [NEEDS_AVR, pytest.mark.xdist_group("avr")]


@pytest.mark.parametrize("board, n_servos, n_coils, flash_max, ram_max", [
    ("uno", 5, 1, 32256 - 2048, 2048 - 512),   # the three-marbles layout
    ("uno", 8, 4, 32256 - 2048, 2048 - 512),   # the Uno's pins' maxima
    ("mega2560", 8, 8, 253952 - 8192, 8192 - 1024),
])
def test_the_firmware_builds_for_n_channels_and_fits(arduino_core, tmp_path, board, n_servos,
                                                     n_coils, flash_max, ram_max):
    r, flash, ram = build_firmware(arduino_core(board), board, tmp_path, n_servos, n_coils)
    assert r.returncode == 0, r.stderr[-2000:]
    print(f"firmware for {board} with {n_servos} servos, {n_coils} coils: {flash} bytes of "
          f"flash, {ram} bytes of RAM")
    assert 0 < flash < flash_max and 0 < ram < ram_max


def test_more_coils_than_the_unos_pins_do_not_compile(arduino_core, tmp_path):
    r, _, _ = build_firmware(arduino_core("uno"), "uno", tmp_path, 2, 5)
    assert r.returncode != 0
    assert "RIG_N_COILS: 1 .. the coil channels this board's pins allow" in r.stderr
    r, _, _ = build_firmware(arduino_core("uno"), "uno", tmp_path, 9, 1)
    assert r.returncode != 0 and "RIG_N_SERVOS: more servos than this board's pins" in r.stderr
