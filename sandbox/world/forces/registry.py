"""The force registry: every effect that acts on the marbles, one entry each, one interface.

Every entry is a :class:`Force`: ``name`` and ``forces_n(ctx)``, a function of one declared
context, :class:`ForceContext` (SI units, a leading members axis: a world's own step is
``members = 1``, an ensemble's lean loop hands a force all its members at once), returning
``(members, n, 2)`` values; optionally ``compiled(ctx)`` (a compiled implementation the parity
test checks bit for bit), ``reference(ctx)`` (an independent definition), ``parity_world(kernel)``
and ``per_member`` (True: called with one-member contexts only). Two kinds of entry implement it:

* **built-in effects** (:class:`BuiltinForce`, ``per_member = True``): magnetic, induced
  marble-marble, capillary, disturbance, drag law, walls, flow, drag. Each lives in its own
  module of this package with its one hot-path definition ``forces_n(ctx)`` (scalar loops: the
  same bits as the compiled kernel), its parameters, its reference and, where the compiled
  kernel computes it too, the name of its C twin (a ``.c`` file beside the module,
  ``#include``d by ``sandbox/world/kernel.c``; drag's is the step itself). The world writes
  what ``forces_n`` returns into the entry's slot of the shared struct (``fm*``, ``fc*``,
  ``fd*``...) in the order of :data:`BUILTIN`.
* **forces from outside** (usually vectorised over members and marbles): chosen in the config
  (``[forces.NAME] impl = "pkg.mod:Class"`` and the class's own parameters:
  :func:`resolve_config`), on the command line (``--force``: :func:`with_cli_forces`), offered
  by installed packages (entry points :data:`ENTRY_POINT_GROUP`: :func:`installed`) or
  registered from Python (:func:`register`). A world sums them, checked (:func:`evaluate`),
  at the predicted mid-step positions into the force the exact drag integration sees (beside
  the external force), on both backends; ``World.forces()`` reports each under its name.

``tests/world/test_force_registry.py`` is one parity test parametrised over :func:`all_forces`:
compiled against Python bit for bit, each entry against its reference, and a vectorised force's
batched rows against each member's own call. Registering or installing a force is therefore
also registering its check.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import importlib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from sandbox.errors import ConfigError, ParameterError, SandboxError, UnknownParameterError
from sandbox.params import _coerce

if TYPE_CHECKING:
    from sandbox.params import Params
    from sandbox.world.flow_field import FlowField
    from sandbox.world.world import World


class EffectState(Protocol):
    """The effects' state a world keeps from step to step (and in its snapshots)."""

    last_act: tuple[float, tuple[float, ...]] | None  # actuators the field model was set to
    flow: FlowField | None  # the surface-flow field (made on its first step)


