"""Ensembles (issues 15, 25): N runs of one scenario in lockstep in one process.

Each member is a world of its own (the same geometry; its own plant parameters, seed and
reference) with its own controller parameters. One tick of the ensemble is one tick of every
member, as :func:`sandbox.control.loop.run_loop` would do it for that member alone, and with
the same objects (issue 25: no hand-written twin of a controller, map or camera here):

* the members' controllers stacked into one (:func:`stack_controllers`: :meth:`~sandbox.
  control.controller.PIFeedForward.stack`, per-entry gains, model, flags and clamp, an
  ``active`` mask for members without a frame; PID, LQI and sliding mode on a raw or Kalman
  observer, :meth:`~sandbox.control.statefb.StateFeedback.stack`, the observers stacked too;
  PI + FF behind an observer, :meth:`~sandbox.control.observer.Observed.stack`; all of these
  with one entry per marble, for one, two or three marbles; one-marble MPC,
  :meth:`~sandbox.control.mpc.MPC.stack`, its plans one kernel), their maps into
  one map of their class (``stack`` and ``command_batch`` of Setup 1's on-axis map, of
  Setup 2's and 3's paper maps and of the two-marble paper map, Eq 18), the camera's measurement
  :func:`sandbox.world.camera.measured_m`: tick kernels that loop over entries, the Python
  source for a run alone and numba's compilation of it for an ensemble (:mod:`sandbox.jit`);
* other controller kinds (a user's class, members on different observer kinds) and maps
  are each member's own object, called member by member (:func:`batching_note` says so in
  one line).

The lean loop (:class:`_Lockstep`; ``setup1``, ``setup2``, ``setup3``, ``mixing-a/b``,
``identify`` on any of its setups: any one-marble run whose controllers stack, with a
stacking map on the plain camera model; and ``two-marbles`` and ``three-marbles``,
:data:`MULTI_MARBLE`, below): the
plant's part of a tick is one C call for every member (``fm_lockstep_plant`` in
``sandbox/world/lockstep.c``:
the steps, a capture recorded, the marble's state read into the tick's columns; the camera
noise is drawn beforehand from each member's generator, as its frames would draw it), then the
tick's objects above on ``(N,)`` arrays, then the set-points back in one call. A captured
member is recorded and goes on; a member that fails (at a magnet) ends there without holding
the others. With added forces (:mod:`sandbox.world.forces`: registered or configured, the same
for every member) the plant steps one step at a time (``fm_lockstep_steps``) and each force is
called once a step for every running member, on one context with a leading members axis
(``fm_lockstep_state`` reads the marbles' state, ``fm_lockstep_external`` writes the summed
force beside the external force): a member whose own call fails ends with that error; a force
declared ``per_member`` sends the ensemble to the per-tick path, where each member's world
steps alone (:func:`lockstep_refusal`, :func:`batching_note` say so); the batching is
:mod:`sandbox.world.forces.members`. The same loop runs single
runs of these scenarios (``sandbox run setup1``, ``sandbox run identify``, ...:
:mod:`sandbox.tasks.lean`) and writes members' ``log.csv``
(``logs=True``, :meth:`Ensemble.member_log`).

Two marbles (``two-marbles``, issue 25 item 3): a world of two marbles steps wholly in C
(the capillary and induced pair forces and the bonds' tension filter have C twins; what
needs Python is the bonds' bookkeeping, :meth:`Bonds.after_step <sandbox.world.bonds.Bonds.
after_step>`, only after a step in which marbles touched or a bond broke), so it takes the
lean loop: ``lockstep.c``'s marble columns are ``(T, n, n_m)``, every tick array has
``n_m`` entries a member (its marbles in world order: the two entries of its controller in
one stack, :func:`stack_controllers`, ``TwoMarbleMap.stack``'s kernel, the camera's ``2 n_m``
draws a frame). The kernel's step filters the held bonds' tensions (``fm_bond_filter``); a step in
which marbles began to touch or a bond's tension passed its pull-off stops that member there
(``lockstep.c``'s ``bond_step``), Python does that step's :meth:`Bonds.after_step
<sandbox.world.bonds.Bonds.after_step>` as the run alone does (the bond made or broken, its
event at that step), and the member's tick goes on in C: no member leaves the lean loop for
a bond. A two-marble ensemble the lean loop refuses
(MPC, a user's controller, another map model, added forces, ...) is not made
(:class:`ConfigError`): ``--ensemble`` runs its members one by one and says why in one line
(:func:`batching_note`).

Three marbles (``three-marbles``, issue 25 item 3) take the same lean loop: ``n_m`` = 3
marbles and the layout's five magnets a world, the three controller entries of each member
in one stack (:func:`stack_controllers`), the camera's ``2 n_m`` draws a frame, the same touch
rule. The array's allocator (:class:`~sandbox.arrays.allocation.ArrayMap`: a
Levenberg-Marquardt least squares, warm-started from the member's last tick) is stacked as
:meth:`ArrayMap.stack <sandbox.arrays.allocation.ArrayMap.stack>`, whose ``command_batch``
is one call of the allocator's tick kernel over all members (the one definition, which a
single run calls for one member; numba's compilation of it from :data:`sandbox.jit.THRESHOLD`
members on: about 16 us a member a tick against 0.25-0.4 ms member by member before). A
layout with small coils (their field steps in Python) is refused, member by member.

The other members (any run the lean loop refuses: a coil DAC, Python built-in effects, a
controller or map that does not stack, ...; ``lean=False``) take the per-tick path:
the members' steps up to the tick go to the compiled kernel in one call (``fm_run_many``); the
members whose steps need Python only for their added forces step one step at a time, the
forces called once for all of them (:meth:`Ensemble._added_forces`); a member whose next step
needs Python otherwise (its first step, no compiled kernel, Python built-in effects) takes
that step through its own :meth:`World.step`; the camera frames and the actuators stay per
member. On either path the references are read once a tick for each distinct trajectory
(members whose trajectories are equal share the reading).

Per-member metrics are those :func:`sandbox.tasks.runner.run_scenario` writes, bit for bit
(``tests/ensemble/test_ensemble.py`` checks a sample of members against single runs on
run_loop's path, and member logs byte for byte); ``wall_s`` and ``realtime_factor`` are the
ensemble's wall time shared out over its members, ``kernel`` is the path taken (``lean`` on
the lean loop).

Batched: scenarios without task logic (no supervisor, no early stop, no task metrics): one
marble, ``setup1``, ``setup2``, ``setup3``, ``mixing-a``, ``mixing-b`` and ``identify`` (its
multi-sine excitation is a trajectory like the others',
:func:`~sandbox.control.trajectories.multisine`; its fit, ``sandbox fit``, comes after the
run) (:data:`SUPPORTED`), and
two or three, ``two-marbles`` and ``three-marbles`` on the lean loop only
(:data:`MULTI_MARBLE`), ``carry`` and ``extract`` on the lean loop with their task logic
(:data:`SUPERVISED`, below; ``extract`` with a needle of Python's on the per-tick path,
:data:`PER_TICK_SUPERVISED`), and a protocol's own scenario
(:data:`BATCHED_PROTOCOLS`: ``sandbox protocol run --runs N --ensemble K``,
:mod:`sandbox.protocol.success`) on either path by the same predicates. What decides is the
scenario, not its name: task logic whose supervisor is a protocol's sequencer
(:func:`sequenced`) is called member by member in the tick; other task logic is refused
(:class:`Ensemble`), and ``--ensemble`` runs such members one by one and says so
(:mod:`sandbox.sweep.batched_executor`).

Extract (issue 25 item 3, :data:`SUPERVISED`): one FM and the needle, on the lean loop as
carry (below), its needle's uptake in C (``needle.c``: :meth:`Microneedle.enter_kernel
<sandbox.world.needle.Microneedle.enter_kernel>` and ``leave_kernel`` around each tick's
kernel steps, :meth:`_Lockstep._plant_needled`); a member stops after a step whose needle
raised an event or is Python's (``FM_NEEDLE``, ``FM_NEEDLE_PY``: the pressing force before
the shell breaks) for :meth:`Microneedle.after_kernel
<sandbox.world.needle.Microneedle.after_kernel>`, then the rest of its tick in C
(:meth:`_Lockstep._bonds`). With a needle whose uptake law is Python's (``needle.mode``
``tapered``, ``poiseuille``, ``washburn``) the ensemble takes the per-tick path
(:data:`PER_TICK_SUPERVISED`, said by :func:`batching_note`): the members' steps batched in
one ``fm_run_many`` call where their needle is in C, the camera's measurement, the controller
and the map where they stack; each member's own protocol sequencer (supervisor, stop,
metrics) called on the tick in run_loop's order (events, supervisor, apply, row, stop), its
rows kept for its metrics (:meth:`Ensemble._supervised`).

Carry (issue 25 item 3, :data:`SUPERVISED`): two marbles (the FM and its passive liquid
marble), the FM alone controlled on Setup 3's map. The camera, the log's columns and the
plant cover both marbles (``n_m`` = 2 a world); the controller and the map see the controlled
marble (``nc`` = 1 entry a member: run_loop's ``controlled``). Its supervisor, stop and
metrics are each member's own :class:`~sandbox.protocol.runtime.Sequencer`, called member by
member in the tick (:meth:`_Lockstep._supervise`, in run_loop's order: after the map and its
saturation, before the command is sent), on run_loop's :class:`~sandbox.control.loop.Tick`
with the member's plant events of the tick (the kernel's, :meth:`_Lockstep.timeline`); its
command replaces the map's (``supervised``, its reason and saturation in the row), the events
it adds follow the plant's in the tick's events, the set-points it plans are read each tick
(:meth:`_Lockstep._references`), and a member whose stop says so ends after that tick's row
(``stopped_by``, not an error) while the others go on; its task metrics are computed from its
rows and events with its world where it stopped. :func:`batching_note` says in one line that
the supervisor is what runs member by member.
"""

from __future__ import annotations

import itertools
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sandbox.control.controller import PIFeedForward
from sandbox.control.metrics import actuator_ranges, percentiles, saturated_fraction, tracking
from sandbox.errors import ConfigError
from sandbox.magnetics.actuation import REASONS, Setup1Map, Setup2Map, Setup3Map, TwoMarbleMap
from sandbox.magnetics.plant_io import ActuationResult, ActuatorCommand
from sandbox.params import Params
from sandbox.world.actuators import clip_current_a, energy_total_j
from sandbox.world.camera import CameraModel, Exposures, draw_rows, measured_m
from sandbox.world.forces import members as forces_members

SUPPORTED = ("setup1", "setup2", "setup3", "mixing-a", "mixing-b", "identify")
#: Batched on the lean loop only (issue 25 item 3): worlds of several marbles (the per-tick
#: path and the single run's lean path are one-marble); refused there, member by member.
MULTI_MARBLE = ("two-marbles", "three-marbles", "carry")
#: The registry's scenarios batched on the lean loop with their supervisor (the protocol's
#: sequencer) called member by member in the tick (:class:`_Lockstep`): ``carry``'s two
#: marbles, its FM controlled by Setup 3's map; ``extract``'s FM and needle (its uptake in C,
#: ``needle.c``, between the needle's ``enter_kernel`` and ``leave_kernel``). The ensemble
#: itself keys on the scenario (:func:`sequenced`), not on this name.
SUPERVISED = ("carry", "extract")
#: Batched too, not a scenario of the registry: a protocol's scenario
#: (sandbox.protocol.runtime.ProtocolModule, NAME "protocol"), its sequencer each member's own
#: (:func:`sequenced`), on the lean loop or the per-tick path.
BATCHED_PROTOCOLS = ("protocol",)
#: The registry's scenarios batched on the per-tick path with each member's own task logic
#: (its protocol's sequencer: supervisor, stop and metrics, called member by member on the
#: tick; issue 25 item 3) when the lean loop refuses them: ``extract`` with a needle whose
#: uptake runs in Python (``needle.mode`` other than pipette and constant;
#: :meth:`Ensemble._supervised`).
PER_TICK_SUPERVISED = ("extract",)


# why the others are refused (one line each; see the module docstring): none of the
# registry's now (a protocol's scenario is batched: BATCHED_PROTOCOLS)
REFUSED: dict[str, str] = {}

#: what of a batched multi-marble scenario still runs member by member inside the lean loop's
#: tick (said by batching_note)
#: (none since three-marbles' allocator is one kernel over the members, sandbox.arrays.
#: allocation's _alloc_tick)
MEMBER_BY_MEMBER: dict[str, str] = {
    "carry": "its supervisor (the protocol's sequencer: the tick's attach/detach events, the "
    "dispense command, steps planned from the measurement, the early stop, the task metrics) "
    "runs member by member inside the lean loop's tick; the physics, controller, map and "
    "camera are batched",
    "extract": "its supervisor (the protocol's sequencer: the approach, the press, the early "
    "stop, the task metrics) runs member by member inside the lean loop's tick; the physics "
    "(the needle's uptake included), controller, map and camera are batched",
}
# the same for any scenario whose supervisor is a protocol's sequencer (a protocol's own)
_SEQ_LEAN = MEMBER_BY_MEMBER["carry"]


def sequenced(sc: Any) -> bool:
    """Whether scenario ``sc``'s task logic is a supervisor that reads only its tick
    (:class:`~sandbox.control.loop.TickOnlySupervisor`, as the protocol's sequencer declares
    itself), which both loops call member by member on run_loop's :class:`Tick`: its time,
    measurement and events (and the needle's volume, on the per-tick path, where the world is
    synced), so the lean loop may call it (carry, extract, a protocol)."""
    from sandbox.control.loop import TickOnlySupervisor

    return isinstance(sc.supervisor, TickOnlySupervisor)


def check_supported(name: str) -> None:
    """Raise :class:`ConfigError` (one line) unless scenario ``name`` can run as an ensemble."""
    if (name not in SUPPORTED and name not in BATCHED_PROTOCOLS and name not in MULTI_MARBLE
            and name not in PER_TICK_SUPERVISED):
        why = REFUSED.get(name, "not a one-marble closed loop without task logic")
        raise ConfigError(
            f"--ensemble: scenario {name!r}: {why}; ensembles run "
            f"{', '.join(SUPPORTED + MULTI_MARBLE + PER_TICK_SUPERVISED)}"
        )


def _stacks(m: Any) -> bool:
    """Whether map ``m`` has a stacked kernel (the lean loop's): Setup 1's on-axis map, Setup
    2's or 3's paper map, the two-marble paper map, an actuator array's allocation
    (:class:`~sandbox.arrays.allocation.ArrayMap`, :func:`_is_array_map`)."""
    if type(m) is Setup1Map:
        return not (m.model == "vector" and m.vector_force is not None)
    if _is_array_map(m):
        return True
    return type(m) in (Setup2Map, Setup3Map, TwoMarbleMap) and m.model == "paper"


def _is_array_map(m: Any) -> bool:
    """Whether ``m`` is an actuator array's allocation (imported only when a map is not one of
    the setups': a run without an array does not import :mod:`sandbox.arrays`)."""
    if type(m) in (Setup1Map, Setup2Map, Setup3Map, TwoMarbleMap):
        return False
    from sandbox.arrays.allocation import ArrayMap

    return type(m) is ArrayMap


def _fallbacks(ctl: Any) -> dict[int, str]:
    """The tick's fallback notes of a stacked controller (member -> ``mpc_fallback:<why>``):
    only a stacked MPC falls back (:attr:`StackedMPC.notes`). Called every tick: a StackedMPC
    exists only once its module is imported (:func:`stack_controllers` imports it), so a run
    without MPC neither imports it nor pays an import statement a tick."""
    mpc = sys.modules.get("sandbox.control.mpc")
    return ctl.notes if mpc is not None and isinstance(ctl, mpc.StackedMPC) else {}


def stack_controllers(ctls: Sequence[Any], entries: int = 1) -> Any:
    """One controller for an ensemble's members (``entries`` each: one per controlled marble,
    in member order) when their kind stacks, else None: PI + FF (:meth:`PIFeedForward.stack`),
    PID / LQI / sliding mode on a raw or Kalman observer (:meth:`~sandbox.control.statefb.
    StateFeedback.stack`, the observers stacked with ``entries`` a member), PI + FF behind an
    observer (:meth:`~sandbox.control.observer.Observed.stack`), for any number of marbles;
    MPC of one or two marbles (:meth:`~sandbox.control.mpc.MPC.stack`, its plans one tick
    kernel). The others (a user's class, members on different observer kinds) run member by
    member."""
    kinds = {type(c) for c in ctls}
    if kinds == {PIFeedForward}:
        if all(c.kp.size == entries and c.ki.size == entries for c in ctls):
            return PIFeedForward.stack(ctls)
        return None
    from sandbox.control.mpc import MPC
    from sandbox.control.observer import MarbleKalman, Observed, RawObserver
    from sandbox.control.statefb import LQI, PID, SlidingMode, StateFeedback

    obs = {type(c.observer) for c in ctls if hasattr(c, "observer")}
    if len(obs) != 1 or not obs <= {RawObserver, MarbleKalman}:
        return None
    try:
        if kinds <= {PID, LQI, SlidingMode}:
            return StateFeedback.stack(ctls, entries)
        if kinds == {MPC} and all(c.n == entries for c in ctls):  # one tick kernel (MPC.stack)
            return MPC.stack(ctls)
        if kinds == {Observed} and all(
            type(c.inner) is PIFeedForward and c.inner.kp.size == entries
            and c.inner.ki.size == entries for c in ctls
        ):
            return Observed.stack(ctls, entries)
    except ConfigError:  # (a stack that cannot be made: member by member)
        return None
    return None


