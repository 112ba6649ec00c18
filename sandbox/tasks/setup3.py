"""Setup 3 (Fig 7): two rotating magnets at a fixed coil current; the sine of Setup 1.

Only repulsion is used (angles 0..90 deg), which gives a stable equilibrium (Fig 7d).
"""

from __future__ import annotations

from sandbox.params import Params
from sandbox.tasks import setup1
from sandbox.tasks.base import Scenario
from sandbox.tasks.registry import register

NAME = "setup3"
DESCRIPTION = "Fig 7: Setup 3, two rotating magnets, repulsion only, x_d = 3 sin(2 pi t/50) cm"
SETUP = 3
TaskParams = setup1.TaskParams
default_params = setup1.default_params


def make_world(params: Params):
    """Channel, the Setup 3 magnets, one ferrofluid marble."""
    return setup1.make_world(params, SETUP)


def build(params: Params) -> Scenario:
    """Eq 14 with the Setup 3 map (Eq 11, 12), angles 0..90 deg."""
    return setup1.build(params, SETUP, "Setup 3 (Fig 7)")


register(__name__, order=7)  # also ``python -m sandbox.tasks.setup3``