class ForceContext:
    """What every force sees on a step, built-in or not: one declared context, SI units, with a
    leading members axis (a world's own context is ``members = 1``; an ensemble's lean loop
    hands a force one context of all its members, ``members = N``).

    A force reads it and returns its values, it does not write it (the built-ins' state in
    :attr:`state` and the built-in disturbance's and flow's draws from :attr:`rng` excepted).

    Every member
    ------------
    members : int
        The leading axis of every array below (1 for a world's own step).
    t_s, dt_s, half_s : float
        Start of the step, its length and half its length, s (the members step in lockstep).
    half_length_m, half_width_m : float
        The channel's half extents, m.
    ids, kinds : tuple
        The marbles' ids and kinds, in the world's order (the members have the same marbles).
    n : int
        Marbles per member.
    member_params : tuple of sandbox.params.Params
        Each member's parameters (a vectorised force's own constants are its own fields).

    Arrays, made on first use in a step, shape ``(members, n)``: ``x0_m``, ``y0_m`` (m, the
    positions at the start of the step), ``x_m``, ``y_m`` (m, the
    predicted mid-step positions ``x + v dt / 2`` where every force is evaluated, x clamped as
    :func:`mid_x_m` says), ``vx_m_s``, ``vy_m_s`` (m/s, start of the step), ``radius_m`` (m),
    ``volume_m3`` (m^3), ``mass_kg`` (kg); ``coil_current_a`` ``(members,)`` (A, the actual
    current) and ``magnet_angles_deg`` ``(members, n_magnets)`` (deg, actual).

    One member's world (``members = 1`` only)
    -----------------------------------------
    params : sandbox.params.Params
        The run's parameters (:attr:`cache` keeps each force's resolved constants, by its key).
    field_model, fast
        The field model (or None) and its plain-float force
        (:class:`~sandbox.magnetics.fastfield.FastDipoleForce`, the C kernel's reference; or
        None: ``field_model.marble_forces``).
    actuators : sandbox.world.actuators.Actuators
        The actual actuator values (``current_a`` in A, ``angles_deg`` in deg).
    rng : numpy.random.Generator
        The run's one generator. A force from outside draws nothing from it (it would shift
        every other effect's random numbers).
    state : EffectState
        The built-in effects' state the world keeps.
    marbles : sequence
        The marbles in the world's order: records with ``id``, ``kind``, ``x``, ``y`` (m),
        ``vx``, ``vy`` (m/s, start of the step), ``radius`` (m), ``volume`` (m^3), ``mass``
        (kg), ``magvol`` (m^3, the magnetised volume), ``sigma`` (capillary charge factor),
        ``c`` (N s/m, this step's drag coefficient), ``fdx``, ``fdy`` (N, the last step's
        disturbance); ``s`` is the same record as the kernel's struct. Read only.
    ferrofluid : sequence
        The ferrofluid marbles among them.
    bonded : container of (int, int)
        The id pairs ``(lo, hi)`` a bond holds.

    A batched context has none of these: a force that reads one declares ``per_member = True``
    (see :class:`Force`); reading one raises :class:`PerMemberError`.

    For references (a frozen context, :meth:`freeze`, made by :func:`context`)
    ---------------------------------------------------------------------------
    rng_state : dict
        The generator's state when the context was made (the step's draws follow from it).
    previous : dict of str to ndarray
        ``World.forces()`` before the step, (n, 2) per slot, N.
    applied : dict of str to ndarray
        ``World.forces()`` after the step (the slots as applied), set by :meth:`with_applied`.
    """

    members = 1

    def __init__(
        self,
        params: Params,
        field_model: Any,
        fast: Any,
        actuators: Any,
        half_length_m: float,
        half_width_m: float,
        rng: np.random.Generator,
        state: EffectState,
    ):
        self.params, self.field_model, self.fast = params, field_model, fast
        self.actuators = actuators
        self.half_length_m, self.half_width_m = half_length_m, half_width_m
        self.rng, self.state = rng, state
        self.member_params: tuple[Params, ...] = (params,)
        self.cache: dict[str, Any] = {}
        self.t_s = self.dt_s = self.half_s = 0.0
        self.marbles: Sequence[Any] = ()
        self.ferrofluid: Sequence[Any] = ()
        self.bonded: Any = ()
        self.rng_state: dict[str, Any] = {}
        self.previous: dict[str, np.ndarray] = {}
        self.applied: dict[str, np.ndarray] = {}
        self._views: dict[str, Any] = {}

    def begin_step(
        self, t_s: float, dt_s: float, marbles: Sequence[Any], ferrofluid: Sequence[Any],
        bonded: Any,
    ) -> None:
        """The entries of a step of ``dt_s`` from ``t_s`` (the arrays are made again)."""
        self.t_s, self.dt_s, self.half_s = t_s, dt_s, 0.5 * dt_s
        self.marbles, self.ferrofluid, self.bonded = marbles, ferrofluid, bonded
        self._views = {}

    def freeze(self) -> ForceContext:
        """Make every array now (a context kept past the step keeps the step's values) and
        record the generator's state."""
        for k in _VIEWS:
            getattr(self, k)
        self.rng_state = dict(copy.deepcopy(dict(self.rng.bit_generator.state)))
        return self

    def with_applied(self, applied: Mapping[str, np.ndarray]) -> ForceContext:
        """This (frozen) context with the step's slots as applied (``World.forces()`` after
        the step): what a reference that checks a step's outcome reads (drag)."""
        self.applied = {k: np.asarray(v, float) for k, v in applied.items()}
        return self

    @property
    def n(self) -> int:
        """Marbles per member."""
        return len(self.ids)

    def _view(self, key: str) -> Any:
        v = self._views.get(key)
        if v is None:
            v = self._views[key] = _VIEWS[key](self)
        return v

    ids = property(lambda self: self._view("ids"))
    x0_m = property(lambda self: self._view("x0_m"))
    y0_m = property(lambda self: self._view("y0_m"))
    kinds = property(lambda self: self._view("kinds"))
    x_m = property(lambda self: self._view("x_m"))
    y_m = property(lambda self: self._view("y_m"))
    vx_m_s = property(lambda self: self._view("vx_m_s"))
    vy_m_s = property(lambda self: self._view("vy_m_s"))
    radius_m = property(lambda self: self._view("radius_m"))
    volume_m3 = property(lambda self: self._view("volume_m3"))
    mass_kg = property(lambda self: self._view("mass_kg"))
    coil_current_a = property(lambda self: self._view("coil_current_a"))
    magnet_angles_deg = property(lambda self: self._view("magnet_angles_deg"))


