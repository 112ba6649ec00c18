"""Running a protocol: its steps as one supervisor of the ordinary closed loop.

Nothing here steps the plant or computes a command on its own: a protocol becomes a
:class:`~sandbox.tasks.base.Scenario` (the setup's controller and actuation map, one set-point
per ferrofluid marble, and :class:`Sequencer` as its supervisor, stop and metrics) run by the
scenario runner (:func:`sandbox.tasks.runner.run_scenario`, i.e. ``run_loop``), which writes
the run folder as ``sandbox run`` does. The steps are the task logic, defined once: the
``carry`` and ``extract`` scenarios are their protocols (``paper/``) run by
:func:`build_scenario`; a ``dispense`` is :class:`sandbox.protocol.steps.Dispense`, an
``extract`` presses with :class:`sandbox.protocol.steps.Press`.

Timing, so that a protocol of timed steps is one continuous path as a scenario's piecewise
trajectory is: the first step's path is in the set-points before the first tick (its
feed-forward on that tick), and a step that ends on the clock (its path's end, a hold's
duration) hands over at its planned end time, not at the tick that notices it; a step that
ends on an event or a measurement hands over at that tick.

Per-step events (``step_started``, ``step_done``, ``step_failed`` with its ``reason``,
``step_skipped``) are added to the tick's events, so they are in ``log.csv``'s ``events``
column and ``metrics.json``'s ``events`` at the tick they happened; ``metrics.json`` also has
``protocol``: the status of every step with its times, tracking error and success.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from sandbox.control.loop import Tick
from sandbox.control.metrics import column
from sandbox.control.trajectories import Constant, Trajectory
from sandbox.magnetics.plant_io import ActuationResult
from sandbox.params import Block, Params, p
from sandbox.protocol import plan
from sandbox.protocol.schema import Parsed, Step

#: Measured distance to the tip that counts as contact, m (the extract scenario's default).
CONTACT_TOL_M = 0.5e-3


@dataclass(frozen=True)
class TaskParams(Block):
    """``task.*`` of a protocol run."""

    _prefix = "task"
    duration_s: float = p(
        3600.0, "s", "longest run (a protocol ends with its last step)",
        "chosen: the sum of the steps' timeouts, at most this", 0.0, 1e6, True,
    )


@dataclass(frozen=True)
class StepEvent:
    """A protocol event (a :class:`~sandbox.control.plant.PlantEvent`)."""

    t_s: float
    kind: str
    data: dict[str, Any] = field(default_factory=dict)


class Setpoint:
    """The set-point of one controlled marble: the current step's path (absolute time), then
    the paths of the steps after it that will start at a known time (``ahead``: the current
    step ends on the clock), planned as the run will start them: what a controller that
    previews the path (MPC) sees ahead, as it saw a scenario's piecewise trajectory."""

    def __init__(self, x0_m: float):
        self.traj: Trajectory = Constant(x0_m)
        self.ahead: list[tuple[float, Trajectory]] = []  # (start s, path), in order

    def __call__(self, t_s: float) -> tuple[float, float, float]:
        for t1, tr in reversed(self.ahead):
            if t_s >= t1:
                return tr(t_s)
        return self.traj(t_s)

    def paths(self) -> tuple[Trajectory, tuple[tuple[float, Trajectory], ...]]:
        """The path objects it reads now: ``(traj, ahead)`` (what an ensemble groups its
        members' set-points by)."""
        return self.traj, tuple(self.ahead)

    def snapshot(self) -> Setpoint:
        """A copy as it is now (the same path objects)."""
        sp = Setpoint(0.0)
        sp.traj, sp.ahead = self.traj, list(self.ahead)
        return sp

    def same(self, other: Setpoint) -> bool:
        """The same path objects as ``other``."""
        return self.traj is other.traj and len(self.ahead) == len(other.ahead) and all(
            a[0] == b[0] and a[1] is b[1] for a, b in zip(self.ahead, other.ahead, strict=True))


def protocol_params(parsed: Parsed, sets: dict[str, Any] | None = None,
                    seed: int | None = None) -> Params:
    """The parameter tree a protocol runs with: defaults, preset, the protocol's controller
    and ``[params]``, its first marbles' volumes, two FMs' gains, ``sets``, ``seed``."""
    from sandbox.params import override
    from sandbox.protocol.schema import resolve_params

    extra: dict[str, Any] = {}
    fms = parsed.ferrofluid
    if fms[0].volume_m3 is not None:
        extra["marble.volume_m3"] = fms[0].volume_m3
    lms = [m for m in parsed.marbles if m.kind == "liquid"]
    if lms and lms[0].volume_m3 is not None:
        extra["liquid.volume_m3"] = lms[0].volume_m3
    if parsed.layout is not None or len(fms) == 2:  # an array or two FMs: the stiffer gains
        from sandbox.tasks.two_marbles import GAINS

        extra.update(GAINS)
    params = resolve_params({**extra, **parsed.params}, parsed.preset, parsed.controller, sets)
    s = seed if seed is not None else parsed.seed
    if s is not None:
        params = override(params, {"sim.seed": s})
    return params


def map_setup(parsed: Parsed) -> int | str:
    """The actuation map's setup: ``"two-marbles"`` for two FMs in Setup 3 (without a layout:
    an array's map is :func:`actuation_map`'s)."""
    return "two-marbles" if len(parsed.ferrofluid) == 2 else parsed.setup


