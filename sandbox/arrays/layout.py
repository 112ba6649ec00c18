"""Actuator layouts as data: which magnets and coils sit where, with their limits.

A :class:`Layout` declares its actuators (SI units throughout):

* ``[[magnet]]``: a permanent magnet (point dipole, or a finite cylinder with
  ``magnet_model = "cylinder"``), ``rotating = true`` on a servo about the channel axis x
  (angle limits and rate) or fixed at ``angle_deg``;
* ``[helmholtz]``: the large coil pair, uniform ``B = k I`` (Eq 13) or the finite loops
  (``model = "loops"``), either at a fixed current or controlled within current limits;
* ``[[coil]]``: small coils of an array (a finite loop with its axis along z, at
  ``position_m``, ``radius_m``, ``turns``, current limit and slew rate).

Every field comes from the existing source models (:mod:`sandbox.magnetics`): a layout
without small coils *is* a :class:`~sandbox.magnetics.model.FieldModel` (the world's fast,
tabulated path then applies unchanged); with small coils it is an :class:`ArrayFieldModel`,
the same model plus each coil's :func:`~sandbox.magnetics.fields.loop_field`.

The paper's Setups 1-3 are layouts of this form (:func:`layout_from_setup`, and the files
``sandbox/arrays/layouts/setup{1,2,3}.toml`` for the default parameters); they give the same
fields bit for bit as :func:`sandbox.magnetics.model.build_field_model`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sandbox.errors import ConfigError, ParameterError, check_finite, check_range
from sandbox.magnetics.fields import loop_field, numerical_gradient
from sandbox.magnetics.force import MarbleMaterial
from sandbox.magnetics.model import FieldModel, marble_forces_of
from sandbox.magnetics.sources import HelmholtzPair, PointDipole, UniformCoil

LAYOUT_DIR = Path(__file__).with_name("layouts")
MAGNET_MODELS = ("dipole", "cylinder")
COIL_MODELS = ("uniform", "loops")
#: the most a layout may hold of each kind (the rig's board drives at most 8 of each)
MAX_ACTUATORS = 16


@dataclass(frozen=True)
class Magnet:
    """A permanent magnet of a layout.

    Attributes
    ----------
    name : str
    position_m : tuple of 3 float
        Centre in m (x along the channel, y across, z up; the water surface is z = 0).
    moment_a_m2 : float
        Dipole moment in A m^2.
    rotating : bool
        On a servo about x (an actuator state) or fixed at ``angle_deg``.
    angle_deg : float
        Rest (start) angle, or the fixed magnet's angle, deg (Eq 9: 0 is the moment along +z).
    angle_min_deg, angle_max_deg : float
        Servo limits, deg, within [-360, 360].
    rate_deg_s : float
        Servo speed, deg/s (the allocator's slew limit).
    diameter_m, length_m : float
        Size of the cylinder (``magnet_model = "cylinder"``), m.
    housing_half_m : float
        Half size of its cubic housing, m (the overlap checks).
    """

    name: str
    position_m: tuple[float, float, float]
    moment_a_m2: float
    rotating: bool = True
    angle_deg: float = 0.0
    angle_min_deg: float = 0.0
    angle_max_deg: float = 180.0
    rate_deg_s: float = 300.0
    diameter_m: float = 0.02
    length_m: float = 0.01
    housing_half_m: float = 0.01


@dataclass(frozen=True)
class Helmholtz:
    """The large coil pair.

    Attributes
    ----------
    model : str
        ``"uniform"`` (``B = k I`` along z) or ``"loops"`` (two finite loops).
    k_t_per_a : float
        Field per ampere, T/A (uniform).
    radius_m, turns : float, int
        The loops' radius in m and turns per coil (loops).
    current_a : float
        The fixed current (not controlled) or the start current, A.
    controlled : bool
        An actuator state within ``[current_min_a, current_max_a]``.
    slew_a_per_s : float
        Driver slew rate, A/s.
    angle_deg : float
        The channel's tilt against the coil axis (``placement.channel_angle_deg``), deg.
    """

    name: str = "coil"
    model: str = "uniform"
    k_t_per_a: float = 1.817e-3
    radius_m: float = 0.5
    turns: int = 1010
    current_a: float = 0.0
    controlled: bool = False
    current_min_a: float = -2.0
    current_max_a: float = 2.0
    slew_a_per_s: float = 20.0
    angle_deg: float = 0.0


@dataclass(frozen=True)
class Coil:
    """A small coil of an array: a finite loop (axis along z) at ``position_m``.

    Attributes
    ----------
    position_m : tuple of 3 float
        Centre of the loop, m (its plane is z = position_m[2]).
    radius_m : float
        Loop radius, m.
    turns : int
    current_max_a : float
        Current limit, A (the current is in ``[-current_max_a, current_max_a]``).
    slew_a_per_s : float
        Driver slew rate, A/s.
    height_m : float
        Height of the winding (its housing for the overlap checks), m.
    """

    name: str
    position_m: tuple[float, float, float]
    radius_m: float
    turns: int
    current_max_a: float = 1.0
    slew_a_per_s: float = 20.0
    height_m: float = 0.002


@dataclass(frozen=True)
class Layout:
    """A set of actuators (see the module docstring)."""

    name: str
    magnets: tuple[Magnet, ...] = ()
    helmholtz: Helmholtz | None = None
    coils: tuple[Coil, ...] = ()
    magnet_model: str = "dipole"
    #: tilt of every magnet's moment out of its plane of rotation, deg (placement error)
    tilt_deg: float = 0.0
    source: str = field(default="", compare=False)

    # ------------------------------------------------------------------ states
    @property
    def rotating_flags(self) -> tuple[bool, ...]:
        """Which magnets turn on a servo (the world's ``rotating_magnets``)."""
        return tuple(m.rotating for m in self.magnets)

    @property
    def n_states(self) -> int:
        """Independent actuator states: servos, a controlled coil pair, small coils."""
        hc = 1 if (self.helmholtz is not None and self.helmholtz.controlled) else 0
        return sum(m.rotating for m in self.magnets) + hc + len(self.coils)

    def state_names(self) -> list[str]:
        """One name per actuator state, with its unit: ``magnet1_angle_deg``, ...."""
        out = [f"{m.name}_angle_deg" for m in self.magnets if m.rotating]
        if self.helmholtz is not None and self.helmholtz.controlled:
            out.append(f"{self.helmholtz.name}_current_a")
        out += [f"{c.name}_current_a" for c in self.coils]
        return out

    # ------------------------------------------------------------------ models
    def field_model(self, params: Any) -> FieldModel | ArrayFieldModel:
        """The full vector field model of the layout, with the marble law of ``params``.

        Without small coils a :class:`FieldModel` (built exactly as
        :func:`~sandbox.magnetics.model.build_field_model` builds the paper's setups), else
        an :class:`ArrayFieldModel` around one.
        """
        from sandbox.magnetics.model import _table_spec

        mk = params.marble
        material = MarbleMaterial(mk.chi, mk.demagnetisation, mk.magnetisation, mk.saturation_t)
        h = self.helmholtz
        coil: UniformCoil | HelmholtzPair
        if h is None:
            coil = UniformCoil(0.0)
        elif h.model == "uniform":
            coil = UniformCoil(h.k_t_per_a, angle_deg=h.angle_deg)
        else:
            coil = HelmholtzPair(h.radius_m, h.turns)
        if h is not None:
            coil.current_a = float(h.current_a)
        magnets = [PointDipole(np.array(m.position_m, float), m.moment_a_m2, m.angle_deg)
                   for m in self.magnets]
        backend = None
        if self.magnet_model == "cylinder" and magnets:
            from sandbox.magnetics.cylinder import CylinderBackend

            backend = CylinderBackend([m.diameter_m for m in self.magnets],
                                      [m.length_m for m in self.magnets])
        finite = backend is not None or isinstance(coil, HelmholtzPair)
        fm = FieldModel(magnets, coil, material, backend, tilt_deg=self.tilt_deg,
                        table_spec=_table_spec(params, finite))
        if not self.coils:
            return fm
        return ArrayFieldModel(fm, self.coils)


class ArrayFieldModel:
    """A :class:`FieldModel` plus an array of small coils (finite loops, axis along z).

    The coils' currents are set with :meth:`set_coil_currents` (A, one per coil); the rest
    behaves as the wrapped model. Field and Jacobian of a coil come from
    :func:`~sandbox.magnetics.fields.loop_field` (exact) and its central differences.
    """

    def __init__(self, base: FieldModel, coils: tuple[Coil, ...]):
        self.base = base
        self.coils = tuple(coils)
        self.coil_currents_a = [0.0] * len(self.coils)
        self._live: Any = None
        self.magnet_positions_m = base.magnet_positions_m
        self.material = base.material

    @property
    def n_magnets(self) -> int:
        """Number of permanent magnets."""
        return self.base.n_magnets

    def set_actuators(self, coil_current_a: float, magnet_angles_deg=()) -> None:
        """As :meth:`FieldModel.set_actuators` (the coil pair and the magnets)."""
        self.base.set_actuators(coil_current_a, magnet_angles_deg)

    def set_coil_currents(self, currents_a) -> None:
        """Currents of the small coils, A, one per coil."""
        cur = [float(v) for v in currents_a]
        if len(cur) != len(self.coils):
            raise ParameterError("coil_currents_a", tuple(cur), "A", f"{len(self.coils)} values")
        self.coil_currents_a = cur

    def bind_actuators(self, actuators: Any) -> None:
        """Take the coils' currents from ``actuators.coil_currents_a`` (the world's actual
        values, A) at every evaluation from now on, instead of :meth:`set_coil_currents`."""
        self._live = actuators

    def coil_currents(self) -> list[float]:
        """The coils' currents now, A, one per coil (the world's actual values once
        :meth:`bind_actuators` was called)."""
        return list(self._live.coil_currents_a if self._live is not None
                    else self.coil_currents_a)

    def _coil_field(self, c: Coil, current_a: float):
        def f(p: np.ndarray) -> np.ndarray:
            q = p - np.array([c.position_m[0], c.position_m[1], 0.0])
            return loop_field(q, c.radius_m, c.position_m[2], c.turns * current_a)
        return f

    def field_and_gradient(self, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Total field (n, 3) in T and Jacobian (n, 3, 3) in T/m."""
        pts = np.atleast_2d(np.asarray(points_m, float))
        B, J = self.base.field_and_gradient(pts)
        cur = self._live.coil_currents_a if self._live is not None else self.coil_currents_a
        for c, i in zip(self.coils, cur, strict=True):
            if i == 0.0:
                continue
            f = self._coil_field(c, i)
            B = B + f(pts)
            J = J + numerical_gradient(f, pts, 1e-5 * c.radius_m)
        return B, J

    def check_points(self, points_m: np.ndarray) -> None:
        """As :meth:`FieldModel.check_points` (the magnets' singular points)."""
        self.base.check_points(points_m)

    def marble_forces(self, points_m, volumes_m3, interactions: bool = False,
                      cutoff_m: float = math.inf) -> np.ndarray:
        """Eq 3 on each marble (N, shape (n, 3)), :func:`marble_forces_of` on this model."""
        return marble_forces_of(self, points_m, volumes_m3, interactions, cutoff_m)


# ---------------------------------------------------------------------- the paper's setups
def layout_from_setup(params: Any, setup: int | str) -> Layout:
    """Setup 1, 2, 3 or ``"two-marbles"`` of ``params`` as a :class:`Layout` (the plant's
    magnets, placement errors included, as :func:`~sandbox.magnetics.model.build_field_model`
    places them).

    Setup 1: a fixed magnet, the coil current controlled. Setup 2: one rotating magnet at the
    fixed current. Setup 3: two rotating magnets of half the moment, 0..90 deg (two-marbles:
    0..180 deg).
    """
    from sandbox.magnetics.model import _placed, magnet_layout

    key = 3 if setup == "two-marbles" else setup
    if key not in (1, 2, 3):
        raise ParameterError("setup", setup, "", "one of 1, 2, 3, two-marbles")
    assert isinstance(key, int)
    mg, c = params.magnets, params.coil
    pl = getattr(params, "placement", None)
    dips = _placed(params, magnet_layout(params, key))
    hi = {1: 0.0, 2: 180.0, 3: 90.0}[key] if setup != "two-marbles" else 180.0
    mags = tuple(
        Magnet(
            f"magnet{k + 1}",
            tuple(float(v) for v in d.position_m),  # type: ignore[arg-type]
            float(d.moment_a_m2),
            rotating=key != 1,
            angle_deg=float(d.angle_deg),
            angle_min_deg=0.0,
            angle_max_deg=hi,
            rate_deg_s=float(mg.servo_rate_deg_s),
            diameter_m=float(mg.diameter_m),
            # a half-moment magnet (Setup 3) is half as long (as build_field_model)
            length_m=float(mg.length_m * d.moment_a_m2 / mg.moment_a_m2),
            housing_half_m=float(mg.housing_half_m),
        )
        for k, d in enumerate(dips)
    )
    helm = Helmholtz(
        "coil", c.model, float(c.k_t_per_a), float(c.loop_radius_m), int(c.turns),
        current_a=0.0 if key == 1 else float(c.fixed_current_a), controlled=key == 1,
        current_min_a=-float(c.max_current_a), current_max_a=float(c.max_current_a),
        slew_a_per_s=float(c.slew_a_per_s),
        angle_deg=float(pl.channel_angle_deg) if pl is not None else 0.0,
    )
    name = "two-marbles" if setup == "two-marbles" else f"setup{key}"
    return Layout(name, mags, helm, (), mg.model,
                  float(pl.magnet_tilt_deg) if pl is not None else 0.0)


# ---------------------------------------------------------------------- files
_MAGNET_KEYS = {f for f in Magnet.__dataclass_fields__}
_HELM_KEYS = {f for f in Helmholtz.__dataclass_fields__}
_COIL_KEYS = {f for f in Coil.__dataclass_fields__}
_TOP_KEYS = {"name", "magnet", "helmholtz", "coil", "magnet_model", "tilt_deg"}


def _vec3(where: str, v: Any) -> tuple[float, float, float]:
    if not isinstance(v, list) or len(v) != 3:
        raise ParameterError(where, v, "m", "a list of 3 coordinates")
    return tuple(check_finite(f"{where}[{i}]", x, "m") for i, x in enumerate(v))  # type: ignore


def _entry(cls: Any, keys: set[str], where: str, tab: Any, auto_name: str) -> Any:
    if not isinstance(tab, dict):
        raise ConfigError(f"{where}: not a table")
    for k in tab:
        if k not in keys:
            raise ParameterError(f"{where}.{k}", tab[k], "", "one of " + ", ".join(sorted(keys)))
    kw = dict(tab)
    kw.setdefault("name", auto_name)
    if not isinstance(kw["name"], str) or not kw["name"]:
        raise ParameterError(f"{where}.name", kw["name"], "", "a non-empty string")
    if "position_m" in kw:
        kw["position_m"] = _vec3(f"layout.{kw['name']}.position_m", kw["position_m"])
    for k, v in kw.items():
        if k in ("name", "position_m", "model"):
            continue
        want = cls.__dataclass_fields__[k].type
        if "bool" in str(want):
            if not isinstance(v, bool):
                raise ParameterError(f"layout.{kw['name']}.{k}", v, "", "true or false")
        elif "int" in str(want) and "float" not in str(want):
            if isinstance(v, bool) or not isinstance(v, int):
                raise ParameterError(f"layout.{kw['name']}.{k}", v, "", "a whole number")
        else:
            kw[k] = check_finite(f"layout.{kw['name']}.{k}", v)
    try:
        return cls(**kw)
    except TypeError as exc:  # a required key is missing
        missing = str(exc).split("argument")[-1].strip().strip(":").strip()
        raise ConfigError(f"{where} ({kw['name']}): missing key {missing}") from None


def layout_from_dict(data: dict[str, Any], source: str = "layout") -> Layout:
    """A :class:`Layout` from a parsed TOML/JSON table (checked by :func:`check_layout`)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: not a table")
    for k in data:
        if k not in _TOP_KEYS:
            raise ParameterError(f"layout.{k}", data[k], "",
                                 "one of " + ", ".join(sorted(_TOP_KEYS)))
    mags = data.get("magnet", [])
    coils = data.get("coil", [])
    if not isinstance(mags, list) or not isinstance(coils, list):
        raise ConfigError(f"{source}: magnet and coil must be arrays of tables ([[magnet]])")
    layout = Layout(
        str(data.get("name", Path(source).stem)),
        tuple(_entry(Magnet, _MAGNET_KEYS, f"layout.magnet[{i}]", t, f"magnet{i + 1}")
              for i, t in enumerate(mags)),
        _entry(Helmholtz, _HELM_KEYS, "layout.helmholtz", data["helmholtz"], "coil")
        if "helmholtz" in data else None,
        tuple(_entry(Coil, _COIL_KEYS, f"layout.coil[{i}]", t, f"coil{i + 1}")
              for i, t in enumerate(coils)),
        str(data.get("magnet_model", "dipole")),
        check_finite("layout.tilt_deg", data.get("tilt_deg", 0.0), "deg"),
        source,
    )
    return layout


def load_layout(path_or_name: str | Path) -> Layout:
    """Read a layout file (TOML), or a built-in layout by name (``setup1``, ``setup2``,
    ``setup3``, ``two-marbles``, ``three-marbles``, ``three-marbles-designed``,
    ``three-marbles-coil``: the files in
    ``sandbox/arrays/layouts/``)."""
    from sandbox.errors import parse_tree, read_text_file

    p = Path(path_or_name)
    if not p.suffix and not p.exists():
        builtin = LAYOUT_DIR / f"{p.name}.toml"
        if builtin.exists():
            p = builtin
        else:
            names = ", ".join(sorted(f.stem for f in LAYOUT_DIR.glob("*.toml")))
            raise ParameterError("LAYOUT", str(path_or_name), "",
                                 f"a .toml file or one of {names}")
    text = read_text_file(p, "layout")
    return layout_from_dict(parse_tree(text, "toml", str(p)), str(p))


def dump_layout(layout: Layout) -> str:
    """The layout as TOML text (:func:`load_layout` reads it back to an equal layout)."""
    def val(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, tuple | list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    lines = [f"name = {val(layout.name)}", f"magnet_model = {val(layout.magnet_model)}",
             f"tilt_deg = {val(layout.tilt_deg)}", ""]
    for m in layout.magnets:
        lines.append("[[magnet]]")
        lines += [f"{k} = {val(getattr(m, k))}" for k in Magnet.__dataclass_fields__]
        lines.append("")
    if layout.helmholtz is not None:
        lines.append("[helmholtz]")
        lines += [f"{k} = {val(getattr(layout.helmholtz, k))}"
                  for k in Helmholtz.__dataclass_fields__]
        lines.append("")
    for c in layout.coils:
        lines.append("[[coil]]")
        lines += [f"{k} = {val(getattr(c, k))}" for k in Coil.__dataclass_fields__]
        lines.append("")
    return "\n".join(lines)


# ---------------------------------------------------------------------- checks
def _boxes_overlap(a: tuple[tuple[float, float], ...], b: tuple[tuple[float, float], ...]):
    """Open boxes (per axis ``(lo, hi)``) overlap: touching faces do not count."""
    return all(lo1 < hi2 and lo2 < hi1 for (lo1, hi1), (lo2, hi2) in zip(a, b, strict=True))


def _box(layout_item: Magnet | Coil) -> tuple[tuple[float, float], ...]:
    x, y, z = layout_item.position_m
    if isinstance(layout_item, Magnet):
        h = layout_item.housing_half_m
        return ((x - h, x + h), (y - h, y + h), (z - h, z + h))
    r, hz = layout_item.radius_m, 0.5 * layout_item.height_m
    return ((x - r, x + r), (y - r, y + r), (z - hz, z + hz))


def check_layout(layout: Layout, params: Any, n_marbles: int | None = None) -> Layout:
    """Refuse a bad layout with a one-line :class:`ParameterError` naming the actuator and key.

    Checks: every limit in range; no housing or winding inside the channel (the box
    ``|x| <= channel.half_length_m``, ``|y| <= channel.width_m / 2`` at the water surface,
    z in ``[-channel depth, 0]`` taken as ``[-2 mm, 0]``... the marble's plane z = 0 is what
    matters: a box that spans z = 0 over the channel's footprint overlaps it); no two
    actuators overlapping each other; and, with ``n_marbles``, at least as many independent
    actuator states as marbles. Returns the layout.
    """
    if layout.magnet_model not in MAGNET_MODELS:
        raise ParameterError("layout.magnet_model", layout.magnet_model, "",
                             " or ".join(MAGNET_MODELS))
    check_range("layout.tilt_deg", layout.tilt_deg, "deg", -45.0, 45.0)
    n_act = len(layout.magnets) + len(layout.coils)
    if n_act > MAX_ACTUATORS:
        raise ParameterError("layout.magnet + layout.coil", n_act, "", f"<= {MAX_ACTUATORS}")
    names = [m.name for m in layout.magnets] + [c.name for c in layout.coils]
    if layout.helmholtz is not None:
        names.append(layout.helmholtz.name)
    for nm in names:
        if names.count(nm) > 1:
            raise ParameterError(f"layout.{nm}.name", nm, "", "a name used by one actuator only")
    for m in layout.magnets:
        w = f"layout.{m.name}"
        check_range(f"{w}.moment_a_m2", m.moment_a_m2, "A m^2", 0.0, 100.0, lo_open=True)
        check_range(f"{w}.angle_min_deg", m.angle_min_deg, "deg", -360.0, 360.0)
        check_range(f"{w}.angle_max_deg", m.angle_max_deg, "deg", m.angle_min_deg, 360.0)
        if m.rotating and not m.angle_min_deg <= m.angle_deg <= m.angle_max_deg:
            raise ParameterError(f"{w}.angle_deg", m.angle_deg, "deg",
                                 f"[{m.angle_min_deg:g}, {m.angle_max_deg:g}] (its limits)")
        check_range(f"{w}.rate_deg_s", m.rate_deg_s, "deg/s", 0.0, 1e5, lo_open=True)
        check_range(f"{w}.diameter_m", m.diameter_m, "m", 0.0, 1.0, lo_open=True)
        check_range(f"{w}.length_m", m.length_m, "m", 0.0, 1.0, lo_open=True)
        check_range(f"{w}.housing_half_m", m.housing_half_m, "m", 0.0, 1.0, lo_open=True)
        if m.housing_half_m < 0.5 * max(m.diameter_m, m.length_m) * (1 - 1e-12):
            raise ParameterError(f"{w}.housing_half_m", m.housing_half_m, "m",
                                 f">= {0.5 * max(m.diameter_m, m.length_m):g} (the magnet fits)")
    h = layout.helmholtz
    if h is not None:
        w = f"layout.{h.name}"
        if h.model not in COIL_MODELS:
            raise ParameterError(f"{w}.model", h.model, "", " or ".join(COIL_MODELS))
        check_range(f"{w}.k_t_per_a", h.k_t_per_a, "T/A", 0.0, 1.0)
        check_range(f"{w}.radius_m", h.radius_m, "m", 0.0, 10.0, lo_open=True)
        check_range(f"{w}.turns", h.turns, "", 1, 1e6)
        check_range(f"{w}.current_max_a", h.current_max_a, "A", -50.0, 50.0)
        check_range(f"{w}.current_min_a", h.current_min_a, "A", -50.0, h.current_max_a)
        lo, hi = (h.current_min_a, h.current_max_a) if h.controlled else (-50.0, 50.0)
        check_range(f"{w}.current_a", h.current_a, "A", lo, hi)
        check_range(f"{w}.slew_a_per_s", h.slew_a_per_s, "A/s", 0.0, 1e6, lo_open=True)
    for c in layout.coils:
        w = f"layout.{c.name}"
        check_range(f"{w}.radius_m", c.radius_m, "m", 0.0, 1.0, lo_open=True)
        check_range(f"{w}.turns", c.turns, "", 1, 1e5)
        check_range(f"{w}.current_max_a", c.current_max_a, "A", 0.0, 50.0, lo_open=True)
        check_range(f"{w}.slew_a_per_s", c.slew_a_per_s, "A/s", 0.0, 1e6, lo_open=True)
        check_range(f"{w}.height_m", c.height_m, "m", 0.0, 1.0, lo_open=True)
    # the channel: its footprint at the water surface (the marbles' plane)
    from sandbox.checks import channel_half_length_m

    # the channel the world builds (placement errors may move its ends to a housing's face)
    hl, hw = channel_half_length_m(params)[0], params.channel.width_m / 2
    chan = ((-hl, hl), (-hw, hw), (-1e-3, 1e-3))
    items: list[Magnet | Coil] = [*layout.magnets, *layout.coils]
    for it in items:
        if _boxes_overlap(_box(it), chan):
            key = "housing_half_m" if isinstance(it, Magnet) else "radius_m"
            raise ParameterError(
                f"layout.{it.name}.position_m", it.position_m, "",
                "a position clear of the channel", hint=f"its {key} box reaches into the channel "
                f"|x| <= {hl:g} m, |y| <= {hw:g} m at the water surface")
    for i, a in enumerate(items):
        for b in items[i + 1:]:
            if _boxes_overlap(_box(a), _box(b)):
                raise ParameterError(f"layout.{b.name}.position_m", b.position_m, "",
                                     f"a position clear of {a.name}",
                                     hint="their housings overlap")
    if n_marbles is not None and layout.n_states < n_marbles:
        raise ParameterError(
            "--marbles", n_marbles, "",
            f"<= {layout.n_states} (layout {layout.name!r} has {layout.n_states} independent "
            "actuator states: servos, a controlled coil pair, small coils)")
    return layout