class PerMemberError(ConfigError):
    """A force read one member's entry (``params``, ``rng``, ``marbles``...) of a batched
    context: it must declare ``per_member = True``. One line naming the force's entry."""


class _NotInABatch:
    """A one-member entry in a batched context: reading it is a :class:`PerMemberError`."""

    def __init__(self, entry: str, members: int):
        self._entry, self._members = entry, members

    def _fail(self, *_: Any) -> Any:
        raise PerMemberError(
            f"ctx.{self._entry} is one member's entry and this context holds {self._members} "
            "members: read the arrays (ctx.x_m ..., ctx.member_params) or declare "
            "per_member = True"
        )

    __getattr__ = __getitem__ = __iter__ = __len__ = __bool__ = __contains__ = _fail


_ABSENT: dict[int, dict[str, _NotInABatch]] = {}  # by members: the stand-ins, made once
_ONE_MEMBER = ("params", "field_model", "fast", "actuators", "rng", "state", "marbles",
               "ferrofluid", "bonded")


def batch_context(
    t_s: float,
    dt_s: float,
    half_length_m: float,
    half_width_m: float,
    ids: tuple[int, ...],
    kinds: tuple[str, ...],
    member_params: Sequence[Params],
    x0_m: np.ndarray,
    y0_m: np.ndarray,
    vx_m_s: np.ndarray,
    vy_m_s: np.ndarray,
    radius_m: np.ndarray,
    volume_m3: np.ndarray,
    mass_kg: np.ndarray,
    coil_current_a: np.ndarray,
    magnet_angles_deg: np.ndarray,
) -> ForceContext:
    """A context of ``members`` worlds stepping in lockstep from their start-of-step state
    (arrays ``(members, n)``: positions m, velocities m/s, radii m, volumes m^3, masses kg;
    the actual coil current ``(members,)`` A and magnet angles ``(members, n_magnets)`` deg).
    The mid-step positions are made here, by :func:`mid_xs_m` (the one array definition a
    world's own context uses too)."""
    ctx = ForceContext.__new__(ForceContext)
    m = int(np.shape(x0_m)[0])
    ctx.members = m
    absent = _ABSENT.get(m)
    if absent is None:
        absent = _ABSENT[m] = {e: _NotInABatch(e, m) for e in _ONE_MEMBER}
    ctx.__dict__.update(absent)
    ctx.cache = {}
    ctx.member_params = tuple(member_params)
    ctx.t_s, ctx.dt_s, ctx.half_s = t_s, dt_s, 0.5 * dt_s
    ctx.half_length_m, ctx.half_width_m = half_length_m, half_width_m
    ctx.rng_state, ctx.previous, ctx.applied = {}, {}, {}
    half = ctx.half_s
    ctx._views = {
        "ids": tuple(ids),
        "kinds": tuple(kinds),
        "x0_m": x0_m,
        "y0_m": y0_m,
        "x_m": mid_xs_m(half_length_m, x0_m, vx_m_s, radius_m, half),
        "y_m": y0_m + vy_m_s * half,
        "vx_m_s": vx_m_s,
        "vy_m_s": vy_m_s,
        "radius_m": radius_m,
        "volume_m3": volume_m3,
        "mass_kg": mass_kg,
        "coil_current_a": coil_current_a,
        "magnet_angles_deg": magnet_angles_deg,
    }
    return ctx


def stack_contexts(ctxs: Sequence[ForceContext]) -> ForceContext:
    """One batched context of several frozen one-member contexts of the same step (the
    parity test's check that a vectorised force's rows are each member's own values)."""
    c0 = ctxs[0]

    def cat(key: str) -> np.ndarray:
        return np.concatenate([np.asarray(getattr(c, key), float) for c in ctxs], axis=0)

    return batch_context(
        c0.t_s, c0.dt_s, c0.half_length_m, c0.half_width_m, c0.ids, c0.kinds,
        [c.params for c in ctxs],
        cat("x0_m"), cat("y0_m"), cat("vx_m_s"), cat("vy_m_s"), cat("radius_m"),
        cat("volume_m3"), cat("mass_kg"), cat("coil_current_a"), cat("magnet_angles_deg"),
    )


def mid_xs_m(
    half_length_m: float, x_m: np.ndarray, vx_m_s: np.ndarray, radius_m: np.ndarray,
    half_s: float,
) -> np.ndarray:
    """:func:`mid_x_m` on arrays (any shape), m: the predicted mid-step x clamped to
    ``|x| <= half_length_m - radius`` (elementwise the same bits as the scalar form)."""
    lim = half_length_m - radius_m
    return np.minimum(np.maximum(x_m + vx_m_s * half_s, -lim), lim)