def layout_of(parsed: Parsed, params: Params) -> Any:
    """The protocol's checked actuator array (``layout``), or None (the setup's magnets)."""
    if parsed.layout is None:
        return None
    from sandbox.arrays.layout import check_layout, load_layout

    return check_layout(load_layout(parsed.layout), params, len(parsed.ferrofluid))


def actuation_map(parsed: Parsed, params: Params) -> Any:
    """The controller's actuation map: the array's allocation (``layout``,
    :func:`sandbox.arrays.allocation.array_map_for`, N FMs at once), else the setup's (the
    two-marble map for two FMs in Setup 3)."""
    lay = layout_of(parsed, params)
    if lay is not None:
        from sandbox.arrays.allocation import array_map_for

        return array_map_for(lay, params)
    from sandbox.magnetics.actuation import build_actuation_map

    return build_actuation_map(params, map_setup(parsed))


def make_world(parsed: Parsed, params: Params) -> Any:
    """The simulated plant: the setup's magnets (or the layout's array), the marbles in
    declared order, the needle."""
    from sandbox.tasks.base import magnets_world

    world = magnets_world(params, parsed.setup, layout_of(parsed, params))
    firsts: dict[str, bool] = {}
    for m in parsed.marbles:
        kw = {}
        if m.volume_m3 is not None and firsts.get(m.kind):
            kw["volume_m3"] = m.volume_m3  # the first of each kind set the tree's volume
        firsts[m.kind] = True
        if m.kind == "ferrofluid":
            world.add_ferrofluid_marble(m.x_m, **kw)
        else:
            world.add_liquid_marble(m.x_m, **kw)
    if parsed.needles:
        world.add_needle()
    return world


class _Env:
    """What the steps share: marble indices, radii, set-points, bonds, the parameters."""

    def __init__(self, parsed: Parsed, params: Params):
        from sandbox.physics import sphere_radius_m

        self.parsed, self.params = parsed, params
        self.index = {m.id: i for i, m in enumerate(parsed.marbles)}
        self.fms = [m.id for m in parsed.ferrofluid]
        self.slot = {mid: j for j, mid in enumerate(self.fms)}
        self.controlled = [self.index[m] for m in self.fms]
        self.radius = {}
        for m in parsed.marbles:
            v = m.volume_m3 or (params.marble.volume_m3 if m.kind == "ferrofluid"
                                else params.liquid.volume_m3)
            self.radius[m.id] = sphere_radius_m(v)
        self.setpoints = [Setpoint(parsed.marble(mid).x_m) for mid in self.fms]
        self.bonds: set[tuple[int, int]] = set()

    def pair(self, a: str, b: str) -> tuple[int, int]:
        i, j = self.index[a], self.index[b]
        return (min(i, j), max(i, j))

    def x(self, tick: Tick, mid: str) -> float:
        xs = tick.measurement.x_m
        i = self.index[mid]
        return float(xs[i]) if len(xs) > i else math.nan

    def contact_m(self, fm: str, target: str, x_fm: float, x_target: float) -> float:
        side = 1.0 if x_target >= x_fm else -1.0
        return x_target - side * (self.radius[fm] + self.radius[target])

    def needle_target_m(self, fm: str) -> float:
        return self.params.needle.tip_x_m - self.radius[fm]


