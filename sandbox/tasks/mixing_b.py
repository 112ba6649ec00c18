"""Mixing (Fig 9b): Setup 1, reciprocating motion while the centre approaches the magnet.

Reading of the garbled printed formula (see ``mixing_a``): centre 2 -> -1 cm over 0..30 s,
then held at -1 cm, with a sine of period 5 s on top.
"""

from __future__ import annotations

from dataclasses import dataclass

from sandbox.params import Params, p
from sandbox.tasks import mixing_a
from sandbox.tasks.base import Scenario
from sandbox.tasks.registry import register

NAME = "mixing-b"
DESCRIPTION = "Fig 9b: Setup 1, 5 s oscillation while the centre moves 2 -> -1 cm over 30 s"


@dataclass(frozen=True)
class TaskParams(mixing_a.TaskParams):
    """Fig 9b's values of the mixing block."""

    duration_s: float = p(
        50.0, "s", "run length", "chosen: 30 s moving + 20 s held", 0.0, 1e5, True
    )
    period_s: float = p(5.0, "s", "oscillation period", "paper Fig 9b", 0.1, 1e4)
    centre0_m: float = p(0.02, "m", "centre at t = 0", "paper Fig 9b caption", -0.08, 0.08)
    centre1_m: float = p(-0.01, "m", "centre after the move", "paper Fig 9b caption", -0.08, 0.08)
    move_s: float = p(30.0, "s", "duration of the centre's move", "paper Fig 9b", 0.1, 1e5)
    x0_m: float = p(0.02, "m", "start position of the marble", "x_d(0)", -0.08, 0.08)


def default_params() -> Params:
    return Params(task=TaskParams())


make_world = mixing_a.make_world


def build(params: Params) -> Scenario:
    return mixing_a.build(params, "Mixing, Setup 1 (Fig 9b)")


register(__name__, order=9.2)  # also ``python -m sandbox.tasks.mixing_b``
