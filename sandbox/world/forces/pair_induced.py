"""Induced dipole-dipole force between ferrofluid marbles in a common field.

Each marble's induced moment ``m_i = chi_eff V_i B(x_i) / mu0`` acts on the others
(``3 mu0 / (4 pi d^4) [...]``, :func:`sandbox.magnetics.fastfield.add_pair_forces`), within
``sim.interaction_cutoff_m``. It is evaluated in the same call as the magnetic force (one
field evaluation gives both, summed in the order of :mod:`sandbox.magnetics.fastfield`), so it has
no ``forces_n`` of its own and shares the ``magnetic`` slot; the kernel's twin is ``fm_pairs``
(``pair_induced.c`` beside this module).

Parameters: ``sim.marble_interaction``, ``sim.interaction_cutoff_m``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sandbox.world.forces._worlds import setup3_world
from sandbox.world.forces.magnetic import field_forces
from sandbox.world.forces.registry import BuiltinForce, ForceContext, not_evaluated

if TYPE_CHECKING:
    from sandbox.world.world import World


def reference(ctx: ForceContext) -> np.ndarray:
    """``field_model.marble_forces`` with the pair terms, (1, n, 2) in N (cut-off included)."""
    return field_forces(ctx, interactions=True)


def _world(kernel: str) -> World:
    # three marbles 4 mm apart, cut-off 6 mm: the outer pair is beyond it
    return setup3_world(
        kernel,
        (0.006, 0.010, 0.014),
        **{"sim.marble_interaction": True, "sim.interaction_cutoff_m": 0.006},
    )


FORCE = BuiltinForce(
    name="pair_induced",
    slot="magnetic",  # summed with the magnetic force (see the module docstring)
    module=__name__,
    params=("sim.marble_interaction", "sim.interaction_cutoff_m"),
    c_twin="fm_pairs",
    forces_n=not_evaluated,
    reference=reference,
    parity_world=_world,
)
