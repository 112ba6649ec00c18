"""Surface flow: the drag of the moving water, ``c u(x, y, t)``, on every marble where it is.

``u`` is one correlated field over the channel (:class:`sandbox.world.flow_field.FlowField`),
advanced once per step (``4 N`` draws from the run's generator, after the disturbance's) and
evaluated at each marble's mid-step position; ``c`` is the marble's drag coefficient of this
step (after the drag law). Python only.

Parameters: ``flow.speed_std_m_s`` (0 = off), ``flow.correlation_length_m``,
``flow.correlation_s``, ``flow.modes``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from sandbox.world.flow_field import FlowField
from sandbox.world.forces._worlds import setup3_world
from sandbox.world.forces.registry import BuiltinForce, ForceContext, mid_x_m

if TYPE_CHECKING:
    from sandbox.world.world import World


def forces_n(ctx: ForceContext) -> np.ndarray:
    """Advance the field by one step; ``c u`` at each marble, (1, n, 2) in N."""
    st = ctx.state
    fl = st.flow
    if fl is None:
        f = ctx.params.flow
        fl = st.flow = FlowField(
            f.speed_std_m_s, f.correlation_length_m, f.correlation_s, f.modes, ctx.rng
        )
    fl.advance(ctx.dt_s, ctx.rng)
    ms = ctx.marbles
    if not ms:
        return np.zeros((1, 0, 2))
    half, lim = ctx.half_s, ctx.half_length_m
    x = np.array([mid_x_m(lim, m.x, m.vx, m.radius, half) for m in ms])
    y = np.array([m.y + m.vy * half for m in ms])
    c = np.array([m.c for m in ms])[:, None]
    return (c * fl.velocity_m_s(x, y))[None]


def reference(ctx: ForceContext) -> np.ndarray:
    """The mode sum written out term by term in plain floats, times ``c``, (1, n, 2) N."""
    fl = ctx.state.flow  # the field as this step advanced it
    assert fl is not None
    out = np.zeros((ctx.n, 2))
    xs, ys = ctx.x_m[0], ctx.y_m[0]
    for i, m in enumerate(ctx.marbles):
        for ax in range(2):
            u = 0.0
            for j in range(fl.n):
                ph = fl.k[ax, j, 0] * xs[i] + fl.k[ax, j, 1] * ys[i]
                u += fl.amp[ax, j, 0] * math.cos(ph) + fl.amp[ax, j, 1] * math.sin(ph)
            out[i, ax] = m.c * fl.std / math.sqrt(fl.n) * u
    return out[None]


def _world(kernel: str) -> World:
    kv = {"flow.speed_std_m_s": 2e-4, "flow.modes": 8}
    return setup3_world(kernel, (0.006, 0.012), **kv)


FORCE = BuiltinForce(
    name="flow",
    slot="flow",
    module=__name__,
    params=("flow.*",),
    c_twin=None,
    forces_n=forces_n,
    reference=reference,
    parity_world=_world,
    rtol=1e-9,
    atol_n=1e-18,
    wanted=lambda world: world.params.flow.speed_std_m_s > 0.0,
)


# -- parameter block flow.* (see sandbox.blocks) --------------------------------------------------

from dataclasses import dataclass  # noqa: E402

from sandbox.params import Block, p, register_block  # noqa: E402


@register_block("flow")
@dataclass(frozen=True)
class SurfaceFlow(Block):
    """Surface ripple as a correlated flow field of the water, felt by every marble where it is."""

    speed_std_m_s: float = p(
        0.0,
        "m/s",
        "standard deviation of the surface velocity per axis (0 = still water)",
        "off by default; rig preset 0.2 mm/s: an estimate of residual surface drift in an "
        "open dish (no measured figure for this pool)",
        0.0,
        0.1,
    )
    correlation_length_m: float = p(
        0.02,
        "m",
        "spatial correlation length (Gaussian covariance)",
        "chosen: a few capillary lengths, shorter than the channel",
        0.0,
        1.0,
        True,
    )
    correlation_s: float = p(
        2.0, "s", "correlation time of the flow (OU modes)", "chosen", 0.0, 1000.0, True
    )
    modes: int = p(
        32,
        "1",
        "random Fourier modes per axis (covariance exact in the mean over the modes)",
        "chosen: 32 modes give the Gaussian covariance within a few percent",
        1,
        4096,
    )
