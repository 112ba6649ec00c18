"""The world's state, declared in one place: what every part of the world reads and writes.

:class:`WorldState` only declares attributes (types and units); :class:`sandbox.world.world.World`
sets them in its constructor and the parts (:mod:`~sandbox.world.bodies`,
:mod:`~sandbox.world.bonds`, :mod:`~sandbox.world.needle`, :mod:`~sandbox.world.stepper`,
:mod:`~sandbox.world.backend`, :mod:`~sandbox.world.snapshot`) are mixins over it, so a reader
(and mypy) sees every field of the world here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import pymunk

if TYPE_CHECKING:
    from sandbox.magnetics.fastfield import FastDipoleForce
    from sandbox.params import Params
    from sandbox.world.actuators import Actuators
    from sandbox.world.bodies import Event, _Marble
    from sandbox.world.camera import CameraModel
    from sandbox.world.flow import FlowField
    from sandbox.world.forces.registry import Apply, Force, ForceContext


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


class WorldState:
    """Attributes of a world (declarations only; SI units unless the name says engine)."""

    # configuration
    params: Params
    field_model: FieldModelLike | None
    rng: np.random.Generator
    dt_s: float  # the physics step, s
    half_width_m: float
    half_length_m: float
    magnet_positions_m: np.ndarray  # (n_magnets, 3), m
    _magnet_xy: list[tuple[float, float]]
    _housings: list[tuple[int, pymunk.Poly]]
    _housing_half_x: float  # x half extent of a housing at the water plane (tilt), m
    actuators: Actuators
    camera: CameraModel
    _frame_t: float  # when the next camera frame is due, s
    _frame_tol: float
    # forces: parameters resolved once (see sandbox.world.forces)
    _interact: bool
    _icut: float
    _fast: FastDipoleForce | None
    _lc: float
    _cap_on: bool
    _cap_k: float
    _cutoff: float
    _pull_offs: dict[tuple[int, int], float]  # each bond's pull-off, N (bonds.pull_off_n)
    _dist_std: float
    _dist_tau: float
    _plugins: tuple[Force, ...]  # forces registered from outside (sandbox.world.forces)
    _plugin_forces: dict[str, np.ndarray]  # their last values, (n, 2) in N
    _fctx: ForceContext  # what every force sees on a step (sandbox.world.forces)
    _fx_all: tuple[Apply, ...]  # the built-in effects' hot paths, in order
    _fx_around_c: tuple[Apply, ...]  # those the compiled kernel does not do for this world
    # rig-like effects (issue 17): resolved once
    _drag_law: str
    _re: dict[int, float]  # each marble's Reynolds number of the last step (drag law on)
    _walls_on: bool
    _flow_std: float
    _flow: FlowField | None
    _rig_forces: dict[str, np.ndarray]  # this step's walls/flow forces, (n, 2) in N
    _rig_sum: bool  # some of them are on
    _act_py: bool  # the actuators step in Python (per-step non-idealities on)
    # time: t = _t_anchor + _n_since * dt_s keeps the step grid exact
    _t_anchor: float
    _n_since: int
    _t: float
    n_steps: int
    n_steps_py: int
    _cur_dt: float
    # bodies
    _space: pymunk.Space
    _marbles: list[_Marble]
    _by_id: dict[int, _Marble]
    _by_shape: dict[pymunk.Shape, _Marble]
    _fms: list[_Marble]
    _next_id: int
    # bonds
    _joints: dict[tuple[int, int], pymunk.SlideJoint]
    _tension: dict[tuple[int, int], float]
    _touch: list[tuple[int, int]]
    # capture, needle
    _captures: list[int]
    _needle_shape: pymunk.Segment | None
    needle_volume_m3: float
    _needle_contacts: list[tuple[_Marble, float]]
    _last_act: tuple[float, tuple[float, ...]] | None
    # events
    events: list[Event]
    _events_popped: int
    # compiled backend (sandbox.world.backend)
    _klib: Any
    _kw: Any
    _kstep: Any
    _krun: Any
    _karr: Any
    _kmag: Any
    _kmom: Any
    _kstr: Any
    _kfield: Any  # the kernel's Langevin / field-table arrays (backend._kernel_field_paths)
    _kbonded: Any
    _kfast: bool
    _kdirty: bool
    _mag_in_c: bool
    _cap_in_c: bool
    _k1_done: bool  # scipy's K1 looked up for the kernel (with a second marble)
    _py_forces: bool

    if TYPE_CHECKING:  # methods one part calls on another (defined in the mixins)

        def _check_dt(self, dt: float, bound: float) -> float: ...

        def dt_max_s(self) -> float: ...

        def _set_marble_volume(self, m: _Marble, v: float) -> None: ...

        def _needle_dist(self, x: float, y: float) -> float: ...

        def _needle_update(self, dt: float, t: float) -> None: ...

        @property
        def has_needle(self) -> bool: ...

        def add_needle(self) -> None: ...

        def _attach(self, t: float) -> None: ...

        def _check_detach(self, dt: float, t: float) -> None: ...

        def _kernel_bind(self) -> None: ...

        def _kernel_bonds(self) -> None: ...

        def _kernel_refresh(self) -> None: ...

        @property
        def t_s(self) -> float: ...