class _Active:
    """A single step while it runs."""

    def __init__(self, env: _Env, step: Step, tick: Tick, attempt: int,
                 t0: float | None = None):
        self.env, self.step, self.attempt = env, step, attempt
        # the step's start: the tick's time, or where the last step ended on the clock
        self.t0 = tick.t_s if t0 is None else t0
        self.helper: Any = None
        self.on_schedule = bool(step.args.get("on_schedule", False))
        self.end_s: float | None = None  # set when done on the clock: the planned end, s
        self._late = False  # a tick at or after the planned end has passed without the end
        self.outcome = ""  # a dispense's or extract's own word for how it ended
        # a marble the step plans from at its start (a fetch's target, a dispense's cargo)
        # had no finite measurement on that tick (a dropped frame): the step fails on its
        # first update with why (its on_failure decides), never a path planned from NaN
        self.unseen = ""
        a, k = step.args, step.kind
        mid = step.marble
        if mid is None:  # hold / wait for every FM
            self.seg = None
            for sp in env.setpoints:
                sp.traj = Constant(sp.traj(self.t0)[0])
            self.timeout = a.get("duration_s", 0.0) + 1.0 if "event" not in a else 60.0
            if "duration_s" in a:
                self.t_end = self.t0 + a["duration_s"]
            else:
                self.t_end = math.inf
        else:
            sp = env.setpoints[env.slot[mid]]
            x0 = sp.traj(self.t0)[0]  # where the last step's path is (not the plan ahead)
            contact = None
            if k == "fetch":
                tgt = a["target"]
                x_tgt = env.x(tick, tgt)
                if (math.isfinite(x_tgt) or "to_m" in a
                        or a.get("shape") == "sine"):  # (these need no contact point)
                    contact = env.contact_m(mid, tgt, x0, x_tgt)
                else:
                    self.unseen = f"{tgt!r} not measured at the step's start (a lost frame)"
                    contact = x0
            needle = env.needle_target_m(mid) if k == "extract" else None
            self.seg = plan.segment(step, x0, self.t0, contact, needle, estimate=False)
            sp.traj = self.seg.traj
            self.t_end = self.seg.t_end_s
            self.timeout = plan.default_timeout_s(step, self.seg, self.t0,
                                                  a.get("settle_s", plan.SETTLE_S))
        if step.timeout_s is not None:
            self.timeout = step.timeout_s
        self.deadline = self.t0 + self.timeout
        self.cargo: tuple[int, int] | None = None
        carries = k in ("carry", "push", "dispense") or (k == "mix" and "cargo" in a)
        if mid is not None and carries:
            self.cargo = env.pair(mid, a["cargo"])
        self.result: dict[str, Any] = {}
        if k == "dispense" and mid is not None:
            from sandbox.protocol.steps import Dispense

            i, j = env.index[mid], env.index[a["cargo"]]
            if "side" in a:  # where the cargo is taken to be (the paper's carry: right)
                side = 1.0 if a["side"] == "right" else -1.0
            else:  # measured at the step's start
                x_fm, x_lm = env.x(tick, mid), env.x(tick, a["cargo"])
                if not (math.isfinite(x_fm) and math.isfinite(x_lm)):
                    self.unseen = (f"{mid!r} or {a['cargo']!r} not measured at the step's "
                                   "start (a lost frame): the cargo's side is not known")
                side = 1.0 if x_lm >= x_fm else -1.0
            angles = (180.0, 0.0) if side > 0 else (0.0, 180.0)
            self.helper = Dispense(self.t0, env.params.coil.fixed_current_a,
                                   a.get("gap_m", plan.GAP_M), a.get("settle_s", plan.SETTLE_S),
                                   env.radius[mid] + env.radius[a["cargo"]], i, j, side, angles)
            self.result["dispense_at_s"] = self.t0
        if k == "extract" and mid is not None:
            from sandbox.protocol.steps import Press

            self.helper = Press(env.params, env.index[mid], a.get("contact_tol_m", CONTACT_TOL_M))
            self.v_needle0 = _needle_volume(tick)
        # before this time (s), a tick without events leaves :meth:`update` "running" with
        # nothing changed: the comparisons update makes (its bonds change only by events);
        # a dispense or extract reads every tick's measurement (-inf: never)
        until = self.deadline - 1e-9
        if k in ("dispense", "extract"):
            until = -math.inf
        elif k == "fetch":
            if self.on_schedule:
                until = min(until, self.t_end - 1e-9)
        elif not (k == "wait" and "event" in a):
            until = min(until, self.t_end - 1e-9)
        self.quiet_until_s = until

    def update(self, tick: Tick) -> tuple[str, ActuationResult | None]:
        """``("running" | "done" | "failed:<reason>", command or None)``."""
        env, step, a, k = self.env, self.step, self.step.args, self.step.kind
        t = tick.t_s
        if self.unseen:
            return f"failed:{self.unseen}", None
        lost = self.cargo is not None and self.cargo not in env.bonds
        if lost and k != "dispense" and not self.on_schedule:
            return f"failed:cargo {a['cargo']!r} is not attached to {step.marble!r}", None
        if k == "dispense":
            cmd = self.helper.command()
            why = self.outcome = self.helper.stop(tick)  # notes the release first
            if self.helper.t_release is not None:
                self.result["released_at_s"] = self.helper.t_release
            if lost and self.helper.t_release is None and not self.on_schedule:
                return f"failed:cargo {a['cargo']!r} is not attached to {step.marble!r}", None
            if why == "dispensed":
                return "done", cmd
            if why == "reattached":
                return "failed:the cargo re-attached after its release", cmd
            return self._timeout(t, "not released"), cmd
        if k == "extract":
            cmd = self.helper(tick)
            why = self.outcome = self.helper.stop(tick)
            until = a.get("until", "either")
            vol = _needle_volume(tick) - self.v_needle0
            self.result["extracted_m3"] = vol
            self.result.update(self.helper.times())
            if "volume_m3" in a and vol >= a["volume_m3"]:
                return "done", cmd
            if why == "extraction_complete" and until in ("either", "complete"):
                return "done", cmd
            if why == "needle_full" and until in ("either", "full"):
                return "done", cmd
            if why:
                return f"failed:{why.replace('_', ' ')} before {until}", cmd
            return self._timeout(t, "no contact" if self.helper.contact_at is None
                                 else "extraction not finished"), cmd
        if k == "fetch":
            if env.pair(step.marble, a["target"]) in env.bonds:  # type: ignore[arg-type]
                self.result["attached_at_s"] = t
                return "done", None
            if self.on_schedule and t >= self.t_end - 1e-9:  # its path ended unattached
                return self._on_time(), None
            return self._timeout(t, f"{a['target']!r} not attached"), None
        if k == "wait" and "event" in a:
            if any(e.kind == a["event"] for e in tick.events):
                return "done", None
            return self._timeout(t, f"no {a['event']} event"), None
        if t >= self.t_end - 1e-9:
            if k in ("move", "carry", "push") and "to_m" in a and not self.on_schedule:
                err = env.x(tick, step.marble) - a["to_m"]  # type: ignore[arg-type]
                if not abs(err) <= a.get("tol_m", plan.TOL_M):
                    self._late = True
                    return self._timeout(t, f"{step.marble!r} {err * 1e3:+.2f} mm from to_m "
                                         f"(tol_m {a.get('tol_m', plan.TOL_M) * 1e3:g} mm)"), None
            return self._on_time(), None
        return self._timeout(t, "not finished"), None

    @property
    def clock_end(self) -> float | None:
        """The planned end (s) when the step surely ends then (its success on the clock: no
        event, measurement or tol_m wait decides it), else None."""
        return _clock_end(self.step, self.t_end)

    def _on_time(self) -> str:
        """Done at the planned end: on its first tick, the next step starts from the planned
        end time (a sequence of timed steps is then one continuous path, as a scenario's
        piecewise trajectory); later (it waited for ``tol_m``), from the tick's."""
        if not self._late and math.isfinite(self.t_end):
            self.end_s = self.t_end
        return "done"

    def _timeout(self, t: float, why: str) -> str:
        if t >= self.deadline - 1e-9:
            return f"failed:timeout after {self.timeout:g} s ({why})"
        return "running"