def unstacked_why(ctls: Sequence[Any], entries: int = 1) -> str:
    """Why :func:`stack_controllers` gives None for ``ctls`` (``entries`` each), one phrase."""
    return "a controller kind that does not stack (a user's class, mixed observer kinds)"


def _camera_refusal(worlds: Sequence[Any]) -> str:
    """Why the members' cameras cannot be batched (``""``: they can): both of the ensemble's
    paths measure a frame as the plain camera model does (:func:`measure_frames`, the
    lean loop's pre-drawn noise), not a rendered camera's tracker (its own measurement and
    dropped frames, its generator's own order of draws)."""
    from sandbox.world.camera import CameraModel

    if any(type(w.camera) is not CameraModel for w in worlds):
        return ("camera.model 'rendered': each member's frames are rendered and tracked alone "
                "(the ensemble measures the plain camera model's frames)")
    return ""


def batching_note(module: Any, params: Params) -> str:
    """What of scenario ``module`` with ``params`` an ensemble does member by member, as one
    line (``""``: everything is batched). The predicates are :meth:`Ensemble._run_per_tick`'s
    and :func:`lockstep_refusal`'s (the caller prints it: never silently slower)."""
    if params.camera.model != "ideal":  # (Ensemble refuses it: _camera_refusal)
        return (f"{module.NAME} runs member by member (camera.model {params.camera.model!r}: "
                "each member's frames are rendered and tracked alone)")
    sc = module.build(params)
    if module.NAME in MULTI_MARBLE or sequenced(sc):  # the lean loop, per tick, one by one
        try:
            ens = Ensemble(module, [params])
        except ConfigError as e:
            return f"{module.NAME} runs member by member ({e})"
        why = ens.lean_refusal()
        if why == "":
            part = MEMBER_BY_MEMBER.get(module.NAME, _SEQ_LEAN if sequenced(sc) else "")
            return f"{module.NAME}: {part}" if part else ""
        # _run_per_tick's predicates
        parts = ["its task logic (the protocol's sequencer: supervisor, stop, metrics)"]
        if stack_controllers([sc.controller]) is None:
            parts.append(f"its controller (control.kind {params.control.kind!r})")
        m = sc.actuation_map
        if not (type(m) in (Setup2Map, Setup3Map) and _stacks(m)):
            parts.append(f"its actuation map ({type(m).__name__}, control.map {m.model!r})")
        w = ens.worlds[0]
        if w.needle.present and not _needle_in_c(w):
            parts.append(f"its needle's uptake (needle.mode {params.needle.mode!r})")
        physics = ("the physics (the needle's uptake included)"
                   if w.needle.present and _needle_in_c(w) else "the physics")
        return (f"{module.NAME}: {' and '.join(parts)} run member by member in the ensemble "
                f"(on the per-tick path: {why}); {physics} and the rest of the tick are batched")
    if module.NAME not in SUPPORTED:
        why = REFUSED.get(module.NAME, "not a one-marble closed loop without task logic")
        return f"{module.NAME} runs member by member ({why})"
    parts = []
    if stack_controllers([sc.controller]) is None:
        parts.append(f"the controller (control.kind {params.control.kind!r}, observer "
                     f"{params.observer.kind!r})")
    m = sc.actuation_map
    if not _stacks(m):
        parts.append(f"the actuation map ({type(m).__name__}, control.map {m.model!r})")
    from sandbox.world.forces.registry import configured, is_per_member, plugins

    added = plugins() + configured(params)
    per = [f.name for f in added if is_per_member(f)]
    if per:  # the physics itself goes member by member
        names = ", ".join(repr(n) for n in per)
        note = (f"{module.NAME}: the force {names} is per member (per_member = True): the "
                "members' steps run member by member")
        return note + (f"; so do {' and '.join(parts)}" if parts else "")
    if not parts:
        return ""
    return (f"{module.NAME}: {' and '.join(parts)} run member by member in the ensemble "
            "(the physics is batched)")


@dataclass
class MemberResult:
    """One member's outcome: its metrics (as its run alone's ``metrics.json``) and, when an
    error ended it, that error's line and the exception (its run alone would have raised it;
    its metrics are then the failed run's: :func:`sandbox.tasks.runner.failed_metrics`)."""

    metrics: dict[str, Any] = field(default_factory=dict)
    error: str = ""
    exc: BaseException | None = None


class EnsembleInterrupted(KeyboardInterrupt):
    """Ctrl-C (a ``KeyboardInterrupt``) during :meth:`Ensemble.run`: each member's result at
    that point, as its run alone leaves it on Ctrl-C (:func:`sandbox.tasks.runner.run_scenario`):
    a running member's metrics of the ticks it completed with ``status: interrupted``, a
    member that had already stopped or failed its own; their logs are written."""

    def __init__(self, results: list[MemberResult]):
        super().__init__("interrupted")
        self.results = results


def mark_interrupted(metrics: dict[str, Any]) -> dict[str, Any]:
    """A run's metrics as Ctrl-C leaves them (run_scenario's and run_lean's keys, in place)."""
    from sandbox.tasks.runner import run_status

    metrics.update(interrupted=True, stopped_by="interrupted", **run_status(True))
    return metrics


