"""Absolute-deadline waiting on a monotonic clock (the rig's time base).

A loop that sleeps one period after its work drifts by the work's duration every tick. Here
every deadline is ``t0 + t_s`` on the clock; when a deadline has already passed the tick is
counted as an overrun and the caller goes on at once: it never bursts through missed ticks to
catch up (the control loop asks for the next deadline, which is again in the future).

The clock and the sleep function are passed in, so tests run thousands of ticks on a fake
clock without sleeping.

Examples
--------
>>> t = [0.0]
>>> dc = DeadlineClock(clock=lambda: t[0], sleep=lambda dt: t.__setitem__(0, t[0] + dt))
>>> dc.start()
>>> dc.wait_until(0.5), t[0]
(0.0, 0.5)
>>> t[0] = 2.0  # the work took too long
>>> dc.wait_until(1.0), dc.overruns
(1.0, 1)
"""

from __future__ import annotations

import time
from collections.abc import Callable


class DeadlineClock:
    """Time since :meth:`start` and sleeping until absolute deadlines.

    Parameters
    ----------
    clock : callable
        Monotonic time in s (``time.monotonic``; frame stamps of the camera use the same).
    sleep : callable
        ``sleep(dt_s)``.
    """

    def __init__(
        self,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ):
        self.clock = clock
        self.sleep = sleep
        self.t0: float | None = None
        self.overruns = 0
        self.max_late_s = 0.0

    def start(self, t0: float | None = None) -> None:
        """Set time zero (default: now)."""
        self.t0 = float(self.clock()) if t0 is None else float(t0)

    @property
    def started(self) -> bool:
        return self.t0 is not None

    @property
    def t_s(self) -> float:
        """Seconds since :meth:`start` (0 before it)."""
        return 0.0 if self.t0 is None else float(self.clock()) - self.t0

    def wait_until(self, t_s: float) -> float:
        """Sleep until ``t0 + t_s``; return how late it already was (0 when on time), s.

        A deadline in the past is an overrun: counted, and no sleep.
        """
        if self.t0 is None:
            self.start()
        assert self.t0 is not None
        deadline = self.t0 + float(t_s)
        late = float(self.clock()) - deadline
        if late > 0.0:
            self.overruns += 1
            self.max_late_s = max(self.max_late_s, late)
            return late
        # sleep may wake a little early on some platforms: top up until the deadline
        for _ in range(3):
            rest = deadline - float(self.clock())
            if rest <= 0.0:
                break
            self.sleep(rest)
        return 0.0
