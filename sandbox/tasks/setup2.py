"""Setup 2 (Fig 6): one rotating magnet at a fixed coil current; the sine of Setup 1.

The controller's map (Eq 10) assumes ``B = B_H``; the plant keeps the magnet's own field, so
this setup tracks worse than Setup 1 (the paper's MAE: 0.94 mm against 0.47 mm).
"""

from __future__ import annotations

from sandbox.params import Params
from sandbox.tasks import setup1
from sandbox.tasks.base import Scenario
from sandbox.tasks.registry import register

NAME = "setup2"
DESCRIPTION = "Fig 6: Setup 2, one rotating magnet at fixed current, x_d = 3 sin(2 pi t/50) cm"
SETUP = 2
TaskParams = setup1.TaskParams

default_params = setup1.default_params


def make_world(params: Params):
    """Channel, the Setup 2 magnets, one ferrofluid marble."""
    return setup1.make_world(params, SETUP)


def build(params: Params) -> Scenario:
    """Eq 14 with the Setup 2 map (Eq 10), angle 0..180 deg."""
    return setup1.build(params, SETUP, "Setup 2 (Fig 6)")


register(__name__, order=6)  # also ``python -m sandbox.tasks.setup2``
