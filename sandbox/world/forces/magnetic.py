"""Magnetic force of the field model on each ferrofluid marble (Eq 3, full vector model).

``F = (chi V / mu0) J^T B`` at the predicted mid-step position (clamped to the channel:
:func:`~sandbox.world.forces.registry.mid_x_m`), with the actual actuator
values (``chi`` the secant susceptibility of the Langevin law, or ``chi_eff``). The definition
is :meth:`sandbox.magnetics.model.FieldModel.marble_forces` (numpy: Langevin law, finite
loops, finite cylinder magnets); the hot path uses its plain-float twin
(:mod:`sandbox.magnetics.fastfield`: point dipoles or tabulated cylinders, uniform coil or
tabulated loops, linear or Langevin law) unless ``field_table.mode = direct`` asks for the
direct finite fields, and the compiled kernel's ``fm_force`` (``magnetic.c`` beside this
module, compiled into ``kernel.c``) does the same arithmetic in C.

Parameters: ``marble.chi``, ``marble.demagnetisation``, ``marble.magnetisation``, the
``magnets.*`` and ``coil.*`` blocks (through the field model).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from sandbox.world.forces._worlds import setup3_world
from sandbox.world.forces.registry import BuiltinForce, ForceContext, mid_x_m

if TYPE_CHECKING:
    from sandbox.world.world import World


def apply(ctx: ForceContext) -> Any:
    """Every ferrofluid marble's magnetic force (and the induced pair force): one ``(fx, fy)``
    in N per ferrofluid marble, or None (no field model, no ferrofluid marble)."""
    fms = ctx.ferrofluid
    fm = ctx.field_model
    if fm is None or not fms:
        return None
    act = ctx.actuators
    key = (act.current_a, act.angles_deg)
    fast = ctx.fast
    st = ctx.state
    if key != st.last_act:
        fm.set_actuators(act.current_a, act.angles_deg)
        if fast is not None:
            fast.set_actuators(act.current_a, act.angles_deg)
        st.last_act = key
    half, lim = ctx.half_s, ctx.half_length_m
    if fast is not None and len(fms) == 1:
        s = fms[0].s
        px = mid_x_m(lim, s.x, s.vx, s.radius, half)
        return (fast.force(px, s.y + s.vy * half, 0.0, s.magvol),)
    sim = ctx.params.sim
    if fast is not None:
        return fast.forces(
            [(mid_x_m(lim, m.x, m.vx, m.radius, half), m.y + m.vy * half, 0.0) for m in fms],
            [m.magvol for m in fms],
            bool(sim.marble_interaction),
            float(sim.interaction_cutoff_m),
        )
    pts = np.array([(mid_x_m(lim, m.x, m.vx, m.radius, half), m.y + m.vy * half, 0.0) for m in fms])
    vol = np.array([m.magvol for m in fms])
    if sim.marble_interaction:
        cut = float(sim.interaction_cutoff_m)
        return fm.marble_forces(pts, vol, interactions=True, cutoff_m=cut).tolist()
    return fm.marble_forces(pts, vol).tolist()


def reference(world: World, ctx: ForceContext, before: dict[str, Any]) -> np.ndarray:
    """The numpy field model at the step's mid-point positions, (n, 2) in N (no pair force)."""
    fm = world.field_model
    assert fm is not None
    fm.set_actuators(ctx.coil_current_a, ctx.magnet_angles_deg)
    ms = ctx.marbles
    pts = np.column_stack([ctx.x_m, ctx.y_m, np.zeros(len(ms))])
    vol = np.array([m.magvol for m in ms])
    return np.asarray(fm.marble_forces(pts, vol), float)[:, :2]


def _world(kernel: str) -> World:
    return setup3_world(kernel, (0.01,), **{"sim.marble_interaction": False})


FORCE = BuiltinForce(
    name="magnetic",
    slot="magnetic",
    module=__name__,
    params=(
        "marble.chi",
        "marble.demagnetisation",
        "marble.magnetisation",
        "marble.saturation_t",
        "magnets.*",
        "coil.*",
        "field_table.*",
    ),
    c_twin="fm_force",
    apply=apply,
    reference=reference,
    parity_world=_world,
    wanted=lambda world: world.field_model is not None,
)
