"""Two marbles (Fig 8): Setup 3's two magnets steer two FMs on their own trajectories.

Eq 16-18: ``F = R C`` with ``C`` the cosines of the two magnet angles, solved for ``C``; both
attraction and repulsion are used (angles 0..180 deg). Trajectories of Eq 19:
``x1 = 3 + 1.5 sin(2 pi t/50)`` cm, ``x2 = -2.5 + cos(2 pi t/100)`` cm.
"""

from __future__ import annotations

from dataclasses import dataclass

from sandbox.control.trajectories import eq19
from sandbox.magnetics.actuation import build_actuation_map
from sandbox.params import Block, Params, override, p
from sandbox.tasks.base import Scenario, magnets_world, tracking_scenario
from sandbox.tasks.registry import register

NAME = "two-marbles"
DESCRIPTION = "Fig 8: two FMs on the trajectories of Eq 19 with two rotating magnets (Eq 16-18)"


@dataclass(frozen=True)
class TaskParams(Block):
    """``task.*`` keys of the two-marble scenario."""

    _prefix = "task"
    duration_s: float = p(
        100.0, "s", "run length (one period of the slower trajectory)", "chosen", 0.0, 1e5, True
    )


#: Stiffer gains than the single-marble runs (also the three-marbles scenario's, and a
#: protocol's with several FMs): near 90 deg the magnets' own attraction, which Eq 16
#: neglects, dominates the small net forces (physics notes).
GAINS = {"control.kp_per_c": -5.0, "control.ki_per_c": -2.0}


def default_params() -> Params:
    """The defaults with the stiffer gains (:data:`GAINS`)."""
    return override(Params(task=TaskParams()), GAINS)


def make_world(params: Params):
    """Setup 3 layout with two ferrofluid marbles at their trajectories' start."""
    world = magnets_world(params, 3)
    for tr in eq19():
        world.add_ferrofluid_marble(tr(0.0)[0])
    return world


def build(params: Params) -> Scenario:
    """Two PI + FF controllers (one array controller) and the two-marble map."""
    return tracking_scenario(params, build_actuation_map(params, "two-marbles"), list(eq19()),
                             "Two marbles, Setup 3 (Fig 8)", screenshots_s=(0.0, 25.0, 50.0))


register(__name__, order=8)  # also ``python -m sandbox.tasks.two_marbles``
