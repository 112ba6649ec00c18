"""Fakes for the hardware tests: a fake clock, a scripted port, the emulator behind a port."""

from __future__ import annotations

import os
import pty
import select
import sys
import threading
import time
import tty
from collections.abc import Callable, Iterable
from pathlib import Path
from types import SimpleNamespace

import pytest
import serial

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:  # plain `pytest` from elsewhere: make `hardware` importable
    sys.path.insert(0, str(ROOT))

from hardware.emulator_core import FirmwareEmulator  # noqa: E402


class FakeClock:
    """A monotonic clock that only moves when told (or when a fake port "blocks")."""

    def __init__(self, t_s: float = 0.0):
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s

    def advance(self, dt_s: float) -> None:
        self.t_s += dt_s


class ScriptedPort:
    """pymeasure-style expected protocol: (sent bytes, reply bytes) pairs, in order.

    ``sent=None`` means the reply is already waiting (a banner). Writing anything but the
    next expected bytes fails the test at once; an empty read "blocks" by advancing the
    clock by the port timeout, so driver timeouts run without sleeping.
    """

    def __init__(self, pairs: Iterable[tuple[bytes | None, bytes]], clock: FakeClock):
        self.pairs = list(pairs)
        self.clock = clock
        self.timeout: float | None = None
        self.port = "scripted://"
        self._next = 0
        self._rx = bytearray()
        self._written = bytearray()
        while self._next < len(self.pairs) and self.pairs[self._next][0] is None:
            self._rx += self.pairs[self._next][1]
            self._next += 1

    @property
    def in_waiting(self) -> int:
        return len(self._rx)

    def write(self, data: bytes) -> int:
        self._written += data
        assert self._next < len(self.pairs), f"unexpected write {bytes(self._written)!r}"
        want = self.pairs[self._next][0]
        assert want is not None
        assert want.startswith(bytes(self._written)), (
            f"sent {bytes(self._written)!r}, expected {want!r}"
        )
        if bytes(self._written) == want:
            self._rx += self.pairs[self._next][1]
            self._written.clear()
            self._next += 1
        return len(data)

    def read(self, size: int = 1) -> bytes:
        if not self._rx:
            self.clock.advance(self.timeout or 0.01)
            return b""
        out = bytes(self._rx[:size])
        del self._rx[:size]
        return out

    def assert_done(self) -> None:
        """Every pair was used and nothing is left in either direction."""
        assert self._next == len(self.pairs), f"unused pairs from {self._next}: {self.pairs}"
        assert not self._rx, f"unread reply bytes {bytes(self._rx)!r}"
        assert not self._written, f"partial write {bytes(self._written)!r}"


class EmulatorPort:
    """A port backed by an in-process emulator (or FaultyLink) on a fake clock.

    Every read ticks the device at the clock's time; an empty read advances the clock by the
    port timeout (the time a real read would have blocked).
    """

    def __init__(self, device, clock: FakeClock):
        self.device = device
        self.clock = clock
        self.timeout: float | None = None
        self.port = "emulator://"
        self._rx = bytearray(device.tick(clock()))

    @property
    def in_waiting(self) -> int:
        self._rx += self.device.tick(self.clock())
        return len(self._rx)

    def write(self, data: bytes) -> int:
        self._rx += self.device.tick(self.clock())
        self._rx += self.device.feed(data)
        return len(data)

    def read(self, size: int = 1) -> bytes:
        self._rx += self.device.tick(self.clock())
        if not self._rx:
            self.clock.advance(self.timeout or 0.01)
            self._rx += self.device.tick(self.clock())
            return b""
        out = bytes(self._rx[:size])
        del self._rx[:size]
        return out


class PtyEmulator:
    """The emulator on the master side of a pseudo-terminal, served by a thread.

    The driver opens ``path`` (the slave) like a real serial device. The emulator boots when
    :meth:`start` is called, like an Arduino resetting when its port opens. ``clock`` is the
    emulator's time source (monotonic by default; tests add offsets to it).
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic, **emulator_kwargs):
        self.master, self.slave = pty.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self.clock = clock
        self.emulator_kwargs = emulator_kwargs
        self.emulator: FirmwareEmulator | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.received = bytearray()

    def start(self) -> None:
        self.emulator = FirmwareEmulator(now_s=self.clock(), **self.emulator_kwargs)
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        emu = self.emulator
        assert emu is not None
        while not self._stop.is_set():
            ready, _, _ = select.select([self.master], [], [], 0.002)
            out = emu.tick(self.clock())
            if ready:
                try:
                    data = os.read(self.master, 1024)
                except OSError:
                    return  # slave side closed
                self.received += data
                out += emu.feed(data)
            if out:
                os.write(self.master, out)

    def unplug(self) -> None:
        """Close the master side: the slave reads fail like a USB unplug."""
        self.stop()
        os.close(self.master)
        self.master = -1

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)

    def close(self) -> None:
        self.stop()
        for fd in (self.master, self.slave):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.master = self.slave = -1


class BrokenPort(ScriptedPort):
    """Works for the scripted pairs, then behaves like an unplugged USB device."""

    def __init__(self, pairs, clock, mode):
        super().__init__(pairs, clock)
        self.mode = mode
        self.writes: list[bytes] = []

    def write(self, data):
        self.writes.append(data)
        if self._next >= len(self.pairs):
            if self.mode == "write":
                raise serial.SerialException("write failed: [Errno 5] Input/output error")
            return len(data)
        return super().write(data)

    @property
    def in_waiting(self):
        return 1 if self.mode == "empty" and self._next >= len(self.pairs) else len(self._rx)

    def read(self, size=1):
        if self._next >= len(self.pairs) and not self._rx:
            if self.mode == "read":
                raise serial.SerialException(
                    "device reports readiness to read but returned no data "
                    "(device disconnected or multiple access on port?)"
                )
            if self.mode == "empty":
                return b""
        return super().read(size)


@pytest.fixture
def hw() -> SimpleNamespace:
    """The fakes, as a fixture (test modules never import conftest)."""
    return SimpleNamespace(
        ScriptedPort=ScriptedPort,
        BrokenPort=BrokenPort,
        EmulatorPort=EmulatorPort,
        PtyEmulator=PtyEmulator,
        FakeClock=FakeClock,
    )


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture(scope="session")
def arduino_core(tmp_path_factory) -> Callable[[str], tuple[Path, list[str]]]:
    """``arduino_core(board)``: the Arduino core's objects for ``board``, built on first use and
    kept for the session (tests/hardware/_avr.py; the avr tests share one xdist group)."""
    from _avr import build_core

    made: dict[str, tuple[Path, list[str]]] = {}

    def get(board: str) -> tuple[Path, list[str]]:
        if board not in made:
            made[board] = build_core(board, tmp_path_factory.mktemp(f"arduino-{board}"))
        return made[board]

    return get


@pytest.fixture
def pty_emulator():
    emu = PtyEmulator()
    yield emu
    emu.close()


@pytest.fixture
def emulators(tmp_path):
    """Start emulators (``hw emulate`` children) for one test: ``emulators(*args, seed=7)``;
    all are stopped at its end."""
    from emulated_rig import Emulator

    made: list[Emulator] = []

    def start(*extra: str, seed: int = 7) -> Emulator:
        e = Emulator(tmp_path, *extra, seed=seed)
        made.append(e)
        return e

    yield start
    for e in made:
        e.stop()
