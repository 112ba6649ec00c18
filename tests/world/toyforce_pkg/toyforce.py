"""A force defined outside the sandbox package (no sandbox file edited): a spring to x = 0.

``F = -k (x, y)`` on every marble. With drag ``c`` and mass ``m`` a marble released at rest at
x0 is a damped oscillator (overdamped for ``k < c^2 / (4 m)``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sandbox.params import Block, default_params, override, p
from sandbox.world import World
from sandbox.world.forces import ForceContext


@dataclass(frozen=True)
class SpringToOrigin:
    """The toy force's parameter block and definition in one."""

    k_n_per_m: float = 2e-6  # spring constant, N/m
    name: str = "spring_to_origin"

    def forces_n(self, ctx: ForceContext) -> np.ndarray:
        """``(members, n, 2)`` in N: vectorised over the members and the marbles."""
        return -self.k_n_per_m * np.stack([ctx.x_m, ctx.y_m], axis=-1)

    def compiled(self, ctx: ForceContext) -> list[list[tuple[float, float]]]:
        """Its "compiled" twin (plain floats standing in for numba or cffi), used when the world
        runs the C kernel; the parity test checks it gives the bits of :meth:`forces_n`."""
        k = self.k_n_per_m
        return [
            [(-k * x, -k * y) for x, y in zip(xs, ys, strict=True)]
            for xs, ys in zip(ctx.x_m.tolist(), ctx.y_m.tolist(), strict=True)
        ]


def toy_world(kernel: str) -> World:
    """One ferrofluid marble at x = 1 cm, no field, no noise."""
    p = override(
        default_params(),
        {"capillary.enabled": False, "camera.noise_std_m": 0.0, "camera.pixel_size_m": 0.0},
    )
    w = World(p, kernel=kernel)
    w.add_ferrofluid_marble(0.01, 0.0)
    return w


@dataclass(frozen=True)
class Wind(Block):
    """A uniform push along x: a force whose parameter block is checked like any block."""

    force_n: float = p(1e-7, "N", "push along x on every marble", "test", lo=-1e-5, hi=1e-5)

    def forces_n(self, ctx: ForceContext) -> np.ndarray:
        """``(members, n, 2)`` in N."""
        out = np.zeros((ctx.members, ctx.n, 2))
        out[..., 0] = self.force_n
        return out
