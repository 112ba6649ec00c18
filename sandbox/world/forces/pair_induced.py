"""Induced dipole-dipole force between ferrofluid marbles in a common field.

Each marble's induced moment ``m_i = chi_eff V_i B(x_i) / mu0`` acts on the others
(``3 mu0 / (4 pi d^4) [...]``, :func:`sandbox.magnetics.force.dipole_dipole_forces`), within
``sim.interaction_cutoff_m``. It is evaluated in the same call as the magnetic force (one
field evaluation gives both, summed in the order of :mod:`sandbox.magnetics.fastfield`), so it has
no ``apply`` of its own and shares the ``magnetic`` slot; the kernel's twin is ``fm_pairs``
(``pair_induced.c`` beside this module).

Parameters: ``sim.marble_interaction``, ``sim.interaction_cutoff_m``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from sandbox.world.forces._worlds import setup3_world
from sandbox.world.forces.registry import BuiltinForce, ForceContext

if TYPE_CHECKING:
    from sandbox.world.world import World


def reference(world: World, ctx: ForceContext, before: dict[str, Any]) -> np.ndarray:
    """Field-model force with the pair terms, (n, 2) in N (numpy, cut-off included)."""
    fm = world.field_model
    assert fm is not None
    fm.set_actuators(ctx.coil_current_a, ctx.magnet_angles_deg)
    ms = ctx.marbles
    pts = np.column_stack([ctx.x_m, ctx.y_m, np.zeros(len(ms))])
    vol = np.array([m.magvol for m in ms])
    cut = float(ctx.params.sim.interaction_cutoff_m)
    f = fm.marble_forces(pts, vol, interactions=True, cutoff_m=cut)
    return np.asarray(f, float)[:, :2]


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
    apply=None,
    reference=reference,
    parity_world=_world,
)
