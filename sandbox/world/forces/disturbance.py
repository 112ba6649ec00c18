"""Random disturbance: a seeded Ornstein-Uhlenbeck force on every marble (both axes).

Exact discretisation of ``dF = -F dt / tau + sigma sqrt(2 / tau) dW``: per step
``F <- F a + s e`` with ``a = exp(-dt / tau)``, ``s = sigma sqrt(1 - exp(-2 dt / tau))`` and
``e`` standard normal draws from the run's one generator (two per marble, x then y). Python
only (the generator is numpy's): with it on, the kernel steps with this Python around it.

Parameters: ``disturbance.force_std_n`` (sigma, N; 0 = off), ``disturbance.correlation_s``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from sandbox.world.forces._worlds import setup3_world
from sandbox.world.forces.registry import BuiltinForce, ForceContext

if TYPE_CHECKING:
    from sandbox.world.world import World


def forces_n(ctx: ForceContext) -> list[list[tuple[float, float]]] | None:
    """Each marble's disturbance advanced by one step, ``(1, n, 2)`` in N from its last value
    ``(fdx, fdy)`` (draws ``2 n`` normals); None when off or without marbles."""
    marbles = ctx.marbles
    n = len(marbles)
    d = ctx.params.disturbance
    std = d.force_std_n
    if std > 0.0 and n:
        dt, tau = ctx.dt_s, d.correlation_s
        a = math.exp(-dt / tau)
        s = std * math.sqrt(-math.expm1(-2.0 * dt / tau))
        e = ctx.rng.standard_normal(2 * n).tolist()
        return [[
            (m.fdx * a + s * e[2 * i], m.fdy * a + s * e[2 * i + 1]) for i, m in enumerate(marbles)
        ]]
    return None


def reference(ctx: ForceContext) -> np.ndarray:
    """The same update from the generator's state before the step, in numpy, (1, n, 2) N."""
    d = ctx.params.disturbance
    bg = type(ctx.rng.bit_generator)()
    bg.state = ctx.rng_state
    e = np.random.Generator(bg).standard_normal((ctx.n, 2))
    a = np.exp(-ctx.dt_s / d.correlation_s)
    s = d.force_std_n * np.sqrt(1.0 - np.exp(-2.0 * ctx.dt_s / d.correlation_s))
    return (np.asarray(ctx.previous["disturbance"], float) * a + s * e)[None]


def _world(kernel: str) -> World:
    kv = {"disturbance.force_std_n": 2e-7, "disturbance.correlation_s": 0.5}
    return setup3_world(kernel, (0.006, 0.012), **kv)


FORCE = BuiltinForce(
    name="disturbance",
    slot="disturbance",
    module=__name__,
    params=("disturbance.force_std_n", "disturbance.correlation_s"),
    c_twin=None,
    forces_n=forces_n,
    reference=reference,
    parity_world=_world,
    rtol=1e-12,
    wanted=lambda world: world.params.disturbance.force_std_n > 0.0,
)


# -- parameter block disturbance.* (see sandbox.blocks) -------------------------------------------

from dataclasses import dataclass  # noqa: E402

from sandbox.params import Block, p, register_block  # noqa: E402


@register_block("disturbance")
@dataclass(frozen=True)
class Disturbance(Block):
    """Seeded random force (surface ripples), low-pass filtered white noise."""

    force_std_n: float = p(
        0.0, "N", "standard deviation of the ripple force per axis", "off by default", 0.0, 1e-3
    )
    correlation_s: float = p(
        0.5, "s", "correlation time of the ripple force", "chosen", 0.0, 100.0, True
    )
