"""Capillary (Cheerios) attraction between floating marbles closer than ``capillary.cutoff_m``.

``F(l) = 2 pi gamma Q1 Q2 K1(l / Lc) / Lc`` along the line of centres (Vella and Mahadevan
2005), not applied between a pair a bond holds (the bond stands for it). The hot loop below is
the one definition the step uses (with the prefactor ``scale 2 pi gamma / Lc^5``, :func:`prefactor`,
resolved once); :func:`sandbox.world.capillary_law.cheerios_force_n` is the formula as written in
the literature, its reference. The kernel's twin is ``fm_capillary`` (``capillary.c`` beside
this module; scipy's own compiled K1).

Parameters: the ``capillary`` block (``enabled``, ``scale``, ``cutoff_m``, contact angles) and
``channel.surface_tension_n_m``, ``channel.water_density_kg_m3``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from sandbox.magnetics.fastfield import near_pairs
from sandbox.world.capillary_law import capillary_length_m, cheerios_force_n, k1
from sandbox.world.forces._worlds import setup3_world
from sandbox.world.forces.registry import BuiltinForce, ForceContext, mid_x_m

if TYPE_CHECKING:
    from sandbox.params import Params
    from sandbox.world.world import World


def on(params: Params) -> bool:
    """Whether the capillary attraction acts at all (``capillary.enabled``, ``scale > 0``)."""
    cp = params.capillary
    return bool(cp.enabled) and cp.scale > 0.0


def prefactor(params: Params, lc_m: float) -> float:
    """``scale 2 pi gamma / Lc^5``: the hot loop's (and the kernel's) prefactor, N/m^5."""
    return params.capillary.scale * 2.0 * math.pi * params.channel.surface_tension_n_m / lc_m**5


def _consts(ctx: ForceContext) -> tuple[bool, float, float, float]:
    """``(on, cutoff_m, Lc_m, prefactor)`` of this world, resolved once."""
    c = ctx.cache.get(__name__)
    if c is None:
        p = ctx.params
        ch = p.channel
        lc = capillary_length_m(ch.surface_tension_n_m, ch.water_density_kg_m3)
        c = ctx.cache[__name__] = (on(p), p.capillary.cutoff_m, lc, prefactor(p, lc))
    return c


def forces_n(ctx: ForceContext) -> list[list[list[float]]] | None:
    """Each marble's capillary force, ``(1, n, 2)`` in N (None with fewer than two marbles:
    the last values stay)."""
    marbles = ctx.marbles
    n = len(marbles)
    if n < 2:
        return None
    out = [[0.0, 0.0] for _ in range(n)]
    cap_on, cut, lc, pk = _consts(ctx)
    if not cap_on:
        return [out]
    joints = ctx.bonded
    half, lim = ctx.half_s, ctx.half_length_m
    px = [mid_x_m(lim, m.x, m.vx, m.radius, half) for m in marbles]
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
        oi, oj = out[i], out[j]
        oi[0] += f * dx
        oi[1] += f * dy
        oj[0] -= f * dx
        oj[1] -= f * dy
    return [out]


def reference(ctx: ForceContext) -> np.ndarray:
    """Pairwise :func:`~sandbox.world.capillary_law.cheerios_force_n`, (1, n, 2) in N."""
    ms = ctx.marbles
    ch, cp = ctx.params.channel, ctx.params.capillary
    lc = _consts(ctx)[2]
    xs, ys = ctx.x_m[0], ctx.y_m[0]
    out = np.zeros((len(ms), 2))
    for i in range(len(ms)):
        for j in range(i + 1, len(ms)):
            dx, dy = xs[j] - xs[i], ys[j] - ys[i]
            d = math.hypot(dx, dy)
            key = tuple(sorted((ms[i].id, ms[j].id)))
            if d >= cp.cutoff_m or key in ctx.bonded:
                continue
            f = cp.scale * cheerios_force_n(
                d, ms[i].radius, ms[j].radius, ms[i].sigma, ms[j].sigma,
                ch.surface_tension_n_m, lc,
            )
            out[i] += f * np.array([dx, dy]) / d
            out[j] -= f * np.array([dx, dy]) / d
    return out[None]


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
    forces_n=forces_n,
    reference=reference,
    parity_world=_world,
    rtol=1e-9,
)