class Ensemble:
    """N members of one scenario, run in lockstep (see the module docstring).

    Parameters
    ----------
    module : ScenarioModule
        The scenario (one of :data:`SUPPORTED`).
    params : sequence of Params
        Each member's parameters (controller, reference, duration).
    plant_params : sequence of Params or None, optional
        Each member's plant parameters (default: its ``params``): a randomised plant under a
        nominal controller.
    logs : bool
        Keep every log column (for :meth:`member_log`: each member's ``log.csv``).
    lean : bool
        Take the lean loop where it holds (False: always the per-tick path, for comparison).
    worlds, scenarios : sequence, optional
        The members' worlds and scenarios if already made (a single run's own).
    """

    def __init__(
        self,
        module: Any,
        params: Sequence[Params],
        plant_params: Sequence[Params | None] | None = None,
        *,
        logs: bool = False,
        worlds: Sequence[Any] | None = None,
        scenarios: Sequence[Any] | None = None,
        lean: bool = True,
    ):
        check_supported(module.NAME)
        self.logs = logs
        self.lean = lean
        if not params:
            raise ConfigError("ensemble: no members")
        self.module = module
        self.params = list(params)
        pp = list(plant_params) if plant_params is not None else [None] * len(self.params)
        self.worlds = list(worlds) if worlds is not None else [
            module.make_world(q if q is not None else p) for p, q in zip(params, pp, strict=True)
        ]
        self.scenarios = (
            list(scenarios) if scenarios is not None else [module.build(p) for p in self.params]
        )
        self.last: _Lockstep | None = None
        self._ls: _Lockstep | None = None  # (lockstep: built once)
        # a protocol's sequencer is called member by member on either path (_Lockstep,
        # _run_per_tick); other task logic is refused
        self.sequenced = all(sequenced(sc) for sc in self.scenarios)
        for sc in self.scenarios:
            if self.sequenced:
                continue
            if sc.supervisor is not None or sc.stop is not None or sc.metrics is not None:
                raise ConfigError(f"ensemble: scenario {module.NAME!r} has task logic")
        if len({w.dt_s for w in self.worlds}) != 1:
            raise ConfigError("ensemble: members must share sim.dt_s")
        why = _camera_refusal(self.worlds)
        if why:
            raise ConfigError(f"ensemble: {why}")
        periods = {1.0 / p.camera.fps for p in self.params}
        durations = {sc.duration_s for sc in self.scenarios}
        if len(periods) != 1 or len(durations) != 1:
            raise ConfigError("ensemble: members must share camera.fps and task.duration_s")
        self.period_s = periods.pop()
        self.duration_s = durations.pop()
        self.plant_params = pp
        # several marbles: the lean loop, or not batched (the per-tick path is one-marble)
        if module.NAME in MULTI_MARBLE or len(self.worlds[0].bodies.marbles) > 1:
            why = self.lean_refusal()
            if why:
                raise ConfigError(f"ensemble: {module.NAME}: {why} (worlds of several marbles "
                                  "are batched on the lean loop only)")

    def lean_refusal(self) -> str:
        """Why this ensemble cannot run on the lean loop, or ``""`` (nothing is changed)."""
        why = lockstep_refusal(self) if self.lean else "lean=False"
        if not why and not self.sequenced and any(
                sc.supervisor is not None for sc in self.scenarios):  # (refused above)
            why = "task logic: each member's supervisor is called on the per-tick path"
        if why:
            return why
        plan = self._plan()
        if plan is None or (self.worlds[0].backend.dirty and (len(plan) < 2 or plan[1] < 2)):
            # a fresh world takes its first step in Python, apart from the frame
            return "the control ticks are not whole kernel runs ending on the camera's frames"
        return ""

    def _plan(self) -> list[int] | None:
        return _tick_plan(self.worlds[0], int(round(self.duration_s / self.period_s)),
                          self.period_s)

    def lockstep(self) -> _Lockstep | None:
        """The lean loop for this ensemble, or None (:meth:`lean_refusal` says why).

        Built once and kept until :meth:`run` runs it: building it draws the members' camera
        noise from their generators, so a second one would be another run's."""
        if self._ls is None:
            if self.lean_refusal():
                return None
            plan = self._plan()
            assert plan is not None
            # a supervised scenario's task metrics read the member's rows: its log's columns
            self._ls = _Lockstep(self, plan, self.logs or self.sequenced)
        return self._ls

    def member_log(self, i: int, path: str | Path) -> None:
        """Write member ``i``'s ``log.csv`` (after :meth:`run` with ``logs``): the bytes of
        its run alone."""
        if self.last is None or not self.logs:
            raise ConfigError("ensemble: member logs need logs=True and the lean loop")
        write_member_log(path, self.last, i)

    def run(self, log_paths: Sequence[str | Path | None] | None = None) -> list[MemberResult]:
        """Run every member to the end; their metrics, in member order.

        ``log_paths``: where to write each member's ``log.csv`` (None: not that member's), the
        bytes of its run alone, on either path (the per-tick path writes them as it goes); a
        failed member's holds the rows up to its failure, as its run alone's.

        A ``KeyboardInterrupt`` (Ctrl-C) raises :class:`EnsembleInterrupted` with every
        member's result at that point, the logs written (the ticks completed).
        """
        t_wall = time.perf_counter()
        if log_paths is not None:
            if len(log_paths) != len(self.worlds):
                raise ConfigError("ensemble: one log path (or None) per member")
            self.logs = True
        ls = self.lockstep()
        self._ls = None  # (run: a later lockstep() is another run's)
        if ls is not None:
            ls.logs = ls.logs or self.logs
            try:
                res = self._run_lean(ls, t_wall)
            except EnsembleInterrupted:
                self._write_logs(ls, log_paths)
                raise
            self._write_logs(ls, log_paths)
            return res
        if self.logs and log_paths is None:
            why = self.lean_refusal()
            raise ConfigError(f"ensemble: member_log needs the lean loop ({why}): give log_paths")
        with _MemberLogs(log_paths) as logs:
            return self._run_per_tick(t_wall, logs)

    @staticmethod
    def _write_logs(ls: _Lockstep, log_paths: Sequence[str | Path | None] | None) -> None:
        for i, path in enumerate(log_paths or ()):
            if path is not None:  # (a failed member's: the rows up to its failure)
                write_member_log(path, ls, i)

    def _run_per_tick(self, t_wall: float, logs: _MemberLogs) -> list[MemberResult]:
        ws = self.worlds
        n = len(ws)
        scs = self.scenarios
        ctls = [sc.controller for sc in scs]
        maps = [sc.actuation_map for sc in scs]
        # one controller and one map for every member where the kind stacks (array-first:
        # the objects a single run uses); else each member's own, member by member
        pi = stack_controllers(ctls)
        # task logic (PER_TICK_SUPERVISED): each member's own supervisor and stop on the tick, as
        # run_loop calls them, its rows kept for its scenario's metrics (run_scenario's)
        sups = [sc.supervisor for sc in scs]
        stops = [sc.stop for sc in scs]
        task = any(f is not None for f in sups + stops)
        rows: list[list[dict[str, Any]]] | None = (
            [[] for _ in range(n)] if any(sc.metrics is not None for sc in scs) else None)
        stopped_by = [""] * n
        done = np.zeros(n, int)  # ticks each member completed (logged rows)
        vec_map = not task and all(
            type(m) is Setup1Map and not (m.model == "vector" and m.vector_force) for m in maps)
        map_cache = Setup1Map.stack(maps) if vec_map else None
        # Setup 2's and 3's paper maps: one command_batch over the members (the kernel a
        # run alone calls for its one entry), the commands made per member
        if not vec_map and len({type(m) for m in maps}) == 1 and type(maps[0]) in (
                Setup2Map, Setup3Map) and all(_stacks(m) for m in maps):
            map_cache = type(maps[0]).stack(maps)
        # the members' references, each distinct trajectory read once a tick
        uniq, which = _trajectory_groups([sc.trajectories[:1] for sc in scs])
        n_ticks = int(round(self.duration_s / self.period_s))
        alive = np.ones(n, bool)
        errors: list[Any] = [""] * n  # the exception that ended a member
        cols = _Columns(n, n_ticks + 1, vec_map)
        events: list[list[Any]] = [[] for _ in range(n)]
        lib = next((w.backend.lib for w in ws if w.backend.lib is not None), None)
        ffi = None
        if lib is not None:
            from sandbox.world.kernel import ffi
        self._cams = [w.camera for w in ws]
        from sandbox.world.camera import CameraModel

        # the plain camera model the generator's only user (its normals drawn in blocks; a
        # rendered camera draws other numbers too: its own generator, its own order)
        if all(w.disturbance_std_n == 0.0 and type(w.camera) is CameraModel for w in ws):
            for cam in self._cams:
                cam.rng = _BlockNormal(cam.rng)
        # run_loop's lost frames (:meth:`_hold`): each member's count of ticks in a row
        # without a finite measurement; the last tick's commands (None: no tick yet)
        self._missing = np.zeros(n, np.intp)
        self._last: tuple[Any, Any] | None = None
        t0s = [w.t_s for w in ws]
        if len(set(t0s)) != 1:
            raise ConfigError("ensemble: members must start at the same time")
        t0 = t0s[0]
        from sandbox.control.loop import TickGuard

        try:
            with TickGuard() as guard:  # each tick's commit whole (_ticks)
                self._ticks(n_ticks, t0, alive, errors, lib, ffi, task, pi, vec_map, maps,
                            ctls, map_cache, uniq, which, cols, events, sups, stops, logs,
                            rows, stopped_by, done, guard)
        except KeyboardInterrupt:
            raise self._interrupted_per_tick(t_wall, cols, done, events, errors, rows,
                                             stopped_by, alive, logs) from None
        wall = (time.perf_counter() - t_wall) / n
        return [
            self._result(i, cols, int(done[i]), events[i], wall,
                         _one_line(errors[i]) if errors[i] else "",
                         rows=None if rows is None else rows[i], stopped_by=stopped_by[i],
                         exc=errors[i] or None)
            for i in range(n)
        ]

    def _interrupted_per_tick(self, t_wall, cols, done, events, errors, rows, stopped_by,
                              alive, logs) -> EnsembleInterrupted:
        """The per-tick path's results after Ctrl-C: each member of the ticks it completed
        (a tick cut short is no row: its rows written to a log already are cut off,
        :meth:`_MemberLogs.keep`), the running ones ``interrupted``."""
        n = len(self.worlds)
        wall = (time.perf_counter() - t_wall) / n
        out = []
        for i in range(n):
            ticks = int(done[i])
            logs.keep(i, ticks)
            mine = None if rows is None else rows[i][:ticks]
            r = self._result(i, cols, ticks, events[i], wall,
                             _one_line(errors[i]) if errors[i] else "", rows=mine,
                             stopped_by=stopped_by[i], exc=errors[i] or None)
            if alive[i] and not errors[i] and not stopped_by[i]:
                mark_interrupted(r.metrics)
            out.append(r)
        return EnsembleInterrupted(out)

    def _ticks(self, n_ticks, t0, alive, errors, lib, ffi, task, pi, vec_map, maps, ctls,
               map_cache, uniq, which, cols, events, sups, stops, logs, rows, stopped_by,
               done, guard) -> None:
        """The per-tick path's ticks (:meth:`_run_per_tick`), filling its arrays; each
        tick's commit (from the members' events to :attr:`done`) whole: a stop signal waits
        for its end (``guard``, :class:`~sandbox.control.loop.TickGuard`)."""
        ws = self.worlds
        n = len(ws)
        for k in range(n_ticks + 1):
            t = t0 + k * self.period_s
            self._advance(t, alive, errors, lib, ffi)
            idx = np.flatnonzero(alive)
            if idx.size == 0:
                break
            if task:  # the supervisors' Ticks get the frame's y too (World.measure's)
                x, valid, y = self._measure(idx, with_y=True)
            else:
                x, valid = self._measure(idx)
            refs = np.array([ts[0](t - t0) for ts in uniq], float)
            xd, vd, ad = np.ascontiguousarray(refs[which].T)
            f_des, cur, sat, force, reasons, cmds = self._control(
                t - t0, x, xd, vd, ad, valid, alive, pi, vec_map, maps, ctls, map_cache
            )
            guard.hold()
            if task:  # each member's Tick arrays: rows of these (made once a tick, its own)
                tick_arrays = [np.asarray(a, float).reshape(n, 1).copy()
                               for a in (x, y, xd, f_des, force)]
            if cols.cur is not None:
                cols.cur[k] = cur
            now: dict[Any, list[Any]] = {}  # each member's events of this tick (numpy int keys)
            if cmds is None:  # Setup 1's map: the coil current only (Actuators.command inline)
                for i in idx:
                    w = ws[i]
                    if len(w.events) != w.event_log.popped:
                        now[i] = w.pop_events()
                        events[i].extend(now[i])
                    a = w.actuators
                    if a.dac_lsb_a != 0.0:  # the DAC's rounding: Actuators.command itself
                        w.apply(ActuatorCommand(float(cur[i]), ()))
                        continue
                    lim = a.max_current_a
                    a.commanded_current_a = min(max(float(cur[i]), -lim), lim)
            elif task:  # run_loop's order: events, supervisor, apply, row, stop
                for i in idx:
                    try:
                        self._supervised(i, k, t - t0, [a[i] for a in tick_arrays], cmds, sat,
                                         reasons, sups[i], stops[i], logs, rows, events,
                                         stopped_by)
                    except Exception as e:  # noqa: BLE001 - a failed member ends, the rest go on
                        alive[i] = False
                        errors[i] = e
                        continue
                    cols.cmd[i].append(cmds[i].as_dict())
            else:
                for i in idx:
                    w = ws[i]
                    ev = w.pop_events()
                    try:
                        w.apply(cmds[i])
                    except Exception as e:  # noqa: BLE001 - a failed member ends, the rest go on
                        alive[i] = False
                        errors[i] = e
                        continue
                    now[i] = ev
                    events[i].extend(ev)
                    if cols.cur is None:
                        cols.cmd[i].append(cmds[i].as_dict())
            if logs.any and not task:
                for i in idx:
                    if alive[i]:
                        cmd = cmds[i] if cmds is not None else ActuatorCommand(float(cur[i]), ())
                        logs.row(i, k, t - t0, ws[i], x[i], xd[i], f_des[i], cmd, bool(sat[i]),
                                 force[i], reasons[i], now.get(i, []))
            cols.x_true[k, idx] = [ws[i].bodies.marbles[0].s.x for i in idx]
            cols.x_meas[k] = x
            cols.xd[k] = xd
            cols.sat[k] = sat
            cols.t[k] = t - t0
            done[idx[alive[idx]]] = k + 1  # (not a member that failed on this tick: no row)
            self._last = (cmds, cur)  # each member's run_loop last_cmd: what a lost frame holds
            if task:  # a member whose stop said why ends here (its row logged), run_loop's break
                alive[idx[[bool(stopped_by[i]) for i in idx]]] = False
            guard.release()

    def _supervised(self, i, k, t, arrays, cmds, sat, reasons, sup, stop, logs,
                    rows, events, stopped_by) -> None:
        """Member ``i``'s tick ``k`` (at ``t`` s from the start) after its controller and
        map, with its task logic as :func:`~sandbox.control.loop.run_loop` runs it: the
        plant's events, the supervisor (which may replace the command), the command applied,
        the row (logged, kept for the metrics), the stop. ``arrays``: its measured x and y,
        set-point, desired force and the map's force, (1,) each. Writes the tick's command,
        its saturation flag and reason back into ``cmds``, ``sat`` and ``reasons``."""
        from sandbox.control.loop import Tick, _row, supervise
        from sandbox.magnetics.plant_io import Measurement

        x, y, xd, f_des, force = arrays
        w = self.worlds[i]
        f = w.camera.delivered  # the frame is due already (_measure took it)
        if f is not None and f.ids == tuple(w.marble_ids) and len(f.ids) == 1:
            # World.measure's: its x and y the ones _measure made of this frame
            # (measure_frames: the frame's own x_m and y_m, the same bits) without making
            # the frame's arrays
            meas = Measurement(t_s=f.t_s, x_m=x, valid=True, y_m=y)
        else:
            meas = w.camera.measurement(w.marble_ids)
        res = ActuationResult(cmds[i], bool(sat[i]), force, reasons[i])
        ev = w.pop_events()
        tick = Tick(k, t, meas, xd, f_des, res, ev, w)
        res, supervised = supervise(sup, tick)
        w.apply(res.command)
        cmds[i], sat[i], reasons[i] = res.command, res.saturated, res.reason
        events[i].extend(ev)  # (after the supervisor: its step events are the tick's too)
        row = _row(tick, res, np.asarray(meas.x_m, float), [0], w, w.true_x_m())
        row["supervised"] = supervised
        if rows is not None:
            rows[i].append(row)
        logs.write(i, row)
        if stop is not None:
            stopped_by[i] = stop(tick)

    def _run_lean(self, ls: _Lockstep, t_wall: float) -> list[MemberResult]:
        try:
            ls.run()
        except KeyboardInterrupt:
            raise self._interrupted_lean(ls, t_wall) from None
        events, errors = ls.finish()
        # the commands' ranges of every member in one call: percentiles along axis 0 are
        # the same sort and interpolation column by column (the same bits)
        ranges: list[dict[str, Any]] | None = None
        cur, ang = ls.cols.cur, ls.cols.ang
        assert cur is not None
        cols = [("coil_current_a", cur)] + [
            (f"magnet{j + 1}_angle_deg", ang[:, :, j]) for j in range(ls.n_ang)
        ] if ang is not None else [("coil_current_a", cur)]
        if ls.done and not ls.status.any() and all(
            np.isfinite(c[: ls.done]).all() for _, c in cols
        ):
            per: list[dict[str, Any]] = [{} for _ in range(len(self.worlds))]
            for key, col in cols:
                c = col[: ls.done]
                lo, hi = c.min(axis=0).tolist(), c.max(axis=0).tolist()
                p2, p98 = (x.tolist() for x in percentiles(c, (2.0, 98.0)))
                for r, a, b, x, y in zip(per, lo, hi, p2, p98, strict=True):
                    r[key] = {"min": a, "max": b, "p2": x, "p98": y}
            ranges = per
        self.last = ls
        wall = (time.perf_counter() - t_wall) / len(self.worlds)
        return [
            self._result(i, ls.cols, ls.ticks_of(i), events[i], wall, errors[i], ranges,
                         lean=True, ls=ls, exc=ls.error_of(i) if errors[i] else None)
            for i in range(len(self.worlds))
        ]

    def _interrupted_lean(self, ls: _Lockstep, t_wall: float) -> EnsembleInterrupted:
        """The lean loop's results after Ctrl-C: each member of the ticks it completed, the
        running ones ``interrupted`` (run_lean's metrics of a run alone on Ctrl-C)."""
        running = ls.status == 0
        ls.cut_short()
        events, errors = ls.finish()
        self.last = ls
        wall = (time.perf_counter() - t_wall) / len(self.worlds)
        out = []
        for i in range(len(self.worlds)):
            r = self._result(i, ls.cols, ls.ticks_of(i), events[i], wall, errors[i],
                             lean=True, ls=ls, exc=ls.error_of(i) if errors[i] else None)
            if running[i]:
                mark_interrupted(r.metrics)
            out.append(r)
        return EnsembleInterrupted(out)

    # ------------------------------------------------------------------ one tick
    def _measure(self, idx: np.ndarray, with_y: bool = False) -> tuple[np.ndarray, ...]:
        """Each member's measured x of its delivered frame (:meth:`World.measure`, one marble),
        (N,) with NaN and not valid for the members not in ``idx``: :func:`measure_frames`
        (a frame without the member's marble: not valid); ``with_y``: its measured y too
        (the third array)."""
        ws = self.worlds
        n = len(ws)
        every = len(idx) == n  # every member alive: no scatter
        got = _frames_xy(ws if every else [ws[i] for i in idx.tolist()], 1, False, with_y)
        assert got is not None  # fallback=False: never None
        xm, seen, ym = got
        if every:
            out = (xm, seen & np.isfinite(xm))
            return (*out, ym) if with_y else out
        x = np.full(n, math.nan)
        valid = np.zeros(n, bool)
        x[idx], valid[idx] = xm, seen & np.isfinite(xm)
        if not with_y:
            return x, valid
        y = np.full(n, math.nan)
        y[idx] = ym
        return x, valid, y

    def _advance(self, t_s: float, alive, errors, lib, ffi) -> None:
        """Every live member to plant time ``t_s`` (World.advance_to, the kernel runs batched);
        a member whose step raises ends, its exception in ``errors``."""
        ws = self.worlds
        pending = [int(i) for i in np.flatnonzero(alive)]
        while pending:
            batch, ks = [], []
            needled: list[int] = []  # members of the batch whose kernel runs do their needle
            nxt = []
            forced: dict[float, list[int]] = {}  # by step start: members that step with forces
            last_key: tuple[float, ...] | None = None
            last_k = 0
            for i in pending:
                w = ws[i]
                dt = w.dt_s
                tol = 1e-6 * dt
                if not (w.stepper.t + dt <= t_s + tol):
                    rest = t_s - w.stepper.t
                    if rest > tol:
                        try:
                            w.step(rest)
                        except Exception as e:  # noqa: BLE001
                            alive[i] = False
                            errors[i] = e
                    continue
                if w.backend.fast or w.backend.needle_run:
                    batch.append(i)
                    if w.backend.needle_run:  # its needle's step in the kernel (needle.c)
                        needled.append(i)
                    # members in lockstep share the state the step count depends on
                    st = w.stepper
                    key = (dt, st.t_anchor, st.n_since, st.frame_t, st.frame_tol)
                    if key != last_key:
                        last_key, last_k = key, w.stepper.steps_in_run(t_s + tol)
                    ks.append(last_k)
                elif forces_members.only_for_added_forces(w):  # one step, the forces batched
                    forced.setdefault(w.stepper.t, []).append(int(i))
                else:
                    try:
                        w.step()
                    except Exception as e:  # noqa: BLE001
                        alive[i] = False
                        errors[i] = e
                        continue
                nxt.append(i)
            stepped = set()  # the members whose forces were evaluated: one kernel step each
            for group in forced.values():
                for j in self._added_forces(group, alive, errors):
                    batch.append(j)
                    ks.append(1)
                    stepped.add(j)
            nxt = [i for i in nxt if alive[i]]
            if batch:
                # Microneedle.kernel_run's enter and leave around the one call (a world alone
                # runs its needle's step so, Backend.refresh's needle_run)
                for i in needled:
                    ws[i].needle.enter_kernel(ws[i].backend.kw, ws[i].dt_s)
                try:
                    res = _run_many(lib, ffi, [ws[i] for i in batch], ws[batch[0]].dt_s, ks)
                finally:
                    for i in needled:
                        ws[i].needle.leave_kernel(ws[i].backend.kw)
                for i, r in zip(batch, res, strict=True):
                    w = ws[i]
                    if i in stepped:  # World.step's own step with its forces (Stepper._step)
                        w.stepper.n_steps_py += 1
                        if r & 0xFF:
                            try:
                                forces_members.finish_flagged_step(w, r & 0xFF)
                            except Exception as e:  # noqa: BLE001
                                alive[i] = False
                                errors[i] = e
                                if i in nxt:
                                    nxt.remove(i)
                            continue
                    try:
                        _after_run(w, r)
                    except Exception as e:  # noqa: BLE001
                        alive[i] = False
                        errors[i] = e
                        if i in nxt:
                            nxt.remove(i)
            pending = nxt

    def _added_forces(self, group: list[int], alive: np.ndarray, errors: list[Any]) -> list[int]:
        """The added forces of members ``group`` (their steps starting at the same time)
        called once for all of them (:func:`sandbox.world.forces.members.per_tick_forces`);
        members whose forces differ take their own step instead. Returns the members ready
        for their kernel step; one whose force fails ends with that error."""
        ws = [self.worlds[i] for i in group]
        key = tuple(id(w) for w in ws)
        if getattr(self, "_fr_key", None) != key:
            self._fr_key, self._fr_ok = key, not forces_members.refusal(ws)
        if not self._fr_ok:  # (differing forces, or one per member: each world its own step)
            for i, w in zip(group, ws, strict=True):
                try:
                    w.step()
                except Exception as e:  # noqa: BLE001
                    alive[i] = False
                    errors[i] = e
            return []
        ready, failed = forces_members.per_tick_forces(ws)
        for r, err in failed.items():
            alive[group[r]] = False
            errors[group[r]] = err
        return [group[r] for r in ready]

    def _control(self, t, x, xd, vd, ad, valid, alive, pi, vec_map, maps, ctls, stacked):
        n = len(maps)
        ok = valid & alive
        self._missing[ok] = 0
        cmds: list[ActuatorCommand] | None = None
        if pi is not None and not ok.any():  # every member holds: run_loop calls nobody
            f = np.full(n, np.nan)
        elif pi is not None:
            f = pi.update(t, np.where(ok, x, 0.0), xd, vd, ad, active=ok)
        else:
            f = np.full(n, np.nan)
            for i in np.flatnonzero(ok):
                f[i] = ctls[i].update(t, x[i : i + 1], xd[i : i + 1], vd[i : i + 1], ad[i : i + 1])[
                    0
                ]
        if vec_map and np.all(ok[alive]):
            cur, sat, force, code = stacked.command_many(np.where(ok, f, 0.0),
                                                         np.where(ok, x, 0.0))
            reasons = [REASONS[c] for c in code.tolist()]
        elif not vec_map and stacked is not None and np.all(ok[alive]):  # turned magnets
            cur, ang, sat, force, code = stacked.command_batch(np.where(ok, f, 0.0),
                                                               np.where(ok, x, 0.0))
            reasons = [REASONS[c] for c in code.tolist()]
            # (_paper_result's command, member by member; an ended member's is not used)
            cmds = [ActuatorCommand(c, tuple(a))
                    for c, a in zip(cur.tolist(), ang.tolist(), strict=True)]
        else:
            cur = np.zeros(n)
            sat = np.zeros(n, bool)
            force = np.full(n, np.nan)
            reasons = [""] * n
            cmds = [ActuatorCommand() for _ in range(n)]
            for i in np.flatnonzero(alive):
                if ok[i]:
                    res = maps[i].command(f[i : i + 1], x[i : i + 1])
                else:
                    res = self._hold(i)
                cmds[i] = res.command
                cur[i] = res.command.coil_current_a
                sat[i] = res.saturated
                force[i] = res.force_n[0]
                reasons[i] = res.reason
        for i, note in _fallbacks(pi).items():
            reasons[i] = f"{reasons[i]};{note}" if reasons[i] else note
        if pi is not None and ok.any():
            pi.saturation(f, force, sat, active=ok)
        elif pi is None:
            for i in np.flatnonzero(ok):
                ctls[i].saturation(f[i : i + 1], force[i : i + 1], bool(sat[i]))
        f = np.where(ok, f, np.nan)
        return f, cur, sat, force, reasons, cmds

    def _hold(self, i: int) -> ActuationResult:
        """Member ``i``'s tick without a finite measurement, as run_loop's: its last command
        again (none yet: ``ActuatorCommand()``), from the second such tick in a row the safe
        command (current 0, the magnets held); not saturated, no force."""
        from sandbox.control.loop import held

        self._missing[i] += 1
        last = None
        if self._last is not None:  # the last tick's command list, else Setup 1's currents
            cmds, cur = self._last
            last = cmds[i] if cmds is not None else ActuatorCommand(float(cur[i]), ())
        return held(last, int(self._missing[i]), 1)

    def _result(self, i, cols, ticks, events, wall, error, ranges=None,
                lean: bool = False, ls: _Lockstep | None = None, rows=None,
                stopped_by: str = "", exc: BaseException | None = None) -> MemberResult:
        if error and exc is None:
            return MemberResult(error=error)
        from sandbox.tasks.runner import _event_dict, failed_metrics

        w = self.worlds[i]
        sc = self.scenarios[i]
        p = self.params[i]
        c = cols.member(i, ticks)
        # with task logic on the per-tick path: run_scenario's metrics of its rows
        log = _log_columns(c, sc.controlled) if rows is None else rows
        sat_fraction = float(np.mean(c["saturated"])) if ticks else math.nan
        if rows is not None:  # (the ticks the supervisor commanded are not tracked)
            sat_fraction = saturated_fraction(rows)
        elif ls is not None and ls.sup:  # the ticks the supervisor commanded are not tracked
            log["supervised"] = ls.supervised[:ticks, i].copy()
            log["saturated"] = c["saturated"]
            sat_fraction = saturated_fraction(log)
        if exc is not None:  # its run alone's metrics.json when its loop raised
            return MemberResult(failed_metrics(self.module.NAME, p.sim.seed, log,
                                               sc.controlled, exc), error=error, exc=exc)
        summary, per = tracking(log, sc.controlled)
        energy = dict(w.energy_j())
        sim_s = float(c["t_s"][-1]) if ticks else 0.0
        metrics: dict[str, Any] = {
            "scenario": self.module.NAME,
            "seed": p.sim.seed,
            **summary,
            "marbles": per,
            "energy_j": energy.get("total", float("nan")),
            "energy_by_actuator_j": {k: v for k, v in energy.items() if k != "total"},
            "actuators": actuator_ranges(log) if ranges is None else ranges[i],
            "saturated_fraction": sat_fraction,
            "events": [_event_dict(e) for e in events],
            "sim_s": sim_s,
            "wall_s": wall,
            "realtime_factor": sim_s / wall if wall > 0 else float("inf"),
            # the path taken: the lean loop (plant steps in C, ticks array-first), else the
            # world's own steps ("c", "c+python", "python")
            "kernel": "lean" if lean else w.kernel,
            "captured": any(e.kind == "captured" for e in events),
            "interrupted": False,
            "stopped_by": stopped_by if ls is None else ls.stopped_by.get(i, ""),
            "status": "completed",  # as run_scenario's (sandbox.tasks.runner.run_status)
            "error": None,
        }
        if sc.metrics is not None and ls is not None and ls.sup:
            # the task's metrics from the member's rows and events, its world at its end; the
            # rows as columns to a metrics that reads them so (``reads_columns``: through
            # sandbox.control.metrics, the same bits), else as run_loop's dicts
            if getattr(sc.metrics, "reads_columns", False):
                rows_of: Any = dict(ls.member_log(i, lists=False).columns)
            else:
                rows_of = ls.member_log(i).dicts()
            metrics.update(sc.metrics(rows_of, events, w))
        elif sc.metrics is not None and rows is not None:  # the per-tick path's rows
            metrics.update(sc.metrics(rows, events, w))
        return MemberResult(metrics)


