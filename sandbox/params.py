"""Parameters: the block machinery, the registry of blocks and the tree of a run.

Every parameter is a field of a frozen dataclass *block*; its metadata holds the unit, the
allowed range, a one-line description and where the default comes from (:func:`p`). Each
block is declared beside the code that reads it (``walls.*`` at the end of
``sandbox/world/forces/walls.py``, ...) and registered with :func:`register_block`;
``sandbox/blocks.py`` lists every owner. A whole run is described by one :class:`Params` tree
of the registered blocks, addressed with dotted keys (``marble.volume_m3``), loadable from
TOML or JSON, overridable with ``key=value`` strings, and dumped to ``params.json`` so a run
can be reproduced bit for bit.

The defaults are chosen together (see ``docs/parameters.md``): with them the paper's
trajectory ``x_d = 3 sin(2 pi t / 50) cm`` is feasible in all three setups within the paper's
actuator ranges, and no magnet captures the marble inside its crossover distance.

Examples
--------
>>> p = default_params()
>>> p.marble.radius_m
0.0015
>>> q = override(p, {"coil.fixed_current_a": "1.2"})
>>> q.coil.fixed_current_a
1.2
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from sandbox._version import __version__
from sandbox.errors import ConfigError, ParameterError, UnknownParameterError, describe_range

if TYPE_CHECKING:  # the blocks' owners are above this layer: imported for the type checker only
    from sandbox.control.controller import Control as Control
    from sandbox.control.observer import ObserverBlock as Observer
    from sandbox.magnetics.fieldtable import FieldTable as FieldTable
    from sandbox.magnetics.model import Coil as Coil
    from sandbox.magnetics.model import Magnets as Magnets
    from sandbox.magnetics.model import Placement as Placement
    from sandbox.world.actuators import ActuatorErrors as ActuatorErrors
    from sandbox.world.bodies import FerrofluidMarble as FerrofluidMarble
    from sandbox.world.bodies import LiquidMarble as LiquidMarble
    from sandbox.world.bonds import Capillary as Capillary
    from sandbox.world.camera import Camera as Camera
    from sandbox.world.forces.disturbance import Disturbance as Disturbance
    from sandbox.world.forces.drag_law import DragLaw as DragLaw
    from sandbox.world.forces.flow import SurfaceFlow as SurfaceFlow
    from sandbox.world.forces.walls import Walls as Walls
    from sandbox.world.needle import Needle as Needle
    from sandbox.world.world import Channel as Channel
    from sandbox.world.world import Sim as Sim


def p(
    default: Any,
    unit: str,
    doc: str,
    source: str,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    choices: tuple[str, ...] | None = None,
) -> Any:
    """A parameter field: default plus metadata (unit, range or choices, doc, source)."""
    meta = dict(
        unit=unit,
        doc=doc,
        source=source,
        lo=lo,
        hi=hi,
        lo_open=lo_open,
        hi_open=hi_open,
        choices=choices,
    )
    return field(default=default, metadata=meta)


class Block:
    """Mixin for parameter blocks: validates every field against its metadata."""

    _prefix = ""

    def __post_init__(self) -> None:
        for f in fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            m = f.metadata
            if not m:
                continue
            name = f"{self._prefix}.{f.name}" if self._prefix else f.name
            if m["choices"] is not None:
                if v not in m["choices"]:
                    raise ParameterError(name, v, "", "one of " + ", ".join(m["choices"]))
                continue
            if isinstance(v, bool):
                continue
            if isinstance(v, (int, float)):
                if not math.isfinite(float(v)):
                    raise ParameterError(name, v, m["unit"], "a finite number")
                lo, hi = m["lo"], m["hi"]
                bad = (lo is not None and (v < lo or (m["lo_open"] and v == lo))) or (
                    hi is not None and (v > hi or (m["hi_open"] and v == hi))
                )
                if bad:
                    rng = describe_range(lo, hi, m["lo_open"], m["hi_open"])
                    raise ParameterError(name, v, m["unit"], rng)


# ------------------------------------------------------------------------------ the registry
# Each block is declared beside the code that reads it (``walls.*`` in
# sandbox/world/forces/walls.py, ...) and registers itself here with :func:`register_block`.
# This module is below its owners (magnetics, world, control), so it never imports them: the
# package root hands it a *loader* (:func:`add_block_loader`) that imports sandbox.blocks, the
# index of every owner, the first time a block is needed.

_REGISTRY: dict[str, type[Block]] = {}
_LOADERS: list[Callable[[], object]] = []
_LOADING = threading.RLock()  # a second thread waits for the first one's loader to finish
_B = TypeVar("_B", bound=type[Block])


def register_block(name: str) -> Callable[[_B], _B]:
    """Class decorator: make a frozen dataclass of :class:`Block` the ``name`` block of the tree.

    ``name`` must be a field of :class:`Params` (which names the blocks, in their order, and
    their types for the type checker); the class is the block's definition, its fields the
    parameters ``name.*``. Registering the same class again (a reload) replaces it; another
    class under a taken name is a :class:`~sandbox.errors.ConfigError`.
    """

    def deco(cls: _B) -> _B:
        if name not in BLOCK_NAMES:
            raise ConfigError(
                f"parameter block {name!r} ({cls.__module__}.{cls.__qualname__}): not a block "
                f"of sandbox.params.Params (add a typed line there; blocks: "
                f"{', '.join(BLOCK_NAMES)})"
            )
        if not (isinstance(cls, type) and issubclass(cls, Block) and dataclasses.is_dataclass(cls)
                and cls.__dataclass_params__.frozen):
            raise ConfigError(
                f"parameter block {name!r}: {cls!r} is not a frozen dataclass of "
                "sandbox.params.Block"
            )
        old = _REGISTRY.get(name)
        if old is not None and (old.__module__, old.__qualname__) != (
            cls.__module__, cls.__qualname__
        ):
            raise ConfigError(
                f"parameter block {name!r}: registered twice ({old.__module__}.{old.__qualname__}"
                f" and {cls.__module__}.{cls.__qualname__})"
            )
        cls._prefix = name  # the dotted prefix its validation errors name
        _REGISTRY[name] = cls
        return cls

    return deco


def add_block_loader(loader: Callable[[], object]) -> None:
    """Let ``loader()`` register the blocks (it imports their owners): called, once, the first
    time a block is not in the registry. The package root adds one (it imports sandbox.blocks)."""
    _LOADERS.append(loader)


def block_class(name: str) -> type[Block]:
    """The registered class of block ``name`` (running the loaders first if it is missing).

    Raises
    ------
    ConfigError
        When no owner module registered it (one line, naming the block).
    """
    cls = _REGISTRY.get(name)
    if cls is None:
        with _LOADING:
            while _LOADERS:
                _LOADERS.pop(0)()
        cls = _REGISTRY.get(name)
    if cls is None:
        raise ConfigError(
            f"parameter block {name!r} is not registered: its owner module was not imported "
            "(import sandbox.blocks, which imports every owner, before building a Params)"
        )
    return cls


def block_classes() -> dict[str, type[Block]]:
    """Every block's class, in the tree's order (``{"marble": FerrofluidMarble, ...}``)."""
    return {name: block_class(name) for name in BLOCK_NAMES}


def _block(name: str) -> Any:
    """A :class:`Params` field whose default is block ``name``'s class from the registry."""
    return field(default_factory=lambda: block_class(name)(), metadata={"block": name})


