"""``sandbox hw emulate`` as a child process: start it, read where it listens, stop it.

For scripts, benchmarks and tests that drive the emulated rig from outside (as a lab drives its
rig): the emulator prints ``PORT``, ``CAMERA`` and ``CALIB`` lines once it is ready; this
reads them, and :meth:`EmulatorProcess.stop` ends it (SIGTERM, then SIGKILL).

>>> with EmulatorProcess(["--seed", "7"]) as emu:  # doctest: +SKIP
...     print(emu.port, emu.camera, emu.calib)
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

#: the lines the emulator prints once it is ready (``KEY value``)
READY_KEYS = ("PORT", "CAMERA", "CALIB")


def terminate(proc: subprocess.Popen, grace_s: float = 5.0) -> None:
    """End ``proc``: SIGTERM, then SIGKILL after ``grace_s`` s; waits for it either way."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class EmulatorProcess:
    """``python -m sandbox hw emulate ARGS`` running until :meth:`stop` (or the ``with`` ends).

    Parameters
    ----------
    args : sequence of str
        The ``hw emulate`` options (``--seed``, ``--set KEY=VALUE``, ``--calib-out``, ...).
    cwd : path, optional
        Working directory of the emulator (its default calibration file goes there).
    env : mapping, optional
        Environment of the child (default: this process's).
    timeout_s : float
        How long to wait for the ready lines, s.
    nice : int, optional
        The emulator's niceness where the system allows it (a negative one needs root): it
        stands in for a board with a CPU of its own, which no load on the host delays.

    Attributes
    ----------
    info : dict of str to str
        The ready lines: ``PORT`` (the serial URL), ``CAMERA`` (``tcp://host:port``), ``CALIB``
        (the calibration JSON's path).
    proc : subprocess.Popen
        The child; its stdout is read by a daemon thread, its stderr kept for errors.

    Raises
    ------
    RuntimeError
        If the emulator exits or stays silent for ``timeout_s`` before it is ready (the message
        has its stderr).
    """

    def __init__(
        self,
        args: Sequence[str] = (),
        *,
        cwd: str | Path | None = None,
        env: Mapping[str, str] | None = None,
        timeout_s: float = 30.0,
        nice: int | None = None,
    ):
        cmd = [sys.executable, "-m", "sandbox", "hw", "emulate", *args]

        def _niceness() -> None:  # where the system allows it (a negative one needs root)
            try:
                os.setpriority(os.PRIO_PROCESS, 0, int(nice or 0))
            except OSError:
                pass

        self.proc = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=cwd,
            env=None if env is None else dict(env),
            preexec_fn=_niceness if nice is not None else None,  # noqa: PLW1509 - no threads yet
        )
        self.info: dict[str, str] = {}
        lines: list[str] = []
        out = self.proc.stdout
        assert out is not None  # stdout=PIPE
        # a thread keeps the pipe drained: the emulator must never block on a full stdout
        threading.Thread(target=lambda: lines.extend(out), daemon=True).start()
        deadline = time.monotonic() + timeout_s
        while not self.ready and time.monotonic() < deadline and self.proc.poll() is None:
            for line in list(lines):
                key, _, value = line.strip().partition(" ")
                self.info[key] = value
            time.sleep(0.02)
        if not self.ready:
            terminate(self.proc)
            err = self.proc.stderr.read() if self.proc.stderr else ""
            self.stop()
            raise RuntimeError(f"hw emulate did not start: {err.strip()[-500:]}")

    @property
    def ready(self) -> bool:
        """Whether all of :data:`READY_KEYS` have been read."""
        return all(k in self.info for k in READY_KEYS)

    @property
    def port(self) -> str:
        """The serial URL for ``hw run --port``."""
        return self.info["PORT"]

    @property
    def camera(self) -> str:
        """The camera URL for ``hw run --camera``."""
        return self.info["CAMERA"]

    @property
    def calib(self) -> str:
        """The calibration file for ``hw run --calib``."""
        return self.info["CALIB"]

    def host_args(self) -> list[str]:
        """``--port P --camera C --calib F``: what ``sandbox hw run`` needs to reach it."""
        return ["--port", self.port, "--camera", self.camera, "--calib", self.calib]

    def stop(self) -> None:
        """End the emulator (SIGTERM, then SIGKILL after 5 s) and close its pipes."""
        terminate(self.proc)
        for pipe in (self.proc.stdout, self.proc.stderr):
            if pipe is not None and not pipe.closed:
                try:
                    pipe.close()
                except (OSError, ValueError):  # the reader thread may hold it mid-read
                    pass

    def __enter__(self) -> EmulatorProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
