"""The task logic of the protocol steps that turn both magnets: ``dispense`` and ``extract``.

One definition: the ``carry`` and ``extract`` scenarios are their protocols
(``sandbox/protocol/paper/``) run by :mod:`sandbox.protocol.runtime`, whose ``dispense`` and
``extract`` steps use these classes. Each sees the loop's :class:`~sandbox.control.loop.Tick`
(measurement, the plant's events) and gives the command that replaces the controller's.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sandbox.control.loop import Tick
from sandbox.magnetics.plant_io import ActuationResult, ActuatorCommand
from sandbox.params import Params

#: The protocol's own events (:class:`sandbox.protocol.runtime.StepEvent`), added to a tick's
#: events by the sequencer: not the plant's.
STEP_EVENTS = frozenset({"step_started", "step_done", "step_failed", "step_skipped"})


class Dispense:
    """A ``dispense`` step: both magnets turned to pull the FM off its cargo.

    From ``t_start_s`` on, the magnets turn to ``angles_deg`` (default: the left one to 180 deg,
    attracting, the right one to 0 deg), which pulls the FM (measurement index ``fm``) away
    from the liquid marble (index ``lm``, on the FM's ``side``: +1 right, -1 left). The release
    is the first detach event of the pair at or after ``t_start_s`` (on a plant without events,
    the rig: the first tick the measured surface gap exceeds ``gap_m``). :meth:`stop` says
    ``"dispensed"`` ``settle_s`` after it, ``"reattached"`` at once if the pair attaches again;
    with ``settle_s = 0`` it says ``"dispensed"`` at the gap (format 1 of the carry scenario).

    Parameters
    ----------
    t_start_s : float
        When the dispense command starts, s.
    current_a : float
        The coil's fixed current, A.
    gap_m, settle_s : float
        Released surface gap (m) and the settle time after the release (s).
    radii_m : float
        The two marbles' radii added, m.
    fm, lm : int
        Measurement indices of the FM and the liquid marble.
    side : float
        +1 when the liquid marble is to the FM's right, -1 to its left.
    angles_deg : tuple of float
        The magnet angles of the dispense command, deg.
    """

    def __init__(self, t_start_s: float, current_a: float, gap_m: float, settle_s: float,
                 radii_m: float, fm: int = 0, lm: int = 1, side: float = 1.0,
                 angles_deg: tuple[float, float] = (180.0, 0.0)):
        self.t_dispense = t_start_s
        self.current_a = current_a
        self.gap_m = gap_m
        self.settle_s = settle_s
        self.radii_m = radii_m
        self.fm, self.lm, self.side = fm, lm, side
        self.angles_deg = angles_deg
        self.pair = (min(fm, lm), max(fm, lm))
        self.t_release: float | None = None

    def command(self) -> ActuationResult:
        """The dispense command (both magnets turned, the fixed current)."""
        cmd = ActuatorCommand(self.current_a, self.angles_deg)
        return ActuationResult(cmd, False, np.full(1, np.nan), "dispense")

    def _apart(self, tick: Tick) -> bool:
        x = tick.measurement.x_m
        i, j = self.fm, self.lm
        return bool(
            len(x) > max(i, j) and math.isfinite(x[i]) and math.isfinite(x[j])
            and (x[j] - x[i]) * self.side - self.radii_m > self.gap_m
        )

    def _ours(self, e: Any) -> bool:
        ids = (e.data or {}).get("ids")
        return ids is None or tuple(ids) == self.pair

    def stop(self, tick: Tick) -> str:
        """``"dispensed"``, ``"reattached"`` or ``""`` (go on); notes the release."""
        if tick.t_s < self.t_dispense:
            return ""
        if self.settle_s <= 0.0:
            return "dispensed" if self._apart(tick) else ""
        events = [e for e in tick.events if e.kind not in STEP_EVENTS]  # the plant's
        for e in events:
            if e.kind == "detach" and self.t_release is None and e.t_s >= self.t_dispense:
                if self._ours(e):
                    self.t_release = e.t_s
            elif e.kind == "attach" and self.t_release is not None and self._ours(e):
                return "reattached"
        if self.t_release is None and not events and self._apart(tick):
            self.t_release = tick.t_s  # no detach event (the rig): the gap says it
        if self.t_release is not None and tick.t_s >= self.t_release + self.settle_s - 1e-9:
            return "dispensed"
        return ""


class Press:
    """An ``extract`` step's press: once the FM (measurement ``index``) is within
    ``contact_tol_m`` (m) of the needle's tip, the magnets turn to the largest force towards the
    needle (the needle's side attracting, the other repelling) until the step ends.

    It notes the plant's ``penetrate``, ``extraction_complete`` and ``needle_full`` events;
    :meth:`stop` says ``"extraction_complete"`` or ``"needle_full"`` 1 s after them.
    """

    def __init__(self, params: Params, index: int = 0, contact_tol_m: float = 0.5e-3):
        self.index = index
        self.tip = params.needle.tip_x_m
        self.r = params.marble.radius_m
        self.tol = contact_tol_m
        self.current_a = params.coil.fixed_current_a
        self.contact_at: float | None = None
        self.completed_at: float | None = None
        self.penetrated_at: float | None = None
        self.full_at: float | None = None  # the needle filled up (needle.finite_capacity)
        self._press: ActuationResult | None = None  # the press command, made once (immutable)

    def __call__(self, tick: Tick) -> ActuationResult | None:
        for e in tick.events:
            if e.kind == "penetrate" and self.penetrated_at is None:
                self.penetrated_at = e.t_s
            if e.kind == "extraction_complete" and self.completed_at is None:
                self.completed_at = e.t_s
            if e.kind == "needle_full" and self.full_at is None:
                self.full_at = e.t_s
        x = tick.measurement.x_m
        i = self.index
        if self.contact_at is None and len(x) > i and math.isfinite(x[i]):
            if x[i] + self.r >= self.tip - self.tol:
                self.contact_at = tick.t_s
        if self.contact_at is None:
            return None
        if self._press is None:
            sign = 1.0 if self.tip > 0 else -1.0  # press towards the needle's side
            angles = (0.0, 180.0) if sign > 0 else (180.0, 0.0)
            force = np.full(1, np.nan)
            force.flags.writeable = False  # one object every tick: nobody may change it
            self._press = ActuationResult(
                ActuatorCommand(self.current_a, angles), False, force, "press")
        return self._press

    def stop(self, tick: Tick) -> str:
        """``"extraction_complete"``, ``"needle_full"`` (1 s after its event) or ``""``."""
        if self.completed_at is not None and tick.t_s >= self.completed_at + 1.0:
            return "extraction_complete"
        if self.full_at is not None and tick.t_s >= self.full_at + 1.0:
            return "needle_full"
        return ""

    def times(self) -> dict[str, float]:
        """``contact_at_s``, ``penetration_at_s``, ``completed_at_s``, ``needle_full_at_s``
        (s; NaN: not yet)."""
        def f(v: float | None) -> float:
            return math.nan if v is None else v

        return {"contact_at_s": f(self.contact_at), "penetration_at_s": f(self.penetrated_at),
                "completed_at_s": f(self.completed_at), "needle_full_at_s": f(self.full_at)}
