"""The bodies part of the world: the per-marble state (a cffi struct shared with the kernel),
the pool they float in (walls, housings), adding and validating marbles, volume changes, the
marbles' true state; and the world's event log (:class:`Events`).

:class:`Bodies` owns the marbles and the pymunk space; the other parts reach them through
:class:`sandbox.world.parts.BodiesView` (``marbles``, ``by_id``, ``by_shape``, ``space``,
``set_volume``) and it asks them only what :class:`sandbox.world.parts.Clearance` declares.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import pymunk

from sandbox.errors import ParameterError, UnknownParameterError, check_finite
from sandbox.physics import (
    drag_coefficient_n_s_per_m,
    effective_susceptibility,
    sphere_radius_m,
)
from sandbox.world import engine_adapter
from sandbox.world.capillary_law import sigma
from sandbox.world.kernel import ffi as _kffi
from sandbox.world.units import (
    _HOUSING,
    _MARBLE,
    _TO_E,
    _WALL,
    COLLISION_SLOP_M,
    DT_MAX_S,
    DT_RELAX_FRACTION,
    M_UNIT_KG,
)

if TYPE_CHECKING:
    from sandbox.params import Params
    from sandbox.world.parts import Clearance

FERROFLUID = "ferrofluid"
LIQUID = "liquid"


@dataclass(frozen=True)
class Event:
    """Something that happened in the world.

    ``kind`` is one of ``"attach"``, ``"detach"``, ``"captured"``, ``"penetrate"``,
    ``"extraction_complete"``; ``data`` holds the marble id(s) and figures (SI units in keys).
    """

    t_s: float
    kind: str
    data: dict[str, Any] = field(default_factory=dict)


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


class _Hot:
    """A float field of the marble's struct ``s``, read and written as a marble attribute."""

    __slots__ = ("name",)

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, obj: Any, owner: type | None = None) -> float:
        v: float = getattr(obj.s, self.name)
        return v

    def __set__(self, obj: Any, value: float) -> None:
        setattr(obj.s, self.name, value)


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
        "ext_x",
        "ext_y",
    )

    # the slots (types for readers and mypy; units SI)
    id: int
    kind: str  # FERROFLUID or LIQUID
    body: pymunk.Body
    shape: pymunk.Circle
    cpb: Any  # the body's Chipmunk handle (engine_adapter.body_handle) or None
    s: Any  # the cffi struct fm_marble (kernel.c) holding the hot fields
    volume: float  # m^3
    volume0: float  # m^3, at creation
    density: float  # kg/m^3
    beta: float
    viscosity: float  # Pa s
    chi_eff: float
    mag_scale: float  # chi_eff / chi_eff of params.marble
    needle_raw: float  # N, this step's needle contact force
    needle_force: float  # N, filtered
    penetrated: bool
    extracting: bool
    t_pen: float  # s
    ext_x: float  # N
    ext_y: float  # N
    # the hot fields: descriptors over ``s`` (engine units for px, py)
    x = _Hot()
    y = _Hot()
    px = _Hot()
    py = _Hot()
    vx = _Hot()
    vy = _Hot()
    vmx = _Hot()
    vmy = _Hot()
    fmx = _Hot()
    fmy = _Hot()
    fcx = _Hot()
    fcy = _Hot()
    fdx = _Hot()
    fdy = _Hot()
    fex = _Hot()
    fey = _Hot()
    c = _Hot()
    mass = _Hot()
    radius = _Hot()
    magvol = _Hot()
    decay = _Hot()
    meanfac = _Hot()
    dt_cache = _Hot()
    sigma = _Hot()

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
        self.ext_x = self.ext_y = 0.0  # set_external_force's force, N (fex holds the sum)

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


assert all(isinstance(_Marble.__dict__[k], _Hot) for k in _HOT)
_MARBLE_STATE = tuple(k for k in _Marble.__slots__ if k not in ("body", "shape", "cpb", "s")) + (
    *_HOT,
    "captured",
)


