"""The simulated plant: a pymunk model of the water pool seen from above.

x runs along the channel, y across it, z is up (the marbles float at z = 0); there is no
gravity in the plane. The world implements :class:`sandbox.control.plant.Plant`.

Units
-----
Everything at the API is SI (m, kg, s, N, A, deg). Inside, pymunk works in

===========  ===========  =========================================
quantity     engine unit  SI
===========  ===========  =========================================
length       1 mm         ``L_UNIT_M = 1e-3`` m
mass         1 mg         ``M_UNIT_KG = 1e-6`` kg
time         1 s          1 s
velocity     1 mm/s       1e-3 m/s
force        mg mm / s^2  ``F_UNIT_N = 1e-9`` N
impulse      mg mm / s    ``IMPULSE_UNIT_N_S = 1e-9`` N s
===========  ===========  =========================================

so a 1.5 mm marble of 17 mg has engine size and mass of order 1-10 and pymunk's contact
defaults fit it (``collision_slop`` is set to 0.02 mm, ``COLLISION_SLOP_M``). The conversion
happens only in this module (bodies are created, read and written here); no engine value
leaves it.

Integration
-----------
Each step of ``dt`` (``sim.dt_s``):

1. every force is evaluated at the predicted mid-step position ``x + v dt / 2`` (second order
   for smooth forces; one field-model call for all ferrofluid marbles): magnetic (the full
   vector model ``field_model.marble_forces`` with the actual actuator values, and the induced
   marble-marble force when ``sim.marble_interaction``, between FMs closer than
   ``sim.interaction_cutoff_m``), capillary (Cheerios law between every
   pair of marbles closer than ``capillary.cutoff_m`` that are not attached), the seeded
   Ornstein-Uhlenbeck disturbance and any external force;
2. drag ``c = 6 pi beta R mu`` (Eq 2) with inertia (Eq 1) is integrated exactly for the constant
   force ``F`` over the step: with ``k = c / m`` and ``v_inf = F / c``,
   ``v_end = v_inf + (v0 - v_inf) e^{-k dt}`` and the step's displacement is
   ``dt * v_mean``, ``v_mean = v_inf + (v0 - v_inf)(1 - e^{-k dt}) / (k dt)``;
3. pymunk gets ``v_end`` as the body velocity (no forces), the position is pre-shifted by
   ``(v_mean - v_end) dt`` so pymunk's move ``v_end dt`` gives the exact displacement, and it
   steps: its solver resolves contacts (walls, housings, needle, marble-marble) and
   attachment joints on the end-of-step velocity, which is then the true velocity.

Steps 1 (magnetic force of the plain-float model), 2 and 3, the read-back, the hard-wall
guard, the capture test and the actuator dynamics run in the compiled kernel
(:mod:`sandbox.world.kernel`) when a C compiler is there, with the same arithmetic in the same
order as the Python path (same bits; ``World(kernel=...)`` chooses). Capillarity, the
disturbance, the induced marble-marble force, the numpy field model (Langevin, finite loops,
magpylib), bonds and the needle stay in Python around it. ``advance_to`` hands whole runs of
steps between camera frames to the kernel when nothing needs Python in between (one marble,
no needle, no disturbance).

This is unconditionally stable for the drag; contacts need ``dt`` well below the relaxation
time: ``dt <= min(DT_MAX_S, DT_RELAX_FRACTION * min(m / c))`` (0.01 s and 0.1 m/c), checked
when the world or a marble is made and for any explicit ``step(dt_s)``.

Attachment
----------
Marbles that touch (a pymunk contact begins) while ``capillary.attach`` is on are joined by a
``SlideJoint`` (min 0, max = R1 + R2): it only pulls, contacts push (a joint shorter than the
contact distance would fight the contact). The pull-apart force is the bond tension: the
joint's impulse over each step (``impulse / dt``), low-pass filtered with
``FORCE_FILTER_TAU_S`` so that the jerk of taking up the slack (the contact overlap, at most
about ``COLLISION_SLOP_M``) does not count. Above ``capillary.pull_off_n`` the joint is removed
(event ``"detach"``). Pulling one marble of a free pair with ``F`` puts only
``F c_other / (c1 + c2)`` on the bond (``F / 2`` for equal marbles). While attached, the pair's
own Cheerios attraction is not applied (the bond stands for it), so ``pull_off_n`` is the
whole adhesion of the pair. A detached pair re-attaches only after a new contact begins.

Capture
-------
A marble that comes within its radius (plus twice the slop) of a magnet housing (a static box
of half size ``magnets.housing_half_m`` at each magnet) gives the event ``"captured"`` once.
A hard-wall guard puts back a marble that crossed a wall or the needle tip within one step
(possible only with the unphysically large linear-law forces right at a magnet).

Needle
------
:meth:`World.add_needle` adds a static segment along the channel axis, tip at
``needle.tip_x_m``, pointing to -x. The pressing force is the contact impulse over the step
(a pymunk ``post_solve`` callback), low-pass filtered with ``FORCE_FILTER_TAU_S`` so the impact
of an arriving marble does not count as pressing. Above ``needle.penetration_n``: event
``"penetrate"``; from then on the core flows into the needle (``needle.mode``: a constant
``rate_m3_s``, or the Washburn law with ``washburn_radius_m``, ``channel.surface_tension_n_m``,
``wetting_angle_deg`` and the marble's viscosity). The marble's volume, radius, mass, drag and
magnetic volume follow every step; the needle's volume is state, and marble + needle volume
is conserved. When the core falls below 1 % of its start: event ``"extraction_complete"``,
and the flow stops (the rest wets the shell).

Examples
--------
>>> from sandbox.params import default_params
>>> w = World(default_params())
>>> i = w.add_ferrofluid_marble(0.0)
>>> w.set_external_force(i, 1e-7, 0.0)
>>> w.advance_to(1.0)
>>> bool(w.state()["x_m"][0] > 0.0)
True
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import pymunk
from scipy.special import k1

from sandbox.control.plant import Measurement
from sandbox.errors import ConfigError, ParameterError, UnknownParameterError, check_finite
from sandbox.magnetics.commands import ActuatorCommand
from sandbox.params import Params, default_params
from sandbox.physics import (
    MU0,
    capillary_length_m,
    drag_coefficient_n_s_per_m,
    effective_susceptibility,
    sphere_radius_m,
)
from sandbox.world import engine_adapter
from sandbox.world import kernel as _kernel
from sandbox.world.actuators import Actuators
from sandbox.world.camera import CameraModel
from sandbox.world.capillary import sigma, washburn_volume_m3
from sandbox.world.fastfield import at_magnet_error, fast_kernel_for, near_pairs
from sandbox.world.kernel import ffi as _kffi

# pymunk's own C accessors (the Body properties wrap exactly these calls), or the properties
_BODY_IO = engine_adapter.body_io()
_FAST_BODY_IO = _BODY_IO is not None
if _BODY_IO is not None:
    _cp_set_pos, _cp_set_vel, _cp_get_pos, _cp_get_vel = _BODY_IO

L_UNIT_M = 1e-3  # one engine length unit in m
M_UNIT_KG = 1e-6  # one engine mass unit in kg
F_UNIT_N = M_UNIT_KG * L_UNIT_M  # one engine force unit in N (time unit 1 s)
IMPULSE_UNIT_N_S = F_UNIT_N  # one engine impulse unit in N s
COLLISION_SLOP_M = 2e-5  # allowed overlap of contacts, m
DT_MAX_S = 0.01  # largest physics step, s
DT_RELAX_FRACTION = 0.1  # dt <= this * min(m / c)
FORCE_FILTER_TAU_S = 0.2  # low-pass time constant of the needle and bond forces, s
EXTRACTION_DONE_FRACTION = 0.01  # extraction complete below this fraction of the start volume

FERROFLUID = "ferrofluid"
LIQUID = "liquid"

_MARBLE, _WALL, _HOUSING, _NEEDLE = 1, 2, 3, 4
_KERNEL_FN_TYPES = {  # the kernel's pointer types (kernel.c) for pymunk's functions
    "space_step": "fm_space_step_fn",
    "set_pos": "fm_set_vect_fn",
    "set_vel": "fm_set_vect_fn",
    "get_pos": "fm_get_vect_fn",
    "get_vel": "fm_get_vect_fn",
}
_TO_E = 1.0 / L_UNIT_M  # m -> mm, m/s -> mm/s
_FROM_E = L_UNIT_M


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


@dataclass(frozen=True)
class Event:
    """Something that happened in the world.

    ``kind`` is one of ``"attach"``, ``"detach"``, ``"captured"``, ``"penetrate"``,
    ``"extraction_complete"``; ``data`` holds the marble id(s) and figures (SI units in keys).
    """

    t_s: float
    kind: str
    data: dict[str, Any] = field(default_factory=dict)


# per-marble state the step reads and writes; it lives in a cffi struct (see
# sandbox.world.kernel) that the compiled kernel and the Python path share
_HOT = (
    "x",
    "y",
    "px",
    "py",
    "vx",
    "vy",
    "vmx",
    "vmy",
    "fmx",
    "fmy",
    "fcx",
    "fcy",
    "fdx",
    "fdy",
    "fex",
    "fey",
    "c",
    "mass",
    "radius",
    "magvol",
    "decay",
    "meanfac",
    "dt_cache",
    "sigma",
)


class _Marble:
    """Per-marble state (SI floats) plus its pymunk body and shape.

    The hot fields (``_HOT``, ``captured``) are properties over the struct ``s``; the step
    itself works on ``s`` directly.
    """

    __slots__ = (
        "id",
        "kind",
        "body",
        "shape",
        "cpb",
        "s",
        "volume",
        "volume0",
        "density",
        "beta",
        "viscosity",
        "chi_eff",
        "mag_scale",
        "needle_raw",
        "needle_force",
        "penetrated",
        "extracting",
        "t_pen",
    )

    def __init__(self) -> None:
        self.s = _kffi.new("fm_marble *")
        self.s.dt_cache = -1.0
        self.s.decay = self.s.meanfac = 1.0
        self.mag_scale = 0.0
        self.needle_raw = 0.0
        self.needle_force = 0.0
        self.penetrated = False
        self.extracting = False
        self.t_pen = math.nan

    @property
    def captured(self) -> bool:
        return bool(self.s.captured)

    @captured.setter
    def captured(self, v: bool) -> None:
        self.s.captured = 1 if v else 0

    def set_volume(self, v: float) -> None:
        s = self.s
        self.volume = v
        s.radius = sphere_radius_m(v)
        s.mass = self.density * v
        s.c = drag_coefficient_n_s_per_m(self.beta, s.radius, self.viscosity)
        s.magvol = v * self.mag_scale
        s.dt_cache = -1.0


def _hot_property(name: str) -> property:
    def get(self: _Marble) -> float:
        return getattr(self.s, name)

    def put(self: _Marble, v: float) -> None:
        setattr(self.s, name, v)

    return property(get, put)


for _name in _HOT:
    setattr(_Marble, _name, _hot_property(_name))
# what a snapshot keeps of a marble
_MARBLE_STATE = tuple(k for k in _Marble.__slots__ if k not in ("body", "shape", "cpb", "s")) + (
    *_HOT,
    "captured",
)


class World:
    """The simulated plant (see the module docstring for units, integration and events).

    Parameters
    ----------
    params : Params, optional
        The parameter tree (default :func:`sandbox.params.default_params`).
    field_model : FieldModel, optional
        Magnetic model (``sandbox.magnetics.model.build_field_model``); None = no magnetic
        force and no magnets. The world evaluates it with the actual actuator values; its own
        actuator state afterwards is not part of the interface (the kernel does not set it).
    rng : numpy.random.Generator, optional
        The run's one generator; default ``numpy.random.default_rng(seed)``.
    seed : int, optional
        Overrides ``params.sim.seed`` when ``rng`` is not given.
    rotating_magnets : sequence of bool, optional
        Which magnets turn on a servo (energy model); default all. Setup 1: ``(False,)``.
    resistance_ohm : float, optional
        Coil resistance (default ``coil.resistance_ohm``).
    initial_command : ActuatorCommand, optional
        Actuator state at t = 0, commanded and actual (no start-up transient).
    camera_prefill : bool
        See :class:`sandbox.world.camera.CameraModel`.
    fast_field : bool
        Use the plain-float twin of the field model's force (:mod:`sandbox.world.fastfield`)
        when it applies (point dipoles, uniform coil, linear law); it agrees to rounding and
        is ~10-30 times cheaper per step.
    kernel : {"auto", "c", "python"}
        Who does the per-step arithmetic: the compiled kernel (:mod:`sandbox.world.kernel`),
        the Python path, or ``"auto"`` (``FM_SANDBOX_KERNEL`` if set, else C when a compiler
        is there). Both give the same bits; C is several times faster.
    """

    def __init__(
        self,
        params: Params | None = None,
        field_model: FieldModelLike | None = None,
        *,
        rng: np.random.Generator | None = None,
        seed: int | None = None,
        rotating_magnets: Sequence[bool] | None = None,
        resistance_ohm: float | None = None,
        initial_command: ActuatorCommand | None = None,
        camera_prefill: bool = True,
        fast_field: bool = True,
        kernel: str = "auto",
    ):
        engine_adapter.check_pymunk()
        self.params = params if params is not None else default_params()
        p = self.params
        self.field_model = field_model
        self.rng = (
            rng if rng is not None else np.random.default_rng(p.sim.seed if seed is None else seed)
        )
        self.dt_s = float(p.sim.dt_s)
        self._check_dt(self.dt_s, DT_MAX_S)
        self.half_width_m = p.channel.width_m / 2.0
        self.half_length_m = p.channel.half_length_m
        self._interact = bool(p.sim.marble_interaction)
        self._icut = float(p.sim.interaction_cutoff_m)
        self._fast = fast_kernel_for(field_model) if (fast_field and field_model) else None
        if field_model is not None:
            self.magnet_positions_m = np.asarray(field_model.magnet_positions_m, float).reshape(
                -1, 3
            )
        else:
            self.magnet_positions_m = np.zeros((0, 3))
        n_mag = len(self.magnet_positions_m)
        self._magnet_xy = [(float(q[0]), float(q[1])) for q in self.magnet_positions_m]
        self.actuators = Actuators(p, n_mag, rotating_magnets, resistance_ohm, initial_command)
        self.camera = CameraModel(p.camera, self.rng, prefill=camera_prefill)
        self._frame_t = self.camera.next_frame_time_s  # when the next frame is due, s
        self._frame_tol = 1e-6 * self.dt_s
        # capillarity
        cp, ch = p.capillary, p.channel
        self._lc = capillary_length_m(ch.surface_tension_n_m, ch.water_density_kg_m3)
        self._cap_on = bool(cp.enabled) and cp.scale > 0.0
        self._cap_k = cp.scale * 2.0 * math.pi * ch.surface_tension_n_m / self._lc**5
        self._cutoff = cp.cutoff_m
        self._pull_off = cp.pull_off_n
        # disturbance
        self._dist_std = p.disturbance.force_std_n
        self._dist_tau = p.disturbance.correlation_s
        # time
        self._t_anchor = 0.0
        self._n_since = 0
        self._t = 0.0
        self.n_steps = 0
        # bodies
        self._marbles: list[_Marble] = []
        self._by_id: dict[int, _Marble] = {}
        self._by_shape: dict[pymunk.Shape, _Marble] = {}
        self._fms: list[_Marble] = []
        self._next_id = 0
        self._joints: dict[tuple[int, int], pymunk.SlideJoint] = {}
        self._tension: dict[tuple[int, int], float] = {}
        self._touch: list[tuple[int, int]] = []
        self._captures: list[int] = []
        self._needle_shape: pymunk.Segment | None = None
        self.needle_volume_m3 = 0.0
        self._needle_contacts: list[tuple[_Marble, float]] = []
        self._cur_dt = self.dt_s
        self._last_act: tuple | None = None
        self.events: list[Event] = []
        self._events_popped = 0
        self._space = self._make_space()
        self._kernel_setup(kernel)

    # ================================================================== construction
    def _make_space(self) -> pymunk.Space:
        s = pymunk.Space()
        s.gravity = (0.0, 0.0)
        s.damping = 1.0
        s.collision_slop = COLLISION_SLOP_M * _TO_E
        sb = s.static_body
        hw, hl = self.half_width_m * _TO_E, self.half_length_m * _TO_E
        walls = [
            pymunk.Segment(sb, (-hl, -hw), (hl, -hw), 0.0),
            pymunk.Segment(sb, (-hl, hw), (hl, hw), 0.0),
            pymunk.Segment(sb, (-hl, -hw), (-hl, hw), 0.0),
            pymunk.Segment(sb, (hl, -hw), (hl, hw), 0.0),
        ]
        for w in walls:
            w.collision_type = _WALL
            w.friction = 0.0
            w.elasticity = 0.0
        s.add(*walls)
        h = self.params.magnets.housing_half_m * _TO_E
        self._housings = []
        for k, pos in enumerate(self.magnet_positions_m):
            cx, cy = pos[0] * _TO_E, pos[1] * _TO_E
            box = pymunk.Poly(
                sb, [(cx - h, cy - h), (cx + h, cy - h), (cx + h, cy + h), (cx - h, cy + h)]
            )
            box.collision_type = _HOUSING
            box.friction = 0.0
            box.elasticity = 0.0
            self._housings.append((k, box))
            s.add(box)
        s.on_collision(_MARBLE, _MARBLE, begin=self._on_marble_begin)
        s.on_collision(_MARBLE, _NEEDLE, post_solve=self._on_needle_post)
        return s

    def _check_dt(self, dt: float, bound: float) -> float:
        try:
            dt = float(dt)
        except (TypeError, ValueError):
            raise ParameterError("sim.dt_s", dt, "s", f"(0, {bound:g}]") from None
        if not (math.isfinite(dt) and 0.0 < dt <= bound * (1.0 + 1e-12)):
            raise ParameterError(
                "sim.dt_s",
                dt,
                "s",
                f"(0, {bound:g}]",
                hint="contacts need dt <= 0.01 s and <= 0.1 m/c",
            )
        return dt

    def dt_max_s(self) -> float:
        """Largest allowed physics step in s: ``min(0.01, 0.1 * min m/c)`` over the marbles."""
        b = DT_MAX_S
        for m in self._marbles:
            b = min(b, DT_RELAX_FRACTION * m.mass / m.c)
        return b

    def _add_marble(
        self,
        kind: str,
        block: Any,
        prefix: str,
        x_m: float,
        y_m: float,
        vx_m_s: float,
        vy_m_s: float,
        overrides: dict[str, Any],
    ) -> int:
        names = {f.name for f in dataclasses.fields(block)}
        for k in overrides:
            if k not in names:
                raise UnknownParameterError(
                    f"{prefix}.{k}", [f"{prefix}.{n}" for n in sorted(names)]
                )
        blk = dataclasses.replace(block, **overrides) if overrides else block
        x = check_finite("x_m", x_m, "m")
        y = check_finite("y_m", y_m, "m")
        vx = check_finite("vx_m_s", vx_m_s, "m/s")
        vy = check_finite("vy_m_s", vy_m_s, "m/s")
        m = _Marble()
        m.kind = kind
        m.density = blk.density_kg_m3
        m.beta = blk.beta
        m.viscosity = blk.viscosity_pa_s
        m.set_volume(blk.volume_m3)
        m.volume0 = m.volume
        r = m.radius
        if kind == FERROFLUID:
            chi = blk.chi
            m.chi_eff = effective_susceptibility(chi, blk.demagnetisation)
            ref = self.params.marble.chi_eff
            m.mag_scale = m.chi_eff / ref if ref > 0.0 else 0.0
        else:
            m.chi_eff = 0.0
            m.mag_scale = 0.0
        m.s.magvol = m.volume * m.mag_scale
        m.s.ferro = 1 if kind == FERROFLUID else 0
        m.sigma = sigma(m.density / self.params.channel.water_density_kg_m3, blk.contact_angle_deg)
        hw, hl = self.half_width_m, self.half_length_m
        if r > hw:
            raise ParameterError(
                f"{prefix}.volume_m3",
                blk.volume_m3,
                "m^3",
                f"a radius <= channel half width {hw:g} m",
                hint=f"radius {r:.4g} m",
            )
        eps = 1e-12  # m: rounding of the sums below
        if abs(y) + r > hw + eps:
            raise ParameterError(
                "y_m",
                y_m,
                "m",
                f"[{-(hw - r):.6g}, {hw - r:.6g}]",
                hint="marble outside the channel",
            )
        if abs(x) + r > hl + eps:
            raise ParameterError(
                "x_m",
                x_m,
                "m",
                f"[{-(hl - r):.6g}, {hl - r:.6g}]",
                hint="marble outside the channel",
            )
        for o in self._marbles:
            d = math.hypot(o.x - x, o.y - y)
            if d < o.radius + r - eps:
                raise ParameterError(
                    "x_m",
                    x_m,
                    "m",
                    f"a centre >= {o.radius + r:.6g} from marble {o.id}",
                    hint=f"overlaps marble {o.id} at x = {o.x:.6g} m",
                )
        if self._needle_shape is not None and self._needle_dist(x, y) < r:
            raise ParameterError(
                "x_m",
                x_m,
                "m",
                "a marble clear of the needle",
                hint="the needle would be inside the marble",
            )
        bound = min(self.dt_max_s(), DT_RELAX_FRACTION * m.mass / m.c)
        self._check_dt(self.dt_s, bound)
        m.id = self._next_id
        self._next_id += 1
        body = pymunk.Body(m.mass / M_UNIT_KG, math.inf)
        body.position = (x * _TO_E, y * _TO_E)
        body.velocity = (vx * _TO_E, vy * _TO_E)
        shape = pymunk.Circle(body, r * _TO_E)
        shape.collision_type = _MARBLE
        shape.friction = 0.0
        shape.elasticity = 0.0
        self._space.add(body, shape)
        m.body, m.shape = body, shape
        m.cpb = engine_adapter.body_handle(body)
        m.x, m.y, m.vx, m.vy = x, y, vx, vy
        m.px, m.py = body.position
        if self._dist_std > 0.0:
            e = self.rng.standard_normal(2)
            m.fdx, m.fdy = float(e[0]) * self._dist_std, float(e[1]) * self._dist_std
        self._marbles.append(m)
        self._by_id[m.id] = m
        self._by_shape[shape] = m
        if kind == FERROFLUID:
            self._fms.append(m)
        self._kernel_bind()
        return m.id

    def add_ferrofluid_marble(
        self,
        x_m: float,
        y_m: float = 0.0,
        *,
        vx_m_s: float = 0.0,
        vy_m_s: float = 0.0,
        **overrides: Any,
    ) -> int:
        """Add a ferrofluid marble at ``(x_m, y_m)``; returns its id.

        ``overrides`` replace fields of ``params.marble`` for this marble (``volume_m3``,
        ``density_kg_m3``, ``chi``, ``beta``, ``viscosity_pa_s``, ``contact_angle_deg``...),
        checked against the same ranges. The magnetic force uses the magnetic volume
        ``V chi_eff / chi_eff(params.marble)``, exact for the linear law.
        """
        return self._add_marble(
            FERROFLUID, self.params.marble, "marble", x_m, y_m, vx_m_s, vy_m_s, overrides
        )

    def add_liquid_marble(
        self,
        x_m: float,
        y_m: float = 0.0,
        *,
        vx_m_s: float = 0.0,
        vy_m_s: float = 0.0,
        **overrides: Any,
    ) -> int:
        """Add a non-magnetic liquid marble (``params.liquid``, overridable); returns its id."""
        return self._add_marble(
            LIQUID, self.params.liquid, "liquid", x_m, y_m, vx_m_s, vy_m_s, overrides
        )

    def _needle_dist(self, x: float, y: float) -> float:
        nd = self.params.needle
        x0, x1 = nd.tip_x_m, nd.tip_x_m + nd.length_m
        cx = min(max(x, x0), x1)
        return math.hypot(x - cx, y) - nd.tip_radius_m

    def add_needle(self) -> None:
        """Add the microneedle (``params.needle``): tip at ``tip_x_m``, pointing to -x."""
        if self._needle_shape is not None:
            return
        nd = self.params.needle
        if abs(nd.tip_x_m) >= self.half_length_m:
            raise ParameterError(
                "needle.tip_x_m",
                nd.tip_x_m,
                "m",
                f"(-{self.half_length_m:g}, {self.half_length_m:g})",
                hint="the tip must be inside the channel",
            )
        for m in self._marbles:
            if self._needle_dist(m.x, m.y) < m.radius:
                raise ParameterError(
                    "needle.tip_x_m",
                    nd.tip_x_m,
                    "m",
                    f"a tip clear of marble {m.id}",
                    hint=f"the needle would be inside marble {m.id}",
                )
        x0 = nd.tip_x_m * _TO_E
        x1 = (nd.tip_x_m + nd.length_m) * _TO_E
        seg = pymunk.Segment(self._space.static_body, (x0, 0.0), (x1, 0.0), nd.tip_radius_m * _TO_E)
        seg.collision_type = _NEEDLE
        seg.friction = 0.0
        seg.elasticity = 0.0
        self._space.add(seg)
        self._needle_shape = seg
        self._kernel_bind()

    @property
    def has_needle(self) -> bool:
        """True once :meth:`add_needle` was called."""
        return self._needle_shape is not None

    def set_external_force(self, marble_id: int, fx_n: float, fy_n: float = 0.0) -> None:
        """Apply a constant extra force (N) to a marble from now on (0, 0 to remove)."""
        m = self._marble(marble_id)
        m.fex = check_finite("fx_n", fx_n, "N")
        m.fey = check_finite("fy_n", fy_n, "N")

    def _marble(self, marble_id: int) -> _Marble:
        try:
            return self._by_id[marble_id]
        except KeyError:
            raise ParameterError(
                "marble_id", marble_id, "", f"one of {sorted(self._by_id)}"
            ) from None

    # ================================================================== callbacks
    def _on_marble_begin(self, arb: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        a, b = arb.shapes
        ma, mb = self._by_shape.get(a), self._by_shape.get(b)
        if ma is not None and mb is not None:
            self._touch.append((min(ma.id, mb.id), max(ma.id, mb.id)))

    def _on_needle_post(self, arb: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        for s in arb.shapes:
            m = self._by_shape.get(s)
            if m is not None:
                j = arb.total_impulse
                m.needle_raw += math.hypot(j.x, j.y) * IMPULSE_UNIT_N_S / self._cur_dt

    # ================================================================== stepping
    @property
    def t_s(self) -> float:
        """Simulated time in s."""
        return self._t

    def step(self, dt_s: float | None = None) -> None:
        """One physics step of ``dt_s`` (default ``sim.dt_s``)."""
        if dt_s is None:
            dt = self.dt_s
            if self._kfast:
                r = self._kstep(self._kw, dt)
                if r:
                    self._kernel_flags(r, dt)
            else:
                self._step(dt)
            self._n_since += 1
            self._t = self._t_anchor + self._n_since * dt
        else:
            dt = self._check_dt(dt_s, self.dt_max_s())
            self._step(dt)
            self._t_anchor = self._t + dt
            self._n_since = 0
            self._t = self._t_anchor
        self.n_steps += 1
        if self._frame_t <= self._t + self._frame_tol:  # _capture_due's test, cached
            self._capture_due()

    def advance_to(self, t_s: float) -> None:
        """Step until plant time ``t_s``.

        Full steps of ``sim.dt_s`` are taken while they fit; a shorter last step lands on
        ``t_s`` exactly. A control period that is a whole number of steps (the default 1/30 s
        is 10 steps of 1/300 s) never needs one, so time stays on the step grid.
        """
        t_s = check_finite("t_s", t_s, "s")
        dt = self.dt_s
        tol = 1e-6 * dt
        if t_s < self._t - tol:
            raise ParameterError("t_s", t_s, "s", f">= current time {self._t:.9g}")
        while self._t + dt <= t_s + tol:
            if self._kfast:
                self._kernel_run(t_s + tol)
            else:
                self.step()
        rest = t_s - self._t
        if rest > tol:
            self.step(rest)

    def _kernel_run(self, t_end: float) -> None:
        """Whole steps in one kernel call, up to ``t_end`` or the next camera frame.

        The same steps as calling :meth:`step` in a loop (time on the same grid, the frame
        taken after the same step).
        """
        dt, a, n0 = self.dt_s, self._t_anchor, self._n_since

        # the predicates of the step-by-step loop, with the same float expressions
        def fits(k: int) -> bool:  # advance_to would take step k
            return a + (n0 + k - 1) * dt + dt <= t_end

        nf, ftol = self._frame_t, self._frame_tol

        def due(j: int) -> bool:  # a frame is due after step j
            return nf <= a + (n0 + j) * dt + ftol

        k = max(int((t_end - a) / dt) - n0, 1)
        while fits(k + 1):
            k += 1
        while k > 1 and not fits(k):
            k -= 1
        j = max(int((nf - a) / dt) - n0, 1)
        while j > 1 and due(j - 1):
            j -= 1
        while not due(j):
            j += 1
        r = self._krun(self._kw, dt, min(k, j))
        taken, flags = r >> 8, r & 0xFF
        self._n_since = n0 + taken
        self.n_steps += taken
        if flags & _kernel.FM_CAPTURED:
            # reported at the end of the step that raised it, as the Python path does
            self._t = a + (self._n_since - 1) * dt
            self._kernel_flags(flags & _kernel.FM_CAPTURED, dt)
        self._t = a + self._n_since * dt
        if flags & _kernel.FM_AT_MAGNET:
            raise at_magnet_error()
        self._capture_due()

    def _kernel_flags(self, r: int, dt: float) -> None:
        if r & _kernel.FM_AT_MAGNET:
            raise at_magnet_error()
        if r & _kernel.FM_CAPTURED:
            for m in self._marbles:
                if m.s.captured == _kernel.CAPTURED_NEW:
                    m.s.captured = 1
                    self._captures.append(m.id)
            if self._kfast:  # otherwise _after reports them
                self._report_captures(self._t + dt)

    def _report_captures(self, t_end: float) -> None:
        for i in self._captures:
            self.events.append(Event(t_end, "captured", {"id": i}))
        self._captures.clear()

    # ------------------------------------------------------------------ kernel binding
    def _kernel_bind(self) -> None:
        """(Re)build the compiled kernel's view of the world after a change of structure."""
        self._kfast = False
        lib = self._klib
        if lib is None:
            return
        kw = self._kw
        ms = self._marbles
        self._karr = _kffi.new("fm_marble *[]", max(len(ms), 1))
        for i, m in enumerate(ms):
            m.s.body = _kffi.cast("void *", self._kaddr(m.body))
            self._karr[i] = m.s
        kw.n = len(ms)
        kw.marbles = self._karr
        fms = self._fms
        self._mag_in_c = self._fast is not None
        kw.mag_in_c = 1 if self._mag_in_c else 0
        kw.needle = 1 if self._needle_shape is not None else 0
        kw.tip = self.params.needle.tip_x_m - self.params.needle.tip_radius_m
        self._py_forces = (
            (self.field_model is not None and bool(fms) and not self._mag_in_c)
            or (len(ms) > 1 and not self._cap_in_c)
            or self._dist_std > 0.0
        )
        self._kernel_bonds()
        self._kdirty = True  # new bodies: pymunk's own step checks them once

    def _kernel_bonds(self) -> None:
        """Tell the kernel which pairs are held by a bond (no capillary force between them)."""
        if self._klib is None:
            return
        ms = self._marbles
        n = len(ms)
        flags = bytearray(max(n * n, 1))
        if self._joints:
            pos = {m.id: k for k, m in enumerate(ms)}
            for a, b in self._joints:
                i, j = sorted((pos[a], pos[b]))
                flags[i * n + j] = 1
        self._kbonded = _kffi.new("unsigned char[]", bytes(flags))
        self._kw.bonded = self._kbonded

    def _kernel_refresh(self) -> None:
        """Whether the next steps can go to the kernel without any Python around them."""
        self._kfast = (
            self._klib is not None
            and not self._kdirty
            and not self._py_forces
            and len(self._marbles) <= 1
            and self._needle_shape is None
        )

    def _kernel_setup(self, kernel: str | None) -> None:
        lib = _kernel.resolve(kernel)
        ptr = _kernel.pymunk_pointers() if lib is not None else None
        if lib is not None and (ptr is None or not _FAST_BODY_IO):
            if kernel == "c":  # pragma: no cover - another pymunk layout
                raise ConfigError("kernel = 'c': this pymunk's layout is not supported")
            lib = None
        self._klib = lib
        self._kfast = self._kdirty = self._mag_in_c = self._cap_in_c = False
        self._py_forces = True
        if lib is None:
            return
        self._kstep, self._krun = lib.fm_step, lib.fm_run
        kw = self._kw = _kffi.new("fm_world *")
        for name, addr in ptr.items():
            setattr(kw, name, _kffi.cast(_KERNEL_FN_TYPES[name], addr))
        kw.space = _kffi.cast("void *", self._kaddr(self._space))
        kw.act = self.actuators.struct
        n_mag = len(self.magnet_positions_m)
        kw.n_mag = n_mag
        pos = [float(c) for c in self.magnet_positions_m.ravel()]
        self._kmag = _kffi.new("double[]", pos or [0.0])
        kw.mag_pos = self._kmag
        self._kmom = _kffi.new("double[]", max(3 * n_mag, 1))
        kw.moments = self._kmom
        fast = self._fast
        strength = fast.magnitudes if fast is not None else [0.0] * n_mag
        self._kstr = _kffi.new("double[]", list(strength) or [0.0])
        kw.mag_strength = self._kstr
        if fast is not None:
            kw.k_t_per_a = fast.k_t_per_a
            kw.chi_eff = fast.chi_eff
        kw.mu0 = MU0
        kw.interact = 1 if self._interact else 0
        kw.icut = self._icut
        k1_addr = _kernel.scipy_k1_pointer()
        self._cap_in_c = k1_addr is not None
        if self._cap_in_c:
            kw.k1 = _kffi.cast("fm_k1_fn", k1_addr)
        kw.cap_in_c = 1 if self._cap_in_c else 0
        kw.cap_on = 1 if self._cap_on else 0
        kw.cap_k, kw.cap_cut, kw.lc = self._cap_k, self._cutoff, self._lc
        kw.hw, kw.hl = self.half_width_m, self.half_length_m
        kw.tol = 2.0 * COLLISION_SLOP_M
        kw.housing_half = self.params.magnets.housing_half_m
        kw.slop2 = 2.0 * COLLISION_SLOP_M
        kw.to_e, kw.from_e = _TO_E, _FROM_E
        self._kernel_bind()

    @staticmethod
    def _kaddr(obj: Any) -> int:
        """Address of a pymunk object's C struct (see :mod:`sandbox.world.engine_adapter`)."""
        return engine_adapter.c_address(obj)

    @property
    def kernel(self) -> str:
        """``"c"`` when the compiled kernel steps this world, else ``"python"``."""
        return "c" if self._klib is not None else "python"

    def _step(self, dt: float) -> None:
        lib = self._klib
        if lib is None:
            self._step_py(dt)
            return
        self._cur_dt = dt
        if self._py_forces:
            self._forces_py(dt, magnetic=not self._mag_in_c, capillary=not self._cap_in_c)
        if self._kdirty:
            r = lib.fm_pre(self._kw, dt)
            if r:
                self._kernel_flags(r, dt)
            self._space.step(dt)
            r = lib.fm_post(self._kw, dt, 1)
            self._kdirty = False
            self._kernel_refresh()
        else:
            r = self._kstep(self._kw, dt)
        if r:
            self._kernel_flags(r, dt)
        self._after(dt, self._t + dt)

    def _step_py(self, dt: float) -> None:
        self._cur_dt = dt
        self._forces_py(dt, magnetic=True, capillary=True)
        self._kinematics_py(dt)
        self._after(dt, self._t + dt)
        self.actuators.advance(dt)

    def _forces_py(self, dt: float, magnetic: bool, capillary: bool) -> None:
        marbles = self._marbles
        half = 0.5 * dt
        act = self.actuators
        # ---- magnetic force (one call for all ferrofluid marbles)
        fms = self._fms
        if magnetic and self.field_model is not None and fms:
            key = (act.current_a, act.angles_deg)
            fast = self._fast
            if key != self._last_act:
                self.field_model.set_actuators(act.current_a, act.angles_deg)
                if fast is not None:
                    fast.set_actuators(act.current_a, act.angles_deg)
                self._last_act = key
            if fast is not None and len(fms) == 1:
                s = fms[0].s
                s.fmx, s.fmy, _ = fast.force(s.x + s.vx * half, s.y + s.vy * half, 0.0, s.magvol)
            elif fast is not None:
                f = fast.forces(
                    [(m.x + m.vx * half, m.y + m.vy * half, 0.0) for m in fms],
                    [m.magvol for m in fms],
                    self._interact,
                    self._icut,
                )
                for m, fi in zip(fms, f, strict=True):
                    m.fmx, m.fmy = fi[0], fi[1]
            else:
                pts = np.array([(m.x + m.vx * half, m.y + m.vy * half, 0.0) for m in fms])
                vol = np.array([m.magvol for m in fms])
                if self._interact:
                    f = self.field_model.marble_forces(
                        pts, vol, interactions=True, cutoff_m=self._icut
                    ).tolist()
                else:
                    f = self.field_model.marble_forces(pts, vol).tolist()
                for m, fi in zip(fms, f, strict=True):
                    m.fmx, m.fmy = fi[0], fi[1]
        # ---- capillary attraction between pairs
        n = len(marbles)
        if capillary and n > 1:
            for m in marbles:
                m.fcx = m.fcy = 0.0
            if self._cap_on:
                self._capillary(marbles, half)
        # ---- disturbance (Ornstein-Uhlenbeck, exact discretisation)
        if self._dist_std > 0.0 and n:
            a = math.exp(-dt / self._dist_tau)
            s = self._dist_std * math.sqrt(-math.expm1(-2.0 * dt / self._dist_tau))
            e = self.rng.standard_normal(2 * n).tolist()
            for i, m in enumerate(marbles):
                m.fdx = m.fdx * a + s * e[2 * i]
                m.fdy = m.fdy * a + s * e[2 * i + 1]

    def _kinematics_py(self, dt: float) -> None:
        marbles = self._marbles
        # ---- exact drag + inertia for the constant force; pymunk gets the mean velocity
        fast_io = _FAST_BODY_IO
        for m in marbles:
            s = m.s
            if s.dt_cache != dt:
                kdt = s.c / s.mass * dt
                s.decay = math.exp(-kdt)
                s.meanfac = -math.expm1(-kdt) / kdt
                s.dt_cache = dt
            c = s.c
            vix = (s.fmx + s.fcx + s.fdx + s.fex) / c
            viy = (s.fmy + s.fcy + s.fdy + s.fey) / c
            dx, dy = s.vx - vix, s.vy - viy
            vex = vix + dx * s.decay
            vey = viy + dy * s.decay
            s.vmx = vmx = vix + dx * s.meanfac
            s.vmy = vmy = viy + dy * s.meanfac
            # pymunk moves the body by v dt with the velocity it is given; give it v_end (what
            # contacts and joints must act on) and pre-shift the position so that the step's
            # displacement is the exact v_mean dt.
            pos = (s.px + (vmx - vex) * dt * _TO_E, s.py + (vmy - vey) * dt * _TO_E)
            vel = (vex * _TO_E, vey * _TO_E)
            if fast_io:
                cpb = m.cpb
                _cp_set_pos(cpb, pos)
                _cp_set_vel(cpb, vel)
            else:
                m.body.position = pos
                m.body.velocity = vel
        self._space.step(dt)
        hw, hl = self.half_width_m, self.half_length_m
        tol = 2.0 * COLLISION_SLOP_M
        needle = self._needle_shape is not None
        tip = self.params.needle.tip_x_m - self.params.needle.tip_radius_m
        housings = self._housings
        for m in marbles:
            s = m.s
            old_x = s.x
            if fast_io:
                cpb = m.cpb
                v = _cp_get_vel(cpb)
                vx, vy = v.x, v.y
                q = _cp_get_pos(cpb)
                s.px, s.py = q.x, q.y
            else:
                vx, vy = m.body.velocity
                s.px, s.py = m.body.position
            s.vx, s.vy = vx * _FROM_E, vy * _FROM_E
            s.x, s.y = s.px * _FROM_E, s.py * _FROM_E
            # hard-wall guard: a marble so fast that it crossed a wall (or the needle tip) in
            # one step, where pymunk cannot see the contact, is put back against it.
            r = s.radius
            x, y = s.x, s.y
            if (
                abs(x) > hl - r + tol
                or abs(y) > hw - r + tol
                or (
                    needle
                    and old_x < tip
                    and abs(y) < r
                    and x > tip - math.sqrt(r * r - y * y) + tol
                )
            ):
                self._guard(m, old_x, tip if needle else None)
            if housings and not s.captured:
                self._check_capture(m)

    def _after(self, dt: float, t_end: float) -> None:
        """Bookkeeping after the engine's step: bonds, captures, the needle."""
        if self._joints:
            self._check_detach(dt, t_end)
        if self._touch:
            self._attach(t_end)
        if self._captures:
            self._report_captures(t_end)
        if self._needle_shape is not None:
            self._needle_update(dt, t_end)

    def _guard(self, m: _Marble, old_x: float, tip: float | None) -> None:
        hw, hl, r = self.half_width_m, self.half_length_m, m.radius
        x, y, vx, vy = m.x, m.y, m.vx, m.vy
        if x > hl - r:
            x, vx = hl - r, min(vx, 0.0)
        elif x < -(hl - r):
            x, vx = -(hl - r), max(vx, 0.0)
        if y > hw - r:
            y, vy = hw - r, min(vy, 0.0)
        elif y < -(hw - r):
            y, vy = -(hw - r), max(vy, 0.0)
        if tip is not None and old_x < tip and abs(y) < r:
            lim = tip - math.sqrt(r * r - y * y)
            if x > lim:
                x, vx = lim, min(vx, 0.0)
        m.x, m.y, m.vx, m.vy = x, y, vx, vy
        m.body.position = (x * _TO_E, y * _TO_E)
        m.body.velocity = (vx * _TO_E, vy * _TO_E)
        m.px, m.py = m.body.position

    def _check_capture(self, m: _Marble) -> None:
        h = self.params.magnets.housing_half_m
        s = m.s
        reach = s.radius + 2.0 * COLLISION_SLOP_M
        x, y = s.x, s.y
        for px, py in self._magnet_xy:
            dx = max(abs(x - px) - h, 0.0)
            dy = max(abs(y - py) - h, 0.0)
            if dx * dx + dy * dy <= reach * reach:
                m.captured = True
                self._captures.append(m.id)
                return

    def _capillary(self, marbles: list[_Marble], half: float) -> None:
        cut = self._cutoff
        lc = self._lc
        pk = self._cap_k
        joints = self._joints
        px = [m.x + m.vx * half for m in marbles]
        py = [m.y + m.vy * half for m in marbles]
        for i, j in near_pairs(px, cut):
            mi, mj = marbles[i], marbles[j]
            dx, dy = px[j] - px[i], py[j] - py[i]
            d = math.sqrt(dx * dx + dy * dy)  # not hypot: the kernel computes the same
            if d >= cut or d <= 0.0:
                continue
            key = (mi.id, mj.id) if mi.id < mj.id else (mj.id, mi.id)
            if key in joints:
                continue
            ri, rj = mi.radius, mj.radius
            f = pk * ri**3 * rj**3 * mi.sigma * mj.sigma * float(k1(d / lc)) / d
            mi.fcx += f * dx
            mi.fcy += f * dy
            mj.fcx -= f * dx
            mj.fcy -= f * dy

    def _attach(self, t: float) -> None:
        if self.params.capillary.attach:
            for key in self._touch:
                if key in self._joints:
                    continue
                a, b = self._by_id[key[0]], self._by_id[key[1]]
                d = a.radius + b.radius
                j = pymunk.SlideJoint(a.body, b.body, (0.0, 0.0), (0.0, 0.0), 0.0, d * _TO_E)
                j.collide_bodies = True
                self._space.add(j)
                self._joints[key] = j
                self._tension[key] = 0.0
                self.events.append(Event(t, "attach", {"ids": key}))
                self._kernel_bonds()
        self._touch.clear()

    def _check_detach(self, dt: float, t: float) -> None:
        alpha = -math.expm1(-dt / FORCE_FILTER_TAU_S)
        for key, j in list(self._joints.items()):
            f = self._tension[key]
            f += (j.impulse * IMPULSE_UNIT_N_S / dt - f) * alpha
            self._tension[key] = f
            if f > self._pull_off:
                self._space.remove(j)
                del self._joints[key]
                del self._tension[key]
                self.events.append(Event(t, "detach", {"ids": key, "force_n": f}))
                self._kernel_bonds()

    def _needle_update(self, dt: float, t: float) -> None:
        nd = self.params.needle
        alpha = -math.expm1(-dt / FORCE_FILTER_TAU_S)
        for m in self._marbles:
            if not m.penetrated:
                if m.needle_raw != 0.0 or m.needle_force != 0.0:
                    m.needle_force += (m.needle_raw - m.needle_force) * alpha
                    m.needle_raw = 0.0
                    if m.needle_force > nd.penetration_n:
                        m.penetrated = True
                        m.extracting = True
                        m.t_pen = t
                        self.events.append(
                            Event(t, "penetrate", {"id": m.id, "force_n": m.needle_force})
                        )
                continue
            m.needle_raw = 0.0
            if not m.extracting:
                continue
            tau = (t - dt) - m.t_pen  # time since penetration at the start of this step
            if nd.mode == "constant":
                dv = nd.rate_m3_s * dt
            else:
                args = (
                    nd.washburn_radius_m,
                    self.params.channel.surface_tension_n_m,
                    nd.wetting_angle_deg,
                    m.viscosity,
                )
                dv = washburn_volume_m3(tau + dt, *args) - washburn_volume_m3(tau, *args)
            dv = min(dv, 0.999 * m.volume)
            self._set_marble_volume(m, m.volume - dv)
            self.needle_volume_m3 += dv
            if m.volume < EXTRACTION_DONE_FRACTION * m.volume0:
                m.extracting = False
                self.events.append(
                    Event(
                        t,
                        "extraction_complete",
                        {
                            "id": m.id,
                            "volume_m3": m.volume,
                            "needle_volume_m3": self.needle_volume_m3,
                        },
                    )
                )

    def _set_marble_volume(self, m: _Marble, v: float) -> None:
        m.set_volume(v)
        m.body.mass = m.mass / M_UNIT_KG
        m.shape.unsafe_set_radius(m.radius * _TO_E)
        for key, j in self._joints.items():
            if m.id in key:
                a, b = self._by_id[key[0]], self._by_id[key[1]]
                j.max = (a.radius + b.radius) * _TO_E

    def _capture_due(self) -> None:
        cam = self.camera
        tol = self._frame_tol
        if cam.next_frame_time_s > self._t + tol:
            self._frame_t = cam.next_frame_time_s
            return
        # frames are taken on the step grid: a frame time inside a step gets the state at the
        # end of that step; with a whole number of steps per frame this is exact.
        ms = self._marbles
        ids = [m.id for m in ms]
        xs = [m.s.x for m in ms]
        ys = [m.s.y for m in ms]
        while cam.next_frame_time_s <= self._t + tol:
            cam.capture(ids, xs, ys)
        self._frame_t = cam.next_frame_time_s

    # ================================================================== plant interface
    def measure(self) -> Measurement:
        """The camera's delivered frame (latency, noise, quantisation), marbles in id order."""
        self._capture_due()
        return self.camera.measurement(self.marble_ids)

    def apply(self, command: ActuatorCommand) -> None:
        """New actuator set-points; the actuators follow with their own dynamics."""
        self.actuators.command(command)

    def actuator_state(self) -> dict[str, float]:
        """Actual actuator values (``coil_current_a``, ``magnet1_angle_deg``...)."""
        return self.actuators.state()

    def energy_j(self) -> dict[str, float]:
        """Energy used per actuator (``coil``, ``magnet1``...) and ``total``, in J."""
        return self.actuators.energy_j()

    @property
    def simulated(self) -> World:
        """The world is its own simulation side (:class:`~sandbox.control.plant.SimulatedPlant`)."""
        return self

    def render(self, overlays: Mapping[str, Any] | None = None, **kwargs: Any) -> np.ndarray:
        """Top view as an ``(H, W, 3)`` BGR image: :func:`sandbox.world.render.render`."""
        from sandbox.world.render import render  # cv2 is imported only to draw

        return render(self, overlays=overlays, **kwargs)

    # ================================================================== reports
    @property
    def marble_ids(self) -> list[int]:
        """Ids of all marbles in creation order."""
        return [m.id for m in self._marbles]

    def kinds(self) -> list[str]:
        """Kind of each marble (``"ferrofluid"`` or ``"liquid"``), in id order."""
        return [m.kind for m in self._marbles]

    def true_x_m(self) -> np.ndarray:
        """True x of every marble in id order, m."""
        return np.array([m.x for m in self._marbles])

    def state(self) -> dict[str, Any]:
        """True state, arrays in id order (SI units in the keys)."""
        ms = self._marbles
        return {
            "t_s": self._t,
            "id": np.array([m.id for m in ms], int),
            "kind": [m.kind for m in ms],
            "x_m": np.array([m.x for m in ms]),
            "y_m": np.array([m.y for m in ms]),
            "vx_m_s": np.array([m.vx for m in ms]),
            "vy_m_s": np.array([m.vy for m in ms]),
            "volume_m3": np.array([m.volume for m in ms]),
            "radius_m": np.array([m.radius for m in ms]),
            "mass_kg": np.array([m.mass for m in ms]),
            "needle_volume_m3": self.needle_volume_m3,
            "needle_force_n": np.array([m.needle_force for m in ms]),
            "penetrated": np.array([m.penetrated for m in ms], bool),
            "attached": sorted(self._joints),
            "bond_tension_n": [self._tension[k] for k in sorted(self._joints)],
        }

    def forces(self) -> dict[str, np.ndarray]:
        """Forces of the last step per marble, (n, 2) arrays in N, id order.

        Keys: ``magnetic``, ``capillary``, ``disturbance``, ``external`` (as applied, at the
        mid-step positions) and ``drag`` (``-c v_mean``, the mean drag over the step; contact
        and joint forces are not included).
        """
        ms = self._marbles
        out = {
            "magnetic": np.array([(m.fmx, m.fmy) for m in ms]).reshape(-1, 2),
            "capillary": np.array([(m.fcx, m.fcy) for m in ms]).reshape(-1, 2),
            "disturbance": np.array([(m.fdx, m.fdy) for m in ms]).reshape(-1, 2),
            "external": np.array([(m.fex, m.fey) for m in ms]).reshape(-1, 2),
            "drag": np.array([(-m.c * m.vmx, -m.c * m.vmy) for m in ms]).reshape(-1, 2),
        }
        return out

    def pop_events(self) -> list[Event]:
        """Events since the last call."""
        new = self.events[self._events_popped :]
        self._events_popped = len(self.events)
        return new

    def geometry(self) -> dict[str, Any]:
        """Static geometry in m, for the renderer."""
        nd = self.params.needle
        return {
            "half_width_m": self.half_width_m,
            "half_length_m": self.half_length_m,
            "magnet_positions_m": self.magnet_positions_m.copy(),
            "housing_half_m": self.params.magnets.housing_half_m,
            "needle": ((nd.tip_x_m, nd.tip_x_m + nd.length_m) if self.has_needle else None),
            "coil_radius_m": self.params.coil.loop_radius_m,
        }

    # ================================================================== snapshots
    def snapshot(self) -> dict[str, Any]:
        """The world's state as plain values (not the pymunk space): see :meth:`restore`."""
        ms = {}
        for m in self._marbles:
            ms[m.id] = {k: getattr(m, k) for k in _MARBLE_STATE}
        return {
            "t": (self._t, self._t_anchor, self._n_since, self.n_steps),
            "marbles": ms,
            "order": [m.id for m in self._marbles],
            "next_id": self._next_id,
            "joints": [(k, self._joints[k].max, self._tension[k]) for k in sorted(self._joints)],
            "needle": self.has_needle,
            "needle_volume_m3": self.needle_volume_m3,
            "actuators": self.actuators.snapshot(),
            "camera": self.camera.snapshot(),
            "rng": copy.deepcopy(self.rng.bit_generator.state),
            "n_events": len(self.events),
            "events_popped": self._events_popped,
            "last_act": self._last_act,
        }

    def restore(self, snap: dict[str, Any]) -> None:
        """Return to a :meth:`snapshot` of this world.

        Marbles added after the snapshot are removed. The trajectory that follows is
        bit-identical to the original when no contact was active at the snapshot; with
        contacts, pymunk's warm-start impulses are not restored and it agrees to solver
        tolerance.
        """
        s = snap
        self._t, self._t_anchor, self._n_since, self.n_steps = s["t"]
        keep = set(s["order"])
        for m in list(self._marbles):
            if m.id not in keep:
                self._space.remove(m.body, m.shape)
                del self._by_id[m.id]
                del self._by_shape[m.shape]
        self._marbles = [self._by_id[i] for i in s["order"]]
        self._fms = [m for m in self._marbles if m.kind == FERROFLUID]
        self._next_id = s["next_id"]
        for i, vals in s["marbles"].items():
            m = self._by_id[i]
            for k, v in vals.items():
                setattr(m, k, v)
            m.body.mass = m.mass / M_UNIT_KG
            m.shape.unsafe_set_radius(m.radius * _TO_E)
            m.body.position = (m.px, m.py)
            m.body.velocity = (m.vx * _TO_E, m.vy * _TO_E)
        for j in self._joints.values():
            self._space.remove(j)
        self._joints = {}
        self._tension = {}
        for key, dmax, ten in s["joints"]:
            a, b = self._by_id[key[0]], self._by_id[key[1]]
            j = pymunk.SlideJoint(a.body, b.body, (0.0, 0.0), (0.0, 0.0), 0.0, dmax)
            self._space.add(j)
            self._joints[key] = j
            self._tension[key] = ten
        if s["needle"] and not self.has_needle:
            self.add_needle()
        self.needle_volume_m3 = s["needle_volume_m3"]
        self.actuators.restore(s["actuators"])
        self.camera.restore(s["camera"])
        self._frame_t = self.camera.next_frame_time_s
        self.rng.bit_generator.state = copy.deepcopy(s["rng"])
        del self.events[s["n_events"] :]
        self._events_popped = min(s["events_popped"], len(self.events))
        self._last_act = None
        self._touch.clear()
        self._captures.clear()
        for m in self._marbles:
            self._space.reindex_shapes_for_body(m.body)
        self._kernel_bind()

    @classmethod
    def for_setup(cls, params: Params, setup: int, **kwargs: Any) -> World:
        """A world with the full field model of Setup 1, 2 or 3 (``sandbox.magnetics``)."""
        from sandbox.magnetics.model import build_field_model

        return cls(params, build_field_model(params, setup), **kwargs)