@dataclass(frozen=True)
class Params:
    """Every parameter of a run. ``task`` is the scenario's own block (or None).

    The fields up to ``placement`` name the blocks, in the tree's order, with their types for
    the type checker; each block's class is its owner's, taken from the registry
    (:func:`block_class`).
    """

    marble: FerrofluidMarble = _block("marble")
    liquid: LiquidMarble = _block("liquid")
    coil: Coil = _block("coil")
    magnets: Magnets = _block("magnets")
    field_table: FieldTable = _block("field_table")  # issue 17 item 4
    channel: Channel = _block("channel")
    capillary: Capillary = _block("capillary")
    needle: Needle = _block("needle")
    camera: Camera = _block("camera")
    control: Control = _block("control")
    observer: Observer = _block("observer")
    disturbance: Disturbance = _block("disturbance")
    sim: Sim = _block("sim")
    # rig-like plant (issue 17): off (or idealised) by default, switched on together by the
    # ``rig`` preset (sandbox/presets/rig.toml)
    drag: DragLaw = _block("drag")
    walls: Walls = _block("walls")
    flow: SurfaceFlow = _block("flow")
    actuators: ActuatorErrors = _block("actuators")
    placement: Placement = _block("placement")
    task: Any = None
    # forces chosen in the config (``[forces.NAME] impl = "pkg.mod:Class"`` and the force's own
    # parameters); validated and filled by sandbox.world.forces (which knows each declaration)
    forces: dict[str, dict[str, Any]] = field(default_factory=dict)