def check_dt(dt: float, bound: float) -> float:
    """``dt`` (s) as a float in ``(0, bound]``, else :class:`ParameterError` on ``sim.dt_s``."""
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


class Events:
    """The world's event log: every part appends through :meth:`emit`, the plant pops."""

    __slots__ = ("log", "popped")

    def __init__(self) -> None:
        self.log: list[Event] = []
        self.popped = 0  # how many :meth:`pop` has handed out

    def emit(self, t_s: float, kind: str, data: dict[str, Any]) -> None:
        """Record event ``kind`` at ``t_s`` (s) with its figures ``data``."""
        self.log.append(Event(t_s, kind, data))

    def pop(self) -> list[Event]:
        """Events since the last call."""
        new = self.log[self.popped :]
        self.popped = len(self.log)
        return new


def make_pool(
    params: Params,
    half_width_m: float,
    half_length_m: float,
    housing_half_x_m: float,
    magnet_positions_m: Any,
) -> tuple[pymunk.Space, list[tuple[int, pymunk.Poly]]]:
    """The pymunk space of the pool: no gravity, the four walls, a static box per magnet
    housing (half sizes ``housing_half_x_m`` along x, ``magnets.housing_half_m`` across)."""
    s = pymunk.Space()
    s.gravity = (0.0, 0.0)
    s.damping = 1.0
    s.collision_slop = COLLISION_SLOP_M * _TO_E
    sb = s.static_body
    hw, hl = half_width_m * _TO_E, half_length_m * _TO_E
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
    h = params.magnets.housing_half_m * _TO_E
    hx = housing_half_x_m * _TO_E  # the tilted mount's section (checks.housing_half_x_m)
    housings = []
    for k, pos in enumerate(magnet_positions_m):
        cx, cy = pos[0] * _TO_E, pos[1] * _TO_E
        box = pymunk.Poly(
            sb, [(cx - hx, cy - h), (cx + hx, cy - h), (cx + hx, cy + h), (cx - hx, cy + h)]
        )
        box.collision_type = _HOUSING
        box.friction = 0.0
        box.elasticity = 0.0
        housings.append((k, box))
        s.add(box)
    return s, housings


def _nothing(*_: Any) -> None:
    """The default listener: nobody to tell."""


