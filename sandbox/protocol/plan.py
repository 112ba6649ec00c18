"""A step's set-point path: one definition for the check's plan and the run.

:func:`segment` turns a step, the set-point where it starts (m) and its start time (s, the
protocol's clock) into a trajectory in absolute protocol time and the time its motion is
planned to end. The check calls it with the planned start of each step, the run with the
set-point and tick at which the step really starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sandbox.control.trajectories import Constant, Piecewise, Ramp, Sine, Smooth, Sum, Trajectory
from sandbox.protocol.schema import Step

#: Default approach time of an ``extract`` step, s (the extract scenario's ``task.approach_s``).
APPROACH_S = 20.0
#: Default positional tolerance at the end of a move or carry, m.
TOL_M = 1e-3
#: Default settle time of a dispense after the release, s (the carry's ``task.settle_s``).
SETTLE_S = 20.0
#: Default released gap of a dispense, m (the carry's ``task.dispensed_gap_m``).
GAP_M = 0.004
#: Planned time from the dispense command to the release, s (Fig 10: about 2 s).
RELEASE_S = 2.0
#: Planned extraction time after contact when the needle's uptake has no closed form, s (the
#: extract scenario's default pipette: about 556 s, measured with `sandbox run extract`).
EXTRACT_S = 560.0


@dataclass(frozen=True)
class Segment:
    """A step's set-point path.

    Attributes
    ----------
    traj : Trajectory
        Absolute protocol time to ``(x, v, a)`` (m, m/s, m/s^2); held after ``t_end_s``.
    t_end_s : float
        When the planned motion ends, s.
    x_end_m : float
        Where the set-point ends, m.
    event_bound : bool
        The step ends on an event (attach, release, extraction), not on the clock.
    t_event_s : float
        The planned time of that event (the check's estimate), s.
    """

    traj: Trajectory
    t_end_s: float
    x_end_m: float
    event_bound: bool = False
    t_event_s: float = math.nan


def _held(traj: Trajectory, t0: float, t1: float) -> Trajectory:
    """``traj`` from ``t0`` to ``t1``, then held at its value at ``t1``."""
    return Piecewise((t0, t1), (traj, Constant(traj(t1)[0])))


def _sine(a: dict, x0: float, t0: float) -> Sine:
    """``x0 + A (sin(w tau + phi) - sin(w tau0 + phi))``: continuous at the step's start;
    ``tau`` is the protocol's clock (``clock = "protocol"``) or the step's."""
    amp, per = a["amplitude_m"], a["period_s"]
    phi = a.get("phase_rad", 0.0)
    w = 2 * math.pi / per
    if a.get("clock", "step") == "protocol":
        return Sine(amp, per, x0 - amp * math.sin(w * t0 + phi), phi)
    return Sine(amp, per, x0 - amp * math.sin(phi), phi - w * t0)


def segment(step: Step, x0: float, t0: float, contact_m: float | None = None,
            needle_target_m: float | None = None, estimate: bool = True) -> Segment:
    """The set-point path of ``step`` from ``x0`` (m) at ``t0`` (s).

    Parameters
    ----------
    step : Step
        A single-marble step (not ``parallel``).
    x0, t0 : float
        Start set-point (m) and start time (s, protocol clock).
    contact_m : float, optional
        For ``fetch`` without ``to_m``: the set-point at contact with the target (m).
    needle_target_m : float, optional
        For ``extract``: the set-point at the needle tip (tip less the FM's radius, m).
    estimate : bool
        Estimate a sine fetch's contact time (``t_event_s``, the check's: a search along the
        path); the run, which waits for the attach event, passes False (``t_event_s`` NaN).
    """
    a, k = step.args, step.kind
    if k in ("move", "fetch", "carry", "push"):
        if a.get("shape") == "sine":
            sine = _sine(a, x0, t0)
            if "until_s" in a:
                t1 = max(float(a["until_s"]), t0)
            elif "duration_s" in a:
                t1 = t0 + a["duration_s"]
            else:  # a fetch that follows the sine until it attaches
                t1 = math.inf
            ev = (_first_contact(sine, t0, t1, x0, contact_m) if k == "fetch" and estimate
                  else math.nan)
            if not math.isfinite(t1):
                return Segment(sine, t1, math.nan, k == "fetch", ev)
            if t1 <= t0:
                return Segment(Constant(x0), t0, x0, k == "fetch", ev)
            return Segment(_held(sine, t0, t1), t1, sine(t1)[0], k == "fetch", ev)
        x1 = a.get("to_m", contact_m if contact_m is not None else x0)
        if "duration_s" in a:
            dur = a["duration_s"]
        else:
            dur = abs(x1 - x0) / a["speed_m_s"]
        if dur <= 0.0 or x1 == x0 or not t0 + dur > t0:  # (a motion shorter than the clock's
            # resolution at t0, a tiny move after a long run: a jump, not an empty ramp)
            return Segment(Constant(x1), t0, x1, k == "fetch", t0 if k == "fetch" else math.nan)
        cls = Smooth if a.get("shape") == "smooth" else Ramp
        tr = cls(x0, x1, t0, t0 + dur)
        return Segment(tr, t0 + dur, x1, k == "fetch", t0 + dur if k == "fetch" else math.nan)
    if k == "mix":
        per = a["period_s"] if "period_s" in a else 1.0 / a["frequency_hz"]
        dur = a["duration_s"] if "duration_s" in a else a["cycles"] * per
        c1 = a.get("centre_to_m", x0)
        if not t0 + dur > t0:  # shorter than the clock's resolution at t0: nothing to mix
            return Segment(Constant(c1), t0, c1)
        osc = Sine(a["amplitude_m"], per, 0.0, -2 * math.pi * t0 / per)
        mix = Sum((Ramp(x0, c1, t0, t0 + dur), osc))
        return Segment(_held(mix, t0, t0 + dur), t0 + dur, mix(t0 + dur)[0])
    if k == "extract":
        tgt = needle_target_m if needle_target_m is not None else x0
        if "approach_s" in a:
            dur = a["approach_s"]
        elif "approach_speed_m_s" in a:
            dur = max(abs(tgt - x0) / a["approach_speed_m_s"], 1e-3)
        else:
            dur = APPROACH_S
        return Segment(Ramp(x0, tgt, t0, t0 + dur), t0 + dur, tgt, True, t0 + dur)
    if k == "dispense":
        return Segment(Constant(x0), t0, x0, True, t0 + RELEASE_S)
    if k == "wait" and "event" in a:
        return Segment(Constant(x0), t0, x0, True, math.nan)
    if k in ("hold", "wait"):
        return Segment(Constant(x0), t0 + a["duration_s"], x0)
    raise ValueError(f"no path for a {k} step")  # pragma: no cover - parse refuses it


def _first_contact(tr: Trajectory, t0: float, t1: float, x0: float, contact: float | None,
                   dt: float = 0.05) -> float:
    """First time (s) the set-point reaches ``contact`` (m) from ``x0``'s side, within
    ``[t0, min(t1, t0 + 1e4)]``; NaN if it does not."""
    if contact is None:
        return math.nan
    side = 1.0 if contact >= x0 else -1.0
    end = min(t1, t0 + 1e4)
    n = int((end - t0) / dt) + 1
    for i in range(n + 1):
        t = t0 + i * dt
        if (tr(t)[0] - contact) * side >= 0.0:
            return t
    return math.nan


def default_timeout_s(step: Step, seg: Segment, t0: float, settle_s: float = SETTLE_S) -> float:
    """The timeout a step gets when it gives none, s after its start ``t0``."""
    planned = seg.t_end_s - t0
    if step.kind == "extract":
        return planned + 2 * EXTRACT_S
    if step.kind == "dispense":
        return 60.0 + settle_s
    if step.kind == "wait" and "event" in step.args:
        return 60.0
    if step.kind == "fetch":
        return (planned if math.isfinite(planned) else 0.0) + 30.0
    return planned + max(10.0, 0.5 * planned)
