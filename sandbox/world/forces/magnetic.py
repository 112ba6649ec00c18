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


def forces_n(ctx: ForceContext) -> Any:
    """Every ferrofluid marble's magnetic force (and the induced pair force), ``(1, n, 2)``:
    ``(fx, fy)`` in N per marble, zero on a liquid marble; None (no field model, no
    ferrofluid marble)."""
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
        return _per_marble(ctx, (fast.force(px, s.y + s.vy * half, 0.0, s.magvol),))
    sim = ctx.params.sim
    if fast is not None:
        return _per_marble(ctx, fast.forces(
            [(mid_x_m(lim, m.x, m.vx, m.radius, half), m.y + m.vy * half, 0.0) for m in fms],
            [m.magvol for m in fms],
            bool(sim.marble_interaction),
            float(sim.interaction_cutoff_m),
        ))
    pts = np.array([(mid_x_m(lim, m.x, m.vx, m.radius, half), m.y + m.vy * half, 0.0) for m in fms])
    vol = np.array([m.magvol for m in fms])
    if sim.marble_interaction:
        cut = float(sim.interaction_cutoff_m)
        f = fm.marble_forces(pts, vol, interactions=True, cutoff_m=cut)
        return _per_marble(ctx, f.tolist())
    return _per_marble(ctx, fm.marble_forces(pts, vol).tolist())


def _per_marble(ctx: ForceContext, per_fm: Any) -> list[Any]:
    """The ferrofluid marbles' values as one member's rows over every marble (zero on a
    liquid marble)."""
    ms = ctx.marbles
    if len(per_fm) == len(ms):
        return [per_fm]
    it = iter(per_fm)
    return [[next(it) if m.s.ferro else (0.0, 0.0) for m in ms]]


def field_forces(ctx: ForceContext, interactions: bool) -> np.ndarray:
    """The numpy field model at the step's mid-point positions, ``(1, n, 2)`` in N (with the
    induced pair terms when ``interactions``): the magnetic entries' reference."""
    fm = ctx.field_model
    assert fm is not None
    fm.set_actuators(float(ctx.coil_current_a[0]), tuple(ctx.magnet_angles_deg[0].tolist()))
    ms = ctx.marbles
    pts = np.column_stack([ctx.x_m[0], ctx.y_m[0], np.zeros(len(ms))])
    vol = np.array([m.magvol for m in ms])
    if interactions:
        cut = float(ctx.params.sim.interaction_cutoff_m)
        f = fm.marble_forces(pts, vol, interactions=True, cutoff_m=cut)
    else:
        f = fm.marble_forces(pts, vol)
    return np.asarray(f, float)[None, :, :2]


def reference(ctx: ForceContext) -> np.ndarray:
    """The numpy field model at the step's mid-point positions, (1, n, 2) in N (no pair force)."""
    return field_forces(ctx, interactions=False)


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
    forces_n=forces_n,
    reference=reference,
    parity_world=_world,
    wanted=lambda world: world.field_model is not None,
)