#: The blocks' names, in the tree's order (``task``, the scenario's, and the ``forces`` table
#: are not registered blocks).
BLOCK_NAMES: tuple[str, ...] = tuple(f.name for f in fields(Params) if "block" in f.metadata)

#: The one class whose name here changed when it moved to its owner (which has a Protocol
#: ``Observer``): ``sandbox.params.Observer`` still names it.
_OLD_NAMES = {"Observer": "observer"}

if not TYPE_CHECKING:  # the type checker reads the imports above instead

    def __getattr__(name: str) -> Any:
        """``sandbox.params.Walls``, ``BLOCKS``...: the names this module had before the blocks
        moved to their owners, looked up in the registry."""
        if name.startswith("_"):
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
        if name == "BLOCKS":
            return block_classes()
        if name in _OLD_NAMES:
            return block_class(_OLD_NAMES[name])
        for cls in block_classes().values():
            if cls.__name__ == name:
                return cls
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def default_params(task: Any = None) -> Params:
    """The default parameter tree, with an optional scenario block."""
    return Params(task=task)


def _blocks(params: Params) -> dict[str, Any]:
    out = {name: getattr(params, name) for name in BLOCK_NAMES}
    if params.task is not None:
        out["task"] = params.task
    return out


def valid_keys(params: Params) -> list[str]:
    """All dotted keys that :func:`override` accepts."""
    return [f"{b}.{f.name}" for b, blk in _blocks(params).items() for f in fields(blk)]


def describe(params: Params) -> list[dict[str, Any]]:
    """One dict per parameter: key, value, unit, allowed range, doc, source."""
    rows = []
    for b, blk in _blocks(params).items():
        for f in fields(blk):
            m: Mapping[str, Any] = f.metadata or {}
            allowed = ""
            if m.get("choices"):
                allowed = "one of " + ", ".join(m["choices"])
            elif f.type in ("float", "int") or isinstance(getattr(blk, f.name), (int, float)):
                if not isinstance(getattr(blk, f.name), bool):
                    allowed = describe_range(
                        m.get("lo"), m.get("hi"), m.get("lo_open", False), m.get("hi_open", False)
                    )
            rows.append(
                dict(
                    key=f"{b}.{f.name}",
                    value=getattr(blk, f.name),
                    unit=m.get("unit", ""),
                    allowed=allowed,
                    doc=m.get("doc", ""),
                    source=m.get("source", ""),
                )
            )
    return rows


