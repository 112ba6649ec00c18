"""Snapshots: the world's state as plain values, and restoring it; each part gives and takes
back its own piece (:meth:`Bodies.snapshot <sandbox.world.bodies.Bodies.snapshot>`,
:meth:`Bonds.snapshot <sandbox.world.bonds.Bonds.snapshot>`, the actuators', the camera's),
the world adds its clock, needle, generator and the forces' state.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from sandbox.world import engine_adapter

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
        # the space's last step: the next one scales the joints' warm start by dt / it
        "space_dt": w.bodies.space.current_time_step,
        "bias": _bias_of(w),
        "needle": w.needle.present,
        "needle_volume_m3": w.needle.volume_m3,
        "actuators": w.actuators.snapshot(),
        "camera": w.camera.snapshot(),
        "rng": copy.deepcopy(w.rng.bit_generator.state),
        "n_events": len(ev.log),
        "events_popped": ev.popped,
        **w.forces_snapshot(),
    }


def restore(world: World, snap: dict[str, Any], rng_state: Mapping[str, Any] | None = None
            ) -> None:
    """Return ``world`` to a :func:`snapshot` of it (see :meth:`World.restore
    <sandbox.world.world.World.restore>`); ``rng_state``: the generator's state to take
    instead of the snapshot's (:func:`renew`'s new seed)."""
    w, s = world, snap
    st, ev = w.stepper, w.event_log
    st.t, st.t_anchor, st.n_since, st.n_steps = s["t"]
    w.bodies.restore(s)
    _set_bias(w, s.get("bias"))
    w.bonds.restore(s["joints"])
    if "space_dt" in s:
        engine_adapter.space_dt(w.bodies.space, s["space_dt"])
    if s["needle"] and not w.needle.present:
        w.needle.add()
    w.needle.volume_m3 = s["needle_volume_m3"]
    w.actuators.restore(s["actuators"])
    w.camera.restore(s["camera"])
    st.frame_t = w.camera.next_frame_time_s
    w.rng.bit_generator.state = copy.deepcopy(s["rng"]) if rng_state is None else rng_state
    w.forces_restore(s)
    del ev.log[s["n_events"] :]
    ev.popped = min(s["events_popped"], len(ev.log))
    st.captures.clear()
    w.bodies.reindex()
    w.backend.bind()


def _bias_of(world: World) -> list[tuple[float, float, float]] | None:
    """The marbles' bias velocities (``v_bias``, ``w_bias``: what a step that solved a
    contact leaves for the next step's position update), or None where they cannot be read
    (:func:`_body_bias`)."""
    bodies = _body_bias(world)
    return None if bodies is None else [(b.v_bias.x, b.v_bias.y, b.w_bias) for b in bodies]


def _set_bias(world: World, bias: list[tuple[float, float, float]] | None) -> None:
    """The marbles' bias velocities back to a :func:`_bias_of` (nothing without them)."""
    bodies = _body_bias(world) if bias is not None else None
    if bodies is None or bias is None:
        return
    for b, (vx, vy, wb) in zip(bodies, bias, strict=True):
        b.v_bias.x, b.v_bias.y, b.w_bias = vx, vy, wb


def initial_state(world: World) -> dict[str, Any] | None:
    """The state of ``world`` as just built (its generator that of its ``sim.seed``), for
    :func:`renew`; None when it cannot be renewed to the bits of a fresh world: its building
    drew from the generator (a fresh world's would then differ with the seed) or it has
    another generator; it has a bond or the needle; forces added from outside (their state
    is theirs, not the snapshot's) or a camera other than the plain model; a pymunk whose
    Chipmunk layout the engine skip has not checked (:func:`_body_bias`: a body's bias
    velocity could not be cleared); several marbles where the space's numbering of shapes
    cannot be set (:func:`_numbering`, see :func:`renew`)."""
    import numpy as np

    from sandbox.world.camera import CameraModel

    w = world
    if (not w.bodies.marbles or w.bonds.joints or w.needle.present or w.added_forces
            or type(w.camera) is not CameraModel
            or w.rng.bit_generator.state
            != np.random.default_rng(w.params.sim.seed).bit_generator.state):
        return None
    if _body_bias(w) is None:  # not readable: a body's bias velocity could not be cleared
        return None
    numbers = shape_numbers(w)
    if numbers is None and len(w.bodies.marbles) != 1:
        return None
    return {**snapshot(w), "shape_numbers": numbers}