def _run_many(lib: Any, ffi: Any, ws: Sequence[Any], dt_s: float,
              steps: Sequence[int], view: Any = None) -> list[int]:
    """``fm_run_many``: world ``ws[j]`` up to ``steps[j]`` whole steps of ``dt_s`` (s) in one
    kernel call; each world's ``fm_run`` result (steps taken << 8 | flags). ``view``: the
    worlds' ``fm_world *[]`` if made already (:meth:`WorldBatch.view`)."""
    m = len(ws)
    out = ffi.new("int[]", m)
    if view is None:
        view = ffi.new("fm_world *[]", [w.backend.kw for w in ws])
    lib.fm_run_many(view, m, dt_s, ffi.new("int[]", list(steps)), out)
    return ffi.unpack(out, m)


def _after_run(w: Any, r: int) -> None:
    """World ``w``'s Python side after its kernel run's result ``r``: :func:`_after_runs` of
    the one world, else :meth:`Stepper.after_kernel_run` (which raises the run's error)."""
    if _after_runs([w], [r]):
        w.stepper.after_kernel_run(r)


#: _after_runs keeps the plain cameras' frames as rows of one Exposures a pass (made Frames
#: when read); False: each a Frame at once (the eager reference the tests compare with)
DEFER_FRAMES = True


def _after_runs(ws: Sequence[Any], res: Sequence[int], xy: Any = None) -> list[int]:
    """The Python side of worlds ``ws`` after their kernel runs' results ``res`` (steps taken
    << 8 | flags), in one pass over the worlds: for a world whose run raised no flag,
    :meth:`Stepper.after_kernel_run`'s clock and its marbles' frames (``capture_due``'s and
    ``CameraModel.capture``'s, in their order: the marbles' ids, true x and y as the
    camera keeps them; the first frame, index 0 with its prefill, is left to
    ``capture_due`` itself). Returns the positions ``j`` of the other worlds, each for
    :meth:`Stepper.after_kernel_run` (not done here).

    A plain camera's one frame of the pass (the usual tick) is a row of the pass's one
    :class:`~sandbox.world.camera.Exposures` instead of a Frame: its noise drawn now from
    its own generator, as ``CameraModel.expose`` draws it, into the row; the Frame made
    when its frames are read (``CameraModel.frames``), the batched measurement reading
    the rows as they are (:func:`_frames_xy`). ``xy``: the worlds' marbles' true x and y
    and their count a world ``n``: ``(x, y, n)``, lists world after world, as the kernel's
    structs hold them (:meth:`WorldBatch.marbles`: the values ``m.s.x``, ``m.s.y`` give);
    None: each marble's own read."""
    rest = []
    xs, ys, xn = xy if xy is not None else ((), (), -1)
    ex: Exposures | None = None
    defer = DEFER_FRAMES
    for j, (w, r) in enumerate(zip(ws, res, strict=True)):
        if r & 0xFF:
            rest.append(j)
            continue
        taken = r >> 8
        st = w.stepper
        st.n_since += taken
        st.n_steps += taken
        t_w = st.t = st.t_anchor + st.n_since * w.dt_s
        cam = w.camera
        k, fps = cam.next_index, cam.fps
        lim = t_w + st.frame_tol
        if k > 0 and k / fps <= lim:
            ms = w.bodies.marbles
            nm = len(ms)
            if defer and nm and (k + 1) / fps > lim and type(cam) is CameraModel:
                if ex is None:  # the pass's rows, appended to through bound methods
                    ex = Exposures(nm, len(ws))
                    row = 0
                    add_k, add_ids = ex.index.append, ex.ids.append
                    add_x, add_y = ex.xt.append, ex.yt.append
                    add_sig, add_pix = ex.sigma.append, ex.pixel.append
                    noisy: list[Any] = []
                    noisy_rows: list[int] = []
                if ex.n == nm:  # one frame, a row: capture's ids and true x, y
                    sig = cam.noise_std_m
                    if sig > 0.0:  # its draws after the pass, in the order of the worlds
                        noisy.append(cam)
                        noisy_rows.append(row)
                    if nm == xn == 1:  # (the structs read in one call)
                        add_ids((ms[0].id,))
                        add_x(xs[j])
                        add_y(ys[j])
                    elif nm == xn:
                        add_ids(tuple([m.id for m in ms]))
                        ex.xt += xs[j * nm:(j + 1) * nm]
                        ex.yt += ys[j * nm:(j + 1) * nm]
                    elif nm == 1:
                        m0 = ms[0]
                        s = m0.s
                        add_ids((m0.id,))
                        add_x(s.x)
                        add_y(s.y)
                    else:
                        add_ids(tuple([m.id for m in ms]))
                        ex.xt += [m.s.x for m in ms]
                        ex.yt += [m.s.y for m in ms]
                    add_k(k)
                    add_sig(sig)
                    add_pix(cam.pixel_size_m)
                    cam.due_rows.append((ex, row))
                    row += 1
                    cam.next_index = k = k + 1
                    st.frame_t = k / fps
                    continue
            frames, expose = cam.frames, cam.expose
            if nm == 1:
                s = ms[0].s
                ids, xt, yt = (ms[0].id,), [s.x], [s.y]
                while k / fps <= lim:
                    frames.append(expose(k, ids, xt, yt))
                    k += 1
            else:
                ids = tuple([m.id for m in ms])
                while k / fps <= lim:  # capture's own lists, one a frame
                    frames.append(expose(k, ids, [m.s.x for m in ms], [m.s.y for m in ms]))
                    k += 1
            cam.next_index = k
        st.frame_t = k / fps
    if ex is not None:  # every row's draws (the kernel's one call where there is one)
        draw_rows(ex, noisy, noisy_rows, ws[0].backend.lib)
    return rest


def _trajectory_groups(trajs: Sequence[Sequence[Any]]) -> tuple[list[Any], np.ndarray]:
    """The distinct ones of the members' trajectories ``trajs`` (member i's, one a marble) and
    each member's index into them: members whose trajectories are equal (a robust run, a sweep
    over other keys) read them once, the same floats as each its own. Hashable trajectories
    (the frozen dataclasses of :mod:`sandbox.control.trajectories`) are grouped by a dict,
    others by equality."""
    uniq: list[Any] = []
    keys: dict[Any, int] = {}
    loose: list[int] = []  # the groups of unhashable ones
    which = np.empty(len(trajs), np.intp)
    for i, ts in enumerate(trajs):
        key = tuple(ts)
        try:
            u = keys.setdefault(key, len(uniq))
        except TypeError:  # (unhashable: compared with the others of its kind)
            u = next((g for g in loose if uniq[g] == key), len(uniq))
            if u == len(uniq):
                loose.append(u)
        if u == len(uniq):
            uniq.append(key)
        which[i] = u
    return uniq, which


def _is_setpoint(tr: Any) -> bool:
    """Whether trajectory ``tr`` is a set-point its supervisor changes (a protocol's
    :class:`~sandbox.protocol.runtime.Setpoint`: ``paths``, ``snapshot`` and ``same``)."""
    return hasattr(tr, "paths") and hasattr(tr, "snapshot") and hasattr(tr, "same")


class _Ident:
    """A key part equal only to the same object (a trajectory not compared by value)."""

    __slots__ = ("obj",)

    def __init__(self, obj: Any):
        self.obj = obj

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Ident) and other.obj is self.obj

    def __hash__(self) -> int:
        return id(self.obj)


def _path_key(v: Any) -> Any:
    """A hashable key equal for trajectories that give the same bits at every time: frozen
    dataclasses (the trajectories of :mod:`sandbox.control.trajectories`, pure functions of
    time) by type and fields, floats by value and sign (0.0 is not -0.0; a NaN is equal only
    to the same object), a set-point by its paths (:meth:`Setpoint.paths
    <sandbox.protocol.runtime.Setpoint>`); any other object by identity."""
    import dataclasses

    t = type(v)
    if t is float:
        return (t, v, math.copysign(1.0, v))
    if t in (int, bool, str) or v is None:
        return (t, v)
    if t is tuple:
        return (t, *(_path_key(x) for x in v))
    if _is_setpoint(v):
        return ("setpoint", _path_key(v.paths()))
    dp = getattr(t, "__dataclass_params__", None)
    if dp is not None and dp.frozen and dataclasses.is_dataclass(v):
        return (t, *(_path_key(getattr(v, f.name)) for f in dataclasses.fields(v)))
    return _Ident(v)


def _one_line(e: BaseException) -> str:
    s = str(e).splitlines()[0] if str(e) else type(e).__name__
    return s[:300]


class _BlockNormal:
    """A camera's noise draws from the run's generator, a block at a time.

    ``standard_normal(2)`` k times gives the same numbers as ``standard_normal(2 k)`` once
    (numpy's Generator keeps no state between calls besides the bit generator's), so while the
    camera is the generator's only user (no disturbance) its frames get the same noise.
    """

    def __init__(self, rng: np.random.Generator, block: int = 4096):
        self.rng, self.block = rng, block
        self.buf = np.zeros(0)
        self.pos = 0

    def standard_normal(self, size: int) -> np.ndarray:
        n = int(size)
        if self.pos + n > self.buf.size:
            rest = self.buf[self.pos :]
            self.buf = np.concatenate([rest, self.rng.standard_normal(max(self.block, n))])
            self.pos = 0
        out = self.buf[self.pos : self.pos + n]
        self.pos += n
        return out


class _Columns:
    """The log columns the metrics need, (ticks, N) arrays filled tick by tick."""

    def __init__(self, n: int, ticks: int, vector_cmd: bool, n_ang: int = 0, nm: int = 1,
                 ctl: Sequence[int] | None = None):
        self.t = np.zeros(ticks)
        # the marbles' columns: nm entries per member (its marbles in world order); the
        # references': one per controlled marble (``ctl``, default all)
        self.nm = nm
        self.ctl = list(range(nm)) if ctl is None else list(ctl)
        self.x_true = np.full((ticks, n * nm), np.nan)
        self.x_meas = np.full((ticks, n * nm), np.nan)
        self.xd = np.full((ticks, n * len(self.ctl)), np.nan)
        self.sat = np.zeros((ticks, n), bool)
        # Setup 1's map commands the coil current only: one column; others: as_dict per tick
        self.cur = np.full((ticks, n), np.nan) if vector_cmd else None
        self.vector_cmd = vector_cmd
        # the lean loop's angle commands (Setups 2 and 3): (ticks, N, magnets commanded)
        self.ang = np.full((ticks, n, n_ang), np.nan) if n_ang else None
        self.cmd: list[list[dict[str, float]]] = [[] for _ in range(n)]

    def member(self, i: int, ticks: int) -> dict[str, Any]:
        """Member ``i``'s columns of its first ``ticks`` ticks: ``err``, ``x_meas``, ``xd``
        (ticks,) for one marble, (ticks, nm) for more."""
        nm, nc = self.nm, len(self.ctl)
        sl: Any = i if nm == 1 else [i * nm + c for c in self.ctl]  # the controlled marbles
        xt = self.x_true[:ticks, sl].copy()
        xd = self.xd[:ticks, i if nm == 1 else slice(i * nc, (i + 1) * nc)].copy()
        if self.cur is not None:
            cmds = {"coil_current_a": self.cur[:ticks, i].copy()}
            for j in range(0 if self.ang is None else self.ang.shape[2]):
                assert self.ang is not None
                cmds[f"magnet{j + 1}_angle_deg"] = self.ang[:ticks, i, j].copy()
        else:
            cmd = self.cmd[i][:ticks]  # (a tick Ctrl-C cut short may have a command)
            keys = list(cmd[0]) if cmd else []
            cmds = {k: np.array([float(d.get(k, math.nan)) for d in cmd]) for k in keys}
        return {
            "t_s": self.t[:ticks].copy(),
            "err": xt - xd,
            "x_meas": self.x_meas[:ticks, sl].copy(),
            "xd": xd,
            "saturated": self.sat[:ticks, i].copy(),
            "cmd": cmds,
        }


def _log_columns(c: dict[str, Any], controlled: Sequence[int]) -> dict[str, np.ndarray]:
    """A member's columns under the log's names, for :mod:`sandbox.control.metrics` (which
    takes columns as well as rows): its one marble's under each controlled index."""
    cols: dict[str, np.ndarray] = {"t_s": c["t_s"]}
    one = c["err"].ndim == 1
    for j, i in enumerate(controlled):  # several marbles: the j-th column is marble i's
        for key, name in (("err", f"err{i}_m"), ("x_meas", f"x{i}_meas_m"), ("xd", f"xd{i}_m")):
            cols[name] = c[key] if one else c[key][:, j]
    for key, v in c["cmd"].items():
        cols[f"cmd_{key}"] = v
    return cols


# ---------------------------------------------------------------------------- the lean loop
_LS_MAGNET, _LS_PYTHON = 1, 3  # lockstep.c's status codes; 3: Python's (2 is no more used)
_LS_STOPPED = 5  # Python's: stopped by its scenario's stop (run_loop's stopped_by): no error


def _tick_plan(w: Any, n_ticks: int, period_s: float) -> list[int] | None:
    """Physics steps before each tick, or None unless every tick is one kernel run ending
    with exactly the tick's camera frame (frame k at tick k: the frame period is the control
    period, a whole number of steps). The predicates are the world's own
    (:meth:`World.advance_to`, :func:`sandbox.world.stepper.steps_in_run`, ``_capture_due``)."""
    st = w.stepper
    key = (w.dt_s, st.t_anchor, st.n_since, st.t, st.frame_tol, w.camera.fps,
           w.camera.next_index, n_ticks, period_s)
    if key not in _PLANS:
        _PLANS.clear()  # one entry: a process runs one kind of run at a time
        _PLANS[key] = _make_plan(w, n_ticks, period_s)
    plan = _PLANS[key]
    return None if plan is None else list(plan)