def _coerce(key: str, raw: Any, current: Any, unit: str) -> Any:
    """Turn a TOML/JSON value or a ``--set`` string into the type of the current value."""
    try:
        if isinstance(current, bool):
            if isinstance(raw, bool):
                return raw
            s = str(raw).strip().lower()
            if s in ("1", "true", "yes", "on"):
                return True
            if s in ("0", "false", "no", "off"):
                return False
            raise ValueError
        if isinstance(current, int):
            # an integer as given (a seed above 2**53 would not survive a float: its
            # neighbours, seed + i of a vector env's copies, would be one world)
            if isinstance(raw, int) and not isinstance(raw, bool):
                return raw
            if isinstance(raw, str) and raw.strip().lstrip("+-").isdigit():
                return int(raw)
            f = float(raw)
            if not f.is_integer():
                raise ValueError
            return int(f)
        if isinstance(current, float):
            if isinstance(raw, bool):
                raise ValueError
            return float(raw)
        if isinstance(current, str):
            return str(raw)
        if isinstance(current, tuple):
            if isinstance(raw, str):
                raw = [x for x in raw.replace(";", ",").split(",") if x.strip()]
            return tuple(float(x) for x in raw)
    except (TypeError, ValueError):
        kind = type(current).__name__
        raise ParameterError(key, raw, unit, f"a value of type {kind}") from None
    return raw


def value_of(params: Params, key: str) -> Any:
    """The value of a dotted key: a block's field (``marble.beta``) or a force's
    (``forces.NAME.KEY``)."""
    bname, _, fname = key.partition(".")
    if bname == "forces":
        name, _, k = fname.partition(".")
        return params.forces[name][k]
    return getattr(getattr(params, bname), fname)


def override(params: Params, values: dict[str, Any]) -> Params:
    """Return a copy of ``params`` with dotted keys replaced (values are type-coerced).

    Raises
    ------
    ParameterError
        For an unknown key (the message lists the valid keys near it) or a value out of range.
    """
    blocks = _blocks(params)
    changes: dict[str, dict[str, Any]] = {}
    table = {k: dict(v) for k, v in params.forces.items()}
    for key, raw in values.items():
        if key.startswith("forces."):  # forces.NAME.KEY: checked by sandbox.world.forces
            _, name, fkey = key.split(".", 2) if key.count(".") >= 2 else (key, "", "")
            if not name or not fkey:
                raise UnknownParameterError(key, ["forces.NAME.impl", "forces.NAME.KEY"])
            table.setdefault(name, {})[fkey] = raw
            continue
        bname, _, fname = key.partition(".")
        blk = blocks.get(bname)
        fdefs = {f.name: f for f in fields(blk)} if blk is not None else {}
        if fname not in fdefs:
            # the valid keys only for the message (a reset of a gym env overrides its seed)
            import difflib  # (only for this message)

            near = difflib.get_close_matches(key, valid_keys(params), n=4, cutoff=0.5)
            raise UnknownParameterError(key, near)
        meta: Mapping[str, Any] = fdefs[fname].metadata or {}
        unit = meta.get("unit", "")
        changes.setdefault(bname, {})[fname] = _coerce(key, raw, getattr(blk, fname), unit)
    new = {}
    for bname, ch in changes.items():
        new[bname] = dataclasses.replace(blocks[bname], **ch)
    if table != params.forces:
        new["forces"] = table
    return dataclasses.replace(params, **new)


def to_dict(params: Params) -> dict[str, dict[str, Any]]:
    """Nested plain dict (JSON-safe) of every resolved parameter."""
    out = {}
    for b, blk in _blocks(params).items():
        out[b] = {
            f.name: (list(v) if isinstance(v := getattr(blk, f.name), tuple) else v)
            for f in fields(blk)
        }
    if params.forces:  # only when some are chosen: other runs' params.json stay as they were
        out["forces"] = {n: dict(v) for n, v in params.forces.items()}
    return out


