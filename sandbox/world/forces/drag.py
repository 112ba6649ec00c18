"""Drag with inertia (Eq 1-2), integrated exactly over a step for the step's constant force.

``c = 6 pi beta R mu`` (:func:`sandbox.physics.drag_coefficient_n_s_per_m`); with
``k = c / m`` and ``v_inf = F / c`` the step's end and mean velocities are
``v_end = v_inf + (v0 - v_inf) e^{-k dt}`` and
``v_mean = v_inf + (v0 - v_inf)(1 - e^{-k dt}) / (k dt)``: the two factors of
:func:`step_factors`, cached per marble and ``dt``. This is not a summed force: the stepper
applies it to the sum of the others (``World.forces()["drag"]`` reports ``-c v_mean``). The
kernel's twin is in ``fm_pre`` (``kernel.c``).

Parameters: ``marble.beta``, ``marble.viscosity_pa_s`` (and ``liquid.*``), the marble's radius.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from sandbox.world.forces._worlds import setup3_world
from sandbox.world.forces.registry import RESERVED, BuiltinForce, ForceContext, not_evaluated

if TYPE_CHECKING:
    from sandbox.world.world import World


def step_factors(c_n_s_per_m: float, mass_kg: float, dt_s: float) -> tuple[float, float]:
    """``(e^{-k dt}, (1 - e^{-k dt}) / (k dt))`` with ``k = c / m``: decay and mean factors."""
    kdt = c_n_s_per_m / mass_kg * dt_s
    return math.exp(-kdt), -math.expm1(-kdt) / kdt


def summed_applied(applied: dict[str, np.ndarray]) -> np.ndarray:
    """The step's summed force from its slots as applied (``World.forces()``), (n, 2) N."""
    a = applied
    total = a["magnetic"] + a["capillary"] + a["disturbance"] + a["external"]
    for name in [k for k in applied if k not in RESERVED]:  # walls, flow, others: beside ext.
        total = total + applied[name]
    return total


def reference(ctx: ForceContext) -> np.ndarray:
    """``-c v_mean`` from the closed form, with the step's summed force, (1, n, 2) in N."""
    total = summed_applied(ctx.applied)
    c = np.array([m.c for m in ctx.marbles])[:, None]
    k = c / ctx.mass_kg[0][:, None]
    v0 = np.column_stack([ctx.vx_m_s[0], ctx.vy_m_s[0]])
    v_inf = total / c
    kdt = k * ctx.dt_s
    v_mean = v_inf + (v0 - v_inf) * (1.0 - np.exp(-kdt)) / kdt
    return (-c * v_mean)[None]


def _world(kernel: str) -> World:
    w = setup3_world(kernel, (0.01,))
    w.set_external_force(w.marble_ids[0], 2e-7, -1e-7)
    return w


FORCE = BuiltinForce(
    name="drag",
    slot="drag",
    module=__name__,
    params=("marble.beta", "marble.viscosity_pa_s", "liquid.beta", "liquid.viscosity_pa_s"),
    c_twin="fm_pre",
    forces_n=not_evaluated,
    reference=reference,
    parity_world=_world,
    rtol=1e-8,
)