_PLANS: dict[tuple[float | int, ...], tuple[int, ...] | None] = {}


def _make_plan(w: Any, n_ticks: int, period_s: float) -> tuple[int, ...] | None:
    from sandbox.world.stepper import steps_in_run

    dt = w.dt_s
    tol = 1e-6 * dt
    ftol = w.stepper.frame_tol
    fps = w.camera.fps
    clock = _Clock(dt, w.stepper.t_anchor, w.stepper.n_since, ftol)
    t_cur = w.stepper.t
    nxt = w.camera.next_index
    t0 = w.t_s
    plan = []
    for k in range(n_ticks + 1):
        t = t0 + k * period_s
        total = 0
        while t_cur + dt <= t + tol:
            clock.frame_t = nxt / fps
            m = steps_in_run(dt, clock.t_anchor, clock.n_since, clock.frame_t, ftol, t + tol)
            clock.n_since += m
            total += m
            t_cur = clock.t_anchor + clock.n_since * dt
            due = 0
            while nxt / fps <= t_cur + ftol:
                nxt += 1
                due += 1
            if due and not (due == 1 and nxt == k + 1 and not t_cur + dt <= t + tol):
                return None
        if t - t_cur > tol:  # a short last step
            return None
        while nxt / fps <= t_cur + ftol:  # measure(): the first frame at tick 0
            nxt += 1
        if nxt != k + 1:
            return None
        plan.append(total)
    return tuple(plan)


@dataclass
class _Clock:
    """The time keeping :func:`sandbox.world.stepper.steps_in_run` reads (members in lockstep)."""

    dt_s: float
    t_anchor: float
    n_since: int
    frame_tol: float
    frame_t: float = 0.0


def lockstep_refusal(ens: Ensemble) -> str:
    """Why ``ens`` cannot run on the lean loop (:class:`_Lockstep`), or ``""``.

    The lean loop is a closed loop whose controllers stack (:func:`stack_controllers`) with a
    map that stacks (Setup 1's on-axis map, Setup 2's or 3's paper map: :func:`_stacks`; two
    marbles on the two-marble paper map, or an actuator array's marbles on its allocation
    without small coils) on one marble whose world steps wholly
    in C (no Python built-in forces or actuator errors, no disturbance, the plain camera model
    with prefill, no DAC), one kernel run and one frame per tick; or, with added forces that
    are the same for every member and none per member (:func:`sandbox.world.forces.members.
    refusal`), one kernel
    step at a time with the forces called once for all members in between.
    """
    from sandbox.world.camera import CameraModel

    dirty = {bool(w.backend.dirty) for w in ens.worlds}
    if len(dirty) != 1:
        return "members not in lockstep"
    nm = len(ens.worlds[0].bodies.marbles)
    for w in ens.worlds:
        if w.backend.lib is None or w.backend.py_builtin or w.stepper.act_py:
            return "a member's steps need Python"
        if w.needle.present and not _needle_in_c(w):
            return "a needle whose uptake law is Python's, needle.mode not pipette or constant"
        array = _is_array_map(ens.scenarios[0].actuation_map)
        if len(w.bodies.marbles) != nm or not (
                array or (w.actuators.n_magnets <= 2 and nm in (1, 2))):
            return ("not one marble (or two on the two-marble map) and at most two magnets, "
                    "or an actuator array's marbles")
        if array and w.actuators.coils:  # the lean loop commands the coil pair and magnets
            return "an actuator array with small coils"
        if w.actuators.n_magnets != ens.worlds[0].actuators.n_magnets:
            return "members with different numbers of magnets"
        if w.needle.present and (nm > 1 or w.added_forces):  # (needle_run: no bond held)
            return "a needle with several marbles or added forces"
        if nm > 1 and (w.bonds.touch or w.added_forces):
            # added forces are batched for one-marble worlds (sandbox.world.forces.members);
            # bonds are the kernel's (fm_bond_filter) but for Python's after their steps
            return "two marbles with a contact pending or added forces"
        cam = w.camera
        if type(cam) is not CameraModel or not cam.prefill or cam.next_index or cam.frames:
            return "not the plain camera model from its first frame"
        if w.disturbance_std_n != 0.0 or w.actuators.dac_lsb_a != 0.0:
            return "disturbance or coil DAC"
        if len(w.events) != w.event_log.popped:
            return "pending events"
    why = forces_members.refusal(ens.worlds)  # the added forces: one call a step for all
    if why:
        return why
    # the controlled marbles: every marble, or (a supervised scenario: carry's FM beside its
    # passive liquid marble) the same subset for every member
    ctl = list(ens.scenarios[0].controlled)
    nc = len(ctl)
    supervised = ens.sequenced
    if stack_controllers([sc.controller for sc in ens.scenarios], nc) is None:
        return unstacked_why([sc.controller for sc in ens.scenarios], nc)
    for sc in ens.scenarios:
        m = sc.actuation_map
        if not _stacks(m) or type(m) is not type(ens.scenarios[0].actuation_map):
            return ("not Setup 1's on-axis map or Setup 2's or 3's or the two-marble paper map, "
                    "the same for all")
        mine = list(sc.controlled)
        if (((type(m) is TwoMarbleMap) != (nc == 2) and not _is_array_map(m))
                or mine != ctl or not (mine == list(range(nm)) or (
                    supervised and mine == sorted(set(mine)) and 0 <= mine[0]
                    and mine[-1] < nm))):
            return "the map's marbles are not the world's"
        if supervised and (sc.supervisor is None or len(sc.trajectories) < nc):
            return "a supervised scenario without its supervisor"

    def clock_key(w: Any) -> tuple[Any, ...]:
        st = w.stepper
        return (w.dt_s, st.t_anchor, st.n_since, st.t, st.frame_tol, w.camera.fps,
                w.camera.latency_frames)

    key = clock_key(ens.worlds[0])
    for w in ens.worlds:
        if clock_key(w) != key:
            return "members not in lockstep"
    return ""


def _needle_in_c(w: Any) -> bool:
    """Whether world ``w``'s needle steps in C on the lean loop (``needle.c``: modes pipette
    and constant; :meth:`Backend.refresh <sandbox.world.backend.Backend.refresh>`'s
    ``needle_run`` once a fresh world's first step is done)."""
    return bool(w.needle.kernel_ok() and not w.bonds.joints)


