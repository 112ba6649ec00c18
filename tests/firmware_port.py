"""A serial port with the firmware emulator behind it and time standing still: the driver's
bytes go in, the firmware's replies come out (tests of the driver's exact lines)."""

from __future__ import annotations

from hardware.emulator_core import FirmwareEmulator


class FirmwarePort:
    """``emu`` behind a port; ``lines`` holds every line written, in order."""

    def __init__(self, emu: FirmwareEmulator | None = None) -> None:
        self.emu = emu if emu is not None else FirmwareEmulator()
        self._out = bytearray(self.emu.tick_ms(0))
        self.lines: list[bytes] = []

    def write(self, data: bytes) -> int:
        self.lines.append(data)
        self._out += self.emu.feed(data)
        return len(data)

    @property
    def in_waiting(self) -> int:
        return len(self._out)

    def read(self, n: int = 1) -> bytes:
        out, self._out = bytes(self._out[:n]), self._out[n:]
        return out

    def verbs(self) -> list[str]:
        """The verb of every line written."""
        return [ln.split(b"*")[0].split()[1].decode() for ln in self.lines]