def _clock_end(step: Step, t_end: float) -> float | None:
    """``t_end`` (s) if ``step`` ends on the clock when it succeeds, else None."""
    a, k = step.args, step.kind
    timed = (k in ("hold", "mix") or (k == "wait" and "event" not in a)
             or (k in ("move", "carry", "push") and ("to_m" not in a or a.get("on_schedule"))))
    return t_end if timed and math.isfinite(t_end) else None


def _needle_volume(tick: Tick) -> float:
    sim = tick.plant.simulated
    if sim is None:
        return math.nan
    return float(getattr(sim, "needle_volume_m3", 0.0))  # World.state()'s, without the state


class _Parallel:
    """A parallel block: its sub-steps at once, done when all are done."""

    def __init__(self, env: _Env, step: Step, tick: Tick, attempt: int,
                 t0: float | None = None):
        self.step, self.t0 = step, tick.t_s if t0 is None else t0
        self.end_s: float | None = None  # a block hands over at the tick it ends
        self.outcome = ""
        self.subs = [_Active(env, s, tick, attempt, t0) for s in step.steps]
        self.state = ["running"] * len(self.subs)
        self.timeout = step.timeout_s if step.timeout_s is not None else max(
            s.timeout for s in self.subs)
        self.deadline = self.t0 + self.timeout
        self.result: dict[str, Any] = {}

    def update(self, tick: Tick) -> tuple[str, ActuationResult | None]:
        for i, s in enumerate(self.subs):
            if self.state[i] == "running":
                self.state[i], _ = s.update(tick)
                if self.state[i] != "running":
                    self.result[s.step.label] = {"status": self.state[i], "t_s": tick.t_s,
                                                 **s.result}
        for i, st in enumerate(self.state):
            if st.startswith("failed:"):
                return f"failed:step {self.subs[i].step.label}: {st[7:]}", None
        if all(st == "done" for st in self.state):
            return "done", None
        if tick.t_s >= self.deadline - 1e-9:
            return f"failed:timeout after {self.timeout:g} s", None
        return "running", None