class _Lockstep:
    """An ensemble on the lean loop: each tick, the plant of every member in one C call
    (``fm_lockstep_plant``), the tick's objects on ``(N,)`` arrays (:meth:`_tick`), the
    set-points back in one call (``fm_lockstep_command``).

    Set up once: the references, the camera noise drawn from each member's generator as its
    frames would draw it; at the end, the bookkeeping (the worlds' clocks, camera buffers,
    events).
    """

    def __init__(self, ens: Ensemble, plan: list[int], logs: bool):
        from sandbox.world.kernel import ffi

        self.ens, self.plan, self.ffi = ens, plan, ffi
        ws, scs = ens.worlds, ens.scenarios
        n, t_n = len(ws), len(plan)
        self.n, self.T = n, t_n
        w0 = ws[0]
        self.lib = w0.backend.lib
        self.t0 = w0.t_s
        self.t_rel = np.array([(self.t0 + k * ens.period_s) - self.t0 for k in range(t_n)])
        # marbles per world (two-marbles: 2); the tick's arrays have n * nm entries, member
        # i's marbles at i * nm .. i * nm + nm - 1 (PIFeedForward.stack's order)
        self.nm = nm = len(w0.bodies.marbles)
        ne = n * nm
        # the controlled marbles (run_loop's ``controlled``, the same for every member): all of
        # them, or a supervised scenario's subset (carry: the FM, not its liquid marble); the
        # controller's and map's arrays have n nc entries, the camera's and the plant's n nm
        self.ctl = [int(c) for c in scs[0].controlled]
        self.nc = nc = len(self.ctl)
        self.all_ctl = self.ctl == list(range(nm))
        # a supervised scenario (SUPERVISED): each member's own supervisor and stop, called
        # member by member in the tick (_supervise), which may change its set-points: they are
        # read each tick (run_loop's order), not up front
        self.sup = ens.sequenced
        if self.sup:
            z = np.full((t_n, n * nc), np.nan)
            self.refs_n = [z, z.copy(), z.copy()]
        else:
            # the references, each distinct trajectory read once a tick (_trajectory_groups),
            # as (T, n nm) rows: each tick hands the controller (n nm,) arrays
            uniq, which = _trajectory_groups([sc.trajectories[:nc] for sc in scs])
            refs = np.array([[[tr(t) for tr in ts] for ts in uniq]
                             for t in self.t_rel.tolist()], float)[:, which].reshape(t_n,
                                                                                     n * nc, 3)
            self.refs_n = [np.ascontiguousarray(refs[:, :, j]) for j in range(3)]
        # the tick's objects, one for all members: the controllers and maps a single run uses
        self.pi = stack_controllers([sc.controller for sc in scs], nc)
        maps = [sc.actuation_map for sc in scs]
        self.maps = maps
        self.map = type(maps[0]).stack(maps)
        # the angles the map commands: none (Setup 1's fixed magnet), one or two magnets, an
        # actuator array's every magnet (the fixed ones at their angle); the reason codes'
        # strings: REASONS, or the array map's own table (StackedArrayMap.reasons, filled as
        # it goes)
        self.reason_names: Sequence[str]
        if _is_array_map(maps[0]):
            self.n_ang, self.reason_names = self.map.n_angles, self.map.reasons
        else:
            self.n_ang = {Setup1Map: 0, Setup2Map: 1, Setup3Map: 2, TwoMarbleMap: 2}[
                type(maps[0])]
            self.reason_names = REASONS
        self.n_mag = max(ws[0].actuators.n_magnets, 1)
        self.act_max = np.array([w.actuators.max_current_a for w in ws], float)
        cams = [w.camera for w in ws]
        lat = cams[0].latency_frames
        self.lat = lat
        self.fps = cams[0].fps
        std = np.array([c.noise_std_m for c in cams], float)
        self.std = np.repeat(std, nm) if nm > 1 else std  # per entry
        pix = np.array([c.pixel_size_m for c in cams], float)
        self.pix = np.repeat(pix, nm) if nm > 1 else pix
        # the frames' noise, drawn as the camera draws it: 2 nm per frame (the marbles' x,
        # then their y), the prefill first
        self.noise = np.zeros((t_n, ne))
        self.noise_y = np.zeros((t_n, ne))  # the y draws (a supervisor's Tick: _measured_y)
        self.draws: list[np.ndarray | None] = [None] * n  # for the camera buffer at the end
        per = 2 * nm
        for i, c in enumerate(cams):
            if std[i] > 0.0:
                d = c.rng.standard_normal(per * (lat + t_n))
                for j in range(nm):
                    self.noise[:, i * nm + j] = d[j : per * t_n : per]
                    self.noise_y[:, i * nm + j] = d[nm + j : per * t_n : per]
                self.draws[i] = d
        self.cols = cols = _Columns(n, t_n, True, self.n_ang, nm, self.ctl)
        assert cols.cur is not None
        cols.t[:] = self.t_rel
        if self.sup:
            cols.xd = self.refs_n[0]  # filled tick by tick
        else:
            cols.xd[:] = self.refs_n[0]
        self.sat8 = cols.sat.view(np.uint8)
        self.logs = logs
        self.y_true = np.full((t_n, ne), np.nan)
        self.fdes = np.full((t_n, n * nc), np.nan)
        # a supervised member's tick: its command replaced (the row's ``supervised``, with
        # the supervisor's reason), its events (the plant's, then the supervisor's own, as
        # the Tick's list), its stop reason (a non-error end after that tick's row)
        self.supervised = np.zeros((t_n, n), bool)
        self.sup_reason: dict[tuple[int, int], str] = {}
        self.tick_events: list[list[tuple[int, list[Any]]]] = [[] for _ in range(n)]
        self.stopped_by: dict[int, str] = {}
        # the members' bond events so far and as last handed to their supervisors (a member
        # whose counts differ has bond events on this tick: _events_at), as arrays so that
        # the tick's candidates are one comparison (_supervise)
        self._n_bonds = np.zeros(n, np.intp)
        self._seen_bonds = np.zeros(n, np.intp)
        # each member's supervisor's quiet_until_s (-inf: call it every tick), as it left it
        # after its last call (it changes only inside its call): a tick without events
        # before it is skipped, for every member in one comparison
        self._quiet_s = np.full(n, -math.inf)
        self._quiet_min = -math.inf  # the smallest of them (over the running members)
        self._n_bonds_all = self._bonds_handed = 0  # bond events made, and seen by _supervise
        # the set-points (_references): each member's trajectories grouped by value, each
        # group read once a tick; a member whose supervisor was called is checked again
        self._ref_check: list[int] = list(range(n))
        self._ref_objs: list[Any] = [None] * n  # what member i's group key was made of
        self._ref_key: list[Any] = [None] * n
        self._ref_gid = np.zeros(n, np.intp)
        self._ref_groups: list[list[Any]] = []
        self.act_cur = np.full((t_n, n), np.nan)
        self.act_ang = np.full((t_n, n, self.n_mag), np.nan)
        self.reason = np.zeros((t_n, n), np.int8)
        self.notes: dict[tuple[int, int], str] = {}  # (tick, member): a controller's note
        self.status = np.zeros(n, np.intc)
        # run_loop's lost frames: a member without a finite measurement of its controlled
        # marbles holds its last command (its controller and map not called), two such ticks
        # in a row send the safe command (:meth:`_hold`); its count of them, and the reason of
        # each held tick's row (tick, member) -> "hold" | "no_frames"
        self.missing = np.zeros(n, np.intp)
        self._missing_any = False
        self.held: dict[tuple[int, int], str] = {}
        self.end_tick = np.full(n, -1, np.intc)
        self.cap_tick = np.full(ne, -1, np.intc)  # per marble
        self.cap_step = np.zeros(ne, np.intc)
        # a member stops after a step whose bonds are Python's (a contact, a break: lockstep.c,
        # bond_step) for Bonds.after_step (_bonds); its events (step, order, tick, event)
        self.bond_step = np.full(n, -1, np.intc)
        self.py_flags = np.zeros(n, np.intc)  # that step's flags (bonds', needle's)
        # (step, order, index, tick, event): order 0 the bonds', 2 the needle's (after the
        # captures', 1: Stepper.kernel_flags' order)
        self.bond_events: list[list[tuple[int, int, int, int, Any]]] = [[] for _ in range(n)]
        # the members whose needle steps in C (needle.c: Microneedle.enter_kernel before the
        # tick's kernel steps, leave_kernel after them; lockstep_refusal: every needle can)
        self.needled = [i for i, w in enumerate(ws) if w.needle.present]
        self.pos = np.zeros(n, np.intc)
        steps = np.array(plan, np.intc)
        self.steps = steps  # the kernel's (tick 1 one short when the worlds are fresh)
        self.cum = [0, *itertools.accumulate(plan)]  # steps before tick k
        self.start = [(w.stepper.t_anchor, w.stepper.n_since, w.n_steps) for w in ws]
        self.dirty = bool(w0.backend.dirty)
        self._fresh_done = False
        self.first_events: dict[int, list[Any]] = {}
        self.py_errors: dict[int, BaseException] = {}
        self._keep: list[Any] = []
        e = self.e = ffi.new("fm_lockstep *")
        e.n, e.n_mag, e.n_m = n, self.n_mag, nm
        self._wsarr = ffi.new("fm_world *[]", [w.backend.kw for w in ws])
        e.ws = self._wsarr
        e.dt = w0.dt_s
        ftypes = dict(ffi.typeof("fm_lockstep").fields)
        arrays: list[tuple[str, np.ndarray]] = [
            ("steps", steps), ("x_true", cols.x_true), ("y_true", self.y_true),
            ("act_cur", self.act_cur), ("act_ang", self.act_ang),
            ("status", self.status), ("end_tick", self.end_tick), ("cap_tick", self.cap_tick),
            ("cap_step", self.cap_step), ("bond_step", self.bond_step),
            ("py_flags", self.py_flags),
        ]
        for name, arr in arrays:
            assert arr.flags.c_contiguous and arr.size >= 1
            self._keep.append(arr)  # the struct holds pointers into these
            setattr(e, name, ffi.from_buffer(ftypes[name].type.item.cname + "[]", arr))
        self._cmd = np.zeros(n)
        self._cmd_c = ffi.from_buffer("double[]", self._cmd)
        self._ang = np.zeros((n, max(self.n_ang, 1)))
        self._ang_c = ffi.from_buffer("double[]", self._ang)
        self.done = 0
        self.guard: Any = None  # a caller's TickGuard for run() (run_lean's), else its own
        # the added forces (registered or configured: the same for every member, none per
        # member, lockstep_refusal): one call a step for all running members (_plant_forces)
        self.forces = (
            forces_members.LockstepForces(ws, self.lib, ffi, e, self.n_mag)
            if w0.added_forces else None
        )

    def _plant_forces(self, k: int) -> None:
        """Tick ``k``'s plant part with the added forces: a step at a time, the forces called
        once for every running member at the step's start (as each member's own step calls
        them), then that step of every member in C. A member whose force fails ends there."""
        assert self.forces is not None
        steps = int(self.steps[k])
        if steps == 0:
            self.lib.fm_lockstep_steps(self.e, k, 0, 0)
            return
        a, n0, _ = self.start[0]  # the members' clocks are one (lockstep_refusal)
        before = self.cum[k] + (1 if self.dirty and k == 1 else 0)  # a fresh world's 1st step
        dt = self.forces.dt
        for j in range(steps):
            failed = self.forces.at(a + (n0 + before + j) * dt, self.status, _LS_PYTHON)
            for i, err in failed.items():  # as its run alone ends: before tick k's row
                self.end_tick[i] = k
                self.py_errors[i] = err
            if self.status.all():
                return
            self.lib.fm_lockstep_steps(self.e, k, j, 1)
            if self.nm > 1:
                self._bonds(k, j, 1)

    def run(self, upto: int | None = None) -> int:
        """Ticks up to ``upto`` (default: all); returns the ticks done.

        Each tick is committed whole (:class:`~sandbox.control.loop.TickGuard`:
        :attr:`guard`, the caller's, or one of its own for the call): a stop signal waits
        for the end of the tick, so none lands between a tick's plant part (its captures
        and bond events noted) or a supervisor's call and :attr:`done`; a
        ``KeyboardInterrupt`` comes out between ticks."""
        from sandbox.control.loop import TickGuard

        end = self.T if upto is None else min(upto, self.T)
        guard = self.guard
        g = TickGuard() if guard is None else guard
        if guard is None:
            g.__enter__()
        try:
            while self.done < end:
                g.hold()
                k = self.done
                if k == 1 and self.dirty and not self._fresh_done:
                    # a fresh world's first step goes through Python (World.step) after tick 0
                    self._first_steps()
                if self.forces is not None:
                    self._plant_forces(k)
                elif self.needled:
                    self._plant_needled(k)
                else:
                    self.lib.fm_lockstep_plant(self.e, k)
                    if self.nm > 1:
                        self._bonds(k, 0, int(self.steps[k]))
                self._tick(k)
                self.done = k + 1
                g.release()
        finally:
            if guard is None:
                g.__exit__()
        return self.done

    def _plant_needled(self, k: int) -> None:
        """Tick ``k``'s plant part with the members' needles in C: each running member's
        :meth:`Microneedle.enter_kernel <sandbox.world.needle.Microneedle.enter_kernel>`, the
        tick's steps (a member stops after a step with the needle's event or its step in
        Python: :meth:`_bonds`), ``leave_kernel`` (what the world's own kernel runs do,
        :meth:`Microneedle.kernel_run <sandbox.world.needle.Microneedle.kernel_run>`), so the
        supervisors read the needle's state of the tick."""
        ws, status = self.ens.worlds, self.status
        # (tick 0 has no steps: a fresh world is still dirty, its first step Python's)
        on = [i for i in self.needled if status[i] == 0] if self.steps[k] else []
        for i in on:
            w = ws[i]
            if not w.backend.needle_run:  # (lockstep_refusal checked it could)
                raise ConfigError("ensemble: a member's needle left the kernel")
            w.needle.enter_kernel(w.backend.kw, w.dt_s)
        try:
            self.lib.fm_lockstep_plant(self.e, k)
            self._bonds(k, 0, int(self.steps[k]))
        finally:
            for i in on:
                ws[i].needle.leave_kernel(ws[i].backend.kw)

    def _bonds(self, k: int, done: int, count: int) -> None:
        """Members that stopped after a step of tick ``k`` whose bonds or needle are Python's
        (marbles began to touch, FM_CONTACT; a bond's tension is above its pull-off, FM_BOND;
        the needle raised an event, FM_NEEDLE, or leaves its step to Python, FM_NEEDLE_PY):
        that step's :meth:`Bonds.after_step <sandbox.world.bonds.Bonds.after_step>` and
        :meth:`Microneedle.after_kernel <sandbox.world.needle.Microneedle.after_kernel>` at
        its time, as its run alone does them (``Stepper.kernel_flags``), then the rest of its
        steps ``done .. done + count - 1`` of the tick in C."""
        from sandbox.world.kernel import FM_BOND, FM_CONTACT
        from sandbox.world.needle import KERNEL_FLAGS

        bs = self.bond_step
        while True:
            idx = np.flatnonzero(bs >= 0)
            if idx.size == 0:
                return
            for i in idx.tolist():
                s = int(bs[i])  # the tick's steps up to and including that one
                bs[i] = -1
                w = self.ens.worlds[i]
                a, n0, _ = self.start[i]
                # the member's step count then (a fresh world's first step was Python's)
                n = n0 + self.cum[k] + s + (self.dirty and k == 1)
                dt = w.dt_s
                t_end = (a + (n - 1) * dt) + dt
                flags = int(self.py_flags[i])
                if flags & (FM_CONTACT | FM_BOND):
                    w.bonds.after_step(dt, t_end, w.stepper.filtered())
                    self._python_events(i, n, 0, k)
                if flags & KERNEL_FLAGS:  # its needle's state out of the kernel and back
                    nd, kw = w.needle, w.backend.kw
                    nd.leave_kernel(kw)
                    w.stepper.n_steps_py += nd.after_kernel(flags, dt, t_end)
                    self._python_events(i, n, 2, k)
                    nd.enter_kernel(kw, dt)
                self.lib.fm_lockstep_member(self.e, i, k, s, done + count - s)

    def _python_events(self, i: int, n: int, order: int, k: int) -> None:
        """Member ``i``'s events that Python just made for its step ``n`` of tick ``k``,
        taken off its log: kept by step, merged with the captures in :meth:`finish`."""
        log = self.ens.worlds[i].event_log
        new = log.pop()
        if new:
            self.bond_events[i].extend((n, order, q, k, ev) for q, ev in enumerate(new))
            self._n_bonds[i] = len(self.bond_events[i])
            self._n_bonds_all += len(new)
            del log.log[len(log.log) - len(new):]
            log.popped = len(log.log)

    def _tick(self, k: int) -> None:
        """Tick ``k`` of every running member, as run_loop's tick of each alone: the frame
        delivered (latency, noise, pixels), the controller, the map, its saturation back to
        the controller, a supervised member's supervisor and stop (:meth:`_supervise`), the
        actuators' set-points."""
        cols = self.cols
        assert cols.cur is not None
        status = self.status
        everyone = not status.any()  # the usual tick: no member has ended (no masks)
        nm, nc = self.nm, self.nc
        x = measured_m(cols.x_true[max(k - self.lat, 0)], self.noise[k], self.std, self.pix)
        # the controlled marbles' entries (run_loop's x_all[controlled]): the controller's
        # and the map's
        xc = x if self.all_ctl else np.ascontiguousarray(x.reshape(-1, nm)[:, self.ctl]).ravel()
        run_e = None  # the running members' controlled entries (nc per member)
        hold = None  # the running members that hold this tick (no finite measurement)
        if everyone and math.isfinite(xc.sum()):
            run = None
            cols.x_meas[k] = x
            self.pos[:] = k + 1
            if self._missing_any:  # frames are back for every member
                self.missing[:] = 0
                self._missing_any = False
        else:
            run = status == 0
            run_m = np.repeat(run, nm) if nm > 1 else run
            cols.x_meas[k, run_m] = x[run_m]
            bad = ~np.isfinite(xc)
            lost = run & (bad.reshape(-1, nc).any(axis=1) if nc > 1 else bad)
            if lost.any():
                hold = self._lost(k, lost)  # (a member that cannot hold here ends)
                run &= status == 0
            if self._missing_any:
                self.missing[run & ~lost] = 0
            run_e = np.repeat(run, nc) if nc > 1 else run
            self.pos[run] = k + 1
            if not run.any():
                return
            xc = np.where(run_e, xc, 0.0)  # an ended member's entries are not used
        # the entries whose controller and map tick: not a holding member's (run_loop calls
        # neither on its tick)
        act_e = run_e
        if hold is not None:
            act_e = run_e & ~(np.repeat(hold, nc) if nc > 1 else hold)
        if self.sup:  # read now: the supervisors of the last tick may have changed them
            self._references(k, run)
        xd, vd, ad = self.refs_n
        if act_e is not None and not act_e.any():  # every running member holds: no tick
            f = np.full(self.n * nc, np.nan)
            cur, sat = np.zeros(self.n), np.zeros(self.n, bool)
            force, reason = np.full(self.n * nc, np.nan), np.zeros(self.n, np.int8)
            ang = None if cols.ang is None else np.zeros((self.n, self.n_ang))
        else:
            f = self.pi.update(self.t_rel[k], xc, xd[k], vd[k], ad[k], active=act_e)
            for i, note in _fallbacks(self.pi).items():
                self.notes[(k, i)] = note
            if act_e is not None:
                f = np.where(act_e, f, 0.0)
            cur, ang, sat, force, reason = self.map.command_batch(f, xc)
            # run_loop's saturation(f_des, force, saturated): one flag for a member's entries
            self.pi.saturation(f, force, np.repeat(sat, nc) if nc > 1 else sat, active=act_e)
        if hold is not None:
            f, cur, ang, sat, force = self._hold(k, hold, f, cur, ang, sat, force)
        stops: list[tuple[int, str]] = []
        if self.sup:
            cur, ang, sat, stops = self._supervise(k, x, f, cur, ang, sat, force, reason, run)
        if run is None:
            self.fdes[k] = f
            cols.cur[k] = cur
            self.sat8[k] = sat
            self.reason[k] = reason
            if ang is not None and cols.ang is not None:
                cols.ang[k] = ang
        else:
            self.fdes[k, run_e] = f[run_e]
            cols.cur[k, run] = cur[run]
            self.sat8[k, run] = sat[run]
            self.reason[k, run] = reason[run]
            if ang is not None and cols.ang is not None:
                cols.ang[k, run] = ang[run]
        # Actuators.command: the current clipped to the coil's limit, the angles as they are
        self._cmd[:] = clip_current_a(cur, self.act_max)
        if ang is not None:
            self._ang[:] = ang
        self.lib.fm_lockstep_command(self.e, self._cmd_c, self._ang_c, self.n_ang)
        for i, why in stops:  # run_loop's stop: after the tick's row and command, no more
            status[i] = _LS_STOPPED
            self.end_tick[i] = k + 1
            self.stopped_by[i] = why

    def _lost(self, k: int, lost: np.ndarray) -> np.ndarray:
        """Tick ``k``'s running members ``lost`` without a finite measurement of their
        controlled marbles: the ones that hold this tick as run_loop does (returned: their
        controller's and map's entries left out of the tick, as their run alone calls
        neither), the ones that cannot ended with why: on tick 0 with turned magnets
        (run_loop's first row would have no angle columns: with the camera's prefilled first
        frame, a finite start, it never happens)."""
        lost = lost.copy()
        if k == 0 and self.n_ang:
            why = "ensemble: a member had no finite measurement on its first tick"
            for i in np.flatnonzero(lost).tolist():
                self._fail(i, k, ConfigError(why))
            return np.zeros_like(lost)
        self.missing[lost] += 1
        self._missing_any = True
        return lost

    def _hold(self, k, hold, f, cur, ang, sat, force):
        """run_loop's tick of the members ``hold`` without a frame: no desired force, the
        last command again (the first tick: ``ActuatorCommand()``), from the second such
        tick in a row the safe command (current 0, the magnets held), not saturated, the
        reason ``hold`` or ``no_frames``. Returns the tick's arrays with theirs."""
        from sandbox.control.loop import held

        cols, nc = self.cols, self.nc
        assert cols.cur is not None
        f, force = f.copy(), np.asarray(force, float).copy()
        cur, sat = cur.copy(), sat.copy()
        ang = None if ang is None else ang.copy()
        for i in np.flatnonzero(hold).tolist():
            f[i * nc:(i + 1) * nc] = np.nan
            force[i * nc:(i + 1) * nc] = np.nan
            # run_loop's rule (held) on the member's last current; the magnets stay where
            # they were under either command
            last = None if k == 0 else ActuatorCommand(float(cols.cur[k - 1, i]), ())
            res = held(last, int(self.missing[i]), nc)
            cur[i] = res.command.coil_current_a
            if ang is not None and cols.ang is not None:
                ang[i] = cols.ang[k - 1, i]  # (k > 0: _lost)
            sat[i] = False
            self.notes.pop((k, i), None)
            self.held[(k, i)] = res.reason
        return f, cur, ang, sat, force

    def _references(self, k: int, run: np.ndarray | None) -> None:
        """Tick ``k``'s set-points of the running supervised members, each read from its own
        trajectories (run_loop's ``tr(t - t0)``); an ended member's entries are 0.

        Members whose trajectories are the same function of time (:func:`_path_key`: a
        protocol's set-points of equal path objects, the members of a sweep often) share one
        read of them a tick; a member's group is made again only after its supervisor was
        called (which alone changes its set-points)."""
        t = float(self.t_rel[k])
        nc = self.nc
        if self._ref_check:
            self._regroup()
        # each group's trajectories read once, made an array once, scattered to its members
        vals = [tr(t) for trs in self._ref_groups for tr in trs]
        a = np.array(vals, float).reshape(-1, nc, 3)[self._ref_gid].reshape(-1, 3)
        off = self.status != 0 if run is None else ~run
        if off.any():
            a[np.repeat(off, nc) if nc > 1 else off] = 0.0
        for j, r in enumerate(self.refs_n):
            r[k] = a[:, j]

    def _regroup(self) -> None:
        """The set-point groups again, for the members to check (:attr:`_ref_check`): a
        member's key is made again only when its trajectories are other objects than those
        its key was made of (:meth:`Setpoint.same <sandbox.protocol.runtime.Setpoint>`)."""
        nc = self.nc
        changed = False
        for i in sorted(set(self._ref_check)):
            trs = self.ens.scenarios[i].trajectories[:nc]
            old = self._ref_objs[i]
            if old is not None and len(old) == len(trs) and all(
                    (o.same(tr) if _is_setpoint(o) and _is_setpoint(tr) else o is tr)
                    for o, tr in zip(old, trs, strict=True)):
                continue
            objs = [tr.snapshot() if _is_setpoint(tr) else tr for tr in trs]
            self._ref_objs[i] = objs
            self._ref_key[i] = tuple(_path_key(o) for o in objs)
            changed = True
        self._ref_check = []
        if not changed:
            return
        index: dict[Any, int] = {}
        groups: list[list[Any]] = []
        gid = self._ref_gid
        for i, key in enumerate(self._ref_key):
            g = index.get(key)
            if g is None:
                g = index[key] = len(groups)
                groups.append(self._ref_objs[i])
            gid[i] = g
        self._ref_groups = groups

    def _supervise(self, k, x, f, cur, ang, sat, force, reason, run):
        """Each running member's supervisor on tick ``k`` (member by member, the objects its
        run alone calls): run_loop's :class:`~sandbox.control.loop.Tick` (its measurement,
        set-points, desired force, the map's result, the plant's events of the tick's steps),
        a command it returns replacing the map's (the row's ``supervised``, its reason and
        saturation), the events it adds kept with the tick's, then its ``stop``. Returns the
        commands (current, angles, saturated) and the members that stop, (member, reason).

        Which members are called is one comparison over all of them: those with events on
        the tick (bonds, captures, a fresh world's first step) or at or past their
        supervisor's ``quiet_until_s``; the others' supervisors would return None and their
        stops "" (the sequencer's quiet ticks), so no ``Tick`` is made for them."""
        t = float(self.t_rel[k])
        n, nm, nc = self.n, self.nm, self.nc
        # the usual tick: before every running member's quiet time, no new bond event, no
        # capture, not a fresh world's first step: nobody to call (scalars, one comparison)
        cap = self.cap_tick == k
        if (t < self._quiet_min and self._n_bonds_all == self._bonds_handed
                and not (k == 1 and self.first_events) and not cap.any()):
            return cur, ang, sat, []
        caps = cap.reshape(-1, nm).any(axis=1) if nm > 1 else cap
        due = (self._n_bonds != self._seen_bonds) | caps | ~(t < self._quiet_s)
        self._bonds_handed = self._n_bonds_all
        if k == 1 and self.first_events:
            due[list(self.first_events)] = True
        running = (self.status == 0) if run is None else run
        due &= running
        called = np.flatnonzero(due).tolist()
        if not called:
            self._quiet_min = float(np.min(self._quiet_s, where=running, initial=math.inf))
            return cur, ang, sat, []
        from sandbox.control.loop import Tick
        from sandbox.magnetics.plant_io import Measurement

        names = self.reason_names
        ws, scs = self.ens.worlds, self.ens.scenarios
        cur, sat = cur.copy(), sat.copy()
        ang = None if ang is None else ang.copy()
        t_frame = (k - self.lat) / self.fps  # the delivered frame's exposure (Frame.t_s)
        # the tick's arrays copied once, each member's Tick a row of them (its own); y the
        # same frame's (its run alone's Measurement.y_m)
        xs, ys = x.reshape(n, nm).copy(), self._measured_y(k).reshape(n, nm)
        xds, fs = self.refs_n[0][k].reshape(n, nc).copy(), f.reshape(n, nc).copy()
        forces = np.asarray(force, float).reshape(n, nc).copy()
        quiet = self._quiet_supervisors()
        stops = []
        for i in called:
            ev = self._events_at(i, k, bool(caps[i]))
            q = quiet[i]
            if q is not None and not ev and t < self._quiet_s[i]:
                continue  # its supervisor would return None and its stop "": nothing to do
            meas = Measurement(t_s=t_frame, x_m=xs[i], valid=True, y_m=ys[i])
            why = self.held.get((k, i)) or names[int(reason[i])]
            note = self.notes.get((k, i))
            if note:
                why = f"{why};{note}" if why else note
            cmd = ActuatorCommand(float(cur[i]), () if ang is None else tuple(ang[i].tolist()))
            res = ActuationResult(cmd, bool(sat[i]), forces[i], why)
            tick = Tick(k, t, meas, xds[i], fs[i], res, ev, ws[i])
            sc = scs[i]
            self._ref_check.append(i)  # its set-points may change in its call
            try:
                new = sc.supervisor(tick)
            except Exception as e:  # noqa: BLE001 - as its run alone raises: this member ends
                self._fail(i, k, e)
                continue
            if q is not None:
                self._quiet_s[i] = q.quiet_until_s
            if new is not None:
                tick.result = new
                c = new.command
                cur[i] = c.coil_current_a
                if c.magnet_angles_deg:
                    if ang is None or len(c.magnet_angles_deg) != ang.shape[1]:
                        raise ConfigError("ensemble: a supervisor's command does not set the "
                                          "map's magnets")
                    ang[i] = c.magnet_angles_deg
                sat[i] = bool(new.saturated)
                self.sup_reason[(k, i)] = new.reason
                self.supervised[k, i] = True
            if ev:  # the plant's events of the tick, then the supervisor's own
                self.tick_events[i].append((k, ev))
            try:
                stop = sc.stop(tick) if sc.stop is not None else ""
            except Exception as e:  # noqa: BLE001 - (after its row: its run alone logged it)
                self._fail(i, k + 1, e)
                continue
            if stop:
                stops.append((i, stop))
        # the earliest quiet time of the members still running (an ended one's is stale: a
        # smaller one only means the members are checked one by one on a tick)
        self._quiet_min = float(np.min(self._quiet_s, where=self.status == 0, initial=math.inf))
        return cur, ang, sat, stops

    def _measured_y(self, k: int) -> np.ndarray:
        """Every entry's measured y of tick ``k``'s delivered frame (m): the camera's
        :func:`measured_m` of the frame's true y with its y draws (:class:`Frame`'s
        ``y_m``)."""
        return measured_m(self.y_true[max(k - self.lat, 0)], self.noise_y[k], self.std,
                          self.pix)

    def _quiet_supervisors(self) -> list[Any]:
        """Per member: its supervisor when it says until when a tick without events changes
        nothing (:attr:`Sequencer.quiet_until_s <sandbox.protocol.runtime.Sequencer>`) and the
        scenario's stop is that supervisor's own (``stop``, ``outcome_stop``: "" meanwhile),
        else None (called every tick)."""
        q = getattr(self, "_quiet", None)
        if q is None:
            q = self._quiet = [
                sc.supervisor if hasattr(sc.supervisor, "quiet_until_s") and (
                    sc.stop is None or getattr(sc.stop, "__self__", None) is sc.supervisor)
                else None for sc in self.ens.scenarios]
        return q

    def _fail(self, i: int, ticks: int, e: BaseException) -> None:
        """Member ``i`` ends with its supervisor's error ``e`` after ``ticks`` logged rows (the
        others go on; no command of this tick is sent to it)."""
        self.status[i] = _LS_PYTHON
        self.end_tick[i] = ticks
        self.py_errors[i] = e

    def _events_at(self, i: int, k: int, captured: bool) -> list[Any]:
        """Member ``i``'s plant events of tick ``k``'s steps (what its ``pop_events`` gives
        run_loop on that tick): a fresh world's first step's at tick 1, then the kernel's
        steps' in step order (:meth:`timeline`)."""
        out = list(self.first_events.get(i, ())) if k == 1 else []
        nb = self._n_bonds[i]
        if nb == self._seen_bonds[i] and not captured:
            return out
        self._seen_bonds[i] = nb
        return out + [e for kk, e in self.timeline(i) if kk == k]

    def _first_steps(self) -> None:
        """World.step of each fresh member (the first step of tick 1); the kernel does the rest
        of the tick's steps."""
        self.steps[1] -= 1
        self._fresh_done = True
        for i, w in enumerate(self.ens.worlds):
            if self.status[i]:
                continue
            try:
                w.step()
            except Exception as e:  # noqa: BLE001 - at a magnet: this member ends
                self.status[i] = _LS_PYTHON
                self.end_tick[i] = 1
                self.pos[i] = 1
                self.py_errors[i] = e
                continue
            if len(w.events) != w.event_log.popped:  # captured or bonded on its first step
                self.first_events[i] = w.pop_events()  # (reported by Python, not the kernel)

    def sync_clock(self, i: int, ticks: int) -> None:
        """Member ``i``'s world clock after ``ticks`` ticks (what its own advance_to leaves)."""
        w = self.ens.worlds[i]
        a, n0, s0 = self.start[i]
        w.stepper.n_since = n0 + self.cum[ticks]
        w.n_steps = s0 + self.cum[ticks]
        w.stepper.t = a + w.stepper.n_since * w.dt_s
        if self.forces is not None and self.cum[ticks] > self.dirty:  # World.forces() reports
            self.forces.record(w, i)  # the added forces' values of the last batched step

    def finish(self) -> tuple[list[list[Any]], list[str]]:
        """Bring each world's Python side to where the kernel left it; events and errors."""
        from sandbox.magnetics.fastfield import at_magnet_error
        from sandbox.world.camera import Frame

        ws = self.ens.worlds
        events: list[list[Any]] = [[] for _ in ws]
        errors = [""] * len(ws)
        lat = self.lat
        cols = self.cols
        for i, w in enumerate(ws):
            st = int(self.status[i])
            ticks = self.ticks_of(i)
            self.sync_clock(i, ticks)
            events[i].extend(self.first_events.get(i, ()))
            for _, ev in self.timeline(i):
                w.events.append(ev)
                events[i].append(ev)
            w.event_log.popped = len(w.events)
            if self.sup:  # run_loop's events: each tick's plant events, then its supervisor's
                events[i] = [e for _, evs in self.tick_events[i] for e in evs]
            if st == _LS_MAGNET:
                errors[i] = _one_line(at_magnet_error())
                continue
            if st == _LS_PYTHON:
                errors[i] = _one_line(self.py_errors[i])
                continue
            # the camera as its own frames would leave it (the last latency + 1 frames)
            cam = w.camera
            cam.next_index = ticks
            w.stepper.frame_t = cam.next_index / cam.fps
            nm = self.nm
            ids = tuple(m.id for m in w.bodies.marbles)
            d = self.draws[i]
            per = 2 * nm
            for j in range(ticks - 1 - lat, ticks):
                kk = max(j, 0)
                e = None if d is None else d[per * (j + lat) : per * (j + lat + 1)].copy()
                cam.frames.append(
                    Frame(j, j / cam.fps, ids, cols.x_true[kk, i * nm : (i + 1) * nm].tolist(),
                          self.y_true[kk, i * nm : (i + 1) * nm].tolist(), e, cam.noise_std_m,
                          cam.pixel_size_m)
                )
        return events, errors

    def timeline(self, i: int) -> list[tuple[int, Any]]:
        """Member ``i``'s events of the kernel's steps, (tick, event) in step order; in a step
        the bonds' first, then the captures in world order, then the needle's
        (``Stepper.kernel_flags``)."""
        from sandbox.world.bodies import Event

        w = self.ens.worlds[i]
        a, n0, _ = self.start[i]
        dt = w.dt_s
        nm = self.nm
        rows = list(self.bond_events[i])
        for j in range(nm):
            k = int(self.cap_tick[i * nm + j])
            if k >= 0:
                # the kernel's count within tick 1 starts after a fresh world's Python step
                n_cap = n0 + self.cum[k] + int(self.cap_step[i * nm + j]) + (self.dirty and k == 1)
                ev = Event((a + (n_cap - 1) * dt) + dt, "captured", {"id": w.bodies.marbles[j].id})
                rows.append((n_cap, 1, j, k, ev))
        rows.sort(key=lambda r: r[:3])
        return [(k, ev) for _, _, _, k, ev in rows]

    def member_log(self, i: int, start: int = 0, stop: int | None = None,
                   lists: bool = True) -> _LogColumns:
        """Member ``i``'s log rows ``start:stop`` (default: all done; needs ``logs``); with
        ``lists=False`` the numeric columns are numpy arrays (for reading, not ``write``)."""
        return _LogColumns(self, i, start, self.ticks_of(i) if stop is None else stop, lists)

    def error_of(self, i: int) -> BaseException | None:
        """The exception member ``i``'s run alone would have raised, or None."""
        from sandbox.magnetics.fastfield import at_magnet_error

        st = int(self.status[i])
        if st == _LS_MAGNET:
            return at_magnet_error()
        return self.py_errors.get(i)

    def ticks_of(self, i: int) -> int:
        """Ticks member ``i`` completed (logged rows)."""
        return int(self.pos[i]) if self.status[i] == 0 else int(self.end_tick[i])

    def cut_short(self) -> None:
        """After a ``KeyboardInterrupt`` inside :meth:`run`: the running members' rows end
        at the last whole tick (:attr:`done`), not at one the interrupt cut short."""
        run = self.status == 0
        self.pos[run] = np.minimum(self.pos[run], self.done)



