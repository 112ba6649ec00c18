"""``sandbox hw emulate`` as a subprocess, shared by the tests that run against it."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
import traceback
from pathlib import Path

from hardware.emulator_process import EmulatorProcess

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}


EMULATOR_NICE = -10
"""The emulator runs ahead of the machine's other processes (where allowed: root): it
stands in for the rig's board, whose own CPU no load on the host delays (the host itself
runs at the machine's default, as it would)."""


HOST_NICE = -5
"""``sandbox hw run`` subprocesses run ahead of the machine's other processes too (where
allowed), behind the emulator: a rig's host is a machine of its own, not one shared with
other test suites; the tests check what the host does, not how it copes with a starved CPU
(a host late by the firmware's 250 ms watchdog is honestly refused, NOT_ENABLED)."""


def host_priority() -> None:
    """``preexec_fn`` of the host subprocesses: :data:`HOST_NICE` where allowed, and SIGINT
    at its default (a suite started in the background, ``cmd &``, ignores SIGINT, and the
    host would inherit that: the tests' Ctrl-C would not reach it)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    try:
        os.setpriority(os.PRIO_PROCESS, 0, HOST_NICE)
    except OSError:
        pass


class Emulator(EmulatorProcess):
    """``sandbox hw emulate`` with a receive log; ``info`` has its PORT, CAMERA and CALIB."""

    def __init__(self, tmp: Path, *extra: str, seed: int = 7):
        self.log = tmp / f"emu-{time.monotonic_ns()}.csv"
        args = ["--seed", str(seed), "--log", str(self.log), "--calib-out",
                str(tmp / "calib.json"), *extra]  # fmt: skip
        super().__init__(args, cwd=tmp, env=ENV, nice=EMULATOR_NICE)

    def rows(self) -> list[dict[str, str]]:
        with open(self.log) as fh:
            return list(csv.DictReader(fh))

    def wait_rows(self, pred, timeout_s: float = 30.0) -> list[dict[str, str]]:
        """The log's rows once ``pred(rows)`` holds (polled; a generous timeout, for loaded
        machines): an event to wait on instead of a fixed sleep."""
        deadline = time.monotonic() + timeout_s
        while True:
            rows = self.rows()
            if pred(rows):
                return rows
            if time.monotonic() > deadline:
                raise AssertionError(f"the emulator's log never got there: {rows[-3:]}")
            time.sleep(0.02)

    def wait_host_gone(self, timeout_s: float = 30.0) -> list[dict[str, str]]:
        """The log's rows once the emulator saw the last host close the port (all it got
        from that host is logged by then)."""
        def gone(rows):
            events = [r["event"] for r in rows if r["event"] in ("host_connect", "host_gone")]
            return bool(events) and events[-1] == "host_gone"

        return self.wait_rows(gone, timeout_s)

    def received(self, since: int = 0) -> list[dict[str, str]]:
        """The lines the emulated firmware received, from the ``since``-th on."""
        return [r for r in self.rows() if r["event"] == "rx"][since:]


def run_host(args, timeout=120) -> subprocess.CompletedProcess:
    """``args`` as a subprocess (the tree on its path), its output captured as text."""
    return subprocess.run(args, capture_output=True, text=True, env=ENV, timeout=timeout,
                          preexec_fn=host_priority)  # noqa: PLW1509 - no threads in it


def run_in_process(args, capsys) -> subprocess.CompletedProcess:
    """``args`` (a ``python -m sandbox ...`` command) through :func:`sandbox.cli.main` in this
    process: what is refused before the coils, and the simulations, need no fresh interpreter
    (its imports cost 1-3 s a run on a loaded machine); the rig runs and the signals stay
    subprocesses (:func:`run_host`), which keep the entry point's exit codes checked."""
    from sandbox.cli import main

    assert args[:3] == [sys.executable, "-m", "sandbox"], args
    capsys.readouterr()
    try:
        status = main(args[3:])
    except Exception:  # what the interpreter does with it: its stack on stderr, exit 1
        traceback.print_exc()
        status = 1
    cap = capsys.readouterr()
    return subprocess.CompletedProcess(args, status, cap.out, cap.err)
