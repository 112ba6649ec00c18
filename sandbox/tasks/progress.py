"""The one-line progress bars on stderr: a run's (:class:`ProgressBar`) and a sweep's
(:class:`SweepProgress`).

Shown only on a terminal, never in a pipe or a file. The command-line side reads the wall
clock for them (``clock``); the loops they report on do not. A light module (nothing but the
standard library) because every ``sandbox`` command imports it.
"""

from __future__ import annotations

import sys
import time


class _Bar:
    """``LABEL [#####.....] TEXT``, rewritten in place; a newline on :meth:`close` if shown."""

    def __init__(self, label: str, stream=None, enabled: bool = True, clock=time.perf_counter):
        self.stream = stream or sys.stderr
        self.enabled = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.label, self.clock = label, clock
        self.t0 = clock()
        self.shown = False

    def _show(self, frac: float, text: str) -> None:
        n = int(frac * 30)
        self.stream.write(f"\r{self.label} [{'#' * n}{'.' * (30 - n)}] {text}")
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()


class ProgressBar(_Bar):
    """``setup1 [#####.....] 16.7% eta 5.0 s``: a run's fraction done, after 1 s, at most
    every 0.1 s (and always at the end)."""

    _last = -1.0  # when it was last shown (s of ``clock``)

    def __call__(self, frac: float) -> None:
        if not self.enabled:
            return
        now = self.clock()
        if now - self.t0 < 1.0 or (now - self._last < 0.1 and frac < 1.0):
            return
        self._last = now
        eta = (now - self.t0) * (1 - frac) / max(frac, 1e-9)
        self._show(frac, f"{frac * 100:5.1f}% eta {eta:5.1f} s")


class SweepProgress(_Bar):
    """``sweep [#####.....] 12/40 done, 1 failed, 28 s left``: the time left from the runs
    done since it started (a resumed sweep's earlier runs took no time here)."""

    start_done: int | None = None

    def __call__(self, done: int, failed: int, total: int, skipped: int = 0) -> None:
        if not self.enabled:
            return
        if self.start_done is None:
            self.start_done = done
        el = self.clock() - self.t0
        new = done - self.start_done
        left = total - done
        eta = f"{el / new * left:.0f} s left" if new > 0 else "-- s left"
        self._show(done / total if total else 1.0, f"{done}/{total} done, {failed} failed, "
                   f"{eta}   ")
