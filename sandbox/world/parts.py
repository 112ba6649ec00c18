"""The interfaces between the world's parts: what each part needs of the others, declared.

:class:`sandbox.world.world.World` is a facade over parts that own their state:
:class:`~sandbox.world.bodies.Bodies` (the marbles and the pool's space),
:class:`~sandbox.world.bodies.Events` (the event log), :class:`~sandbox.world.bonds.Bonds`,
:class:`~sandbox.world.needle.Microneedle`, :class:`~sandbox.world.actuators.Actuators`, the camera
(:class:`~sandbox.world.camera.CameraModel`), :class:`~sandbox.world.stepper.Stepper` and its
:class:`~sandbox.world.backend.Backend` (the compiled kernel, or none: the Python path). A part
holds the others only as these protocols (or as a callable the world wires), so what crosses
a seam is listed here and nowhere else; no part reads another's private attributes.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

if TYPE_CHECKING:
    import pymunk

    from sandbox.world.bodies import _Marble


class FieldModelLike(Protocol):
    """What the world needs of :class:`sandbox.magnetics.model.FieldModel`."""

    magnet_positions_m: np.ndarray

    @property
    def n_magnets(self) -> int: ...

    def set_actuators(self, coil_current_a: float, magnet_angles_deg: Sequence[float]) -> None: ...

    def marble_forces(
        self,
        points_m: np.ndarray,
        volumes_m3: np.ndarray,
        interactions: bool = False,
        cutoff_m: float = math.inf,
    ) -> np.ndarray: ...


class BodiesView(Protocol):
    """What bonds, needle, stepper and backend use of :class:`~sandbox.world.bodies.Bodies`."""

    space: pymunk.Space
    marbles: list[_Marble]  # id order
    fms: list[_Marble]  # the ferrofluid marbles
    by_id: dict[int, _Marble]
    by_shape: dict[Any, _Marble]

    def set_volume(self, m: _Marble, v: float) -> None: ...

    def dt_max_s(self) -> float: ...


class EventSink(Protocol):
    """Where a part reports what happened (:class:`~sandbox.world.bodies.Events`)."""

    def emit(self, t_s: float, kind: str, data: dict[str, Any]) -> None: ...


class Clearance(Protocol):
    """What the bodies ask the needle before placing a marble."""

    @property
    def present(self) -> bool: ...

    def dist_m(self, x_m: float, y_m: float) -> float: ...


class StepClock(Protocol):
    """What the needle's contact callback reads of the stepper: the step under way, s."""

    cur_dt: float


class BondsView(Protocol):
    """What the stepper and the backend use of :class:`~sandbox.world.bonds.Bonds`."""

    joints: dict[tuple[int, int], Any]  # the held pairs (ids, ascending) and their joints
    on_touch: Callable[[], None] | None  # called as a contact begins (pymunk's callback)
    slots: dict[tuple[int, int], Any]  # each bond's fm_bond (tension, pull-off, joint)
    c: Any  # the held bonds as the kernel filters them (fm_bonds)

    def after_step(self, dt: float, t_end: float, filtered: bool = False) -> None: ...

    def limit(self, key: tuple[int, int]) -> float: ...


class NeedleView(Protocol):
    """What the stepper and the backend use of :class:`~sandbox.world.needle.Microneedle`."""

    @property
    def present(self) -> bool: ...

    @property
    def tip_x_m(self) -> float: ...

    def update(self, dt: float, t: float) -> None: ...

    def kernel_ok(self) -> bool: ...

    def kernel_run(self, lib: Any, kw: Any, dt: float, n: int) -> int: ...

    def after_kernel(self, r: int, dt: float, t: float) -> int: ...


class CameraLike(Protocol):
    """What the stepper uses of the camera (:class:`~sandbox.world.camera.CameraModel`)."""

    @property
    def next_frame_time_s(self) -> float: ...

    def capture(self, ids: Sequence[int], xs: Sequence[float], ys: Sequence[float]) -> Any: ...


class ActuatorsLike(Protocol):
    """What the stepper and the backend use of :class:`~sandbox.world.actuators.Actuators`."""

    struct: Any  # the cffi fm_actuators the kernel steps
    per_step: bool  # some non-ideality needs Python every step

    def advance(self, dt: float) -> None: ...