def _mid_xs(c: ForceContext) -> np.ndarray:
    lim, h = c.half_length_m, c.half_s
    return np.array([[mid_x_m(lim, m.x, m.vx, m.radius, h) for m in c.marbles]], float)


# a world's own context (one member): each array from the marbles' records, (1, n); the mid-step
# x by the scalar mid_x_m (the form the built-ins' loops and the kernel's fm_mid_x use; a batched
# context takes mid_xs_m, the same bits: the parity test compares a batch's rows with these)
_VIEWS: dict[str, Callable[[ForceContext], Any]] = {
    "ids": lambda c: tuple(m.id for m in c.marbles),
    "kinds": lambda c: tuple(m.kind for m in c.marbles),
    "x0_m": lambda c: np.array([[m.x for m in c.marbles]], float),
    "y0_m": lambda c: np.array([[m.y for m in c.marbles]], float),
    "x_m": _mid_xs,
    "y_m": lambda c: np.array([[m.y + m.vy * c.half_s for m in c.marbles]], float),
    "vx_m_s": lambda c: np.array([[m.vx for m in c.marbles]], float),
    "vy_m_s": lambda c: np.array([[m.vy for m in c.marbles]], float),
    "radius_m": lambda c: np.array([[m.radius for m in c.marbles]], float),
    "volume_m3": lambda c: np.array([[m.volume for m in c.marbles]], float),
    "mass_kg": lambda c: np.array([[m.mass for m in c.marbles]], float),
    "coil_current_a": lambda c: np.array([float(c.actuators.current_a)]),
    "magnet_angles_deg": lambda c: np.array([[float(a) for a in c.actuators.angles_deg]],
                                            float).reshape(1, -1),
}


#: What a force returns: an array (or nested lists, the built-ins' scalar loops) of shape
#: ``(ctx.members, ctx.n, 2)``, one row per member and marble, or None (a built-in's "nothing
#: this step": its slot keeps its values).
Values = Any


@runtime_checkable
class Force(Protocol):
    """One force, built-in or from outside: ``name`` and ``forces_n(ctx)``.

    ``forces_n(ctx)`` is a function of the step's :class:`ForceContext` only, returning an
    array of shape ``(ctx.members, ctx.n, 2)``: ``(fx, fy)`` in N on each marble of each
    member at its mid-step position (a built-in entry whose slot is not a force says what its
    two columns are: :attr:`BuiltinForce.columns`). No clock, and no draws from the run's
    generator (they would shift every other effect's random numbers; the built-in disturbance
    and flow, whose draws are their definition, excepted). Row ``i`` must depend on member
    ``i``'s entries only, so that one call over an ensemble's members gives each member the
    bits of its run alone.

    Optional members, used when present:

    ``per_member`` (bool, default False)
        True: the force reads one world's entries (``ctx.params``, ``ctx.marbles``,
        ``ctx.rng``...) and is only called with ``members = 1`` contexts (every built-in is);
        an ensemble then steps its members one by one and says so in one line.
    ``compiled(ctx)``
        A compiled implementation of the same values (numba, cffi...), called when the world
        runs the C kernel; the parity test checks it gives the same bits (a built-in's
        compiled implementation is its C twin, :attr:`BuiltinForce.c_twin`).
    ``reference(ctx)``
        An independent definition, the same shape, that the parity test compares with, on a
        frozen context (:func:`context`: it also holds the generator's state before the step
        and ``World.forces()`` before and after it).
    ``parity_world(kernel)``
        A small world that exercises the force on ``"c"`` and ``"python"``.
    ``rtol``, ``atol_n``
        How close the reference must be.

    A dataclass's fields (but ``name``) are its parameters in the config (``[forces.NAME]``);
    a :class:`sandbox.params.Block` checks their units and ranges.
    """

    @property
    def name(self) -> str: ...

    def forces_n(self, ctx: ForceContext) -> Values: ...


#: A force's step: ``forces_n(ctx)`` -> its values (see :class:`Force`).
Apply = Callable[[ForceContext], Values]
Reference = Callable[[ForceContext], np.ndarray]


def not_evaluated(ctx: ForceContext) -> None:
    """The ``forces_n`` of a built-in entry another evaluation produces (the induced pair
    force inside the magnetic call) or that is no summed force (drag, integrated exactly by
    the stepper): nothing of its own; its reference checks its slot."""
    return None