class Sequencer:
    """The protocol's steps in order: the loop's supervisor, its stop and its metrics.

    Each tick it notes the plant's attach/detach events (which pairs are bonded), lets the
    running step decide (running, done, failed) and may replace the command (dispense,
    press); a finished step starts the next on the same tick, from the set-point where the
    last one left it. ``on_failure``: ``abort`` ends the run (``stopped_by`` ``step_failed``),
    ``skip`` goes on, ``retry N`` starts the step again up to N times.
    """

    #: it reads only its tick (sandbox.control.loop.TickOnlySupervisor): ensembles call it
    tick_only: Literal[True] = True

    def __init__(self, parsed: Parsed, params: Params):
        self.parsed = parsed
        self.env = _Env(parsed, params)
        self.i = 0  # index of the current step
        self.active: _Active | _Parallel | None = None
        self.attempt = 0
        self.ended = ""
        self.records: list[dict[str, Any]] = [
            {"step": s.label, "kind": s.kind, "name": s.name, "marbles": s.marbles(),
             "status": "not_run", "reason": "", "attempts": 0, "t_start_s": None,
             "t_end_s": None}
            for s in parsed.steps
        ]
        self.step_events: list[StepEvent] = []
        self.outcome = ""  # the last dispense's or extract's word: dispensed, reattached, ...
        self.duration_s = math.inf  # the run's length (build_scenario sets it), s
        #: Before this time (s) a tick without events changes nothing: the call returns None
        #: and :meth:`stop` says "" (the running step ends on the clock or an event; -inf:
        #: call it every tick). A caller may skip such ticks (the lean loop's members do).
        self.quiet_until_s = -math.inf
        self._prime()

    def _prime(self) -> None:
        """The first step's paths from t = 0 in the set-points before the first tick (from the
        declared positions), so that tick has the path's set-point and feed-forward (the step
        itself starts on that tick, from the measurement); and the steps after it planned
        ahead where they start on the clock."""
        env = self.env
        first = self.parsed.steps[0]
        t_end: float = math.inf
        for s in first.steps if first.kind == "parallel" else (first,):
            mid = s.marble
            if mid is None or s.kind in ("wait", "dispense"):
                t_end = s.args.get("duration_s", math.inf)
                continue
            sp = env.setpoints[env.slot[mid]]
            x0 = sp(0.0)[0]
            contact = None
            if s.kind == "fetch":
                tgt = s.args["target"]
                contact = env.contact_m(mid, tgt, x0, self.parsed.marble(tgt).x_m)
            needle = env.needle_target_m(mid) if s.kind == "extract" else None
            seg = plan.segment(s, x0, 0.0, contact, needle, estimate=False)
            sp.traj = seg.traj
            t_end = seg.t_end_s
        if first.kind != "parallel":
            self._plan_ahead(0, _clock_end(first, t_end))

    #: How many steps ahead the set-points are planned (a preview is a second or so).
    AHEAD = 3

    def _plan_ahead(self, i: int, t_end: float | None) -> None:
        """Plan the steps after step ``i`` into the set-points (:attr:`Setpoint.ahead`) while
        each starts at a known time (its predecessor ends on the clock, ``t_end``, s) and its
        path needs no measurement, exactly as the run will start them then."""
        env = self.env
        for sp in env.setpoints:
            sp.ahead = []
        steps = self.parsed.steps
        x = {mid: env.setpoints[env.slot[mid]].traj for mid in env.fms}  # the paths now
        for j in range(i + 1, min(i + 1 + self.AHEAD, len(steps))):
            s = steps[j]
            if t_end is None or s.kind == "parallel" or s.kind == "fetch" or s.kind == "dispense":
                return  # a fetch's contact, a dispense's side: from the measurement
            if s.marble is None:  # every FM holds
                for mid in env.fms:
                    sp = env.setpoints[env.slot[mid]]
                    held = Constant(x[mid](t_end)[0])
                    sp.ahead.append((t_end, held))
                    x[mid] = held
                t_end = _clock_end(s, t_end + s.args["duration_s"]) if "duration_s" in \
                    s.args else None
                continue
            mid = s.marble
            needle = env.needle_target_m(mid) if s.kind == "extract" else None
            seg = plan.segment(s, x[mid](t_end)[0], t_end, None, needle, estimate=False)
            env.setpoints[env.slot[mid]].ahead.append((t_end, seg.traj))
            x[mid] = seg.traj
            t_end = _clock_end(s, seg.t_end_s)

    @property
    def trajectories(self) -> list[Setpoint]:
        return self.env.setpoints

    @property
    def current(self) -> str:
        """The label of the step running now ("" when none)."""
        return self.parsed.steps[self.i].label if self.active is not None else ""

    def _emit(self, tick: Tick, kind: str, **data: Any) -> None:
        from sandbox.protocol.steps import STEP_EVENTS

        assert kind in STEP_EVENTS
        e = StepEvent(tick.t_s, kind, data)
        tick.events.append(e)  # into the row's events and the run's event list
        self.step_events.append(e)

    def _start(self, tick: Tick, t0: float | None = None) -> None:
        step = self.parsed.steps[self.i]
        cls = _Parallel if step.kind == "parallel" else _Active
        self.active = cls(self.env, step, tick, self.attempt, t0)
        rec = self.records[self.i]
        rec["attempts"] = self.attempt + 1
        if rec["t_start_s"] is None:
            rec["t_start_s"] = self.active.t0
        ends = None if isinstance(self.active, _Parallel) else self.active.clock_end
        self._plan_ahead(self.i, ends)
        rec["status"] = "running"
        self._emit(tick, "step_started", step=step.label, do=step.kind,
                   attempt=self.attempt + 1)

    def __call__(self, tick: Tick) -> ActuationResult | None:
        if tick.t_s < self.quiet_until_s and not tick.events:
            return None
        self.quiet_until_s = -math.inf
        for e in tick.events:
            ids = (e.data or {}).get("ids")
            if ids is not None and e.kind == "attach":
                self.env.bonds.add(tuple(ids))
            elif ids is not None and e.kind == "detach":
                self.env.bonds.discard(tuple(ids))
        if self.ended:
            return None
        if self.active is None:
            self._start(tick)
        cmd = None
        for _ in range(len(self.parsed.steps) + 10):  # steps that end on the tick they start
            assert self.active is not None
            state, cmd = self.active.update(tick)
            if state == "running":
                if isinstance(self.active, _Active):
                    self.quiet_until_s = self.active.quiet_until_s
                return cmd
            t_end = self.active.end_s if state == "done" else None
            if not self._finish(tick, state, t_end):
                return cmd
            if self.ended:
                return cmd
            self._start(tick, t_end)
        return cmd

    def _finish(self, tick: Tick, state: str, t_end: float | None = None) -> bool:
        """Record the end of the current step (at ``t_end``, s, when it ended on the clock,
        else at the tick); True if another step starts now."""
        step, rec = self.parsed.steps[self.i], self.records[self.i]
        assert self.active is not None
        rec["t_end_s"] = tick.t_s if t_end is None else t_end
        rec.update(self.active.result)
        if self.active.outcome:
            self.outcome = self.active.outcome
        if state == "done":
            rec["status"], rec["reason"] = "done", ""
            self._emit(tick, "step_done", step=step.label, do=step.kind)
        else:
            why = state[len("failed:"):]
            rec["reason"] = why
            self._emit(tick, "step_failed", step=step.label, do=step.kind, reason=why)
            if step.on_failure == "retry" and self.attempt < step.retries:
                self.attempt += 1
                rec["status"] = "retrying"
                self._start(tick)
                return False
            if step.on_failure == "skip":
                rec["status"] = "skipped"
                self._emit(tick, "step_skipped", step=step.label, do=step.kind)
            else:
                rec["status"] = "failed"
                self.active = None
                self.ended = "step_failed"
                return False
        self.active, self.attempt = None, 0
        self.i += 1
        if self.i >= len(self.parsed.steps):
            self.ended = "protocol_done"
            return False
        return True

    def stop(self, tick: Tick) -> str:
        return self.ended

    def outcome_stop(self, tick: Tick) -> str:
        """:meth:`stop`, naming how the last dispense or extract ended when it did
        (``dispensed``, ``extraction_complete``, ...: the paper scenarios' stop reasons)."""
        return (self.outcome or self.ended) if self.stop(tick) else ""

    def metrics(self, rows: Any, events: Any, plant: Any) -> dict[str, Any]:
        """``protocol``: every step's record with its tracking error; the run's status.
        ``rows``: the run's rows as dicts or as columns (:data:`sandbox.control.metrics.Rows`:
        ``reads_columns``, so an ensemble hands it its columns without making dicts)."""
        t = column(rows, "t_s")  # (the rows as dicts or as columns: the same bits)
        recs = []
        for j, (s, rec) in enumerate(zip(self.parsed.steps, self.records, strict=True)):
            r = dict(rec)
            if j == self.i and self.active is not None:  # the step the run ended in
                r.update(self.active.result)
            if r["status"] == "running":
                whole = len(t) and t[-1] >= self.duration_s - 0.5 / self.env.params.camera.fps
                if whole:  # the loop ran its whole duration: not a stop (Ctrl-C, an error)
                    r["status"] = "unfinished"
                    r["reason"] = "the run's duration (task.duration_s) ended in this step"
                else:
                    r["status"], r["reason"] = "interrupted", "the run stopped in this step"
                r["t_end_s"] = float(t[-1]) if len(t) else None
            if r["t_start_s"] is not None and r["t_end_s"] is not None:
                r["duration_s"] = r["t_end_s"] - r["t_start_s"]
                r.update(self._tracking(rows, t, s, r["t_start_s"], r["t_end_s"]))
            else:
                r["duration_s"] = None
            r["success"] = r["status"] == "done"
            recs.append(r)
        failed = next((r for r in recs if r["status"] == "failed"), None)
        stopped = next((r for r in recs if r["status"] == "interrupted"), None)
        unfinished = next((r for r in recs if r["status"] == "unfinished"), None)
        status = ("failed" if failed else "interrupted" if stopped
                  else "completed" if self.ended == "protocol_done" else "incomplete")
        out: dict[str, Any] = {
            "protocol": {
                "name": self.parsed.name,
                "setup": self.parsed.setup,
                "status": status,
                "current_step": (stopped or unfinished or {}).get("step"),
                "steps": recs,
                "n_done": sum(r["status"] == "done" for r in recs),
                "n_steps": len(recs),
            },
            "step_events": [{"t": e.t_s, "kind": e.kind, **e.data} for e in self.step_events],
        }
        att = [e.t_s for e in events if e.kind == "attach"]
        out["attached_at_s"] = att[0] if att else math.nan
        ex = [r for r in recs if r["kind"] == "extract" and "extracted_m3" in r]
        if ex:
            v0 = self.env.params.marble.volume_m3
            out["extracted_fraction"] = ex[-1]["extracted_m3"] / v0
        if failed:
            out["status"] = "failed"
            out["error"] = f"step {failed['step']} ({failed['kind']}): {failed['reason']}"
        elif status == "incomplete":  # the run's duration ended first
            out["status"] = "failed"
            out["error"] = "the run's duration (task.duration_s) ended before the last step"
        return out

    def _tracking(self, rows, t, step: Step, t0: float, t1: float) -> dict[str, Any]:
        fms = [m for m in step.marbles() if m in self.env.slot]
        sel = (t >= t0) & (t <= t1)
        if not fms or not sel.any():
            return {}
        errs = []
        for m in fms:
            col = f"err{self.env.index[m]}_m"
            e = column(rows, col)[sel]
            errs.append(np.abs(e[np.isfinite(e)]))
        e = np.concatenate(errs) if errs else np.zeros(0)
        if not len(e):
            return {}
        return {"mae_mm": float(e.mean() * 1e3), "max_error_mm": float(e.max() * 1e3)}


