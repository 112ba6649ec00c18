"""Magnetic force of the field model on each ferrofluid marble (Eq 3, full vector model).

``F = (chi V / mu0) J^T B`` at the predicted mid-step position (clamped to the channel:
:func:`~sandbox.world.forces.registry.mid_x_m`), with the actual actuator
values (``chi`` the secant susceptibility of the Langevin law, or ``chi_eff``). Two
implementations, under the parity test: the plain-float definition
(:mod:`sandbox.magnetics.fastfield`: the law, the induced pair force and the point-dipole
field once; :class:`~sandbox.magnetics.fastfield.FastDipoleForce` with tabulated cylinders /
loops, the world's Python path) and the compiled kernel's ``fm_force`` (``magnetic.c`` beside
this module, compiled into ``kernel.c``), the same arithmetic, bit for bit. A field model the
kernel does not mirror (``field_table.mode = direct``: the finite fields evaluated directly;
a field model of another type) goes through ``field_model.marble_forces``: its own field
sources, the same plain-float law. The reference is that, with the direct fields
(:func:`reference`: it checks the tables).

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
    pts = [(mid_x_m(lim, m.x, m.vx, m.radius, half), m.y + m.vy * half, 0.0) for m in fms]
    vol = [m.magvol for m in fms]
    pairs = (bool(sim.marble_interaction), float(sim.interaction_cutoff_m))
    if fast is not None:
        return _per_marble(ctx, fast.forces(pts, vol, *pairs))
    return _per_marble(ctx, fm.marble_forces(np.array(pts), np.array(vol), *pairs).tolist())


def _per_marble(ctx: ForceContext, per_fm: Any) -> list[Any]:
    """The ferrofluid marbles' values as one member's rows over every marble (zero on a
    liquid marble)."""
    ms = ctx.marbles
    if len(per_fm) == len(ms):
        return [per_fm]
    it = iter(per_fm)
    return [[next(it) if m.s.ferro else (0.0, 0.0) for m in ms]]


def field_forces(ctx: ForceContext, interactions: bool) -> np.ndarray:
    """``field_model.marble_forces`` (its direct fields) at the step's mid-point positions,
    ``(1, n, 2)`` in N (with the induced pair terms when ``interactions``): the magnetic
    entries' reference."""
    fm = ctx.field_model
    assert fm is not None
    fm.set_actuators(float(ctx.coil_current_a[0]), tuple(ctx.magnet_angles_deg[0].tolist()))
    ms = ctx.marbles
    pts = np.column_stack([ctx.x_m[0], ctx.y_m[0], np.zeros(len(ms))])
    vol = np.array([m.magvol for m in ms])
    f = fm.marble_forces(pts, vol, interactions, float(ctx.params.sim.interaction_cutoff_m))
    return np.asarray(f, float)[None, :, :2]


def reference(ctx: ForceContext) -> np.ndarray:
    """``field_model.marble_forces`` at the step's mid-point positions, (1, n, 2) in N (no pair
    force)."""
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