@dataclass(frozen=True)
class BuiltinForce:
    """One built-in effect: a :class:`Force` (``name``, ``forces_n``, ``reference``,
    ``parity_world``, ``rtol``, ``atol_n``, ``per_member = True``) with where it is defined,
    its slot and how the compiled kernel computes it.

    Attributes
    ----------
    name : str
        The entry's name.
    forces_n : callable
        ``forces_n(ctx)`` with a one-member context: ``(1, n, 2)`` values (nested lists from
        the scalar loops: the same bits as the compiled kernel) that the world writes into the
        slot, or None (nothing this step: the slot keeps its values). ``magnetic``,
        ``capillary``, ``disturbance``: ``(fx, fy)`` N per marble (the magnetic force zero
        on a liquid marble; it carries the induced pair force too); ``walls``, ``flow``:
        ``(fx, fy)`` N, summed beside the external force; ``drag_law``: ``(c, Re)`` per
        marble (this step's drag coefficient N s/m, Reynolds number 1). :func:`not_evaluated`
        for ``pair_induced`` and ``drag``.
    reference : callable
        ``reference(ctx) -> (1, n, 2)`` in N from the independent definition (the field
        model's direct fields, the Cheerios law of :mod:`sandbox.world.capillary_law`...), on
        the frozen context of the step (:func:`context`, its ``applied`` slots set after the
        step); compared with the slot as applied.
    parity_world : callable
        ``parity_world(kernel) -> World`` with this effect active, for ``"c"`` and ``"python"``.
    slot : str
        The key in ``World.forces()`` it is written into.
    module : str
        The module holding its definition.
    params : tuple of str
        Its parameters (dotted names in :class:`sandbox.params.Params`).
    c_twin : str or None
        The C function (in ``<module>.c`` beside it, or ``kernel.c``) computing the same bits,
        or None (Python only).
    rtol, atol_n : float
        How close the reference must be (the hot path and the reference differ in rounding).
    wanted : callable
        ``wanted(world) -> bool``: whether the effect can act in this world at all (fixed
        for its lifetime: parameters, field model); a world skips the others.
    columns : tuple of str
        What the two values per marble are (``("fx_n", "fy_n")``, the drag law's
        ``("c_n_s_per_m", "re")``).
    """

    name: str
    forces_n: Apply
    reference: Reference
    parity_world: Callable[[str], World]
    slot: str
    module: str
    params: tuple[str, ...]
    c_twin: str | None
    rtol: float = 1e-9
    atol_n: float = 1e-18
    wanted: Callable[[World], bool] = lambda world: True
    columns: tuple[str, str] = ("fx_n", "fy_n")
    per_member: bool = True

    @property
    def evaluated(self) -> bool:
        """Whether the world calls :attr:`forces_n` (not :func:`not_evaluated`)."""
        return self.forces_n is not not_evaluated


_PLUGINS: dict[str, Force] = {}

#: The entry-point group through which an installed package offers forces by name
#: (``wind = "mypkg.wind:Wind"``), as ``fm_sandbox.scenarios`` offers scenarios.
ENTRY_POINT_GROUP = "fm_sandbox.forces"

#: Names a force cannot take: the slots of ``World.forces()`` the world fills itself.
RESERVED = ("magnetic", "capillary", "disturbance", "external", "drag")


class ForceError(SandboxError):
    """A force failed on a step: it raised, or returned a wrong shape or a non-finite value.

    One line naming the force (the CLI prints it and exits with status 2; the run's log so far
    is kept, its ``metrics.json`` says ``failed`` with this line).
    """


def _impl_key(force: object) -> str:
    """``module:qualname`` of what implements ``force`` (its class, or itself if a class)."""
    cls = force if isinstance(force, type) else type(force)
    return f"{cls.__module__}:{cls.__qualname__}"


def _check_name(name: str) -> None:
    if name in RESERVED or name in [f.name for f in builtin()]:
        raise ValueError(f"force name {name!r} is already registered (a built-in entry)")


def register(force: Force) -> Force:
    """Register ``force`` for worlds made from now on; returns it (usable as a decorator).

    Registering the same implementation (``module:qualname``) under its name again replaces
    the old one: a reloaded module registers again without an error.

    Raises
    ------
    ValueError
        The name is a built-in entry's, or another implementation's.
    TypeError
        ``force`` has no ``name`` and ``forces_n(ctx)``.
    """
    if not isinstance(force, Force):
        raise TypeError(
            f"{force!r}: a force needs a name and forces_n(ctx) -> (members, n, 2) array in N"
        )
    name = str(force.name)
    _check_name(name)
    old = _PLUGINS.get(name)
    if old is not None and _impl_key(old) != _impl_key(force):
        raise ValueError(f"force name {name!r} is already registered (by {_impl_key(old)})")
    _PLUGINS[name] = force
    return force


def unregister(name: str) -> None:
    """Remove a registered force (worlds already made keep it)."""
    _PLUGINS.pop(name, None)


@contextlib.contextmanager
def registered(force: Force) -> Iterator[Force]:
    """``with registered(f): ...``: ``f`` is registered inside the block only."""
    register(force)
    try:
        yield force
    finally:
        unregister(force.name)


