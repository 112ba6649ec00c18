"""Capillary (Cheerios) attraction between floating marbles closer than ``capillary.cutoff_m``.

``F(l) = 2 pi gamma Q1 Q2 K1(l / Lc) / Lc`` along the line of centres (Vella and Mahadevan
2005), not applied between a pair a bond holds (the bond stands for it). The hot loop below is
the one definition the step uses (with the prefactor ``scale 2 pi gamma / Lc^5`` resolved once,
``World._cap_k``); :func:`sandbox.world.capillary.cheerios_force_n` is the formula as written in
the literature, its reference. The kernel's twin is ``fm_capillary`` (``capillary.c`` beside
this module; scipy's own compiled K1).

Parameters: the ``capillary`` block (``enabled``, ``scale``, ``cutoff_m``, contact angles) and
``channel.surface_tension_n_m``, ``channel.water_density_kg_m3``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from sandbox.magnetics.fastfield import near_pairs
from sandbox.world.capillary import cheerios_force_n, k1
from sandbox.world.forces._worlds import setup3_world
from sandbox.world.forces.registry import BuiltinForce, ForceContext, mid_x_m

if TYPE_CHECKING:
    from sandbox.world.world import World


def apply(world: World, dt: float, half: float) -> None:
    """Write each marble's capillary force into ``fc`` (zero with fewer than two marbles)."""
    marbles = world._marbles
    if len(marbles) < 2:
        return
    for m in marbles:
        m.fcx = m.fcy = 0.0
    if not world._cap_on:
        return
    cut = world._cutoff
    lc = world._lc
    pk = world._cap_k
    joints = world._joints
    px = [mid_x_m(world, m.x, m.vx, m.radius, half) for m in marbles]
    py = [m.y + m.vy * half for m in marbles]
    for i, j in near_pairs(px, cut):
        mi, mj = marbles[i], marbles[j]
        dx, dy = px[j] - px[i], py[j] - py[i]
        d = math.sqrt(dx * dx + dy * dy)  # not hypot: the kernel computes the same
        if d >= cut or d <= 0.0:
            continue
        key = (mi.id, mj.id) if mi.id < mj.id else (mj.id, mi.id)
        if key in joints:
            continue
        ri, rj = mi.radius, mj.radius
        f = pk * ri**3 * rj**3 * mi.sigma * mj.sigma * float(k1(d / lc)) / d
        mi.fcx += f * dx
        mi.fcy += f * dy
        mj.fcx -= f * dx
        mj.fcy -= f * dy


def reference(world: World, ctx: ForceContext, before: dict[str, Any]) -> np.ndarray:
    """Pairwise :func:`~sandbox.world.capillary.cheerios_force_n`, (n, 2) in N."""
    ms = world._marbles
    ch, cp = world.params.channel, world.params.capillary
    out = np.zeros((len(ms), 2))
    for i in range(len(ms)):
        for j in range(i + 1, len(ms)):
            dx, dy = ctx.x_m[j] - ctx.x_m[i], ctx.y_m[j] - ctx.y_m[i]
            d = math.hypot(dx, dy)
            key = tuple(sorted((ms[i].id, ms[j].id)))
            if d >= cp.cutoff_m or key in world._joints:
                continue
            f = cp.scale * cheerios_force_n(
                d, ms[i].radius, ms[j].radius, ms[i].sigma, ms[j].sigma,
                ch.surface_tension_n_m, world._lc,
            )
            out[i] += f * np.array([dx, dy]) / d
            out[j] -= f * np.array([dx, dy]) / d
    return out


def _world(kernel: str) -> World:
    # three marbles 4 mm apart, cut-off 6 mm: the outer pair is beyond it; no bonds form
    w = setup3_world(
        kernel,
        (0.006, 0.010, 0.014),
        **{"capillary.enabled": True, "capillary.cutoff_m": 0.006, "capillary.attach": False},
    )
    return w


FORCE = BuiltinForce(
    name="capillary",
    slot="capillary",
    module=__name__,
    params=("capillary.*", "channel.surface_tension_n_m", "channel.water_density_kg_m3"),
    c_twin="fm_capillary",
    apply=apply,
    reference=reference,
    parity_world=_world,
    rtol=1e-9,
)
