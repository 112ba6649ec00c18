"""What a scenario is: the pieces a task module assembles for the loop runner.

A task module (see ``setup1.py`` for the template) defines

* ``NAME`` and ``DESCRIPTION``;
* ``TaskParams``: a frozen parameter block (prefix ``task``) with at least ``duration_s``;
* ``default_params() -> Params``: the defaults, with any scenario-specific changes;
* ``make_world(params) -> World``: the simulated plant with its marbles and fixtures;
* ``build(params) -> Scenario``: controller, actuation map, trajectories, task logic.

``build`` never touches the plant, so the same scenario runs on the rig in hardware mode.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from sandbox.control.controller import Controller, build_controller
from sandbox.control.loop import Tick
from sandbox.control.plant import ActuationMap
from sandbox.control.trajectories import Trajectory


@dataclass
class Scenario:
    """Everything the loop runner needs besides the plant.

    Attributes
    ----------
    controller : Controller
        e.g. PIFeedForward.
    actuation_map : ActuationMap
        Setup1Map, Setup2Map, Setup3Map or TwoMarbleMap.
    trajectories : sequence of Trajectory
        One per controlled marble.
    controlled : sequence of int
        Indices of the controlled marbles in the plant's measurement.
    duration_s : float
    title : str
        For plots.
    supervisor : callable, optional
        Task logic on each tick (may replace the command).
    stop : callable, optional
        Returns a reason to end early.
    metrics : callable, optional
        ``metrics(rows, events, plant) -> dict`` of task-specific metrics.
    screenshots_s : tuple of float
        Default screenshot times.
    n_marbles : int
        Marbles the plant measures (controlled or not).
    """

    controller: Controller
    actuation_map: ActuationMap
    trajectories: Sequence[Trajectory]
    controlled: Sequence[int]
    duration_s: float
    title: str
    supervisor: Callable[[Tick], Any] | None = None
    stop: Callable[[Tick], str] | None = None
    metrics: Callable[..., dict[str, Any]] | None = None
    screenshots_s: tuple[float, ...] = ()
    n_marbles: int = 1


def tracking_scenario(params: Any, actuation_map: ActuationMap, trajectories: Sequence[Trajectory],
                      title: str, screenshots_s: tuple[float, ...] = ()) -> Scenario:
    """A scenario that tracks ``trajectories`` with every marble: the controller of
    ``params.control`` over ``actuation_map``, one marble a trajectory (all measured and
    controlled), ``task.duration_s`` long."""
    n = len(trajectories)
    return Scenario(
        controller=build_controller(params, n, actuation_map=actuation_map,
                                    trajectories=trajectories),
        actuation_map=actuation_map,
        trajectories=trajectories,
        controlled=list(range(n)),
        duration_s=params.task.duration_s,
        title=title,
        screenshots_s=screenshots_s,
        n_marbles=n,
    )


def magnets_world(params: Any, setup: int = 1, layout: Any = None) -> Any:
    """The simulated plant with no marble yet: the channel and the magnets of ``layout``
    (an actuator array: its own magnets, moments and servos) or else of the paper's
    ``setup`` (:func:`sandbox.magnetics.model.build_field_model`), Setup 1's magnet fixed
    (no servo, no servo energy)."""
    from sandbox.magnetics.model import build_field_model
    from sandbox.world import World

    if layout is not None:
        return World(params, field_model=layout.field_model(params),
                     rotating_magnets=layout.rotating_flags)
    rotating = (False,) if setup == 1 else None
    return World(params, field_model=build_field_model(params, setup), rotating_magnets=rotating)