# ------------------------------------------------------------------ forces in the config


class _Named:
    """A configured force under its table's name (``[forces.NAME]``), the object's own
    attributes (``reference``, ``parity_world``...) passed through."""

    def __init__(self, name: str, impl: str, force: Any, values: Mapping[str, Any]):
        self.name, self.impl, self.force = name, impl, force
        self.forces_n = force.forces_n
        # what makes two members' forces one (an ensemble calls it once for both)
        self.key = (name, impl, tuple(sorted((k, repr(v)) for k, v in values.items())))

    def __getattr__(self, attr: str) -> Any:
        return getattr(self.force, attr)

    def __repr__(self) -> str:
        return f"<force {self.name!r} = {self.impl}>"


def installed() -> dict[str, str]:
    """Forces offered by installed packages: entry point name -> ``"module:attr"``."""
    from importlib.metadata import entry_points

    return {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}


def load_impl(name: str, spec: str) -> Any:
    """The object ``"package.module:Class"`` names (a class, or a force object).

    Raises
    ------
    ConfigError
        Not of that form, not importable, or no such attribute (one line naming the force).
    """
    where = f"forces.{name}.impl = {spec!r}"
    mod, sep, attr = str(spec).partition(":")
    if not sep or not mod.strip() or not attr.strip():
        raise ConfigError(f"{where}: expected 'package.module:Class'")
    try:
        obj: Any = importlib.import_module(mod.strip())
    except Exception as e:  # any import failure is the user's module's: one line
        raise ConfigError(f"{where}: cannot import {mod.strip()} ({_first_line(e)})") from None
    for part in attr.strip().split("."):
        if not hasattr(obj, part):
            raise ConfigError(f"{where}: {mod.strip()} has no {attr.strip()}")
        obj = getattr(obj, part)
    return obj


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    first = " ".join(text.splitlines()[0].split()) if text else ""
    return f"{type(e).__name__}: {first}" if first else type(e).__name__


def _declared(impl: Any) -> dict[str, dataclasses.Field[Any]]:
    """The parameters a force class declares: its dataclass fields but ``name``."""
    if isinstance(impl, type) and dataclasses.is_dataclass(impl):
        return {f.name: f for f in dataclasses.fields(impl) if f.name != "name" and f.init}
    return {}


def _build(name: str, raw: Mapping[str, Any]) -> tuple[str, Any, dict[str, Any]]:
    """``(impl spec, force object, its every parameter)`` of ``[forces.NAME]``, validated."""
    if not name.replace("_", "a").isalnum() or not name[:1].isalpha():
        raise ConfigError(f"forces.{name}: a force's name is letters, digits, _ (a letter first)")
    try:
        _check_name(name)
    except ValueError as e:
        raise ConfigError(f"forces.{name}: {e}") from None
    if name in _PLUGINS:
        raise ConfigError(f"forces.{name}: a registered force has this name")
    if not isinstance(raw, Mapping):
        raise ConfigError(f"forces.{name}: expected a table (impl = 'package.module:Class', ...)")
    spec = raw.get("impl")
    if spec is None:
        offered = installed()
        if name not in offered:
            have = ", ".join(sorted(offered)) or "none installed"
            raise ConfigError(
                f"forces.{name}: no impl given and no installed force of that name "
                f"(entry points {ENTRY_POINT_GROUP}: {have})"
            )
        spec = offered[name]
    if not isinstance(spec, str):
        raise ConfigError(f"forces.{name}.impl = {spec!r}: expected 'package.module:Class'")
    impl = load_impl(name, spec)
    decl = _declared(impl)
    given = {k: v for k, v in raw.items() if k != "impl"}
    for k in given:
        if k not in decl:
            import difflib  # (only for the message)

            near = difflib.get_close_matches(k, list(decl), n=4, cutoff=0.5)
            raise UnknownParameterError(
                f"forces.{name}.{k}", [f"forces.{name}.{n}" for n in near] or
                [f"forces.{name}.{n}" for n in decl][:4]
            )
    values: dict[str, Any] = {}
    for k, f in decl.items():
        unit = str(dict(f.metadata or {}).get("unit", ""))
        if f.default is not dataclasses.MISSING:
            current = f.default
        elif f.default_factory is not dataclasses.MISSING:
            current = f.default_factory()
        else:
            current = None
        if k not in given:
            if current is None:
                raise ParameterError(f"forces.{name}.{k}", None, unit, "a value (no default)")
            values[k] = current
        else:
            values[k] = _coerce(f"forces.{name}.{k}", given[k], current, unit)
    try:
        if isinstance(impl, type):
            kw = dict(values)
            if dataclasses.is_dataclass(impl) and any(
                f.name == "name" and f.init for f in dataclasses.fields(impl)
            ):
                kw["name"] = name  # reported under its table's name
            force = impl(**kw)
        else:
            if values:
                raise ConfigError(f"forces.{name}: {spec} is an object, it takes no parameters")
            force = impl
    except ParameterError as e:  # the block's own range check: name it under the table
        raise ParameterError(f"forces.{name}.{e.name}", e.value, e.unit, e.allowed) from None
    except SandboxError:
        raise
    except Exception as e:
        raise ConfigError(f"forces.{name} = {spec}: cannot be made ({_first_line(e)})") from None
    if not callable(getattr(force, "forces_n", None)):
        raise ConfigError(
            f"forces.{name} = {spec}: has no forces_n(ctx) -> (members, n, 2) array in N"
        )
    plain = {k: (list(v) if isinstance(v, tuple) else v) for k, v in values.items()}
    return spec, force, plain


