"""Snapshots: the world's state as plain values, and restoring it; each part gives and takes
back its own piece (:meth:`Bodies.snapshot <sandbox.world.bodies.Bodies.snapshot>`,
:meth:`Bonds.snapshot <sandbox.world.bonds.Bonds.snapshot>`, the actuators', the camera's),
the world adds its clock, needle, generator and the forces' state.
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sandbox.world.world import World


def snapshot(world: World) -> dict[str, Any]:
    """``world``'s state as plain values (not the pymunk space): see :func:`restore`."""
    w = world
    st, ev = w.stepper, w.event_log
    bodies = w.bodies.snapshot()
    return {
        "t": (st.t, st.t_anchor, st.n_since, st.n_steps),
        "marbles": bodies["marbles"],
        "order": bodies["order"],
        "next_id": bodies["next_id"],
        "joints": w.bonds.snapshot(),
        "needle": w.needle.present,
        "needle_volume_m3": w.needle.volume_m3,
        "actuators": w.actuators.snapshot(),
        "camera": w.camera.snapshot(),
        "rng": copy.deepcopy(w.rng.bit_generator.state),
        "n_events": len(ev.log),
        "events_popped": ev.popped,
        **w.forces_snapshot(),
    }


def restore(world: World, snap: dict[str, Any]) -> None:
    """Return ``world`` to a :func:`snapshot` of it (see :meth:`World.restore
    <sandbox.world.world.World.restore>`)."""
    w, s = world, snap
    st, ev = w.stepper, w.event_log
    st.t, st.t_anchor, st.n_since, st.n_steps = s["t"]
    w.bodies.restore(s)
    w.bonds.restore(s["joints"])
    if s["needle"] and not w.needle.present:
        w.needle.add()
    w.needle.volume_m3 = s["needle_volume_m3"]
    w.actuators.restore(s["actuators"])
    w.camera.restore(s["camera"])
    st.frame_t = w.camera.next_frame_time_s
    w.rng.bit_generator.state = copy.deepcopy(s["rng"])
    w.forces_restore(s)
    del ev.log[s["n_events"] :]
    ev.popped = min(s["events_popped"], len(ev.log))
    st.captures.clear()
    w.bodies.reindex()
    w.backend.bind()
