"""The needle part of the world, the microneedle: contact, penetration above the shell's
threshold, uptake of the core, extraction complete or needle full (see
:mod:`sandbox.world.world`).

The default needle is the paper's pulled pipette (``needle.mode = pipette``): its bore is a
cone from the tip radius ``a0`` to the capillary's bore ``A = capillary_id_m / 2`` over the
pull length ``lp``, then the straight capillary up to ``length_m``. It holds
:func:`~sandbox.world.capillary_law.pipette_volume_m3` of its length, and takes the core up by the
tapered-bore Lucas-Washburn law (:func:`~sandbox.world.capillary_law.pipette_fill_rate_m2_s`):
the filled column ``l`` is in Poiseuille flow, ``Q = dP / R(l)``, with
``R(l) = int_0^l 8 mu / (pi a(s)^4) ds`` (cone plus cylinder) and
``dP = 2 gamma cos(theta) / a(l) + 2 gamma / R_marble`` (the meniscus' capillary pressure and
the core's Laplace pressure pushing at the tip); the meniscus moves at ``Q / (pi a(l)^2)``.
The world integrates ``d(l^2)/dt`` (finite at ``l = 0``) by RK4 over each step, the marble's
Laplace pressure following its shrinking radius within the step.

Issue 25: with the compiled kernel, whole kernel runs of a world do the needle's step too
(``needle.c``, the same bits: :meth:`Microneedle.kernel_run`) in the modes pipette and
constant; a step where a marble not yet through the shell touches the needle, or that also
began a contact or raised a capture, is left to :meth:`Microneedle.update` (Python), as are
the other modes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import pymunk

from sandbox.errors import ParameterError
from sandbox.physics import sphere_radius_m
from sandbox.world import engine_adapter
from sandbox.world.capillary_law import (
    pipette_fill_rate_m2_s,
    pipette_length_m,
    pipette_volume_m3,
    poiseuille_rate_m3_s,
    tapered_fill_rate_m2_s,
    tapered_length_m,
    tapered_volume_m3,
    washburn_volume_m3,
)
from sandbox.world.kernel import ffi as _kffi
from sandbox.world.units import (
    _MARBLE,
    _NEEDLE,
    _TO_E,
    EXTRACTION_DONE_FRACTION,
    FORCE_FILTER_TAU_S,
    IMPULSE_UNIT_N_S,
    M_UNIT_KG,
)

if TYPE_CHECKING:
    from sandbox.params import Params
    from sandbox.world.parts import BodiesView, EventSink, StepClock


FM_NEEDLE = 64  # kernel flag (needle.c): the needle raised an event in the run's last step
FM_NEEDLE_PY = 128  # kernel flag: that step's needle is left to Python (update)
KERNEL_FLAGS = FM_NEEDLE | FM_NEEDLE_PY
_KERNEL_MODES = {"pipette": 0, "constant": 1}  # needle.c's fm_needle.mode
_KERNEL_EVENTS = {1: "penetrate", 2: "needle_full", 3: "extraction_complete"}
# pymunk's setters Bodies.set_volume calls (Body.mass, Circle.unsafe_set_radius)
_SETTERS = engine_adapter.chipmunk_functions("cpBodySetMass", "cpCircleShapeSetRadius")


def _rk4(g: Callable[[float], float], s: float, dt: float) -> float:
    """One classical Runge-Kutta step of ``ds/dt = g(s)`` over ``dt``."""
    k1 = g(s)
    k2 = g(s + 0.5 * dt * k1)
    k3 = g(s + 0.5 * dt * k2)
    k4 = g(s + dt * k3)
    return s + dt * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0


class Microneedle:
    """The microneedle, the world's needle part (absent until :meth:`add`; its parameters
    are the block :class:`Needle`).

    Parameters
    ----------
    params : Params
    half_length_m : float
        The channel's half length, m (the tip must be inside).
    bodies : BodiesView
        The marbles it touches and takes up, the space its shape lives in.
    events : EventSink
        Where ``penetrate``, ``needle_full`` and ``extraction_complete`` go.
    on_change : callable
        Called once the needle is in the pool (the backend rebinds).

    ``clock`` (a :class:`~sandbox.world.parts.StepClock`, the stepper) is wired by the world:
    the contact callback turns an impulse into a force over the step under way.
    """

    def __init__(
        self,
        params: Params,
        half_length_m: float,
        bodies: BodiesView,
        events: EventSink,
        on_change: Callable[[], None],
    ) -> None:
        self.params = params
        self.half_length_m = half_length_m
        self.bodies = bodies
        self.events = events
        self.on_change = on_change
        self.clock: StepClock | None = None
        self.shape: pymunk.Segment | None = None
        self.volume_m3 = 0.0  # what it holds, m^3
        self._k: Any = None  # needle.c's fm_needle (kernel_run), built at first use
        self._k_marbles: tuple[Any, ...] = ()  # the marbles its fm_needle_marble array holds
        self._k_elems: list[Any] = []
        self._k_arr: Any = None
        self._post_off = False  # pymunk's callback off: every marble is through (kernel_run)

    @property
    def present(self) -> bool:
        """True once :meth:`add` was called."""
        return self.shape is not None

    @property
    def tip_x_m(self) -> float:
        """Where the tip's front is, m: ``needle.tip_x_m - needle.tip_radius_m``."""
        nd = self.params.needle
        return nd.tip_x_m - nd.tip_radius_m

    def dist_m(self, x: float, y: float) -> float:
        """Distance in m from ``(x, y)`` to the needle's surface (negative inside)."""
        nd = self.params.needle
        x0, x1 = nd.tip_x_m, nd.tip_x_m + nd.length_m
        cx = min(max(x, x0), x1)
        return math.hypot(x - cx, y) - nd.tip_radius_m

    def add(self) -> None:
        """Add the microneedle (``params.needle``): tip at ``tip_x_m``, pointing to -x."""
        if self.shape is not None:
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
        if nd.mode == "pipette" and nd.tip_radius_m >= 0.5 * nd.capillary_id_m:
            raise ParameterError(
                "needle.tip_radius_m",
                nd.tip_radius_m,
                "m",
                f"(0, {0.5 * nd.capillary_id_m:g}) (below the bore, needle.capillary_id_m / 2)",
                hint="a pulled pipette narrows towards its tip",
            )
        if nd.capillary_id_m >= nd.capillary_od_m:
            raise ParameterError(
                "needle.capillary_id_m",
                nd.capillary_id_m,
                "m",
                f"(0, {nd.capillary_od_m:g}) (below needle.capillary_od_m)",
                hint="the bore must be narrower than the glass",
            )
        for m in self.bodies.marbles:
            if self.dist_m(m.x, m.y) < m.radius:
                raise ParameterError(
                    "needle.tip_x_m",
                    nd.tip_x_m,
                    "m",
                    f"a tip clear of marble {m.id}",
                    hint=f"the needle would be inside marble {m.id}",
                )
        if nd.finite_capacity and nd.prefill_m3 >= self.capacity_m3:
            raise ParameterError(
                "needle.prefill_m3",
                nd.prefill_m3,
                "m^3",
                f"[0, {self.capacity_m3:.4g}) ("
                + (
                    "the taper over pull_length_m and the capillary's bore to length_m"
                    if nd.mode == "pipette"
                    else "the cone from tip_radius_m to washburn_radius_m over length_m"
                    if nd.mode == "tapered"
                    else "pi washburn_radius_m^2 length_m"
                )
                + ")",
                hint="the needle is full before penetration",
            )
        self.volume_m3 = nd.prefill_m3 if nd.finite_capacity else 0.0
        x0 = nd.tip_x_m * _TO_E
        x1 = (nd.tip_x_m + nd.length_m) * _TO_E
        space = self.bodies.space
        seg = pymunk.Segment(space.static_body, (x0, 0.0), (x1, 0.0), nd.tip_radius_m * _TO_E)
        seg.collision_type = _NEEDLE
        seg.friction = 0.0
        seg.elasticity = 0.0
        space.add(seg)
        self.shape = seg
        self.on_change()

    @property
    def capacity_m3(self) -> float:
        """What the needle holds, m^3: the pulled pipette's taper and capillary (mode pipette),
        the cone (tapered), else ``pi a^2 length`` (``a = needle.washburn_radius_m``);
        infinite unless ``needle.finite_capacity``."""
        nd = self.params.needle
        if not nd.finite_capacity:
            return math.inf
        if nd.mode == "pipette":
            return pipette_volume_m3(
                nd.length_m, nd.tip_radius_m, 0.5 * nd.capillary_id_m, nd.pull_length_m
            )
        if nd.mode == "tapered":
            return tapered_volume_m3(nd.length_m, nd.tip_radius_m, self._needle_taper())
        return math.pi * nd.washburn_radius_m**2 * nd.length_m

    def _needle_taper(self) -> float:
        """``k = (a_bore - a_tip) / length`` of the tapered bore (mode tapered)."""
        nd = self.params.needle
        return (nd.washburn_radius_m - nd.tip_radius_m) / nd.length_m

    def _tapered_dv(self, dt: float, viscosity: float) -> float:
        """Volume taken up over ``dt`` by the conical bore from its present fill (RK4 in l^2)."""
        nd = self.params.needle
        k = self._needle_taper()
        args = (
            nd.tip_radius_m,
            k,
            self.params.channel.surface_tension_n_m,
            nd.wetting_angle_deg,
            viscosity,
        )
        v0 = self.volume_m3
        s = tapered_length_m(v0, nd.tip_radius_m, k) ** 2

        def g(s_: float) -> float:
            return tapered_fill_rate_m2_s(math.sqrt(max(s_, 0.0)), *args)

        s1 = _rk4(g, s, dt)
        return tapered_volume_m3(math.sqrt(s1), nd.tip_radius_m, k) - v0

    def _pipette_dv(self, dt: float, marble_volume_m3: float) -> float:
        """Volume the pulled pipette takes up over ``dt`` from its present fill (RK4 in l^2).

        The drive includes the marble's Laplace pressure ``2 gamma / R``, its radius from the
        volume left at each RK4 stage.
        """
        nd = self.params.needle
        a0, big, lp = nd.tip_radius_m, 0.5 * nd.capillary_id_m, nd.pull_length_m
        gamma, mu = nd.liquid_surface_tension_n_m, nd.liquid_viscosity_pa_s
        th = nd.wetting_angle_deg
        v0 = self.volume_m3
        s = pipette_length_m(v0, a0, big, lp) ** 2
        floor = 1e-3 * marble_volume_m3

        def g(s_: float) -> float:
            l_ = math.sqrt(max(s_, 0.0))
            left = max(marble_volume_m3 - (pipette_volume_m3(l_, a0, big, lp) - v0), floor)
            drive = 2.0 * gamma / sphere_radius_m(left)
            return pipette_fill_rate_m2_s(l_, a0, big, lp, gamma, th, mu, drive)

        s1 = _rk4(g, s, dt)
        return pipette_volume_m3(math.sqrt(s1), a0, big, lp) - v0

    def on_post(self, arb: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        """pymunk's callback after a marble-needle contact was solved: its force, N."""
        assert self.clock is not None  # wired by the world before any step
        dt = self.clock.cur_dt
        by_shape = self.bodies.by_shape
        for s in arb.shapes:
            m = by_shape.get(s)
            if m is not None and not m.penetrated:  # once through, update ignores the force
                j = arb.total_impulse
                m.needle_raw += math.hypot(j.x, j.y) * IMPULSE_UNIT_N_S / dt
                if self._k is not None:
                    self._k.touch = 1  # a kernel run leaves this step to update

    def update(self, dt: float, t: float) -> None:
        """After a step of ``dt`` (s) ending at ``t``: filter the contact forces, penetrate,
        take the cores up."""
        nd = self.params.needle
        alpha = -math.expm1(-dt / FORCE_FILTER_TAU_S)
        for m in self.bodies.marbles:
            if not m.penetrated:
                if m.needle_raw != 0.0 or m.needle_force != 0.0:
                    m.needle_force += (m.needle_raw - m.needle_force) * alpha
                    m.needle_raw = 0.0
                    if m.needle_force > nd.penetration_threshold_n(m.radius):
                        m.penetrated = True
                        m.extracting = True
                        m.t_pen = t
                        self.events.emit(t, "penetrate", {"id": m.id, "force_n": m.needle_force})
                continue
            m.needle_raw = 0.0
            if not m.extracting:
                continue
            tau = (t - dt) - m.t_pen  # time since penetration at the start of this step
            if nd.mode == "pipette":
                dv = self._pipette_dv(dt, m.volume)
            elif nd.mode == "constant":
                dv = nd.rate_m3_s * dt
            elif nd.mode == "tapered":
                dv = self._tapered_dv(dt, m.viscosity)
            elif nd.mode == "poiseuille":
                dv = (
                    poiseuille_rate_m3_s(
                        nd.washburn_radius_m, nd.pump_pressure_pa, m.viscosity, nd.length_m
                    )
                    * dt
                )
            else:
                args = (
                    nd.washburn_radius_m,
                    self.params.channel.surface_tension_n_m,
                    nd.wetting_angle_deg,
                    m.viscosity,
                )
                dv = washburn_volume_m3(tau + dt, *args) - washburn_volume_m3(tau, *args)
            dv = min(dv, 0.999 * m.volume)
            room = self.capacity_m3 - self.volume_m3  # inf without a capacity
            full = dv >= room
            if full:
                dv = room
            self.bodies.set_volume(m, m.volume - dv)
            self.volume_m3 += dv
            if full:
                m.extracting = False
                self.events.emit(
                    t,
                    "needle_full",
                    {"id": m.id, "volume_m3": m.volume, "needle_volume_m3": self.volume_m3},
                )
                continue
            if m.volume < EXTRACTION_DONE_FRACTION * m.volume0:
                m.extracting = False
                self.events.emit(
                    t,
                    "extraction_complete",
                    {"id": m.id, "volume_m3": m.volume, "needle_volume_m3": self.volume_m3},
                )

    # -- the kernel's needle step (needle.c, issue 25) ----------------------------------------
    def kernel_ok(self) -> bool:
        """True when the kernel can do this needle's step (``needle.c``): modes pipette and
        constant, and pymunk's setters at hand. Called by the backend after every change of
        structure (a marble added, a snapshot restored): pymunk's callback is back on if a
        marble not yet through its shell is there."""
        if self._post_off and not all(m.penetrated for m in self.bodies.marbles):
            self._post_solve(True)
        return (
            self.shape is not None
            and self.params.needle.mode in _KERNEL_MODES
            and _SETTERS is not None
        )

    def _kernel_struct(self) -> Any:
        """needle.c's ``fm_needle`` for this needle's parameters (the powers of constants
        computed here, as the Python path computes them)."""
        nd = self.params.needle
        k = _kffi.new("fm_needle *")
        k.mode = _KERNEL_MODES[nd.mode]
        k.fixed = 1 if nd.penetration_model == "fixed" else 0
        k.penetration_n = nd.penetration_n
        k.gamma = nd.liquid_surface_tension_n_m
        k.tip_area2 = nd.tip_outer_radius_m**2
        a0, big = nd.tip_radius_m, 0.5 * nd.capillary_id_m
        k.a0, k.big, k.lp, k.mu = a0, big, nd.pull_length_m, nd.liquid_viscosity_pa_s
        k.a03, k.big3, k.big4 = a0**3, big**3, big**4
        k.cap_c = 2.0 * nd.liquid_surface_tension_n_m * math.cos(math.radians(nd.wetting_angle_deg))
        k.rate = nd.rate_m3_s
        k.capacity = self.capacity_m3
        k.tau, k.done_frac = FORCE_FILTER_TAU_S, EXTRACTION_DONE_FRACTION
        k.m_unit, k.to_e = M_UNIT_KG, _TO_E
        assert _SETTERS is not None  # kernel_ok
        k.set_mass = _kffi.cast("fm_cp_set_double_fn", _SETTERS[0])
        k.set_radius = _kffi.cast("fm_cp_set_double_fn", _SETTERS[1])
        return k

    def _sync_in(self) -> Any:
        """The marbles' needle state into the kernel's structs (before a run)."""
        k = self._k
        if k is None:
            k = self._k = self._kernel_struct()
        ms = tuple(self.bodies.marbles)
        if ms != self._k_marbles:  # marbles added or removed: a new array, in their order
            arr = _kffi.new("fm_needle_marble[]", max(len(ms), 1))
            for e, m in zip(arr, ms, strict=False):
                e.shape = _kffi.cast("void *", engine_adapter.c_address(m.shape))
            k.ms, k.n = arr, len(ms)
            self._k_marbles, self._k_elems = ms, [arr[i] for i in range(len(ms))]
            self._k_arr = arr  # kept alive
        for e, m in zip(self._k_elems, ms, strict=True):
            e.volume, e.volume0, e.density = m.volume, m.volume0, m.density
            e.beta, e.viscosity, e.mag_scale = m.beta, m.viscosity, m.mag_scale
            e.force = m.needle_force
            e.penetrated, e.extracting = m.penetrated, m.extracting
            e.event = 0
        k.volume = self.volume_m3
        k.touch = 0
        return k

    def _sync_out(self) -> None:
        """The kernel's needle state back into the marbles (after a run)."""
        for e, m in zip(self._k_elems, self._k_marbles, strict=True):
            m.volume = e.volume
            m.needle_force = e.force
            m.penetrated, m.extracting = bool(e.penetrated), bool(e.extracting)
        self.volume_m3 = self._k.volume

    def _post_solve(self, on: bool) -> None:
        """pymunk's marble-needle callback (:meth:`on_post`) on or off."""
        self.bodies.space.on_collision(
            _MARBLE, _NEEDLE, post_solve=self.on_post if on else pymunk.empty_callback
        )
        self._post_off = not on

    def kernel_run(self, lib: Any, kw: Any, dt: float, n: int) -> int:
        """``fm_run`` of up to ``n`` whole steps of ``dt`` (s) with the needle's step in C
        (between :meth:`enter_kernel` and :meth:`leave_kernel`): its result (steps << 8 |
        flags; :data:`FM_NEEDLE`, :data:`FM_NEEDLE_PY` for :meth:`after_kernel`)."""
        self.enter_kernel(kw, dt)
        try:
            r = int(lib.fm_run(kw, dt, n))
        finally:
            self.leave_kernel(kw)
        return r

    def enter_kernel(self, kw: Any, dt: float) -> None:
        """Before kernel runs of steps of ``dt`` (s) with the needle's step in C: the
        marbles' needle state into ``needle.c``'s structs, ``fm_world.nd`` set on ``kw``.
        While every marble is through its shell the pressing force is not needed
        (:meth:`on_post` would do nothing), so pymunk's callback is off from then on (it costs
        a Python call a step); :meth:`kernel_ok` turns it back on."""
        k = self._sync_in()
        quiet = all(m.penetrated for m in self._k_marbles)
        if quiet != self._post_off:
            self._post_solve(not quiet)
        assert self.clock is not None  # wired by the world before any step
        self.clock.cur_dt = dt  # the step under way in the runs (on_post's)
        kw.nd = k

    def leave_kernel(self, kw: Any) -> None:
        """After :meth:`enter_kernel`'s runs: ``fm_world.nd`` cleared (the per-step paths
        leave the needle to Python), the kernel's needle state back into the marbles."""
        kw.nd = _kffi.NULL
        self._sync_out()

    def after_kernel(self, r: int, dt: float, t: float) -> int:
        """After a kernel run whose last step (of ``dt`` s, ending at ``t`` s) raised
        ``r``'s needle flags: emit the kernel's events, or do the step's needle in Python
        (:data:`FM_NEEDLE_PY`). Returns 1 for a step of Python's, else 0."""
        if r & FM_NEEDLE_PY:
            self.update(dt, t)
            return 1
        for e, m in zip(self._k_elems, self._k_marbles, strict=True):
            ev = e.event
            if not ev:
                continue
            e.event = 0
            kind = _KERNEL_EVENTS[ev]
            if ev == 1:
                m.t_pen = t
                self.events.emit(t, kind, {"id": m.id, "force_n": e.ev_value})
            else:
                self.events.emit(
                    t, kind, {"id": m.id, "volume_m3": e.ev_value, "needle_volume_m3": e.ev_needle}
                )
        return 0



# -- parameter block needle.* (see sandbox.blocks) ------------------------------------------------

from dataclasses import dataclass  # noqa: E402
from math import pi  # noqa: E402

from sandbox.params import Block, p, register_block  # noqa: E402


@register_block("needle")
@dataclass(frozen=True)
class Needle(Block):
    """The microneedle for the extract task (a static segment along x, tip towards -x).

    The default is the paper's (section 3.3.3): a pipette pulled (Sutter P-97) from
    borosilicate capillary glass of 1.6 mm outer diameter to a 20-50 um tip, which takes up
    the whole core. Its bore is a cone from ``tip_radius_m`` to the capillary's bore
    ``capillary_id_m / 2`` over ``pull_length_m``, then the capillary's straight bore up to
    ``length_m``; what it holds follows from that geometry (``mode = pipette``).
    """

    tip_x_m: float = p(
        0.04,
        "m",
        "x of the needle tip",
        "chosen: the right magnet at 180 deg presses the marble on with 1.34 uN there, above "
        "the penetration threshold; closer to it the approach runs inside its capture range",
        -10.0,
        10.0,
    )
    length_m: float = p(
        0.05,
        "m",
        "length of the needle from its tip (mode pipette: the taper plus the capillary beyond)",
        "half a 10 cm capillary (the standard length of pipette glass, e.g. Sutter's BF150-86-10"
        "): the P-97 pulls one capillary into two pipettes",
        0.0,
        1.0,
        True,
    )
    tip_radius_m: float = p(
        15e-6, "m", "inner radius of the tip", "paper: tip diameter 20-50 um", 0.0, 1e-2, True
    )
    # issue 27 item 1: the pulled pipette's geometry
    pull_length_m: float = p(
        6e-3,
        "m",
        "length of the taper from the tip to the capillary's full bore (mode pipette)",
        "chosen within the few-mm tapers a P-97 gives 20-50 um tips (Sutter's pipette cookbook: "
        "short tapers of about 3-8 mm); the uptake time grows about in proportion to it",
        0.0,
        1.0,
        True,
    )
    capillary_od_m: float = p(
        1.6e-3,
        "m",
        "outer diameter of the capillary the pipette is pulled from (the tip keeps its ratio "
        "to capillary_id_m)",
        "paper, section 3.3.3: capillary glass of 1.6 mm outer diameter",
        0.0,
        0.1,
        True,
    )
    capillary_id_m: float = p(
        0.86e-3,
        "m",
        "inner diameter of the capillary: the bore beyond the taper (mode pipette)",
        "supplier catalogue: Sutter Instrument borosilicate standard wall BF150-86-10, 0.86 mm "
        "ID (1.5 mm OD); the paper's 1.6 mm OD glass is not specified further, and the physics "
        "notes give 0.86-1.2 mm ID for 1.5-1.6 mm OD (the smallest bore: 5.8 uL per cm)",
        0.0,
        0.1,
        True,
    )
    liquid_viscosity_pa_s: float = p(
        5e-3,
        "Pa s",
        "viscosity of the ferrofluid core in the uptake (mode pipette)",
        "Ferrotec EMG 70x datasheets: below 5 mPa s (physics notes); the bound, so the uptake "
        "time is an upper estimate (it scales with the viscosity)",
        0.0,
        10.0,
        True,
    )
    liquid_surface_tension_n_m: float = p(
        0.072,
        "N/m",
        "surface tension of the ferrofluid core: capillary and Laplace pressures of the uptake, "
        "the penetration threshold (mode pipette, penetration_model laplace)",
        "water's 72 mN/m (physics notes): the EMG datasheets give none for the water-based "
        "fluid; a surfactant lowers it, which slows the uptake and lowers the threshold in "
        "proportion",
        0.0,
        1.0,
        True,
    )
    penetration_model: str = p(
        "laplace",
        "",
        "laplace: the tip breaks through when it presses harder than the core's Laplace "
        "pressure 2 gamma / R over its end face pi r_o^2 (r_o = tip_radius_m capillary_od_m / "
        "capillary_id_m); fixed: at penetration_n",
        "laplace, derived: a liquid marble is a drop of effective surface tension about the "
        "liquid's (Aussillous and Quere 2006), so a flat tip indents it once its pressure "
        "exceeds the core's, and the wetting glass then draws the liquid through the shell; "
        "0.24 uN for the defaults. No measured value exists (physics notes); fixed is the "
        "format-1/2 behaviour",
        choices=("laplace", "fixed"),
    )
    penetration_n: float = p(
        1.0e-6,
        "N",
        "contact force that breaks the powder shell (penetration_model fixed)",
        "chosen below the maximum pressing force at the tip; the wetting "
        "bound 2 pi a gamma is 4.5-11 uN (physics notes)",
        0.0,
        1.0,
        True,
    )
    mode: str = p(
        "pipette",
        "",
        "uptake law after penetration: the pulled pipette (tapered-bore Washburn law, cone "
        "then capillary, with the core's Laplace pressure), constant rate, Washburn in the "
        "bore washburn_radius_m, Washburn in a bore tapering from tip_radius_m to "
        "washburn_radius_m over length_m, or Poiseuille flow driven by a pump",
        "pipette: issue 27 (the paper's needle, section 3.3.3); the others issue 3 and physics "
        "notes (issue 17 item 9)",
        choices=("pipette", "constant", "washburn", "tapered", "poiseuille"),
    )
    rate_m3_s: float = p(
        0.5e-9,
        "m^3/s",
        "constant uptake rate (0.5 uL/s, mode constant)",
        "chosen: a 14 uL core in about 30 s",
        0.0,
        1e-3,
        True,
    )
    washburn_radius_m: float = p(
        0.1e-3,
        "m",
        "effective bore radius for the Washburn law (modes washburn, tapered, poiseuille, "
        "constant's capacity)",
        "chosen: the shank, not the 15 um tip (which would take days)",
        0.0,
        1e-2,
        True,
    )
    wetting_angle_deg: float = p(
        20.0, "deg", "contact angle of ferrofluid on glass", "physics notes", 0.0, 89.0
    )
    pump_pressure_pa: float = p(
        1000.0,
        "Pa",
        "pressure difference of the pump (mode poiseuille): Q = pi a^4 dP / (8 mu length)",
        "physics notes (Poiseuille with a pump); 1 kPa an estimate for a syringe pump",
        0.0,
        1e6,
        True,
    )
    finite_capacity: bool = p(
        True,
        "",
        "the needle holds its bore volume (mode pipette: the cone plus the capillary; "
        "tapered: the cone from tip_radius_m to washburn_radius_m; otherwise pi a^2 length, "
        "a = washburn_radius_m); uptake stops when full",
        "on: the paper's pipette holds 26.8 uL (1.2 uL in the taper), the 14.1 uL core fits; "
        "a 2 cm needle of 100 um bore holds 0.63 uL (issue 17 item 9); off is an ideal sink",
    )
    prefill_m3: float = p(
        0.0,
        "m^3",
        "liquid already in the needle before penetration (finite capacity)",
        "an empty needle",
        0.0,
        1e-3,
    )

    @property
    def tip_outer_radius_m(self) -> float:
        """Outer radius of the tip, m: a pulled pipette keeps its capillary's OD/ID ratio."""
        return self.tip_radius_m * self.capillary_od_m / self.capillary_id_m

    def penetration_threshold_n(self, marble_radius_m: float) -> float:
        """The pressing force that breaks the shell of a marble of this radius, N."""
        if self.penetration_model == "fixed":
            return self.penetration_n
        laplace_pa = 2.0 * self.liquid_surface_tension_n_m / marble_radius_m
        return laplace_pa * pi * self.tip_outer_radius_m**2
