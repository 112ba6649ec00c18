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


def initial_state(world: World) -> dict[str, Any] | None:
    """The state of ``world`` as just built (its generator that of its ``sim.seed``), for
    :func:`renew`; None when it cannot be renewed to the bits of a fresh world: its building
    drew from the generator (a fresh world's would then differ with the seed) or it has
    another generator; it has other than one marble, a bond or the needle (the pymunk
    space's order of several shapes, see :func:`renew`); forces added from outside (their
    state is theirs, not the snapshot's) or a camera other than the plain model."""
    import numpy as np

    from sandbox.world.camera import CameraModel

    w = world
    if (len(w.bodies.marbles) != 1 or w.bonds.joints or w.needle.present or w.added_forces
            or type(w.camera) is not CameraModel
            or w.rng.bit_generator.state
            != np.random.default_rng(w.params.sim.seed).bit_generator.state):
        return None
    return snapshot(w)


def renew(world: World, snap: dict[str, Any], params: Any) -> bool:
    """``world`` back to its :func:`initial_state` ``snap`` with ``params`` (the ones it was
    built with but ``sim.seed``) and the generator of ``params.sim.seed``, as a fresh world of
    ``params`` would be, bit for bit; False, having done nothing, when it cannot be (its
    marbles or bonds are no longer those of ``snap``: then build a fresh one).

    The pymunk space is made as a fresh one is: the marble's body and shape leave it and come
    back (no contact cached from the episode, its bounding-box leaf new at the start). A fresh
    space numbers its shapes in order; the one that comes back takes a new number, which no
    step's order depends on for one dynamic shape (the static ones keep theirs), so only a
    world of one marble is renewed.
    """
    import numpy as np

    w = world
    if ([m.id for m in w.bodies.marbles] != snap["order"] or w.bonds.joints
            or w.needle.present or w.bodies.next_id != snap["next_id"]):
        return False
    restore(w, snap)
    w.rng.bit_generator.state = np.random.default_rng(params.sim.seed).bit_generator.state
    w.params = params
    space = w.bodies.space
    for m in w.bodies.marbles:
        space.remove(m.body, m.shape)
        space.add(m.body, m.shape)  # the same body: the kernel's view (bound by restore) holds
    return True
