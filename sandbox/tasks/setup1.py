"""Setup 1 (Fig 5): coil current with a fixed magnet; x_d = 3 sin(2 pi t / 50) cm for 50 s.

This module is the template for a scenario: copy it (into this package or your own), change
``NAME``, ``TaskParams``, ``make_world`` and ``build``; its last line ``register(__name__)``
registers it (see :mod:`sandbox.tasks.registry` for scenarios in your own package).

Run it with ``sandbox run setup1`` or ``python -m sandbox.tasks.setup1 [--set key=value]``.
"""

from __future__ import annotations

from dataclasses import dataclass

from sandbox.control.trajectories import Sine
from sandbox.magnetics.actuation import build_actuation_map
from sandbox.params import Block, Params, p
from sandbox.tasks.base import Scenario, magnets_world, tracking_scenario
from sandbox.tasks.registry import register

NAME = "setup1"
DESCRIPTION = "Fig 5: Setup 1, coil current with a fixed magnet, x_d = 3 sin(2 pi t/50) cm, 50 s"
SETUP = 1


@dataclass(frozen=True)
class TaskParams(Block):
    """The scenario's own parameters (``task.*`` keys)."""

    _prefix = "task"
    duration_s: float = p(50.0, "s", "run length", "paper Fig 5", 0.0, 1e5, True)
    amplitude_m: float = p(0.03, "m", "amplitude of the sine (Eq 15)", "paper Eq 15", 0.0, 0.08)
    period_s: float = p(50.0, "s", "period of the sine (Eq 15)", "paper Eq 15", 0.1, 1e4)
    x0_m: float = p(0.0, "m", "start position of the marble (at rest)", "x_d(0) = 0", -0.08, 0.08)


def default_params() -> Params:
    """Defaults of this scenario: the common tree plus ``TaskParams``."""
    return Params(task=TaskParams())


def make_world(params: Params, setup: int = SETUP):
    """The simulated plant: the channel, the setup's magnet(s), one ferrofluid marble."""
    world = magnets_world(params, setup)
    world.add_ferrofluid_marble(params.task.x0_m)
    return world


def build(params: Params, setup: int = SETUP, title: str = "Setup 1 (Fig 5)") -> Scenario:
    """Controller (Eq 14), actuation map (Eq 8 + 13) and trajectory (Eq 15)."""
    t = params.task
    return tracking_scenario(params, build_actuation_map(params, setup),
                             [Sine(t.amplitude_m, t.period_s)], title,
                             screenshots_s=(0.0, t.period_s / 4, t.period_s * 3 / 4))


register(__name__, order=5)  # also ``python -m sandbox.tasks.setup1``