class Bodies:
    """The marbles of a world and the space they move in.

    Parameters
    ----------
    params : Params
    space : pymunk.Space
        The pool (:func:`make_pool`).
    rng : numpy.random.Generator
        The run's generator (a new marble's first disturbance sample).
    half_width_m, half_length_m : float
        The channel's half extents, m.
    dt_s : float
        The physics step, s (a new marble must allow it).
    disturbance_std_n : float
        ``disturbance.force_std_n``: a new marble starts with a sample of it, N.

    The world wires three listeners: ``clearance`` (is a point clear of the needle),
    ``on_resize(marble)`` (after a volume change; the bonds resize their joints) and
    ``on_change()`` (after a marble was added; the backend rebinds).
    """

    def __init__(
        self,
        params: Params,
        space: pymunk.Space,
        rng: np.random.Generator,
        half_width_m: float,
        half_length_m: float,
        dt_s: float,
        disturbance_std_n: float,
    ) -> None:
        self.params = params
        self.space = space
        self.rng = rng
        self.half_width_m = half_width_m
        self.half_length_m = half_length_m
        self.dt_s = dt_s
        self.disturbance_std_n = disturbance_std_n
        self.marbles: list[_Marble] = []  # creation (id) order
        self.by_id: dict[int, _Marble] = {}
        self.by_shape: dict[pymunk.Shape, _Marble] = {}
        self.fms: list[_Marble] = []  # the ferrofluid ones
        self.next_id = 0
        self.clearance: Clearance | None = None
        self.on_resize: Callable[[_Marble], None] = _nothing
        self.on_change: Callable[[], None] = _nothing

    def dt_max_s(self) -> float:
        """Largest allowed physics step in s: ``min(0.01, 0.1 * min m/c)`` over the marbles."""
        b = DT_MAX_S
        for m in self.marbles:
            b = min(b, DT_RELAX_FRACTION * m.mass / m.c)
        return b

    def add(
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
        """Add a marble of ``kind`` from parameter ``block`` (named ``prefix``) with
        ``overrides``, at ``(x_m, y_m)`` moving at ``(vx_m_s, vy_m_s)``; returns its id."""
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
        for name, given, v, half in (("y_m", y_m, y, hw), ("x_m", x_m, x, hl)):
            if abs(v) + r > half + eps:
                raise ParameterError(name, given, "m", f"[{-(half - r):.6g}, {half - r:.6g}]",
                                     hint="marble outside the channel")
        for o in self.marbles:
            d = math.hypot(o.x - x, o.y - y)
            if d < o.radius + r - eps:
                raise ParameterError(
                    "x_m",
                    x_m,
                    "m",
                    f"a centre >= {o.radius + r:.6g} from marble {o.id}",
                    hint=f"overlaps marble {o.id} at x = {o.x:.6g} m",
                )
        cl = self.clearance
        if cl is not None and cl.present and cl.dist_m(x, y) < r:
            raise ParameterError(
                "x_m",
                x_m,
                "m",
                "a marble clear of the needle",
                hint="the needle would be inside the marble",
            )
        if not m.c > 0.0 or not m.mass > 0.0:  # in range but so small that c or m underflows
            tiny = [(k, u, v) for k, u, v in (("volume_m3", "m^3", m.volume), ("beta", "1", m.beta),
                                              ("viscosity_pa_s", "Pa s", m.viscosity))
                    if v < 1e-200] or [("beta", "1", m.beta)]
            k, u, v = tiny[0]
            raise ParameterError(
                f"{prefix}.{k}", v, u,
                hint=f"too small: drag 6 pi beta R mu {m.c:.3g} N s/m, mass {m.mass:.3g} kg",
            )
        bound = min(self.dt_max_s(), DT_RELAX_FRACTION * m.mass / m.c)
        check_dt(self.dt_s, bound)
        m.id = self.next_id
        self.next_id += 1
        body = pymunk.Body(m.mass / M_UNIT_KG, math.inf)
        body.position = (x * _TO_E, y * _TO_E)
        body.velocity = (vx * _TO_E, vy * _TO_E)
        shape = pymunk.Circle(body, r * _TO_E)
        shape.collision_type = _MARBLE
        shape.friction = 0.0
        shape.elasticity = 0.0
        self.space.add(body, shape)
        m.body, m.shape = body, shape
        m.cpb = engine_adapter.body_handle(body)
        m.x, m.y, m.vx, m.vy = x, y, vx, vy
        m.px, m.py = body.position
        std = self.disturbance_std_n
        if std > 0.0:
            e = self.rng.standard_normal(2)
            m.fdx, m.fdy = float(e[0]) * std, float(e[1]) * std
        self.marbles.append(m)
        self.by_id[m.id] = m
        self.by_shape[shape] = m
        if kind == FERROFLUID:
            self.fms.append(m)
        self.on_change()
        return m.id

    def set_external_force(self, marble_id: int, fx_n: float, fy_n: float = 0.0) -> None:
        """Apply a constant extra force (N) to a marble from now on (0, 0 to remove)."""
        m = self.marble(marble_id)
        m.fex = m.ext_x = check_finite("fx_n", fx_n, "N")
        m.fey = m.ext_y = check_finite("fy_n", fy_n, "N")

    def marble(self, marble_id: int) -> _Marble:
        """The marble of id ``marble_id`` (a :class:`ParameterError` naming the ids if none)."""
        try:
            return self.by_id[marble_id]
        except KeyError:
            raise ParameterError(
                "marble_id", marble_id, "", f"one of {sorted(self.by_id)}"
            ) from None

    def set_volume(self, m: _Marble, v: float) -> None:
        """Marble ``m`` now holds ``v`` m^3: its radius, mass, drag, body and shape follow."""
        m.set_volume(v)
        m.body.mass = m.mass / M_UNIT_KG
        m.shape.unsafe_set_radius(m.radius * _TO_E)
        self.on_resize(m)

    @property
    def ids(self) -> list[int]:
        """Ids of all marbles in creation order."""
        return [m.id for m in self.marbles]

    def state(self) -> dict[str, Any]:
        """The marbles' true state, arrays in id order (SI units in the keys)."""
        ms = self.marbles
        return {
            "id": np.array([m.id for m in ms], int),
            "kind": [m.kind for m in ms],
            "x_m": np.array([m.x for m in ms]),
            "y_m": np.array([m.y for m in ms]),
            "vx_m_s": np.array([m.vx for m in ms]),
            "vy_m_s": np.array([m.vy for m in ms]),
            "volume_m3": np.array([m.volume for m in ms]),
            "radius_m": np.array([m.radius for m in ms]),
            "mass_kg": np.array([m.mass for m in ms]),
            "needle_force_n": np.array([m.needle_force for m in ms]),
            "penetrated": np.array([m.penetrated for m in ms], bool),
        }

    def snapshot(self) -> dict[str, Any]:
        """The marbles as plain values (see :meth:`restore`)."""
        return {
            "marbles": {m.id: {k: getattr(m, k) for k in _MARBLE_STATE} for m in self.marbles},
            "order": [m.id for m in self.marbles],
            "next_id": self.next_id,
        }

    def restore(self, snap: dict[str, Any]) -> None:
        """Back to :meth:`snapshot` ``snap``: later marbles leave the space, the others get
        their values, bodies and shapes back."""
        keep = set(snap["order"])
        for m in list(self.marbles):
            if m.id not in keep:
                self.space.remove(m.body, m.shape)
                del self.by_id[m.id]
                del self.by_shape[m.shape]
        self.marbles[:] = [self.by_id[i] for i in snap["order"]]
        self.fms[:] = [m for m in self.marbles if m.kind == FERROFLUID]
        self.next_id = snap["next_id"]
        for i, vals in snap["marbles"].items():
            m = self.by_id[i]
            for k, v in vals.items():
                setattr(m, k, v)
            m.body.mass = m.mass / M_UNIT_KG
            m.shape.unsafe_set_radius(m.radius * _TO_E)
            m.body.position = (m.px, m.py)
            m.body.velocity = (m.vx * _TO_E, m.vy * _TO_E)

    def reindex(self) -> None:
        """Tell the space the marbles' shapes moved (after a restore)."""
        for m in self.marbles:
            self.space.reindex_shapes_for_body(m.body)


# -- parameter blocks marble.* and liquid.* (see sandbox.blocks) ----------------------------------

from dataclasses import dataclass  # noqa: E402
from math import pi  # noqa: E402

from sandbox import physics  # noqa: E402
from sandbox.params import Block, p, register_block  # noqa: E402


@register_block("marble")
@dataclass(frozen=True)
class FerrofluidMarble(Block):
    """The ferrofluid marble (FM): a ferrofluid droplet coated in hydrophobic powder."""

    volume_m3: float = p(
        4.0 / 3.0 * pi * 1.5e-3**3,
        "m^3",
        "liquid volume of the marble (14.1 uL, radius 1.5 mm)",
        "physics notes, reference parameter set (R = 1.5 mm)",
        0.0,
        1e-6,
        True,
    )
    density_kg_m3: float = p(
        1200.0,
        "kg/m^3",
        "density of the ferrofluid core",
        "physics notes: EMG 70x datasheets 1100-1290",
        100.0,
        20000.0,
    )
    chi: float = p(
        1.5,
        "1",
        "intrinsic SI volume susceptibility chi0 of the ferrofluid",
        "EMG 707 datasheet 1.51 (physics notes); gives chi_eff = 1.0",
        0.0,
        100.0,
    )
    demagnetisation: bool = p(
        True, "", "use chi_eff = 3 chi / (3 + chi) for a sphere", "physics notes, Eq 3 check"
    )
    magnetisation: str = p(
        "langevin",
        "",
        "Langevin saturation M = Ms L(3 chi0 H_in / Ms) with the sphere's demagnetisation "
        "(H_in = H0 - M/3, solved self-consistently; chi_eff at low field), or linear "
        "M = chi_eff H0",
        "Rosensweig, Ferrohydrodynamics (1985) ch. 2 (Langevin law of a dilute ferrofluid); "
        "sphere factor N = 1/3; physics notes: M/M_linear 0.99 at 2 mT, 0.92 at 5 mT, 0.75 at "
        "10 mT, 0.47 at 20 mT with EMG 707's chi0 and Ms; issue 17 item 4 (on by default, "
        "linear overstates the force 19.5x at 0.21 T near a magnet)",
        choices=("linear", "langevin"),
    )
    saturation_t: float = p(
        0.011,
        "T",
        "saturation magnetisation mu0 Ms (Langevin law)",
        "EMG 707 datasheet 11 mT (physics notes)",
        0.0,
        2.0,
        True,
    )
    beta: float = p(
        1.0,
        "1",
        "friction correction factor of Eq 2",
        "physics notes reference set; measured values vary (Ooi 2016)",
        0.0,
        1e4,
        True,
    )
    viscosity_pa_s: float = p(
        1.0e-3,
        "Pa s",
        "dynamic viscosity mu of Eq 2",
        "water, 1.0 mPa s (physics notes)",
        0.0,
        10.0,
        True,
    )
    contact_angle_deg: float = p(
        150.0,
        "deg",
        "apparent contact angle with the water (capillarity)",
        "physics notes, Cheerios figures (theta = 150 deg)",
        90.0,
        180.0,
    )

    @property
    def radius_m(self) -> float:
        """Radius of the spherical marble in m."""
        return round(physics.sphere_radius_m(self.volume_m3), 15)

    @property
    def mass_kg(self) -> float:
        """Mass in kg."""
        return self.density_kg_m3 * self.volume_m3

    @property
    def chi_eff(self) -> float:
        """Effective susceptibility (demagnetising factor 1/3 when switched on)."""
        return physics.effective_susceptibility(self.chi, self.demagnetisation)

    @property
    def drag_n_s_per_m(self) -> float:
        """Drag coefficient c = 6 pi beta R mu of Eq 2, in N s / m."""
        return physics.drag_coefficient_n_s_per_m(self.beta, self.radius_m, self.viscosity_pa_s)


@register_block("liquid")
@dataclass(frozen=True)
class LiquidMarble(Block):
    """A non-magnetic liquid marble (water in PTFE powder) for the carry task."""

    volume_m3: float = p(
        4.0 / 3.0 * pi * 1.5e-3**3,
        "m^3",
        "volume (14.1 uL, R = 1.5 mm)",
        "chosen equal to the FM, as in Fig 10a",
        0.0,
        1e-6,
        True,
    )
    density_kg_m3: float = p(998.0, "kg/m^3", "density (water core)", "water", 100.0, 20000.0)
    beta: float = p(1.0, "1", "friction correction factor", "same as the FM", 0.0, 1e4, True)
    viscosity_pa_s: float = p(1.0e-3, "Pa s", "viscosity in Eq 2", "water", 0.0, 10.0, True)
    contact_angle_deg: float = p(
        150.0,
        "deg",
        "apparent contact angle with the water",
        "physics notes (PTFE-coated marble)",
        90.0,
        180.0,
    )