class _MemberLogs:
    """The per-tick path's member logs: ``run_loop``'s rows (:func:`sandbox.control.loop._row`)
    into a :class:`~sandbox.control.loop.CsvLog` per member, written as they go."""

    def __init__(self, paths: Sequence[str | Path | None] | None):
        self.paths = list(paths or ())
        self.any = any(p is not None for p in self.paths)
        self._fh: dict[int, Any] = {}
        self._log: dict[int, Any] = {}
        self._rows = [0] * len(self.paths)  # rows written per member
        self._keep: dict[int, int] = {}  # member: rows its log keeps (after Ctrl-C)

    def __enter__(self) -> _MemberLogs:
        from sandbox.control.loop import CsvLog

        for i, p in enumerate(self.paths):
            if p is not None:
                self._fh[i] = open(p, "w", newline="")  # noqa: SIM115 - closed in __exit__
                self._log[i] = CsvLog(self._fh[i])
        return self

    def __exit__(self, *exc: Any) -> None:
        for log in self._log.values():
            log.flush()  # the rows CsvLog still holds
        for fh in self._fh.values():
            fh.close()
        for i, n in self._keep.items():
            if i in self._fh and self._rows[i] > n:
                _keep_rows(Path(self.paths[i]), n)  # type: ignore[arg-type]

    def keep(self, i: int, n: int) -> None:
        """Member ``i``'s log is to end after ``n`` rows (a tick that Ctrl-C cut short logged
        some members' rows only), on closing."""
        self._keep[i] = n

    def write(self, i: int, row: dict[str, Any]) -> None:
        """Member ``i``'s row as run_loop made it (none if it has no log)."""
        if i in self._log:
            self._rows[i] += 1
            self._log[i](row)

    def row(self, i, k, t, w, x, xd, f, cmd, sat, force, reason, events) -> None:
        """Member ``i``'s row of tick ``k`` (after the command was applied), as run_loop's."""
        if i not in self._log:
            return
        from sandbox.control.loop import Tick, _row
        from sandbox.control.plant import Measurement

        xa = np.array([x])
        res = ActuationResult(cmd, sat, np.array([force]), reason)
        tick = Tick(k, t, Measurement(t_s=t, x_m=xa), np.array([xd]), np.array([f]), res,
                    events, w)
        row = _row(tick, res, xa, [0], w, w.true_x_m())
        row["supervised"] = False
        self._rows[i] += 1
        self._log[i](row)


def _keep_rows(path: Path, n: int) -> None:
    """Cut ``log.csv`` at ``path`` after its header and ``n`` rows (whole lines; none: an
    empty file, as a run_loop run with no row leaves it)."""
    lines = path.read_bytes().splitlines(keepends=True)
    path.write_bytes(b"".join(lines[: 1 + n]) if n else b"")


def _tolist(a: np.ndarray) -> list[Any]:
    return a.tolist()


def _as_is(a: np.ndarray) -> np.ndarray:
    return a


class _LogColumns:
    """Rows ``start:stop`` of one member's ``log.csv`` from the lean loop's columns: the rows
    :func:`sandbox.control.loop.run_loop` makes (the same keys, types and values), written
    as :class:`~sandbox.control.loop.CsvLog` writes them."""

    _BOOL = frozenset({"saturated", "frame_valid", "supervised"})

    def __init__(self, ls: _Lockstep, i: int, start: int, stop: int, lists: bool = True):
        # lists=False (the live viewer's rows, issue 14): the numeric columns stay numpy views
        tl = _tolist if lists else _as_is
        cols = ls.cols
        assert cols.cur is not None and ls.logs
        sl = (slice(start, stop), i)
        n = stop - start
        n_mag = ls.ens.worlds[i].actuators.n_magnets
        ev = [""] * n
        nm, nc = ls.nm, ls.nc
        if ls.sup:  # each tick's events as its Tick had them (the plant's, the supervisor's)
            for k, evs in ls.tick_events[i]:
                if start <= k < stop:
                    ev[k - start] = ";".join(e.kind for e in evs)
        else:
            if i in ls.first_events and start <= 1 < stop:  # on the first step (Python): tick 1
                ev[1 - start] = ";".join(e.kind for e in ls.first_events[i])
            for k, e in ls.timeline(i):  # on the tick whose steps raised it, in step order
                if start <= k < stop:
                    r = k - start
                    ev[r] = f"{ev[r]};{e.kind}" if ev[r] else e.kind
        # run_loop's order: each marble's true and measured x, then each controlled marble's
        # reference, error and desired force
        marbles: list[tuple[str, Any]] = []
        refs: list[tuple[str, Any]] = []
        for j in range(nm):
            e_sl = (slice(start, stop), i * nm + j)
            marbles += [(f"x{j}_true_m", tl(cols.x_true[e_sl])),
                        (f"x{j}_meas_m", tl(cols.x_meas[e_sl]))]
        for jj, j in enumerate(ls.ctl):
            c_sl = (slice(start, stop), i * nc + jj)
            xt, xd = cols.x_true[start:stop, i * nm + j], cols.xd[c_sl]
            refs += [(f"xd{j}_m", tl(xd)), (f"err{j}_m", tl(xt - xd)),
                     (f"fdes{j}_n", tl(ls.fdes[c_sl]))]
        self.columns: list[tuple[str, Any]] = [
            ("t_s", tl(cols.t[start:stop])),
            *marbles,
            *refs,
            ("cmd_coil_current_a", tl(cols.cur[sl])),
            *((f"cmd_magnet{j + 1}_angle_deg", tl(cols.ang[start:stop, i, j]))
              for j in range(ls.n_ang) if cols.ang is not None),
            ("act_coil_current_a", tl(ls.act_cur[sl])),
            *((f"act_magnet{j + 1}_angle_deg", tl(ls.act_ang[start:stop, i, j]))
              for j in range(n_mag)),
            ("saturated", tl(ls.sat8[sl])),
            ("reason", _reasons(ls, i, start, stop)),
            ("frame_valid", [1] * n),
            ("events", ev),
            ("supervised", tl(ls.supervised[sl].astype(np.uint8))),
        ]

    def header(self) -> list[str]:
        return [k for k, _ in self.columns]

    def write(self, fh: Any, header: bool) -> None:
        """Append the rows (bools as 0/1, floats as the csv module writes them) to ``fh``."""
        import csv

        w = csv.writer(fh, lineterminator="\n")
        if header:
            w.writerow(self.header())
        w.writerows(zip(*(v for _, v in self.columns), strict=True))

    def dicts(self) -> list[dict[str, Any]]:
        """The rows as run_loop's dicts (bools as bool)."""
        keys = self.header()
        cols = [[x == 1 for x in v] if k in self._BOOL else v for k, v in self.columns]
        return [dict(zip(keys, r, strict=True)) for r in zip(*cols, strict=True)]


