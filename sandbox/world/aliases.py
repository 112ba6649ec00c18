"""The world's old private names, each an alias of the part that now owns the state.

Before issue 26 the world was one object of mixins, and code outside the parts read (and
wrote) its private attributes. The built-in forces no longer do (they see a declared
``ForceContext``); the ensemble's lockstep still does (``sandbox/ensemble.py``: the clock, the
frame schedule, the kernel's struct), and so do the protocol check and the gym (``_marbles``)
and a few tests. Each name below forwards to its owner, so those callers keep
working unchanged; a caller moving to the part's own attribute (``w.bodies.marbles``,
``w.stepper.t``...) needs no alias. Nothing in the parts uses these.
"""

from __future__ import annotations

from operator import attrgetter
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import pymunk

    from sandbox.world.backend import Backend
    from sandbox.world.bodies import Bodies, Events, _Marble
    from sandbox.world.bonds import Bonds
    from sandbox.world.needle import Microneedle
    from sandbox.world.stepper import Stepper

#: old name -> (part, attribute): read and written through
_ALIASES = {
    # bodies
    "_marbles": ("bodies", "marbles"),
    "_by_id": ("bodies", "by_id"),
    # needle, events
    "_needle_shape": ("needle", "shape"),
    "_events_popped": ("event_log", "popped"),
    # the stepper: time, frames, captures
    "_t": ("stepper", "t"),
    "_t_anchor": ("stepper", "t_anchor"),
    "_n_since": ("stepper", "n_since"),
    "_frame_t": ("stepper", "frame_t"),
    "_frame_tol": ("stepper", "frame_tol"),
    "_magnet_xy": ("stepper", "magnet_xy"),
    "_act_py": ("stepper", "act_py"),
    "_capture_due": ("stepper", "capture_due"),
    "_steps_in_run": ("stepper", "steps_in_run"),
    "_after_kernel_run": ("stepper", "after_kernel_run"),
    # the forces' state
    "_flow": ("force_state", "flow"),
    # the backend
    "_klib": ("backend", "lib"),
    "_kw": ("backend", "kw"),
    "_kfast": ("backend", "fast"),
    "_kdirty": ("backend", "dirty"),
    "_py_forces": ("backend", "py_forces"),
}


def _alias(part: str, attr: str) -> property:
    def put(self: Any, v: Any) -> None:
        setattr(getattr(self, part), attr, v)

    # attrgetter reads the dotted path in C: the ensemble's lockstep reads these every tick
    doc = f"Alias of ``{part}.{attr}`` (see :mod:`sandbox.world.aliases`)."
    return property(attrgetter(f"{part}.{attr}"), put, doc=doc)


class LegacyNames:
    """The old private names of :class:`~sandbox.world.world.World` (see the module doc)."""

    if TYPE_CHECKING:
        bodies: Bodies
        bonds: Bonds
        needle: Microneedle
        event_log: Events
        stepper: Stepper
        backend: Backend

        _marbles: list[_Marble]
        _by_id: dict[int, _Marble]
        _needle_shape: pymunk.Segment | None
        _events_popped: int
        _t: float
        _t_anchor: float
        _n_since: int
        _frame_t: float
        _frame_tol: float
        _magnet_xy: list[tuple[float, float]]
        _act_py: bool
        _klib: Any
        _kw: Any
        _kfast: bool
        _kdirty: bool
        _py_forces: bool
        _flow: Any

        def _capture_due(self) -> None: ...

        def _steps_in_run(self, t_end: float) -> int: ...

        def _after_kernel_run(self, r: int) -> None: ...


for _name, (_part, _attr) in _ALIASES.items():
    setattr(LegacyNames, _name, _alias(_part, _attr))