def resolve_config(params: Params) -> Params:
    """``params`` with its ``forces`` table checked and every force's parameters filled.

    Each ``[forces.NAME]`` entry: ``impl = "package.module:Class"`` (or none: the installed
    force of that name, :data:`ENTRY_POINT_GROUP`) and the class's own parameters (its
    dataclass fields; a :class:`sandbox.params.Block` checks units and ranges). The result is
    what ``params.json`` records, so ``--config`` replays the run with its forces.

    Raises
    ------
    ConfigError, ParameterError
        One line naming the force (and the parameter, its unit and range).
    """
    if not params.forces:
        return params
    table = {}
    for name, raw in params.forces.items():
        spec, _, values = _build(name, raw)
        table[name] = {"impl": spec, **values}
    return dataclasses.replace(params, forces=table)


def parameter(params: Params, key: str) -> tuple[Any, Mapping[str, Any]]:
    """``forces.NAME.KEY``'s value in ``params`` (resolved: :func:`resolve_config`) and its
    declared metadata (``unit``, ``lo``, ``hi``, ...), for a sweep or a Monte Carlo over it.

    Raises
    ------
    UnknownParameterError
        ``key`` is not a parameter of a force ``params`` adds.
    """
    _, name, k = (key.split(".", 2) + ["", ""])[:3]
    raw = params.forces.get(name)
    if raw is None or k == "impl" or k not in raw:
        known = [f"forces.{n}.{p}" for n, r in params.forces.items() for p in r if p != "impl"]
        import difflib  # (only for the message)

        near = difflib.get_close_matches(key, known, n=4, cutoff=0.5)
        raise UnknownParameterError(key, near)
    decl = _declared(load_impl(name, raw["impl"]))
    meta = dict(decl[k].metadata or {}) if k in decl else {}
    return raw[k], meta


def configured(params: Params) -> tuple[Force, ...]:
    """The force objects of ``params.forces`` (see :func:`resolve_config`), in table order."""
    out = []
    for name, raw in params.forces.items():
        spec, force, values = _build(name, raw)
        out.append(_Named(name, spec, force, values))
    return tuple(out)


def with_cli_forces(params: Params, specs: Sequence[str]) -> Params:
    """``--force NAME=package.module:Class`` (or ``--force NAME``: the installed force of that
    name) added to ``params.forces``; its parameters then by ``--set forces.NAME.KEY=V``."""
    if not specs:
        return params
    table = {k: dict(v) for k, v in params.forces.items()}
    for s in specs:
        name, sep, spec = str(s).partition("=")
        name = name.strip()
        if not name:
            raise ConfigError(f"--force {s!r}: expected NAME=package.module:Class or NAME")
        entry = table.setdefault(name, {})
        if sep:
            entry["impl"] = spec.strip()
    return dataclasses.replace(params, forces=table)


def plugins() -> tuple[Force, ...]:
    """The registered (non-built-in) forces, in registration order."""
    return tuple(_PLUGINS.values())


_BUILTIN: list[BuiltinForce] = []  # set once by the package (sandbox/world/forces/__init__.py)


def set_builtin(entries: Sequence[BuiltinForce]) -> None:
    """The package hands the registry its built-in entries (the entries' modules import the
    registry, so the registry does not import them)."""
    _BUILTIN[:] = list(entries)


def builtin() -> tuple[BuiltinForce, ...]:
    """The built-in effects in evaluation order (see :data:`sandbox.world.forces.BUILTIN`)."""
    return tuple(_BUILTIN)


def all_forces() -> tuple[BuiltinForce | Force, ...]:
    """Every entry: built-in effects, the registered forces, then the installed ones
    (:data:`ENTRY_POINT_GROUP`, with their default parameters)."""
    offered = {n: {"impl": v} for n, v in installed().items() if n not in _PLUGINS}
    return (*builtin(), *plugins(), *(_configured_one(n, raw) for n, raw in offered.items()))


