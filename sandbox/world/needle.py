"""The needle part of the world, the microneedle: contact, penetration above the shell's
threshold, uptake of the core, extraction complete or needle full (see
:mod:`sandbox.world.world`).

The default needle is the paper's pulled pipette (``needle.mode = pipette``): its bore is a
cone from the tip radius ``a0`` to the capillary's bore ``A = capillary_id_m / 2`` over the
pull length ``lp``, then the straight capillary up to ``length_m``. It holds
:func:`~sandbox.world.capillary.pipette_volume_m3` of its length, and takes the core up by the
tapered-bore Lucas-Washburn law (:func:`~sandbox.world.capillary.pipette_fill_rate_m2_s`):
the filled column ``l`` is in Poiseuille flow, ``Q = dP / R(l)``, with
``R(l) = int_0^l 8 mu / (pi a(s)^4) ds`` (cone plus cylinder) and
``dP = 2 gamma cos(theta) / a(l) + 2 gamma / R_marble`` (the meniscus' capillary pressure and
the core's Laplace pressure pushing at the tip); the meniscus moves at ``Q / (pi a(l)^2)``.
The world integrates ``d(l^2)/dt`` (finite at ``l = 0``) by RK4 over each step, the marble's
Laplace pressure following its shrinking radius within the step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import pymunk

from sandbox.errors import ParameterError
from sandbox.world.capillary import (
    pipette_fill_rate_m2_s,
    pipette_length_m,
    pipette_volume_m3,
    poiseuille_rate_m3_s,
    tapered_fill_rate_m2_s,
    tapered_length_m,
    tapered_volume_m3,
    washburn_volume_m3,
)
from sandbox.world.units import (
    _NEEDLE,
    _TO_E,
    EXTRACTION_DONE_FRACTION,
    FORCE_FILTER_TAU_S,
    IMPULSE_UNIT_N_S,
)

if TYPE_CHECKING:
    from sandbox.params import Params
    from sandbox.world.parts import BodiesView, EventSink, StepClock


class Needle:
    """The microneedle (absent until :meth:`add`).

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

        k1 = g(s)
        k2 = g(s + 0.5 * dt * k1)
        k3 = g(s + 0.5 * dt * k2)
        k4 = g(s + dt * k3)
        s1 = s + dt * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0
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
            drive = 2.0 * gamma / (3.0 * left / (4.0 * math.pi)) ** (1.0 / 3.0)
            return pipette_fill_rate_m2_s(l_, a0, big, lp, gamma, th, mu, drive)

        k1 = g(s)
        k2 = g(s + 0.5 * dt * k1)
        k3 = g(s + 0.5 * dt * k2)
        k4 = g(s + dt * k3)
        s1 = s + dt * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0
        return pipette_volume_m3(math.sqrt(s1), a0, big, lp) - v0

    def on_post(self, arb: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        """pymunk's callback after a marble-needle contact was solved: its force, N."""
        assert self.clock is not None  # wired by the world before any step
        dt = self.clock.cur_dt
        by_shape = self.bodies.by_shape
        for s in arb.shapes:
            m = by_shape.get(s)
            if m is not None:
                j = arb.total_impulse
                m.needle_raw += math.hypot(j.x, j.y) * IMPULSE_UNIT_N_S / dt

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
