"""Mixing (Fig 9a): Setup 1, fast reciprocating motion while the centre moves away.

The printed formula ``x_d = 0.1 t sin(2 pi t/6)`` is garbled (it grows without bound and does
not match the caption); the caption's reading is used: the centre moves 0 -> 2 cm over
0..20 s and then holds, with a sine of period 6 s on top. The amplitude is not stated: the
default 3 mm tracks within the current limit (1 cm saturates the coils on the far side,
where the force falls as r^-4).
"""

from __future__ import annotations

from dataclasses import dataclass

from sandbox.control.trajectories import moving_centre_sine
from sandbox.magnetics.actuation import build_actuation_map
from sandbox.params import Block, Params, p
from sandbox.tasks import setup1
from sandbox.tasks.base import Scenario, tracking_scenario
from sandbox.tasks.registry import register

NAME = "mixing-a"
DESCRIPTION = "Fig 9a: Setup 1, 6 s oscillation while the centre moves 0 -> 2 cm over 20 s"


@dataclass(frozen=True)
class TaskParams(Block):
    """``task.*`` keys of the Fig 9 mixing scenarios."""

    _prefix = "task"
    duration_s: float = p(
        40.0, "s", "run length", "chosen: 20 s moving + 20 s held", 0.0, 1e5, True
    )
    amplitude_m: float = p(
        0.003,
        "m",
        "oscillation amplitude (not stated in the paper)",
        "physics notes: 2-3 mm track within +-1.5 A",
        0.0,
        0.05,
    )
    period_s: float = p(6.0, "s", "oscillation period", "paper Fig 9a", 0.1, 1e4)
    centre0_m: float = p(0.0, "m", "centre at t = 0", "paper Fig 9a caption", -0.08, 0.08)
    centre1_m: float = p(0.02, "m", "centre after the move", "paper Fig 9a caption", -0.08, 0.08)
    move_s: float = p(20.0, "s", "duration of the centre's move", "paper Fig 9a", 0.1, 1e5)
    x0_m: float = p(0.0, "m", "start position of the marble", "x_d(0)", -0.08, 0.08)


def default_params() -> Params:
    return Params(task=TaskParams())


def make_world(params: Params):
    """The Setup 1 world with the marble at ``task.x0_m``."""
    return setup1.make_world(params, 1)


def build(params: Params, title: str = "Mixing, Setup 1 (Fig 9a)") -> Scenario:
    t = params.task
    traj = moving_centre_sine(t.centre0_m, t.centre1_m, t.move_s, t.amplitude_m, t.period_s)
    return tracking_scenario(params, build_actuation_map(params, 1), [traj], title,
                             screenshots_s=(0.0, t.move_s))


register(__name__, order=9.1)  # also ``python -m sandbox.tasks.mixing_a``