def _configured_one(name: str, raw: Mapping[str, Any]) -> Force:
    spec, force, values = _build(name, raw)
    return _Named(name, spec, force, values)


def mid_x_m(
    half_length_m: float, x_m: float, vx_m_s: float, radius_m: float, half_s: float
) -> float:
    """x of a marble's force-evaluation point this step, m: the predicted mid-step
    ``x + vx dt / 2``, clamped to where its centre can be, ``|x| <= half_length_m - radius``.

    The end walls are the magnet housings' faces or lie before them (:func:`sandbox.checks.
    channel_half_length_m`), so no force is evaluated inside a housing or beyond an end: near a
    housing the unclamped point of a fast marble lies inside the magnet, where the force
    flips sign and throws the marble back (issue 27 item 2). Across the channel (3.6 mm, the
    field nearly uniform) the point is not clamped. The kernel's twin is ``fm_mid_x``.
    """
    lim = half_length_m - radius_m
    px = x_m + vx_m_s * half_s
    if px > lim:
        return lim
    if px < -lim:
        return -lim
    return px


_WORLD: list[type] = []  # the World class, registered by sandbox.world.world when it is made


def register_world(cls: type) -> None:
    """The world registers its class here, so the entries' parity worlds can be built without
    the forces importing the world (which imports them)."""
    _WORLD[:] = [cls]


def world_class() -> Any:
    """The registered World class (``sandbox.world`` imported: every World user has)."""
    if not _WORLD:
        raise RuntimeError("sandbox.world.forces: no World registered (import sandbox.world)")
    return _WORLD[0]


def context(world: World, dt_s: float) -> ForceContext:
    """The frozen :class:`ForceContext` of ``world``'s next step of ``dt_s`` (its arrays, the
    generator's state and ``World.forces()`` as they are now), for a reference."""
    return world.force_context(dt_s)


def batch_key(force: object) -> Any:
    """What makes the same force in two worlds one force (a configured force: its table's
    name, implementation and parameters; a registered one: the object itself)."""
    return getattr(force, "key", None) or ("object", id(force))


def is_per_member(force: object) -> bool:
    """Whether ``force`` is called with one-member contexts only (``per_member = True``)."""
    return bool(getattr(force, "per_member", False))


def evaluate(force: Force, ctx: ForceContext, compiled: bool = False) -> np.ndarray:
    """``force.forces_n(ctx)`` as a ``(ctx.members, ctx.n, 2)`` float array in N, checked.

    With ``compiled`` (the world runs the C kernel) a force's optional ``compiled(ctx)``, its
    compiled implementation (numba, cffi...), is called instead; the parity test checks that it
    gives the same bits as ``forces_n``.

    Raises
    ------
    ForceError
        The force raised, or returned another shape or a non-finite value: one line naming it.
    PerMemberError
        A force not declared ``per_member`` read a one-member entry of a batched context.
    """
    n, members = ctx.n, ctx.members
    fn = (getattr(force, "compiled", None) if compiled else None) or force.forces_n
    try:
        out = np.asarray(fn(ctx), dtype=float)
    except PerMemberError as e:
        raise PerMemberError(f"force {force.name!r}: {e}") from None
    except SandboxError as e:
        raise ForceError(f"force {force.name!r} at t = {ctx.t_s:.6g} s: {e}") from e
    except Exception as e:  # the force's own failure, whatever it is: one line naming it
        at = f"force {force.name!r} raised at t = {ctx.t_s:.6g} s"
        raise ForceError(f"{at}: {_first_line(e)}") from e
    if out.shape != (members, n, 2):
        raise ForceError(
            f"force {force.name!r} returned shape {out.shape} at t = {ctx.t_s:.6g} s: expected "
            f"({members}, {n}, 2), one (fx, fy) in N per member and marble"
        )
    if not np.isfinite(out).all():
        ok = np.isfinite(out).all(axis=2)  # (members, n)
        rows, cols = np.nonzero(~ok)
        bad = ", ".join(str(ctx.ids[j]) for j in sorted(set(cols.tolist())))
        who = "" if members == 1 else f"member {int(rows[0])}, "
        raise ForceError(
            f"force {force.name!r} returned a non-finite value at t = {ctx.t_s:.6g} s "
            f"({who}marble id {bad})"
        )
    return out


def summed(values: Iterable[np.ndarray], members: int, n: int) -> np.ndarray:
    """The forces summed beside the external force, ``(members, n, 2)`` N: zeros, then each
    force in order (the world's step and the ensemble's lean loop add the same way)."""
    total = np.zeros((members, n, 2))
    for v in values:
        total += v
    return total