# the metrics read the rows through sandbox.control.metrics (dicts or columns, the same bits)
Sequencer.metrics.__dict__["reads_columns"] = True


def planned_duration_s(parsed: Parsed, params: Params) -> float:
    """The run's longest duration: the sum of the steps' timeouts (capped at
    ``task.duration_s``), s."""
    from sandbox.protocol.physcheck import build_plan

    pl = build_plan(parsed, params)
    return min(sum(r["timeout_s"] * (1 + r.get("retries", 0)) for r in pl["steps"]) + 1.0,
               params.task.duration_s)


class ProtocolModule:
    """A protocol seen as a scenario module (``NAME``, ``default_params``, ``make_world``,
    ``build``), so the scenario runner runs it and writes its run folder."""

    DESCRIPTION = "a protocol (sandbox protocol run)"

    def __init__(self, parsed: Parsed, params: Params, source: str = ""):
        self.parsed, self.params, self.source = parsed, params, source
        self.NAME = "protocol"
        self.N_LIGHT = sum(m.kind == "liquid" for m in parsed.marbles)  # the rig's trackers
        self.sequencer: Sequencer | None = None

    def default_params(self) -> Params:
        return self.params

    def make_world(self, params: Params) -> Any:
        return make_world(self.parsed, params)

    def build(self, params: Params) -> Any:
        sc = build_scenario(self.parsed, params)
        self.sequencer = sc.supervisor
        return sc


