"""Reynolds-number drag law: ``c = 6 pi beta R mu f(Re)`` with ``Re = rho_w |v| 2R / mu``.

``f`` is :func:`sandbox.physics.drag_correction` (Stokes 1, Oseen ``1 + 3 Re / 16``,
Schiller-Naumann ``1 + 0.15 Re^0.687``); the paper's beta still multiplies. Not a summed
force: before each step this entry sets each marble's drag coefficient from its speed at the
start of the step, and the stepper's exact integration (:mod:`.drag`) uses it for the step (the
law is explicit in ``c`` only, first order in ``dt``; the relaxation time ``m / c`` is about
0.2-0.6 s against a 3.3 ms step). Python only: with a law other than Stokes the compiled kernel
steps one by one with this Python around it. ``World.log_columns()`` gives each marble's
``Re`` (``re<i>`` in ``log.csv``).

Parameters: ``drag.law``, ``marble.beta``, ``marble.viscosity_pa_s``,
``channel.water_density_kg_m3``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from sandbox.physics import drag_coefficient_n_s_per_m, drag_correction, reynolds_number
from sandbox.world.forces._worlds import setup3_world
from sandbox.world.forces.drag import summed_applied
from sandbox.world.forces.registry import BuiltinForce, ForceContext

if TYPE_CHECKING:
    from sandbox.world.world import World


def forces_n(ctx: ForceContext) -> list[list[tuple[float, float]]]:
    """Each marble's drag coefficient for this step from its Reynolds number at the start of
    the step: ``(1, n, 2)``, ``(c, Re)`` per marble (N s/m, 1; :attr:`BuiltinForce.columns`)."""
    p = ctx.params
    law = p.drag.law
    rho = p.channel.water_density_kg_m3
    out = []
    for m in ctx.marbles:
        s = m.s
        r = reynolds_number(math.hypot(s.vx, s.vy), s.radius, m.viscosity, rho)
        out.append(
            (drag_coefficient_n_s_per_m(m.beta, s.radius, m.viscosity) * drag_correction(law, r), r)
        )
    return [out]


def reference(ctx: ForceContext) -> np.ndarray:
    """``-c v_mean`` with ``c`` from the law at the start velocity (closed forms), (1, n, 2) N,
    for the step's summed force (the slots as applied, ``ctx.applied``)."""
    p = ctx.params
    total = summed_applied(ctx.applied)
    out = np.zeros((ctx.n, 2))
    vx, vy, r, mass = ctx.vx_m_s[0], ctx.vy_m_s[0], ctx.radius_m[0], ctx.mass_kg[0]
    for i, m in enumerate(ctx.marbles):
        v = math.hypot(vx[i], vy[i])
        re = p.channel.water_density_kg_m3 * v * 2.0 * r[i] / m.viscosity
        law = p.drag.law
        fac = {"stokes": 1.0, "oseen": 1.0 + 3.0 * re / 16.0}.get(law, 1.0 + 0.15 * re**0.687)
        c = 6.0 * math.pi * m.beta * r[i] * m.viscosity * fac
        k = c / mass[i] * ctx.dt_s
        v0 = np.array([vx[i], vy[i]])
        vinf = total[i] / c
        out[i] = -c * (vinf + (v0 - vinf) * (1.0 - math.exp(-k)) / k)
    return out[None]


def _world(kernel: str) -> World:
    w = setup3_world(kernel, (0.01,), **{"drag.law": "schiller_naumann"})
    w.set_external_force(w.marble_ids[0], 4e-6, -1e-7)  # fast: Re of a few
    return w


FORCE = BuiltinForce(
    name="drag_law",
    slot="drag",
    module=__name__,
    params=("drag.law", "marble.beta", "marble.viscosity_pa_s", "channel.water_density_kg_m3"),
    c_twin=None,
    forces_n=forces_n,
    reference=reference,
    parity_world=_world,
    rtol=1e-9,
    wanted=lambda world: world.params.drag.law != "stokes",
    columns=("c_n_s_per_m", "re"),
)


# -- parameter block drag.* (see sandbox.blocks) --------------------------------------------------

from dataclasses import dataclass  # noqa: E402

from sandbox.params import Block, p, register_block  # noqa: E402


@register_block("drag")
@dataclass(frozen=True)
class DragLaw(Block):
    """Which drag law multiplies the paper's ``6 pi beta R mu`` (Eq 2)."""

    law: str = p(
        "stokes",
        "",
        "drag law in the marble's Reynolds number Re = rho_w |v| 2R / mu: stokes (Eq 2), "
        "oseen c (1 + 3 Re / 16), or schiller_naumann c (1 + 0.15 Re^0.687); beta multiplies all",
        "Oseen 1910 (Re < 1); Schiller and Naumann 1933 (Clift, Grace and Weber 1978, "
        "Table 5.2, Re < 800); the paper uses Stokes",
        choices=("stokes", "oseen", "schiller_naumann"),
    )
