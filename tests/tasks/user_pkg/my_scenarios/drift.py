"""A user's scenario: Setup 1 holding the marble at 5 mm (registers itself, own package)."""

from __future__ import annotations

from dataclasses import dataclass

from sandbox.control.controller import gains_from_params
from sandbox.control.trajectories import Ramp
from sandbox.magnetics.actuation import build_actuation_map
from sandbox.magnetics.model import build_field_model
from sandbox.params import Block, Params, p
from sandbox.tasks import register
from sandbox.tasks.base import Scenario
from sandbox.world import World

NAME = "user-hold"
DESCRIPTION = "a user's scenario: Setup 1 holds the marble at 5 mm"


@dataclass(frozen=True)
class TaskParams(Block):
    _prefix = "task"
    duration_s: float = p(2.0, "s", "run length", "user", 0.0, None)


def default_params() -> Params:
    return Params(task=TaskParams())


def make_world(params: Params) -> World:
    w = World(params, build_field_model(params, 1), rotating_magnets=(False,))
    w.add_ferrofluid_marble(0.0)
    return w


def build(params: Params) -> Scenario:
    return Scenario(
        controller=gains_from_params(params, n=1),
        actuation_map=build_actuation_map(params, 1),
        trajectories=[Ramp(0.0, 0.005, 0.0, 1.0)],
        controlled=[0],
        duration_s=params.task.duration_s,
        title="user hold",
    )


register(__name__)