def build_scenario(parsed: Parsed, params: Params, **kw: Any) -> Any:
    """The :class:`~sandbox.tasks.base.Scenario` that runs ``parsed`` with ``params``: the
    setup's actuation map and controller (a step's own where it names one), one set-point per
    FM and a new :class:`Sequencer` as supervisor, stop and metrics (``scenario.supervisor``).
    ``kw`` replaces the Scenario's fields (a scenario built from its protocol gives its own
    duration, title, stop, metrics and screenshots)."""
    from sandbox.control.controller import build_controller
    from sandbox.tasks.base import Scenario

    seq = Sequencer(parsed, params)
    amap = actuation_map(parsed, params)
    trajs = seq.trajectories
    n = len(trajs)
    ctl: Any = build_controller(params, n, actuation_map=amap, trajectories=trajs)
    kinds = {s.controller for s in _flat(parsed.steps) if s.controller}
    if kinds:
        ctl = Switching(params, n, amap, trajs, ctl, seq)
    fields: dict[str, Any] = {
        "duration_s": planned_duration_s(parsed, params) if "duration_s" not in kw else 0.0,
        "title": f"Protocol {parsed.name}, Setup {parsed.setup}",
        "stop": seq.stop, "metrics": seq.metrics, "screenshots_s": (),
        "n_marbles": len(parsed.marbles),
    }
    fields.update(kw)
    seq.duration_s = float(fields["duration_s"])
    return Scenario(controller=ctl, actuation_map=amap, trajectories=trajs,
                    controlled=seq.env.controlled, supervisor=seq, **fields)


def paper_protocol(name: str) -> dict[str, Any]:
    """The document of a protocol of ``sandbox/protocol/paper/`` (``name``: its file), the
    definition of a scenario built from it: a new copy on each call (the caller may change
    it), the file read and parsed once per process (an ensemble builds each member's)."""
    import copy

    return copy.deepcopy(_paper_document(name))


@functools.cache
def _paper_document(name: str) -> dict[str, Any]:
    import tomllib

    path = Path(__file__).with_name("paper") / name
    with path.open("rb") as fh:
        return tomllib.load(fh)


def scheduled_start_s(parsed: Parsed, label: str) -> float:
    """When step ``label`` is planned to start, s: each step's path from the last one's end
    (:func:`plan.segment`, the run's), a fetch taken to its path's end (``until_s``), i.e.
    the schedule of a protocol whose steps keep it (``on_schedule``)."""
    t = 0.0
    x = {m.id: m.x_m for m in parsed.ferrofluid}
    for step in parsed.steps:
        if step.label == label:
            return t
        ends = []
        for s in step.steps if step.kind == "parallel" else (step,):
            if s.marble is None or s.marble not in x:
                ends.append(t + s.args.get("duration_s", 0.0))
                continue
            seg = plan.segment(s, x[s.marble], t, estimate=False)
            x[s.marble] = seg.x_end_m if math.isfinite(seg.x_end_m) else x[s.marble]
            ends.append(seg.t_end_s if math.isfinite(seg.t_end_s) else t)
        t = max(ends, default=t)
    raise KeyError(label)


def _flat(steps: tuple[Step, ...]) -> list[Step]:
    return [x for s in steps for x in ((s, *s.steps) if s.kind == "parallel" else (s,))]


class Switching:
    """The run's controller, or a step's own (``controller = "lqr"``) while that step runs;
    each kind is built once from the run's parameters with ``control.kind`` set."""

    def __init__(self, params: Params, n: int, amap: Any, trajs: Any, base: Any,
                 seq: Sequencer):
        self.params, self.n, self.amap, self.trajs = params, n, amap, trajs
        self.base, self.seq = base, seq
        self.built: dict[str, Any] = {}

    def _now(self) -> Any:
        seq = self.seq
        if seq.active is None:
            return self.base
        kind = seq.parsed.steps[seq.i].controller
        if not kind:
            return self.base
        if kind not in self.built:
            from sandbox.control.controller import build_controller
            from sandbox.params import override

            p2 = override(self.params, {"control.kind": kind})
            self.built[kind] = build_controller(p2, self.n, actuation_map=self.amap,
                                                trajectories=self.trajs)
        return self.built[kind]

    def reset(self) -> None:
        self.base.reset()
        for c in self.built.values():
            c.reset()

    def update(self, t_s, x_m, x_d_m, v_d_m_s, a_d_m_s2):
        self._cur = self._now()
        return self._cur.update(t_s, x_m, x_d_m, v_d_m_s, a_d_m_s2)

    def saturation(self, f_des_n, f_achieved_n, saturated):
        return getattr(self, "_cur", self.base).saturation(f_des_n, f_achieved_n, saturated)


def steps_record(module: Any) -> dict[str, Any] | None:
    """The ``protocol`` section of a run its loop did not finish (an exception, a rig fault):
    the steps done, the step it was in (``interrupted``), the rest ``not_run``."""
    seq = getattr(module, "sequencer", None)
    if seq is None:
        return None
    pr = seq.metrics([], [], None)["protocol"]
    if pr["status"] in ("interrupted", "incomplete"):
        pr["status"] = "failed"
    return pr


def add_steps_record(module: Any, metrics_path: Path) -> None:
    """Add :func:`steps_record` to a ``metrics.json`` already written (nothing is lost)."""
    import json

    from sandbox.tasks.runner import jsonable

    pr = steps_record(module)
    if pr is None:
        return
    try:
        m = json.loads(metrics_path.read_text())
    except (OSError, ValueError):
        m = {}
    m["protocol"] = pr
    metrics_path.write_text(json.dumps(jsonable(m), indent=2))