def renew(world: World, snap: dict[str, Any], params: Any) -> bool:
    """``world`` back to its :func:`initial_state` ``snap`` with ``params`` (the ones it was
    built with but ``sim.seed``) and the generator of ``params.sim.seed``, as a fresh world of
    ``params`` would be, bit for bit; False, having done nothing, when it cannot be (its
    marbles or bonds are no longer those of ``snap``: then build a fresh one).

    The bodies' bias velocities (Chipmunk's ``v_bias``, ``w_bias``: what a step that solved
    a contact leaves for the next step's position update) are cleared, as a fresh body's;
    pymunk gives no access to them, so through ``engine_skip.c``'s checked layout. The
    pymunk space is made as a fresh one is: the marbles' bodies and shapes leave it (no
    contact cached from the episode, the dynamic tree and its leaf set empty) and come back
    in the order they were built, their shapes numbered as a fresh space numbers them
    (Chipmunk's shape counter set back to the first marble's number, by pymunk's own
    ``cpSpaceSetShapeIDCounter``, which its pickling uses): the tree's leaves, keyed by
    those numbers, are visited in a fresh space's order, so contacts are found and solved in
    that order. The dynamic tree's leaf set never held more than the marbles, so it has a
    fresh one's size. Without those functions (another pymunk) a world of one marble is
    still renewed: its shape takes a new number, which no step's order depends on for one
    dynamic shape (the static ones keep theirs).
    """
    import numpy as np

    w = world
    if ([m.id for m in w.bodies.marbles] != snap["order"] or w.bonds.joints
            or w.needle.present or w.bodies.next_id != snap["next_id"]):
        return False
    # default_rng(seed)'s generator state (its bit generator is PCG64(seed))
    restore(w, snap, rng_state=np.random.PCG64(params.sim.seed).state)
    w.params = params
    # a step that solved a contact leaves the bodies' bias velocities for the next one's
    # position update (which clears them); pymunk does not restore them: a fresh body's 0
    for b in _body_bias(w) or ():
        b.v_bias.x = b.v_bias.y = b.w_bias = 0.0
    space = w.bodies.space
    ms = w.bodies.marbles
    for m in ms:
        space.remove(m.body, m.shape)
    numbers = snap["shape_numbers"]
    fn = _numbering() if numbers is not None else None
    if fn is not None:
        fn[1](_ptr(space), numbers[0])
    for m in ms:  # the same bodies: the kernel's view (bound by restore) holds
        space.add(m.body, m.shape)
    # the shapes take the counter's numbers in turn: back at its fresh value, they have theirs
    if fn is not None and fn[0](_ptr(space)) != numbers[-1] + 1:  # pragma: no cover - a bug
        raise AssertionError("renew: the space numbers the marbles' shapes otherwise")
    return True


def _body_bias(world: World) -> list[Any] | None:
    """The marbles' Chipmunk bodies (``engine_skip.c``'s ``fm_cp_body``, whose
    ``v_bias`` and ``w_bias`` :func:`renew` clears), or None where that layout is not
    this pymunk's (``engine_adapter.skip_pointers``: checked field by field once a
    process)."""
    from sandbox.world import engine_adapter
    from sandbox.world.kernel import ffi

    if engine_adapter.skip_pointers(ffi) is None:
        return None
    return [ffi.cast("fm_cp_body *", engine_adapter.c_address(m.body))
            for m in world.bodies.marbles]


def shape_numbers(world: World) -> list[int] | None:
    """The numbers (Chipmunk's ``hashid``) of ``world``'s marbles' shapes, in the marbles'
    order, when they are the last ones its space gave (a fresh world numbers them so: the
    pool's static shapes first); None when they are not, or without pymunk's functions for
    them (:func:`_numbering`)."""
    fn = _numbering()
    if fn is None:
        return None
    get_counter, _, get_hash = fn
    ids = [int(get_hash(_ptr(m.shape))) for m in world.bodies.marbles]
    counter = int(get_counter(_ptr(world.bodies.space)))
    return ids if ids == list(range(counter - len(ids), counter)) else None


def _ptr(obj: Any) -> Any:
    """``obj``'s C struct (a pymunk space or shape) as the kernel's ``void *``."""
    from sandbox.world import engine_adapter
    from sandbox.world.kernel import ffi

    return ffi.cast("void *", engine_adapter.c_address(obj))


_NUMBERING: dict[str, Any] = {}


def _numbering() -> tuple[Any, Any, Any] | None:
    """pymunk's ``cpSpaceGetShapeIDCounter``, ``cpSpaceSetShapeIDCounter`` and
    ``cpShapeGetHashID`` (its extensions for pickling a space) as callables, or None where
    this pymunk has not got them (``engine_adapter.chipmunk_functions``)."""
    if "fn" not in _NUMBERING:
        from sandbox.world import engine_adapter
        from sandbox.world.kernel import ffi

        addr = engine_adapter.chipmunk_functions(
            "cpSpaceGetShapeIDCounter", "cpSpaceSetShapeIDCounter", "cpShapeGetHashID")
        _NUMBERING["fn"] = None if addr is None else (
            ffi.cast("uintptr_t (*)(void *)", addr[0]),
            ffi.cast("void (*)(void *, uintptr_t)", addr[1]),
            ffi.cast("uintptr_t (*)(void *)", addr[2]))
    return _NUMBERING["fn"]
