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
factors are in :mod:`sandbox.world.units` and are used only inside :mod:`sandbox.world`
(bodies are created, read and written there); no engine value leaves the package.

Modules
-------
:class:`World` is the facade over parts that own their state (see ``docs/architecture.md``):
``bodies`` (:class:`~sandbox.world.bodies.Bodies`: the marbles and the pool's space),
``event_log`` (:class:`~sandbox.world.bodies.Events`), ``bonds``
(:class:`~sandbox.world.bonds.Bonds`), ``needle`` (:class:`~sandbox.world.needle.Microneedle`),
``actuators`` (:class:`~sandbox.world.actuators.Actuators`), ``camera``
(:class:`~sandbox.world.camera.CameraModel`), ``stepper``
(:class:`~sandbox.world.stepper.Stepper`) and its ``backend``
(:class:`~sandbox.world.backend.Backend`). What each needs of the others is declared in
:mod:`sandbox.world.parts`; every force is an entry of the registry :mod:`sandbox.world.forces`.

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
disturbance, the induced marble-marble force, the direct finite-size fields
(``field_table.mode = direct``) stay in Python around it; so do a bond's making and breaking
and the needle's first contact with a marble (the kernel stops after such a step). A held
bond's tension filter (``fm_bond_filter``) and the needle's uptake (``needle.c``, modes
``pipette`` and ``constant``) run in the kernel. ``advance_to`` hands whole runs of steps
between camera frames to the kernel when nothing needs Python in between (no disturbance,
no force of Python's; :meth:`~sandbox.world.backend.Backend.refresh` decides).

This is unconditionally stable for the drag; contacts need ``dt`` well below the relaxation
time: ``dt <= min(DT_MAX_S, DT_RELAX_FRACTION * min(m / c))`` (0.01 s and 0.1 m/c), checked
when the world or a marble is made and for any explicit ``step(dt_s)``.

Attachment
----------
Marbles that touch (a pymunk contact begins) while ``capillary.attach`` is on are joined by a
``SlideJoint`` (min 0, max = R1 + R2): it only pulls, contacts push (a joint shorter than the
contact distance would fight the contact). The pull-apart force is the bond tension: the
joint's impulse over each step (``impulse / dt``), low-pass filtered with
``capillary.bond_filter_s`` (0.01 s, so that the one-step jerk of taking up the slack, the
contact overlap of at most about ``COLLISION_SLOP_M``, does not count; format 1 used 0.2 s,
which broke the bond late). Above the pair's pull-off (``capillary.pull_off_model``:
its own Cheerios attraction at contact, see :mod:`~sandbox.world.bonds`) the joint is removed
(event ``"detach"``). Pulling one marble of a free pair with ``F`` puts only
``F c_other / (c1 + c2)`` on the bond (``F / 2`` for equal marbles). While attached, the pair's
own Cheerios attraction is not applied (the bond stands for it), so the pull-off is the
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
of an arriving marble does not count as pressing. Above the shell's threshold
(``Needle.penetration_threshold_n``: the core's Laplace pressure over the tip's end face, or
``needle.penetration_n``): event ``"penetrate"``; from then on the core flows into the needle
(``needle.mode``: the paper's pulled pipette by the tapered-bore Washburn law, see
:mod:`sandbox.world.needle`; or a constant ``rate_m3_s``, or the Washburn law with
``washburn_radius_m``, ``channel.surface_tension_n_m``, ``wetting_angle_deg`` and the
marble's viscosity). The marble's volume, radius, mass, drag and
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
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from sandbox.checks import channel_half_length_m, housing_half_x_m
from sandbox.magnetics.fastfield import fast_kernel_for
from sandbox.magnetics.plant_io import ActuatorCommand, Measurement
from sandbox.params import Params, default_params
from sandbox.physics import capillary_length_m
from sandbox.world import engine_adapter, forces
from sandbox.world import snapshot as _snapshot
from sandbox.world.actuators import Actuators
from sandbox.world.backend import Backend, KernelForces
from sandbox.world.bodies import FERROFLUID, LIQUID, Bodies, Event, Events, check_dt, make_pool
from sandbox.world.bonds import Bonds
from sandbox.world.camera import CameraModel
from sandbox.world.forces.registry import (
    Apply,
    ForceContext,
    evaluate,
    register_world,
    summed,
)
from sandbox.world.needle import Microneedle
from sandbox.world.parts import FieldModelLike
from sandbox.world.stepper import Stepper
from sandbox.world.units import (
    _MARBLE,
    _NEEDLE,
    COLLISION_SLOP_M,
    DT_MAX_S,
    F_UNIT_N,
    IMPULSE_UNIT_N_S,
    L_UNIT_M,
    M_UNIT_KG,
)

if TYPE_CHECKING:
    from sandbox.magnetics.fastfield import FastDipoleForce
    from sandbox.world.flow_field import FlowField
    from sandbox.world.forces.registry import Force

__all__ = [
    "COLLISION_SLOP_M",
    "FERROFLUID",
    "F_UNIT_N",
    "IMPULSE_UNIT_N_S",
    "LIQUID",
    "L_UNIT_M",
    "M_UNIT_KG",
    "Event",
    "FieldModelLike",
    "World",
]


# each built-in effect's slot, by its step function (the world writes what it returns there)
_SLOT = {f.forces_n: f.slot for f in forces.BUILTIN if f.evaluated}


class EffectState:
    """The built-in effects' state the world keeps (and snapshots): what the forces' context
    (:class:`~sandbox.world.forces.ForceContext`) hands them as ``state``."""

    __slots__ = ("flow", "last_act")

    def __init__(self) -> None:
        self.last_act: tuple[float, tuple[float, ...]] | None = None  # the magnetic force's key
        self.flow: FlowField | None = None  # the surface-flow field (issue 17), drawn when due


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
        Use the magnetic force's plain-float definition (:mod:`sandbox.magnetics.fastfield`,
        which the C kernel mirrors) when it applies (point dipoles or tabulated cylinders,
        uniform coil or tabulated loops); False: the field model's array form, the same law
        point by point (and the only one for ``field_table.mode = direct``).
    kernel : {"auto", "c", "python"}
        Who does the per-step arithmetic: the compiled kernel (:mod:`sandbox.world.kernel`),
        the Python path, or ``"auto"`` (``FM_SANDBOX_KERNEL`` if set, else C when a compiler
        is there). Both give the same bits; C is several times faster.

    The parts are attributes: ``bodies``, ``event_log``, ``bonds``, ``needle``,
    ``actuators``, ``camera``, ``stepper``, ``backend`` (see the module docstring).
    """

    params: Params
    # the forces' settings, resolved once, and their state (sandbox.world.forces reads them)
    field_model: FieldModelLike | None
    force_state: EffectState
    _interact: bool
    _icut: float  # m
    _fast: FastDipoleForce | None
    _lc: float  # capillary length, m
    _cap_on: bool
    _cap_k: float
    _cutoff: float  # m
    _dist_std: float  # N
    _drag_law: str
    _re: dict[int, float]  # each marble's Reynolds number of the last step (drag law on)
    _walls_on: bool
    _flow_std: float  # m/s
    _rig_forces: dict[str, np.ndarray]  # this step's walls/flow forces, (n, 2) in N
    _rig_sum: bool  # some of them are on
    _fx_all: tuple[Apply, ...]  # the built-in effects' hot paths, in order
    _plugins: tuple[Force, ...]  # forces registered from outside
    _plugin_forces: dict[str, np.ndarray]  # their last values, (1, n, 2) or (n, 2) in N
    _fctx: ForceContext  # what every force sees on a step (sandbox.world.forces)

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
        check_dt(self.dt_s, DT_MAX_S)
        self.half_width_m = p.channel.width_m / 2.0
        # the ends at the housings' faces that placement errors move (issue 27 item 2)
        self.half_length_m = channel_half_length_m(p)[0]
        housing_hx = housing_half_x_m(p)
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
        self.actuators = Actuators(
            p, n_mag, rotating_magnets, resistance_ohm, initial_command, rng=self.rng,
            coils=getattr(field_model, "coils", ()),
        )
        bind = getattr(field_model, "bind_actuators", None)  # an array's small coils
        if bind is not None:
            bind(self.actuators)
        self.camera = self._make_camera(camera_prefill)
        # capillarity
        cp, ch = p.capillary, p.channel
        self._lc = capillary_length_m(ch.surface_tension_n_m, ch.water_density_kg_m3)
        self._cap_on = forces.capillary.on(p)
        self._cap_k = forces.capillary.prefactor(p, self._lc)
        self._cutoff = cp.cutoff_m
        # disturbance
        self._dist_std = p.disturbance.force_std_n
        # rig-like effects (issue 17)
        self._drag_law = p.drag.law
        self._re = {}
        self._walls_on = forces.walls.on(p)
        self._flow_std = p.flow.speed_std_m_s
        self._rig_forces = {}
        self._rig_sum = self._walls_on or self._flow_std > 0.0
        self.force_state = EffectState()
        # the parts: each owns its state; the world wires what one tells another
        hw, hl = self.half_width_m, self.half_length_m
        space, _ = make_pool(p, hw, hl, housing_hx, self.magnet_positions_m)
        self.event_log = Events()
        self.bodies = Bodies(p, space, self.rng, hw, hl, self.dt_s, self._dist_std)
        self.bonds = Bonds(p, self._lc, self.bodies, self.event_log, on_change=_later)
        self.needle = Microneedle(p, hl, self.bodies, self.event_log, on_change=_later)
        self.bodies.clearance = self.needle
        self.bodies.on_resize = self.bonds.resize
        space.on_collision(_MARBLE, _MARBLE, begin=self.bonds.on_begin)
        space.on_collision(_MARBLE, _NEEDLE, post_solve=self.needle.on_post)
        # the force registry: built-in effects in order, then forces registered from outside
        self._fx_all = tuple(f.forces_n for f in forces.BUILTIN if f.evaluated and f.wanted(self))
        # registered forces, then those of the config ([forces.NAME], checked: one line if not)
        self._plugins = forces.plugins() + forces.configured(p)
        self._fctx = self._new_force_context()  # what every force sees (ForceContext)
        self._plugin_forces = {}
        self.backend = Backend(
            p,
            self.bodies,
            self.bonds,
            self.needle,
            self.actuators,
            self.magnet_positions_m,
            hw,
            hl,
            housing_hx,
            KernelForces(
                fast=self._fast,
                interact=self._interact,
                icut=self._icut,
                cap_on=self._cap_on,
                cap_k=self._cap_k,
                cutoff=self._cutoff,
                lc=self._lc,
                dist_std=self._dist_std,
                plugins=self._plugins,
                has_field=field_model is not None,
            ),
            wanted=lambda f: bool(f.wanted(self)),
        )
        self.bodies.on_change = self.needle.on_change = self.backend.bind
        self.bonds.on_change = self.backend.bind_bonds
        self.stepper = Stepper(
            self.dt_s,
            p,
            self.bodies,
            self.bonds,
            self.needle,
            self.actuators,
            self.camera,
            self.event_log,
            self.backend,
            self._forces_py,
            self._fx_all,
            hw,
            hl,
            [(float(q[0]), float(q[1])) for q in self.magnet_positions_m],
            housing_hx,
        )
        self.needle.clock = self.stepper
        self.backend.setup(kernel)

    def _make_camera(self, prefill: bool) -> CameraModel:
        p = self.params
        if p.camera.model == "rendered":  # issue 17: rendered frames, the rig's tracker
            from sandbox.world.camera_rendered import RenderedCameraModel

            return RenderedCameraModel(p.camera, self.rng, self, prefill=prefill)
        return CameraModel(p.camera, self.rng, prefill=prefill)

    def _new_force_context(self) -> ForceContext:
        """This world's :class:`~sandbox.world.forces.ForceContext` (its per-world entries)."""
        return ForceContext(
            self.params, self.field_model, self._fast, self.actuators, self.half_length_m,
            self.half_width_m, self.rng, self.force_state,
        )

    def force_context(self, dt_s: float) -> ForceContext:
        """The context the forces see on this world's next step of ``dt_s``, frozen now: its
        arrays, the generator's state and :meth:`forces` (see
        :class:`~sandbox.world.forces.ForceContext`)."""
        ctx = self._new_force_context()
        ctx.cache = self._fctx.cache
        b = self.bodies
        ctx.begin_step(self.stepper.t, dt_s, list(b.marbles), list(b.fms), dict(self.bonds.joints))
        ctx.previous = self.forces()
        return ctx.freeze()

    @property
    def added_forces(self) -> tuple[Force, ...]:
        """The forces from outside this world sums (registered, then configured), in order."""
        return self._plugins

    def record_forces(self, values: dict[str, np.ndarray]) -> None:
        """What the added forces gave on the last step, (n, 2) N by name, when someone else
        evaluated them for this world (the ensemble's lean loop): :meth:`forces` reports it."""
        self._plugin_forces = values  # (n, 2) or (1, n, 2) arrays: forces() reshapes them

    def _forces_py(self, dt: float, effects: tuple[Apply, ...]) -> None:
        """The registry's effects on the Python side (all, or those the kernel does not do):
        each a function of the step's context; the world writes what it returns."""
        ctx = self._fctx
        ctx.begin_step(self.stepper.t, dt, self.bodies.marbles, self.bodies.fms, self.bonds.joints)
        for forces_n in effects:
            out = forces_n(ctx)
            if out is None:
                continue
            slot = _SLOT[forces_n]
            out = out[0]  # the world's one member
            if slot == "magnetic":
                for m, f in zip(self.bodies.marbles, out, strict=True):
                    s = m.s
                    s.fmx, s.fmy = f[0], f[1]
            elif slot == "capillary":
                for m, f in zip(self.bodies.marbles, out, strict=True):
                    s = m.s
                    s.fcx, s.fcy = f[0], f[1]
            elif slot == "disturbance":
                for m, f in zip(self.bodies.marbles, out, strict=True):
                    s = m.s
                    s.fdx, s.fdy = f[0], f[1]
            elif slot == "drag":  # the drag law: this step's coefficients
                re = self._re
                for m, (c, r) in zip(self.bodies.marbles, out, strict=True):
                    re[m.id] = r
                    s = m.s
                    if c != s.c:
                        s.c = c
                        s.dt_cache = -1.0
            else:  # walls, flow: summed with the registered forces
                self._rig_forces[slot] = out
        if self._plugins or self._rig_sum:
            self._sum_beside_external(ctx)

    def _sum_beside_external(self, ctx: ForceContext) -> None:
        """Sum walls, flow and the registered forces (each checked: :func:`~sandbox.world.
        forces.evaluate`) into each marble's force, beside its external force."""
        n = len(self.bodies.marbles)
        last: dict[str, np.ndarray] = {}
        for name, fi in self._rig_forces.items():
            last[name] = np.asarray(fi, float)[None]  # (1, n, 2)
        in_c = self.backend.lib is not None
        for f in self._plugins:
            last[f.name] = evaluate(f, ctx, in_c)
        total = summed(last.values(), 1, n)[0]
        self._plugin_forces = last  # (1, n, 2) each: forces() reports them as (n, 2)
        for m, (fx, fy) in zip(self.bodies.marbles, total.tolist(), strict=True):
            m.fex = m.ext_x + fx
            m.fey = m.ext_y + fy

    # ================================================================== marbles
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
        return self.bodies.add(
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
        return self.bodies.add(
            LIQUID, self.params.liquid, "liquid", x_m, y_m, vx_m_s, vy_m_s, overrides
        )

    def set_external_force(self, marble_id: int, fx_n: float, fy_n: float = 0.0) -> None:
        """Apply a constant extra force (N) to a marble from now on (0, 0 to remove)."""
        self.bodies.set_external_force(marble_id, fx_n, fy_n)

    @property
    def capillary_length_m(self) -> float:
        """The water's capillary length ``sqrt(gamma / (rho g))``, m."""
        return self._lc

    @property
    def disturbance_std_n(self) -> float:
        """Standard deviation of the random disturbance force per step, N (0: none)."""
        return self._dist_std

    @property
    def marble_ids(self) -> list[int]:
        """Ids of all marbles in creation order."""
        return self.bodies.ids

    def kinds(self) -> list[str]:
        """Kind of each marble (``"ferrofluid"`` or ``"liquid"``), in id order."""
        return [m.kind for m in self.bodies.marbles]

    def true_x_m(self) -> np.ndarray:
        """True x of every marble in id order, m."""
        return np.array([m.x for m in self.bodies.marbles])

    def dt_max_s(self) -> float:
        """Largest allowed physics step in s: ``min(0.01, 0.1 * min m/c)`` over the marbles."""
        return self.bodies.dt_max_s()

    def state(self) -> dict[str, Any]:
        """True state, arrays in id order (SI units in the keys)."""
        b = self.bodies.state()
        return {
            "t_s": self.stepper.t,
            **{k: b[k] for k in ("id", "kind", "x_m", "y_m", "vx_m_s", "vy_m_s")},
            **{k: b[k] for k in ("volume_m3", "radius_m", "mass_kg")},
            "needle_volume_m3": self.needle.volume_m3,
            "needle_force_n": b["needle_force_n"],
            "penetrated": b["penetrated"],
            **self.bonds.state(),
        }

    # ================================================================== needle
    def add_needle(self) -> None:
        """Add the microneedle (``params.needle``): tip at ``tip_x_m``, pointing to -x."""
        self.needle.add()

    @property
    def has_needle(self) -> bool:
        """True once :meth:`add_needle` was called."""
        return self.needle.present

    @property
    def needle_capacity_m3(self) -> float:
        """What the needle holds, m^3 (:attr:`Microneedle.capacity_m3
        <sandbox.world.needle.Microneedle.capacity_m3>`; infinite unless
        ``needle.finite_capacity``)."""
        return self.needle.capacity_m3

    @property
    def needle_volume_m3(self) -> float:
        """What the needle has taken up (plus its prefill), m^3."""
        return self.needle.volume_m3

    @needle_volume_m3.setter
    def needle_volume_m3(self, v: float) -> None:
        self.needle.volume_m3 = v

    # ================================================================== time
    @property
    def t_s(self) -> float:
        """Simulated time in s."""
        return self.stepper.t

    def step(self, dt_s: float | None = None) -> None:
        """One physics step of ``dt_s`` (default ``sim.dt_s``)."""
        self.stepper.step(dt_s)

    def advance_to(self, t_s: float) -> None:
        """Step until plant time ``t_s``.

        Full steps of ``sim.dt_s`` are taken while they fit; a shorter last step lands on
        ``t_s`` exactly. A control period that is a whole number of steps (the default 1/30 s
        is 10 steps of 1/300 s) never needs one, so time stays on the step grid.
        """
        self.stepper.advance_to(t_s)

    @property
    def n_steps(self) -> int:
        """Physics steps taken."""
        return self.stepper.n_steps

    @n_steps.setter
    def n_steps(self, n: int) -> None:
        self.stepper.n_steps = n

    @property
    def n_steps_py(self) -> int:
        """Steps that took Python (not the kernel's whole step)."""
        return self.stepper.n_steps_py

    @property
    def kernel(self) -> str:
        """The path the steps so far took: ``"c"`` (the compiled kernel's whole step; at most
        1 % of them through Python: a fresh world's first step, a short last one),
        ``"c+python"`` (more: Python forces, actuator errors, the needle in a mode C does not
        step, a bond held between marbles),
        ``"python"`` (no compiled kernel)."""
        return self.backend.path(self.stepper.n_steps, self.stepper.n_steps_py)

    # ================================================================== plant interface
    def measure(self) -> Measurement:
        """The camera's delivered frame (latency, noise, quantisation), marbles in id order."""
        self.stepper.capture_due()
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
    def forces(self) -> dict[str, np.ndarray]:
        """Forces of the last step per marble, (n, 2) arrays in N, id order.

        Keys: ``magnetic``, ``capillary``, ``disturbance``, ``external`` (as applied, at the
        mid-step positions) and ``drag`` (``-c v_mean``, the mean drag over the step; contact
        and joint forces are not included); ``walls`` and ``flow`` when on, and each
        registered or configured force under its name (:mod:`sandbox.world.forces`).
        """
        ms = self.bodies.marbles
        out = {
            "magnetic": np.array([(m.fmx, m.fmy) for m in ms]).reshape(-1, 2),
            "capillary": np.array([(m.fcx, m.fcy) for m in ms]).reshape(-1, 2),
            "disturbance": np.array([(m.fdx, m.fdy) for m in ms]).reshape(-1, 2),
            "external": np.array([(m.ext_x, m.ext_y) for m in ms]).reshape(-1, 2),
            "drag": np.array([(-m.c * m.vmx, -m.c * m.vmy) for m in ms]).reshape(-1, 2),
        }
        for name, f in self._plugin_forces.items():  # registered forces, by name
            out[name] = np.asarray(f, float).reshape(-1, 2)
        return out

    def surface_flow_m_s(self) -> np.ndarray:
        """The water's surface velocity (``flow.*``) at each marble now, (n, 2) in m/s, id
        order: zeros without surface flow (a marble moving with it is at rest in the water)."""
        ms = self.bodies.marbles
        if self.force_state.flow is None or not ms:
            return np.zeros((len(ms), 2))
        return self.force_state.flow.velocity_m_s(
            np.array([m.x for m in ms]), np.array([m.y for m in ms])
        )

    def log_columns(self) -> dict[str, float]:
        """Extra per-tick log columns of the plant: ``re<i>`` (each marble's Reynolds number,
        in id order) when ``drag.law`` is not Stokes; empty otherwise."""
        if self._drag_law == "stokes":
            return {}
        return {f"re{i}": float(self._re.get(m, 0.0)) for i, m in enumerate(self.marble_ids)}

    def pop_events(self) -> list[Event]:
        """Events since the last call."""
        return self.event_log.pop()

    @property
    def events(self) -> list[Event]:
        """Every event so far, in order (:meth:`pop_events` hands out the new ones)."""
        return self.event_log.log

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
        return _snapshot.snapshot(self)

    def restore(self, snap: dict[str, Any]) -> None:
        """Return to a :meth:`snapshot` of this world.

        Marbles added after the snapshot are removed. The trajectory that follows is
        bit-identical to the original when no contact was active at the snapshot nor in
        the few steps before it (Chipmunk's ``collision_persistence``), in this world or
        in another built alike: a bond's joint gets its accumulated impulse back (the warm
        start of its next step), the space its last step (which scales it) and the bodies
        their bias velocities (what a contact's last solve leaves for the next position
        update). The space's cached contacts (Chipmunk's arbiters, their warm starts and
        the broad phase's pairs) are not part of a snapshot: with a contact then, the run
        agrees to solver tolerance. Without pymunk's internals (another pymunk,
        ``engine_adapter.status``) neither the joint's nor the bodies' part is kept.
        """
        _snapshot.restore(self, snap)

    def forces_snapshot(self) -> dict[str, Any]:
        """The forces' own state as plain values (for :meth:`snapshot`)."""
        return {
            "last_act": self.force_state.last_act,
            "flow": copy.deepcopy(self.force_state.flow),  # surface-flow field (issue 17), or None
            "re": dict(self._re),
        }

    def forces_restore(self, snap: dict[str, Any]) -> None:
        """Back to the forces' state of a :meth:`snapshot`."""
        self.force_state.flow = copy.deepcopy(snap.get("flow"))
        self._re = dict(snap.get("re", {}))
        self.force_state.last_act = None

    @classmethod
    def for_setup(cls, params: Params, setup: int, **kwargs: Any) -> World:
        """A world with the full field model of Setup 1, 2 or 3 (``sandbox.magnetics``)."""
        from sandbox.magnetics.model import build_field_model

        return cls(params, build_field_model(params, setup), **kwargs)


register_world(World)  # the entries' parity worlds are Worlds (forces/_worlds.py)


def _later() -> None:
    """A listener until the backend exists (nothing changes before it is wired)."""


# -- parameter blocks channel.* and sim.* (see sandbox.blocks) ------------------------------------

from dataclasses import dataclass  # noqa: E402

from sandbox.params import Block, p, register_block  # noqa: E402


@register_block("channel")
@dataclass(frozen=True)
class Channel(Block):
    """The water pool: a straight channel along x, seen from above."""

    width_m: float = p(
        3.6e-3,
        "m",
        "channel width (a little over a marble diameter)",
        "chosen: 1.2 x the default marble diameter",
        0.0,
        1.0,
        True,
    )
    half_length_m: float = p(
        0.09,
        "m",
        "channel runs from -L to +L; end walls there",
        "chosen: up to the magnet housings at 10 cm - 1 cm",
        0.0,
        10.0,
        True,
    )
    surface_tension_n_m: float = p(
        0.072, "N/m", "water surface tension", "physics notes", 0.0, 1.0, True
    )
    water_density_kg_m3: float = p(998.0, "kg/m^3", "water density", "physics notes", 100.0, 2e4)


@register_block("sim")
@dataclass(frozen=True)
class Sim(Block):
    """Simulation settings."""

    dt_s: float = p(
        1.0 / 300.0, "s", "physics time step", "chosen: 10 steps a camera frame", 0.0, 0.05, True
    )
    seed: int = p(0, "1", "seed of the run's one random generator", "", 0, 2**63 - 1)
    marble_interaction: bool = p(
        True, "", "induced dipole-dipole force between FMs", "physics notes"
    )
    interaction_cutoff_m: float = p(
        0.2,
        "m",
        "range beyond which the induced dipole-dipole force between FMs is dropped",
        "chosen: longer than the default channel, so no pair is cut there; the force falls as "
        "d^-4 and is < 5e-4 of the magnet's force at 2 A beyond 4 cm (0.04 keeps the cost "
        "near-linear in the number of FMs along a long channel)",
        0.0,
        10.0,
        True,
    )