def rig_module(path: str, sets: Any = (), seed: int | None = None,
               check: bool = True) -> tuple[ProtocolModule, Params]:
    """A protocol file as the scenario module ``sandbox hw run --protocol`` runs (and the
    emulator simulates), with its parameters; one-line errors before the port is opened.

    On the rig the tracker reports the dark (ferrofluid) marbles first, so they must be
    declared first; with ``check`` a protocol the physical check fails is refused.
    """
    from sandbox.errors import ConfigError
    from sandbox.params import parse_set
    from sandbox.protocol.schema import Protocol

    kv = dict(parse_set(x) for x in sets)
    proto = Protocol.load(path)
    parsed = proto.check(kv)
    if parsed.layout is not None:
        raise ConfigError(f"protocol {path}: layout = {parsed.layout!r}: the rig has Setup 3's "
                          "two magnets, not an actuator array (run it in simulation)")
    kinds = [m.kind for m in parsed.marbles]
    if kinds != sorted(kinds):  # "ferrofluid" < "liquid"
        raise ConfigError(f"protocol {path}: on the rig the camera reports the ferrofluid "
                          "marbles first: declare them before the liquid ones")
    params = protocol_params(parsed, kv, seed)
    if check:
        from sandbox.protocol.physcheck import build_plan

        bad = [r for r in build_plan(parsed, params)["steps"] if r["verdict"] == "fail"]
        if bad:
            r = bad[0]
            raise ConfigError(f"protocol {path}: the check predicts step {r['step']} "
                              f"({r['kind']}) to fail ({r['reason']}): not run on the rig "
                              f"(sandbox protocol check {path})")
    module = ProtocolModule(parsed, params, path)
    module.N_LIGHT = kinds.count("liquid")
    return module, params


def run_dir_module(path: str | Path) -> tuple[ProtocolModule, Params]:
    """The protocol and parameters of a protocol's run folder (its ``protocol.toml`` and
    ``params.json``): what ``sandbox view DIR`` re-renders the run's frames from."""
    from sandbox.errors import ConfigError
    from sandbox.params import load_file, override
    from sandbox.protocol.schema import Protocol

    d = Path(path)
    if not (d / "protocol.toml").is_file():
        raise ConfigError(f"run directory {d}: a protocol's run without protocol.toml")
    parsed = Protocol.load(d / "protocol.toml").check()
    flat = {k: v for k, v in load_file(d / "params.json").items() if not k.startswith("__")}
    params = override(protocol_params(parsed), flat)
    return ProtocolModule(parsed, params, str(d / "protocol.toml")), params


def run_protocol(parsed: Parsed, params: Params, out_dir: str | Path, *, plots: bool = True,
                 quiet: bool = True, plant: Any = None, source: str = "",
                 live: Any = None, document: str | None = None) -> Any:
    """Run a checked protocol; returns the runner's :class:`~sandbox.tasks.runner.RunResult`.

    Writes ``out_dir`` as ``sandbox run`` does (``params.json``, ``log.csv``, ``metrics.json``
    with ``protocol`` and ``step_events``, plots) plus ``protocol.toml`` (the document run)
    and ``timeline.png`` (planned and run positions). Ctrl-C: the runner writes the metrics
    (the step it was in) and the log to that tick, then raises KeyboardInterrupt. ``live``:
    the viewer's hook (``--live``), as for ``sandbox run``. ``document``: the protocol's TOML
    text, written to ``protocol.toml`` first (``sandbox view DIR`` needs it).
    """
    from sandbox.tasks.runner import run_scenario

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if document is not None:
        (out / "protocol.toml").write_text(document)
    module = ProtocolModule(parsed, params, source)
    write_run_plan(parsed, params, out)  # before the run: the live page reads it
    try:
        res = run_scenario(module, params, out, plant=plant, plots=plots, quiet=quiet,
                           screenshots_s=(), lean=False, live=live)
    except Exception:  # the runner wrote metrics.json without the steps: add where it was
        add_steps_record(module, out / "metrics.json")
        raise
    finally:
        if plots:
            _timeline(parsed, params, out)
    return res


def write_run_plan(parsed: Parsed, params: Params, out: Path) -> None:
    """The run folder's ``plan.json`` in the viewer's schema (docs/viewer.md: ``steps`` with
    ``index``, ``kind``, ``marbles``, ``start_s``, ``end_s``; ``marbles`` with each planned
    path ``t_s``, ``x_m``), the physical check's full plan under ``check``; the viewer shows
    it with the current step. A plan that cannot be built is left out (the run goes on)."""
    import json

    from sandbox.protocol.physcheck import build_plan
    from sandbox.tasks.runner import jsonable

    try:
        pl = build_plan(parsed, params)
    except (OSError, ValueError):
        return
    steps = [{"index": j + 1, "kind": str(r["kind"]), "marbles": list(r["marbles"]),
              "start_s": float(r["t_start_s"]), "end_s": float(r["t_end_s"])}
             for j, r in enumerate(pl["steps"])]
    doc = {"steps": steps, "marbles": pl["paths"], "check": pl}
    (out / "plan.json").write_text(json.dumps(jsonable(doc), indent=2))


def _timeline(parsed: Parsed, params: Params, out: Path) -> None:
    """``timeline.png``: the plan with what ran over it (when a log exists)."""
    from sandbox.protocol.physcheck import build_plan, plot_timeline

    try:
        pl = build_plan(parsed, params)
        plot_timeline(pl, out / "timeline.png", log=out / "log.csv")
    except (OSError, ValueError):  # a plot is not worth losing the run's outcome for
        pass