def _reasons(ls: _Lockstep, i: int, start: int, stop: int) -> list[str]:
    """Member ``i``'s ``reason`` column, rows ``start:stop``: the map's reason and the
    controller's note (as run_loop joins them)."""
    names = ls.reason_names
    out = [names[c] for c in ls.reason[start:stop, i].tolist()]
    for (k, j), note in ls.notes.items():
        if j == i and start <= k < stop:
            r = out[k - start]
            out[k - start] = f"{r};{note}" if r else note
    for (k, j), why in ls.held.items():  # a held tick (lost frames): run_loop's reason
        if j == i and start <= k < stop:
            out[k - start] = why
    for (k, j), why in ls.sup_reason.items():  # a supervisor's command: its reason
        if j == i and start <= k < stop:
            out[k - start] = why
    return out


def write_member_log(path: str | Path, ls: _Lockstep, i: int) -> None:
    """``log.csv`` of member ``i`` (the same bytes as its run alone)."""
    with open(path, "w", newline="") as fh:
        ls.member_log(i).write(fh, header=True)


# ----------------------------------------------------------------------------- per-tick API
# Issue 13 (sandbox/gym/vector.py, the batched Gymnasium vector env): the ensemble's batched
# advance for a caller that runs its own control. Kept apart from Ensemble.run on purpose.


class WorldBatch(Ensemble):
    """Worlds stepped together, each to its own plant time: the kernel runs in one call.

    :meth:`advance` is :meth:`World.advance_to` for the chosen members, through
    :meth:`Ensemble._advance` (``fm_run_many`` over the members on the kernel, a member that
    needs Python steps alone). The caller owns the worlds and their control; ``worlds`` may be
    replaced member by member (a new episode's world).
    """

    def __init__(self, worlds: Sequence[Any]):  # no scenario: only the worlds are stepped
        self.worlds = list(worlds)
        # (the worlds, their fm_world *[], their Actuators) of the last view: kept while
        # the same worlds are asked for (a vector env's every step, between its resets)
        self._view: tuple[list[Any], Any, list[Any]] | None = None

    def view(self, sel: list[Any]) -> Any:
        """The compiled kernel's ``fm_world *[]`` of worlds ``sel`` (for one call over them:
        ``fm_run_many``, :meth:`marbles`, :meth:`energies`, :meth:`command_currents`),
        made once while ``sel`` are the same worlds; None where a world has no kernel."""
        v = self._view
        if v is not None and v[0] == sel:  # (the same objects: list equality by identity first)
            return v[1]
        if not sel or any(w.backend.lib is None for w in sel):
            return None
        from sandbox.world.kernel import ffi

        kws = ffi.new("fm_world *[]", [w.backend.kw for w in sel])
        self._view = (list(sel), kws, [w.actuators for w in sel])
        return kws

    def _sel(self, idx: Sequence[int]) -> list[Any]:
        ws = self.worlds
        return ws if len(idx) == len(ws) else [ws[i] for i in idx]

    def marbles(self, idx: Sequence[int], n: int) -> np.ndarray | None:
        """Members ``idx``' marbles' x, y, vx, vy and radius (m, m/s) as their structs hold
        them (``m.s.x``, ...: the same doubles), ``(len(idx) * n, 5)`` world after world, in
        one kernel call; None without the kernel or where a world has not ``n`` marbles."""
        sel = self._sel(idx)
        kws = self.view(sel)
        if kws is None:
            return None
        out = np.empty((len(sel) * n, 5))
        if sel[0].backend.lib.fm_batch_marbles(kws, len(sel), n, _dptr(out)) != 0:
            return None
        return out

    def energies(self, idx: Sequence[int]) -> np.ndarray:
        """Members ``idx``' actuators' energies so far (J, (len(idx),)): each one's
        :meth:`Actuators.total_energy_j`, its parts read from the structs in one kernel call
        where there is one (summed by the same :func:`energy_total_j`)."""
        sel = self._sel(idx)
        kws = self.view(sel)
        if kws is not None:
            n_mag = sel[0].actuators.n_magnets
            parts = np.empty((len(sel), 1 + n_mag))
            if sel[0].backend.lib.fm_batch_energies(kws, len(sel), n_mag, _dptr(parts)) == 0:
                return energy_total_j(parts[:, 0], parts[:, 1:].T)
        return np.array([w.actuators.total_energy_j() for w in sel], float)

    def advance(self, idx: Sequence[int], t_s: Sequence[float]) -> dict[int, str]:
        """World ``idx[j]`` to plant time ``t_s[j]`` (s), for every j.

        Members sharing a target time and ``sim.dt_s`` go in one kernel call. Returns
        ``{member: one-line error}`` for members whose step raised (their world stopped
        there); empty when all arrived.
        """
        ws = self.worlds
        n = len(ws)
        errors: list[Any] = [""] * n  # (_advance leaves a failed member's exception)
        lib = next((ws[i].backend.lib for i in idx if ws[i].backend.lib is not None), None)
        ffi = None
        if lib is not None:
            from sandbox.world.kernel import ffi
        groups: dict[tuple[float, float], list[int]] = {}
        for i, t in zip(idx, t_s, strict=True):
            groups.setdefault((float(t), ws[i].dt_s), []).append(int(i))
        for (t, _), members in groups.items():
            alive = np.zeros(n, bool)
            alive[members] = True
            self._advance(t, alive, errors, lib, ffi)
        return {i: _one_line(e) for i, e in enumerate(errors) if e}

    def advance_together(self, idx: Sequence[int], t_s: float) -> dict[int, str] | None:
        """:meth:`advance` of members ``idx`` to one plant time ``t_s`` (s) when their clocks
        are one and their steps are wholly the kernel's (``backend.fast``: one marble, or
        several while no bond holds): the tick's steps in one ``fm_run_many`` call (one step
        count, worked out once), each world's clock and frames after (:func:`_after_runs`); a
        member whose run stopped on a flag (a capture, a contact) goes the rest of the way by
        its own :meth:`World.advance_to`, as a world alone does. Returns
        None, having done nothing, when the members cannot go so (then :meth:`advance`);
        else ``{member: one-line error}``."""
        sel = self._sel(idx)
        w0 = sel[0]
        st0 = w0.stepper
        dt = w0.dt_s
        tol = 1e-6 * dt
        key = (dt, st0.t_anchor, st0.n_since, st0.frame_t, st0.frame_tol)
        for w in sel:
            st = w.stepper
            if (not w.backend.fast
                    or (w.dt_s, st.t_anchor, st.n_since, st.frame_t, st.frame_tol) != key):
                return None
        if not (st0.t + dt <= t_s + tol):
            return None
        k = st0.steps_in_run(t_s + tol)
        # one kernel run must end at t_s (else advance_to would run again, or a short step)
        if abs(t_s - (st0.t_anchor + (st0.n_since + k) * dt)) > tol:
            return None
        from sandbox.world.kernel import ffi

        errors: dict[int, str] = {}
        lib = w0.backend.lib
        view = self.view(sel)
        res = _run_many(lib, ffi, sel, dt, [k] * len(sel), view)
        xy = None
        if view is not None:  # the marbles' true x, y for the frames, in one call
            nm = len(w0.bodies.marbles)
            pos = np.empty((len(sel) * nm, 5))
            if lib.fm_batch_marbles(view, len(sel), nm, _dptr(pos)) == 0:
                xy = (pos[:, 0].tolist(), pos[:, 1].tolist(), nm)
        for j in _after_runs(sel, res, xy):  # the worlds not done in its one pass
            i, w, r = idx[j], sel[j], res[j]
            try:
                w.stepper.after_kernel_run(r)
                if r & 0xFF:  # stopped after a flagged step (a capture, a contact's bonds):
                    w.advance_to(t_s)  # the rest of the way as World.advance_to goes on
            except Exception as e:  # noqa: BLE001
                errors[int(i)] = _one_line(e)
        return errors

    def command_currents(self, idx: Sequence[int], current_a: np.ndarray,
                         angles_deg: np.ndarray | None = None) -> bool:
        """:meth:`Actuators.command` for members ``idx``: ``current_a`` (A, (len(idx),)) each
        clipped to its coil's limit (:func:`clip_current_a` on the array, the same bits) and
        set as the commanded current; ``angles_deg`` (deg, (len(idx), n_magnets)) each row
        its member's magnet angle commands, None keeps the previous ones. Returns False,
        having done nothing, when a value is not finite, a member's driver has a DAC or its
        drive shapes the angles, or a row is not one angle a magnet (then each member's own
        ``apply``, which says why or shapes them)."""
        sel = self._sel(idx)
        kws = self.view(sel)
        acts = [w.actuators for w in sel] if kws is None else self._view[2]  # type: ignore[index]
        if not np.isfinite(current_a).all() or max([a.dac_lsb_a for a in acts]) > 0.0:
            return False
        if angles_deg is not None and (
                not np.isfinite(angles_deg).all()
                or any(a.shapes_angles or a.n_magnets != angles_deg.shape[1] for a in acts)):
            return False
        lim = np.array([a.max_current_a for a in acts], float)
        cur_a = clip_current_a(current_a, lim)
        if angles_deg is None and kws is not None:  # the structs' set-points in one call
            cur_a = np.ascontiguousarray(cur_a, float)
            sel[0].backend.lib.fm_batch_command(kws, len(sel), _dptr(cur_a))
            return True
        cur = cur_a.tolist()
        if angles_deg is None:
            for a, c in zip(acts, cur, strict=True):
                a.struct.commanded = c
            return True
        for a, c, row in zip(acts, cur, angles_deg.tolist(), strict=True):  # one pass
            a.struct.commanded = c
            a.commanded_angles_deg = row
        return True

    def measure(self, idx: Sequence[int], n_marbles: int = 1, fallback: bool = False
                ) -> tuple[np.ndarray, np.ndarray] | None:
        """Members ``idx``' measured x (m), ``(len(idx) * n_marbles,)``, and whether each has
        a delivered frame of its marbles, on the plain camera model: :meth:`World.measure`'s
        x part, at once (:func:`measure_frames`; a frame without the member's marbles: NaN
        and False, or with ``fallback`` None: then the caller measures each world itself)."""
        ws = self.worlds
        return measure_frames([ws[i] for i in idx], n_marbles, fallback)


def _dptr(a: np.ndarray) -> Any:
    """A C-contiguous float64 array's data as the kernel's ``double *`` (numpy's buffer:
    ``ndarray.ctypes`` costs about 5 us a call)."""
    from sandbox.world.kernel import ffi

    return ffi.from_buffer("double *", a)


def measure_frames(worlds: Sequence[Any], n: int, fallback: bool = False
                   ) -> tuple[np.ndarray, np.ndarray] | None:
    """:meth:`World.measure`'s x part for worlds of ``n`` marbles each on the plain camera
    model, at once: each world's due frames taken (``capture_due``), its delivered frame's
    true x, noise, its std and pixel size gathered (:class:`~sandbox.world.camera.Frame`'s
    fields), then :func:`measured_m` over every entry in one call (its kernel entry by
    entry: the bits of each frame's own ``x_m``).

    Returns the measured x ``(len(worlds) * n,)`` (m) and whether a frame with the world's
    marbles was delivered, ``(len(worlds),)``. No frame yet: NaN, False. A frame without
    the world's marbles (``n == 1``: a frame of no marble; else its ids not the world's
    ``marble_ids``, ``n`` of them in order): NaN, False; with ``fallback``, None instead
    (the caller then takes each world's own measure).
    """
    got = _frames_xy(worlds, n, fallback, False)
    return None if got is None else got[:2]


def _frames_xy(worlds: Sequence[Any], n: int, fallback: bool, with_y: bool
               ) -> tuple[np.ndarray, np.ndarray, Any] | None:
    """:func:`measure_frames`, and with ``with_y`` the measured y ``(len(worlds) * n,)``
    (m) as the third entry (:class:`~sandbox.world.camera.Frame`'s ``y_m``: the frame's
    true y with its y draws; NaN where x is), else None there."""
    m = len(worlds)
    ex = _delivered_rows(worlds, n)
    if ex is not None:  # the delivered frames are rows 0..m-1 of one Exposures
        return _rows_xy(ex, m, n, with_y)
    # gathered in lists, made arrays once (a numpy item write per field is slower)
    xt, e, std, pix = [math.nan] * (m * n), [0.0] * (m * n), [0.0] * (m * n), [0.0] * (m * n)
    yt, ey = ([math.nan] * (m * n), [0.0] * (m * n)) if with_y else ([], [])
    got = [False] * m
    for j, w in enumerate(worlds):
        st = w.stepper
        if st.frame_t <= st.t + st.frame_tol:
            st.capture_due()
        # the delivered frame's fields (CameraModel.delivered's, a row not made a Frame)
        f = w.camera.delivered_parts()
        if f is None:  # no frame delivered yet
            continue
        ids, xl, yl, noise, sigma, pixel = f
        # one marble: a frame of a marble is its marble's (a one-marble world keeps it);
        # several: the frame's ids must be the world's n
        if (not xl if n == 1 else len(ids) != n or list(ids) != w.marble_ids):
            if fallback:
                return None
            continue
        got[j] = True
        if n == 1:
            xt[j] = xl[0]
            if noise is not None:  # else its standard deviation stays 0 (no noise)
                e[j] = noise[0]
                std[j] = sigma
            pix[j] = pixel
            if with_y:
                yt[j] = yl[0]
                if noise is not None:
                    ey[j] = noise[1]
            continue
        k = j * n
        xt[k:k + n] = xl
        if noise is not None:
            nl = noise.tolist()  # x's draws, then y's
            e[k:k + n] = nl[:n]
            std[k:k + n] = [sigma] * n
        pix[k:k + n] = [pixel] * n
        if with_y:
            yt[k:k + n] = yl
            if noise is not None:
                ey[k:k + n] = nl[n:2 * n]
    seen = np.array(got, bool)
    if not with_y:
        return measured_m(np.array(xt, float), np.array(e, float), np.array(std, float),
                          np.array(pix, float)), seen, None
    # x and y in one call (the kernel entry by entry: the bits of each frame's x_m, y_m)
    both = measured_m(np.array(xt + yt, float), np.array(e + ey, float),
                      np.array(std + std, float), np.array(pix + pix, float))
    return both[:m * n], seen, both[m * n:]


def _delivered_rows(worlds: Sequence[Any], n: int) -> Exposures | None:
    """The :class:`~sandbox.world.camera.Exposures` whose rows ``0..len(worlds)-1`` are the
    worlds' delivered frames, in order, each of the world's ``n`` marbles (``n == 1``: a
    marble; else its ``marble_ids``), no frame due now: the usual tick after
    :func:`_after_runs`; else None (then :func:`_frames_xy` reads each world's frames)."""
    ex = None
    for j, w in enumerate(worlds):
        st = w.stepper
        if st.frame_t <= st.t + st.frame_tol:  # capture_due would take a frame
            return None
        cam = w.camera
        due = cam.due_rows
        back = cam.latency_frames + 1
        if len(due) < back:  # (not a row: a Frame, or none delivered yet)
            return None
        ej, row = due[-back]
        if ex is None:
            ex = ej
            if ex.n != n:
                return None
        if ej is not ex or row != j or (n > 1 and list(ex.ids[j]) != w.marble_ids):
            return None
    return ex


def _rows_xy(ex: Exposures, m: int, n: int, with_y: bool
             ) -> tuple[np.ndarray, np.ndarray, Any]:
    """:func:`_frames_xy` of frames that are rows ``0..m-1`` of ``ex``: the same fields
    (true x, the x draws, their std, the pixel size; y likewise) as arrays, one
    :func:`measured_m` call (the bits of each row's Frame's ``x_m``, ``y_m``)."""
    k = m * n
    d = ex.draws[:m]  # zeros in a row without noise, whose std is 0 (measured_m adds nothing)
    std = np.repeat(np.array(ex.sigma[:m], float), n) if n > 1 else np.array(ex.sigma[:m])
    # (contiguous: the kernel's compiled signature)
    e, ey = np.ascontiguousarray(d[:, :n]).reshape(-1), np.ascontiguousarray(d[:, n:]).reshape(-1)
    pix = np.repeat(np.array(ex.pixel[:m], float), n) if n > 1 else np.array(ex.pixel[:m])
    seen = np.ones(m, bool)
    if not with_y:
        return measured_m(np.array(ex.xt[:k], float), e, std, pix), seen, None
    both = measured_m(np.array(ex.xt[:k] + ex.yt[:k], float), np.concatenate((e, ey)),
                      np.concatenate((std, std)), np.concatenate((pix, pix)))
    return both[:k], seen, both[k:]
