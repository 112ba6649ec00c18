"""Three marbles (issue 29): three FMs on three independent trajectories in one channel,
steered by an actuator array through the force allocation of :mod:`sandbox.arrays`.

The layout is ``task.layout`` (default ``three-marbles-designed``, the design tool's; the
first, ``three-marbles``, found by a scan: ``sandbox/arrays/layouts/``), the
map :class:`~sandbox.arrays.allocation.ArrayMap` (it meets the ``ActuationMap`` protocol, so
every ``control.kind`` uses it). Trajectories: ``x_k = c_k + A sin(2 pi t / T_k)`` with
``c = (-s, 0, +s)`` (``task.spacing_m``, default 4 cm), ``A = task.amplitude_m`` and
``T = (40, 30, 50)`` s.
"""

from __future__ import annotations

from dataclasses import dataclass

from sandbox.control.trajectories import Sine
from sandbox.params import Block, Params, override, p
from sandbox.tasks import two_marbles
from sandbox.tasks.base import Scenario, magnets_world, tracking_scenario
from sandbox.tasks.registry import register

NAME = "three-marbles"
DESCRIPTION = ("issue 29: three FMs on three independent sines in one channel, an array of five "
               "rotating magnets, force allocation per tick")
PERIODS_S = (40.0, 30.0, 50.0)


@dataclass(frozen=True)
class TaskParams(Block):
    """``task.*`` keys of the three-marble scenario."""

    _prefix = "task"
    duration_s: float = p(60.0, "s", "run length", "chosen (1.5 periods of the slowest sine)",
                          0.0, 1e5, True)
    amplitude_m: float = p(0.01, "m", "amplitude of each marble's sine", "chosen", 0.0, 0.02)
    spacing_m: float = p(0.04, "m", "distance between the sines' centres (-s, 0, +s)",
                         "chosen", 0.01, 0.08)
    layout: str = p("three-marbles-designed", "", "the actuator layout: a built-in name "
                    "(sandbox/arrays/layouts) or a .toml file", "docs/arrays.md")


def default_params() -> Params:
    """The two-marble scenario's stiffer gains (the magnets' own fields, which a small net
    force must cancel, make the marbles' open loop less stable than in Setup 1)."""
    return override(Params(task=TaskParams()), two_marbles.GAINS)


def layout_of(params: Params):
    """The checked layout of ``task.layout`` (one line naming the actuator and key if bad)."""
    from sandbox.arrays.layout import check_layout, load_layout

    return check_layout(load_layout(params.task.layout), params, 3)


def trajectories(params: Params) -> list[Sine]:
    """The three sines."""
    a, s = params.task.amplitude_m, params.task.spacing_m
    return [Sine(a, t, c) for c, t in zip((-s, 0.0, s), PERIODS_S, strict=True)]


def make_world(params: Params):
    """The channel, the layout's magnets (the world's own magnets: positions, moments,
    servos) and three FMs at their trajectories' start."""
    world = magnets_world(params, layout=layout_of(params))
    for tr in trajectories(params):
        world.add_ferrofluid_marble(tr(0.0)[0])
    return world


def build(params: Params) -> Scenario:
    """Three PI + FF controllers (one array controller) and the array's force allocation."""
    from sandbox.arrays.allocation import array_map_for
    from sandbox.errors import ParameterError

    if params.control.kind == "mpc":  # its plan is written for one or two marbles
        raise ParameterError("control.kind", "mpc", "", "pi_ff, pid, lqi or smc with three "
                             "marbles (mpc plans for one or two)")
    return tracking_scenario(params, array_map_for(layout_of(params), params),
                             trajectories(params), "Three marbles, actuator array (issue 29)",
                             screenshots_s=(0.0, 15.0, 30.0))


register(__name__, order=21)  # also ``python -m sandbox.tasks.three_marbles``
