"""Menisci at the walls: capillary force between each marble and the four channel walls.

For each wall at distance ``s < walls.cutoff_m`` from a marble's centre, the force along the
wall's normal is :func:`sandbox.world.capillary_law.wall_force_n` (the marble's capillary charge
``Q = R^3 Sigma / Lc^2`` in the wall's own meniscus of height
:func:`~sandbox.world.capillary_law.wall_meniscus_height_m`, plus its mirror image), times
``walls.scale``. Walls are treated as infinite planes (corners and the housings are ignored).
With the defaults of the rig preset (a PMMA wall, 70 deg) a floating ferrofluid marble
(``Q > 0``: it sinks into the surface) is pushed away from each side wall, so it is held on the
centre line; a hydrophobic wall (> 90 deg) would pull it to the wall. Python only.

Parameters: ``walls.*``, ``channel.surface_tension_n_m``, ``channel.water_density_kg_m3``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sandbox.world.capillary_law import (
    capillary_charge_m,
    capillary_length_m,
    wall_energy_j,
    wall_force_n,
    wall_meniscus_height_m,
)
from sandbox.world.forces._worlds import setup3_world
from sandbox.world.forces.registry import BuiltinForce, ForceContext, mid_x_m

if TYPE_CHECKING:
    from sandbox.params import Params
    from sandbox.world.world import World


def on(params: Params) -> bool:
    """Whether the walls' menisci act at all (``walls.enabled``, ``scale > 0``)."""
    return bool(params.walls.enabled) and params.walls.scale > 0.0


def _walls(ctx: ForceContext, x: float, y: float) -> list[tuple[float, float, float]]:
    """``(s, nx, ny)`` for each wall within the cut-off: distance and the unit normal away."""
    hw, hl, cut = ctx.half_width_m, ctx.half_length_m, ctx.params.walls.cutoff_m
    out = []
    for s, nx, ny in (
        (hw - y, 0.0, -1.0),
        (hw + y, 0.0, 1.0),
        (hl - x, -1.0, 0.0),
        (hl + x, 1.0, 0.0),
    ):
        if 0.0 < s < cut:
            out.append((s, nx, ny))
    return out


def _consts(ctx: ForceContext) -> tuple[float, float, float, bool, float]:
    """``(h0, gamma, scale, image, Lc)`` of this world, resolved once."""
    c = ctx.cache.get(__name__)
    if c is None:
        wp, ch = ctx.params.walls, ctx.params.channel
        lc = capillary_length_m(ch.surface_tension_n_m, ch.water_density_kg_m3)
        c = ctx.cache[__name__] = (
            wall_meniscus_height_m(wp.contact_angle_deg, lc),
            ch.surface_tension_n_m,
            wp.scale,
            bool(wp.image),
            lc,
        )
    return c


def forces_n(ctx: ForceContext) -> np.ndarray:
    """This step's wall force on every marble at its mid-step position, (1, n, 2) in N."""
    h0, gamma, scale, image, lc = _consts(ctx)
    half, lim = ctx.half_s, ctx.half_length_m
    out = np.zeros((len(ctx.marbles), 2))
    for i, m in enumerate(ctx.marbles):
        s_ = m.s
        q = capillary_charge_m(s_.radius, s_.sigma, lc)
        px = mid_x_m(lim, s_.x, s_.vx, s_.radius, half)
        for s, nx, ny in _walls(ctx, px, s_.y + s_.vy * half):
            f = scale * wall_force_n(s, q, h0, gamma, lc, image)
            out[i, 0] += f * nx
            out[i, 1] += f * ny
    return out[None]


def reference(ctx: ForceContext) -> np.ndarray:
    """``-grad E`` by central differences of :func:`wall_energy_j` (independent of the force),
    (1, n, 2) in N."""
    h0, gamma, scale, image, lc = _consts(ctx)
    out = np.zeros((ctx.n, 2))
    eps = 1e-7
    for i, m in enumerate(ctx.marbles):
        q = capillary_charge_m(ctx.radius_m[0, i], m.sigma, lc)

        def energy(x: float, y: float, q: float = q) -> float:
            return sum(
                scale * wall_energy_j(s, q, h0, gamma, lc, image) for s, _, _ in _walls(ctx, x, y)
            )

        x, y = ctx.x_m[0, i], ctx.y_m[0, i]
        out[i, 0] = -(energy(x + eps, y) - energy(x - eps, y)) / (2 * eps)
        out[i, 1] = -(energy(x, y + eps) - energy(x, y - eps)) / (2 * eps)
    return out[None]


def _world(kernel: str) -> World:
    # two marbles off the centre line, one near an end wall
    w = setup3_world(kernel, (0.0, 0.0875), **{"walls.enabled": True})
    return w


FORCE = BuiltinForce(
    name="walls",
    slot="walls",
    module=__name__,
    params=("walls.*", "channel.surface_tension_n_m", "channel.water_density_kg_m3"),
    c_twin=None,
    forces_n=forces_n,
    reference=reference,
    parity_world=_world,
    rtol=1e-5,
    atol_n=1e-12,
    wanted=lambda world: on(world.params),
)


# -- parameter block walls.* (see sandbox.blocks) -------------------------------------------------

from dataclasses import dataclass  # noqa: E402

from sandbox.params import Block, p, register_block  # noqa: E402


@register_block("walls")
@dataclass(frozen=True)
class Walls(Block):
    """Capillary forces between a floating marble and the channel walls (menisci)."""

    enabled: bool = p(False, "", "marble-wall capillary force (menisci)", "off: idealised walls")
    contact_angle_deg: float = p(
        70.0,
        "deg",
        "contact angle of water on the wall (sets the wall's own meniscus height)",
        "PMMA 68-75 deg (e.g. Ma et al., Langmuir 23 (2007) 2153); 90 deg = no wall meniscus",
        0.0,
        180.0,
    )
    image: bool = p(
        True,
        "",
        "add the marble's mirror image (the wall keeps its contact angle: same-sign image)",
        "Kralchevsky and Nagayama, Adv. Colloid Interface Sci. 85 (2000) 145, image method",
    )
    scale: float = p(
        1.0,
        "1",
        "multiplier on the wall law (1 = the literature law, unscaled)",
        "the law as published; no measured figure for this channel",
        0.0,
        10.0,
    )
    cutoff_m: float = p(
        0.046,
        "m",
        "wall distance beyond which the force is dropped",
        "derived (issue 27 item 4, as capillary.cutoff_m for item 3): the meniscus push it "
        "drops, 2.5 pN on the FM at 46 mm, moves the least-dragged marble at most 0.08 mm in "
        "the 900 s extract run; the format-3 11 mm dropped 0.99 uN (35 mm/s) and set the rig "
        "preset's carry result",
        0.0,
        1.0,
        True,
    )
