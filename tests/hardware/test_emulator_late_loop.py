"""The emulator's loop run late (a loaded machine), stepped by hand on a fake clock: bytes
that came while it was not running are the firmware's at its last look, so its own lateness
never trips the watchdog on a host that was on time; a host that really was late is still
refused."""

from __future__ import annotations

import io

import pytest
import serial

from hardware.emulator import Emulator, EmulatorOptions
from hardware.line_protocol import encode_command
from sandbox.tasks import get
from sandbox.tasks.runner import resolve_params


@pytest.fixture
def stepped():
    """(emulator on a fake clock, the host's open port, clock): the board booted."""
    t = [0.0]
    module = get("setup1")
    emu = Emulator(module, resolve_params(module), EmulatorOptions(), out=io.StringIO(),
                   clock=lambda: t[0])
    port = serial.serial_for_url(emu.serial.path, exclusive=True, timeout=0.001)
    try:
        for _ in range(40):  # 0.4 s in 10 ms looks: the open, the 0.2 s boot, the banner
            emu.step()
            t[0] += 0.01
        assert b"READY" in port.read(4096)
        yield emu, port, t
    finally:
        port.close()
        emu.close()


def _reply(emu, port, line: bytes) -> bytes:
    """``line`` written by the host, the emulator's next look, the reply's bytes."""
    port.write(line)
    port.flush()
    got = b""
    for _ in range(200):
        emu.step()
        got += port.read(4096)
        if got.endswith(b"\n"):
            return got
    raise AssertionError(f"no reply to {line!r}: {got!r}")


@pytest.mark.parametrize(("host_late", "ok"), [(False, True), (True, False)])
def test_the_emulators_own_lateness_trips_no_watchdog(stepped, host_late, ok):
    emu, port, t = stepped
    assert b" OK" in _reply(emu, port, encode_command(1, "ENABLE"))
    if host_late:  # the host itself waits 0.3 s (looked at all along): the watchdog's 250 ms
        for _ in range(30):
            t[0] += 0.01
            emu.step()
    # the SET comes in time; the emulator's loop then does not run for 0.3 s
    port.write(encode_command(2, "SET", "0.500", "90.0", "90.0"))
    port.flush()
    t[0] += 0.3
    got = _reply(emu, port, b"")
    assert (b"2 OK " in got) is ok, got
    assert (b"ERR 5" in got) is not ok, got  # NOT_ENABLED: the watchdog tripped