def params_document(params: Params, scenario: str) -> dict[str, Any]:
    """The ``params.json`` a run writes: format, scenario, seed and every resolved parameter.

    ``sandbox run NAME --config DIR/params.json`` reads it back through :func:`load_file`.
    """
    from sandbox.params_history import PARAMS_SCHEMA

    return {
        "format": PARAMS_FORMAT,
        # which keys this writer had, exactly (sandbox.params_history.ADDED up to ``schema``)
        "written_by": {"package": __version__, "schema": PARAMS_SCHEMA},
        "scenario": scenario,
        "seed": params.sim.seed,
        "params": to_dict(params),
    }


def flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}``."""
    out: dict[str, Any] = {}
    for k, v in tree.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.update(flatten(v, key))
        else:
            out[key] = v
    return out


#: Format of the ``params.json`` a run writes (its top-level ``format`` key; absent means 1).
#: A file also says which parameters its writer had (``written_by.schema``); a key it lacks
#: takes the value it had then, from :mod:`sandbox.params_history` (a parameter added to the
#: tree needs a row there: ``tests/world/test_legacy_params.py`` says which).
PARAMS_FORMAT = 3


def _legacy_fill(flat: dict[str, Any], meta: Mapping[str, Any]) -> None:
    """Fill the keys a ``params.json`` lacks with the values its writer's version had.

    ``meta`` is the file's top level without ``params`` (``format``, ``written_by``,
    ``scenario``). See :func:`sandbox.params_history.record`.
    """
    from sandbox.params_history import PARAMS_SCHEMA, record

    fmt = meta.get("format", 1)
    try:
        version = int(fmt)
    except (TypeError, ValueError):
        raise ConfigError(
            f"params.json format {fmt!r}: expected an integer 1..{PARAMS_FORMAT}"
        ) from None
    if not 1 <= version <= PARAMS_FORMAT:
        raise ConfigError(f"params.json format {version}: this version reads 1..{PARAMS_FORMAT}")
    schema = None
    if "written_by" in meta:
        wb = meta["written_by"]
        schema = wb.get("schema") if isinstance(wb, dict) else None
        if isinstance(schema, bool) or not isinstance(schema, int) or not (
            0 <= schema <= PARAMS_SCHEMA
        ):
            raise ConfigError(
                f"params.json written_by.schema {schema!r}: this version reads an integer "
                f"0..{PARAMS_SCHEMA} (a newer version wrote it?)"
            )
    scenario = meta.get("scenario")
    for key, value in record(version, scenario if isinstance(scenario, str) else None,
                             schema, flat).items():
        flat.setdefault(key, list(value) if isinstance(value, list) else value)


def load_file(path: str | Path) -> dict[str, Any]:
    """Read a TOML or JSON config into flat dotted keys.

    A ``params.json`` written by a run is accepted as it is (keys ``scenario``, ``seed`` and
    ``format`` at the top level, if present, are returned too under ``__scenario`` etc.). Keys
    the file lacks take the values its writer's version had (:mod:`sandbox.params_history`), so
    an old run replays as it did.
    """
    from sandbox.errors import parse_tree, read_text_file

    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in ("toml", "json"):
        raise ConfigError(f"config {path}: unknown format (use .toml or .json)")
    # a regular file of bounded size (no FIFO, no /dev/zero), bounded nesting and digits
    text = read_text_file(path, "config")
    data = parse_tree(text, fmt, f"config {path}")
    if not isinstance(data, dict):
        raise ConfigError(f"config {path}: top level must be a table of parameter blocks")
    if "params" in data and isinstance(data["params"], dict):
        meta = {k: v for k, v in data.items() if k != "params"}
        flat = flatten(data["params"])
        _legacy_fill(flat, meta)
        flat.update({f"__{k}": v for k, v in meta.items() if not isinstance(v, dict)})
        return flat
    return flatten(data)


def parse_set(expr: str) -> tuple[str, str]:
    """Split a ``key=value`` string; ConfigError if there is no ``=``."""
    key, sep, value = expr.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set {expr!r}: expected key=value, e.g. marble.beta=2")
    return key.strip(), value.strip()
