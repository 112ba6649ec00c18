"""Helpers of the viewer tests: the sandbox command as a subprocess, JavaScript polling."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

from hardware.emulator_process import terminate

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
URL_RE = re.compile(r"(http://\S+)")

CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync",
                  "--force-device-scale-factor=1", "--window-size=1400,1200")


def sandbox_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "sandbox", *args]


TIMING_NICE = -10
"""Niceness of the rig's processes in the browser tests (the emulator and the host), when the
system allows it (root): other sessions' load on the shared 2-core machine must not decide
the timing figures, and the control host goes before the browser, as a rig PC would run it."""

BROWSER_NICE = -5
"""Chromium's niceness there: ahead of other sessions' load, behind the rig's processes. At
the rig's own niceness, on these 2 cores beside the emulator (which simulates the camera and
the firmware), the page's drawing costs the loop a few overruns (docs/viewer.md)."""


def raise_priority(nice: int):
    """``preexec_fn``: the child at niceness ``nice`` when the system allows it (else as is)."""

    def pre() -> None:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, nice)
        except OSError:
            pass

    return pre


class Proc:
    """A subprocess whose stdout and stderr lines are collected by threads.

    ``nice``: the process's niceness if the system allows it (a negative one needs root);
    the rig-timing test runs the host and the emulator as a rig PC runs its control host,
    ahead of whatever else the shared machine runs."""

    def __init__(self, args: list[str], cwd: Path | None = None, nice: int | None = None):
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env=ENV, cwd=cwd,
                                     preexec_fn=None if nice is None else raise_priority(nice))
        self.out: list[str] = []
        self.err: list[str] = []
        self._pumps = [threading.Thread(target=self._pump, args=(stream, sink), daemon=True)
                       for stream, sink in ((self.proc.stdout, self.out),
                                            (self.proc.stderr, self.err))]
        for th in self._pumps:
            th.start()

    @staticmethod
    def _pump(stream, sink) -> None:
        for line in stream:
            sink.append(line)

    def wait_line(self, pattern: str, timeout_s: float = 90.0) -> str:
        """The first output line matching ``pattern`` (the timeout only catches a process
        that never prints it: generous, a loaded machine starts a process slowly)."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in list(self.out):
                if rx.search(line):
                    return line
            if self.proc.poll() is not None:
                time.sleep(0.1)
                for line in list(self.out):
                    if rx.search(line):
                        return line
                break
            time.sleep(0.02)
        raise AssertionError(f"no line matching {pattern!r}; stdout {''.join(self.out)!r} "
                             f"stderr {''.join(self.err)!r}")

    def url(self, timeout_s: float = 90.0) -> str:
        m = URL_RE.search(self.wait_line(r"http://", timeout_s))
        assert m
        return m.group(1)

    def stop(self) -> None:
        terminate(self.proc)
        for th in self._pumps:
            th.join(5)
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream is not None:
                stream.close()


def wait_js(drv, expr: str, timeout_s: float = 60.0):
    """Poll a JavaScript expression until it is truthy; returns its value. (The timeout only
    catches a page that never gets there: generous, a loaded machine's run and page are slow.)"""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = drv.execute_script(f"return ({expr});")
        if v:
            return v
        time.sleep(0.03)
    raise AssertionError(f"timed out waiting for {expr}")
