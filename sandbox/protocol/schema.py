"""The protocol format: marbles, fixtures and ordered steps, from TOML or from Python.

A protocol is a plain document (a dict: what ``tomllib`` reads from the file, or what the
:class:`Protocol` builder methods put together). :func:`parse` checks it completely before
anything runs and gives the typed, validated pieces (:class:`Marble`, :class:`NeedleFixture`,
:class:`Step`); every problem is one :class:`ProtocolError` line naming the step, the key, its
unit and its range. ``docs/protocols.md`` describes every key.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sandbox.errors import ConfigError, describe_range

KINDS = ("ferrofluid", "liquid")
#: Every step and the keys it takes besides the common ones (:data:`COMMON`).
MOTION = ("to_m", "speed_m_s", "duration_s", "shape", "amplitude_m", "period_s", "phase_rad",
          "clock", "until_s", "tol_m", "on_schedule")
STEP_KEYS: dict[str, tuple[str, ...]] = {
    "move": MOTION,
    "fetch": ("target", *MOTION),
    "carry": ("cargo", *MOTION),
    "push": ("cargo", *MOTION),
    "hold": ("duration_s",),
    "dispense": ("cargo", "settle_s", "gap_m", "side", "on_schedule"),
    "mix": ("cargo", "amplitude_m", "frequency_hz", "period_s", "duration_s", "cycles",
            "centre_to_m"),
    "extract": ("needle", "approach_s", "approach_speed_m_s", "until", "volume_m3",
                "contact_tol_m"),
    "wait": ("duration_s", "event"),
    "parallel": ("steps",),
}
COMMON = ("do", "name", "marble", "timeout_s", "on_failure", "controller")
#: Steps that move a ferrofluid marble by the magnets' force (a liquid marble cannot take them).
MAGNETIC = ("move", "fetch", "carry", "push", "hold", "dispense", "mix", "extract")
#: Steps allowed inside a ``parallel`` block.
PARALLEL_OK = ("move", "hold", "fetch", "carry", "push", "mix", "wait")
SHAPES = ("linear", "smooth", "sine")
CLOCKS = ("step", "protocol")
UNTIL = ("either", "complete", "full")
SIDES = ("right", "left")  # a dispense's cargo, to the FM's right or left
EVENTS = ("attach", "detach", "penetrate", "extraction_complete", "needle_full", "captured")
#: Numeric keys: unit, low, high, low open, high open.
RANGES: dict[str, tuple[str, float, float, bool, bool]] = {
    "speed_m_s": ("m/s", 0.0, 0.05, True, False),
    "duration_s": ("s", 0.0, 1e5, True, False),
    "amplitude_m": ("m", 0.0, 0.08, False, False),  # 0: a sine that holds
    "period_s": ("s", 0.1, 1e4, False, False),
    "phase_rad": ("rad", -2 * math.pi, 2 * math.pi, False, False),
    "until_s": ("s", 0.0, 1e5, True, False),
    "tol_m": ("m", 0.0, 0.01, True, False),
    "settle_s": ("s", 0.0, 100.0, False, False),
    "gap_m": ("m", 0.0, 0.05, False, False),
    "frequency_hz": ("Hz", 0.0, 10.0, True, False),
    "cycles": ("", 0.0, 1e4, True, False),
    "approach_s": ("s", 0.1, 1e5, False, False),
    "approach_speed_m_s": ("m/s", 0.0, 0.05, True, False),
    "volume_m3": ("m^3", 0.0, 1e-7, True, False),
    "contact_tol_m": ("m", 0.0, 0.01, False, False),
    "timeout_s": ("s", 0.0, 1e5, True, False),
}
#: Positions, checked against the channel (its half length less the marble's radius).
POSITIONS = ("to_m", "centre_to_m")
MARBLE_KEYS = ("id", "kind", "x_m", "volume_m3", "label")
def _needle_keys() -> tuple[str, ...]:
    """A needle's keys: ``id`` and every ``needle.*`` parameter (its geometry and uptake)."""
    from dataclasses import fields

    from sandbox.params import default_params

    return ("id", *(f.name for f in fields(default_params().needle) if not f.name.startswith("_")))
TOP_KEYS = ("name", "description", "setup", "layout", "preset", "seed", "controller", "params",
            "marbles", "needles", "steps")
_ID = re.compile(r"^[A-Za-z_][A-Za-z0-9_-]{0,31}$")


class ProtocolError(ConfigError):
    """A protocol that cannot run as written: one line naming where, the key, unit and range."""


@dataclass(frozen=True)
class Marble:
    """A marble of the protocol: ``kind`` ferrofluid or liquid, start ``x_m`` (m) on the axis,
    ``volume_m3`` (m^3; None: the parameter tree's ``marble.volume_m3`` / ``liquid.volume_m3``)."""

    id: str
    kind: str
    x_m: float
    volume_m3: float | None = None
    label: str = ""


@dataclass(frozen=True)
class NeedleFixture:
    """The microneedle: tip at ``tip_x_m`` (m), pointing to -x; ``geometry`` are ``needle.*``
    parameters (SI) for this needle."""

    id: str
    tip_x_m: float
    geometry: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Step:
    """One step: ``kind`` (``do``), its ``marble``, keys ``args`` (SI), ``timeout_s`` (None:
    from the plan), ``on_failure`` (abort, skip or retry with ``retries``), an optional
    ``controller`` kind, and for ``parallel`` its sub-steps."""

    kind: str
    label: str  # "3" or "3.1" inside a parallel block
    marble: str | None = None
    args: dict[str, Any] = field(default_factory=dict)
    timeout_s: float | None = None
    on_failure: str = "abort"
    retries: int = 0
    controller: str | None = None
    name: str = ""
    steps: tuple[Step, ...] = ()

    @property
    def where(self) -> str:
        return f"step {self.label} ({self.kind})"

    def marbles(self) -> list[str]:
        """Every marble this step names (its own, target, cargo; sub-steps' for parallel)."""
        if self.kind == "parallel":
            return [m for s in self.steps for m in s.marbles()]
        out = [self.marble] if self.marble else []
        out += [self.args[k] for k in ("target", "cargo") if k in self.args]
        return out


@dataclass(frozen=True)
class Parsed:
    """A checked protocol."""

    name: str
    description: str
    setup: int
    preset: str | None
    seed: int | None
    controller: str | None
    params: dict[str, Any]
    marbles: tuple[Marble, ...]
    needles: tuple[NeedleFixture, ...]
    steps: tuple[Step, ...]
    layout: str | None = None  # an actuator array (sandbox/arrays/layouts/ or a .toml file)

    def marble(self, mid: str) -> Marble:
        return next(m for m in self.marbles if m.id == mid)

    @property
    def ferrofluid(self) -> list[Marble]:
        return [m for m in self.marbles if m.kind == "ferrofluid"]


class _Where:
    """Formats the one-line errors: ``protocol SRC: WHERE: KEY = V UNIT is invalid: ...``."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, where: str, msg: str) -> ProtocolError:
        pre = f"protocol {self.source}: " + (f"{where}: " if where else "")
        return ProtocolError(pre + msg)

    def number(self, where: str, key: str, v: Any, unit: str, lo: float | None, hi: float | None,
               lo_open: bool = False, hi_open: bool = False) -> float:
        u = f" {unit}" if unit else ""
        rng = describe_range(lo, hi, lo_open, hi_open)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(where, f"{key} = {v!r} is invalid: allowed a number in {rng}{u}")
        x = float(v)
        bad = not math.isfinite(x) or (lo is not None and (x < lo or (lo_open and x == lo))) or (
            hi is not None and (x > hi or (hi_open and x == hi)))
        if bad:
            raise self.fail(where, f"{key} = {v!r}{u} is invalid: allowed {rng}{u}")
        return x

    def choice(self, where: str, key: str, v: Any, allowed: tuple[str, ...]) -> str:
        if not isinstance(v, str) or v not in allowed:
            raise self.fail(where, f"{key} = {v!r} is invalid: allowed one of {', '.join(allowed)}")
        return v

    def controller(self, where: str, v: Any) -> str:
        """A ``control.kind`` (the controller registry's own check)."""
        from sandbox.control.controller import CONTROLLERS, check_kind
        from sandbox.errors import ParameterError

        try:
            if not isinstance(v, str):
                raise ParameterError("controller", v)
            check_kind(v)
        except ParameterError:
            raise self.fail(where, f"controller = {v!r} is invalid: allowed one of "
                            f"{', '.join(CONTROLLERS)} or package.module:Class") from None
        return v

    def keys(self, where: str, d: dict[str, Any], allowed: tuple[str, ...], what: str) -> None:
        import difflib

        for k in d:
            if k not in allowed:
                near = difflib.get_close_matches(str(k), allowed, n=2)
                hint = f" (did you mean {', '.join(near)}?)" if near else ""
                raise self.fail(where, f"unknown key {k!r} for {what}: allowed "
                                f"{', '.join(allowed)}{hint}")


def _channel_half_m(params: Any) -> float:
    from sandbox.checks import channel_half_length_m

    return channel_half_length_m(params)[0]


def resolve_params(doc_params: dict[str, Any], preset: str | None, controller: str | None,
                   sets: dict[str, Any] | None = None) -> Any:
    """The parameter tree of a protocol: the defaults with its task block, the preset, its
    ``[params]`` table, then ``sets`` (``--set``)."""
    from sandbox.params import Params, override
    from sandbox.protocol.runtime import TaskParams

    params = Params(task=TaskParams())
    if preset:
        from sandbox.presets import load as load_preset

        params = override(params, load_preset(preset))
    if controller:
        params = override(params, {"control.kind": controller})
    if doc_params:
        params = override(params, dict(doc_params))
    if sets:
        params = override(params, dict(sets))
    return params


def parse(doc: Any, source: str = "<python>", sets: dict[str, Any] | None = None,
          params: Any = None) -> Parsed:
    """Check a protocol document; returns the typed pieces or raises :class:`ProtocolError`.

    ``sets``: parameter overrides (``--set``) applied after the document's ``[params]``; the
    positions are checked against the channel of the resulting tree. ``params``: the tree the
    protocol will run with instead (a scenario built from its protocol, whose parameters are
    the scenario's): the positions are checked against its channel.
    """
    w = _Where(source)
    if not isinstance(doc, dict):
        raise w.fail("", "a protocol is a table (TOML) or a dict")
    w.keys("", doc, TOP_KEYS, "a protocol")
    setup = doc.get("setup")
    if isinstance(setup, bool) or setup not in (1, 2, 3):
        raise w.fail("", f"setup = {setup!r} is invalid: allowed 1, 2 or 3 (the paper's setups)")
    preset = doc.get("preset")
    if preset is not None:
        from sandbox.presets import names

        w.choice("", "preset", preset, tuple(names()))
    seed = doc.get("seed")
    if seed is not None:
        from sandbox.argtypes import SEED_MAX

        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= SEED_MAX:
            raise w.fail("", f"seed = {seed!r} is invalid: allowed an integer in [0, {SEED_MAX}]")
    controller = doc.get("controller")
    if controller is not None:
        w.controller("", controller)
    raw_params = doc.get("params", {})
    if not isinstance(raw_params, dict):
        raise w.fail("", "params must be a table of dotted parameter keys (see sandbox params)")
    flat = _flatten(raw_params)
    # marbles
    raw_m = doc.get("marbles")
    if not isinstance(raw_m, list) or not raw_m:
        raise w.fail("", "marbles: declare at least one marble ([[marbles]] with id, kind, x_m)")
    marbles: list[Marble] = []
    for i, m in enumerate(raw_m, 1):
        where = f"marble {i}"
        if not isinstance(m, dict):
            raise w.fail(where, "must be a table with id, kind, x_m")
        w.keys(where, m, MARBLE_KEYS, "a marble")
        mid = m.get("id")
        if not isinstance(mid, str) or not _ID.match(mid):
            raise w.fail(where, f"id = {mid!r} is invalid: allowed a name of letters, digits, _ -")
        where = f"marble {mid!r}"
        if any(x.id == mid for x in marbles):
            raise w.fail(where, "declared twice")
        kind = w.choice(where, "kind", m.get("kind"), KINDS)
        if "x_m" not in m:
            raise w.fail(where, "x_m (start position in m) is missing")
        x = w.number(where, "x_m", m["x_m"], "m", -1.0, 1.0)
        vol = m.get("volume_m3")
        if vol is not None:
            vol = w.number(where, "volume_m3", vol, "m^3", 1e-10, 1e-7)
        label = m.get("label", "")
        if not isinstance(label, str):
            raise w.fail(where, f"label = {label!r} is invalid: allowed a text")
        marbles.append(Marble(mid, kind, x, vol, label))
    fms = [m for m in marbles if m.kind == "ferrofluid"]
    if not fms:
        raise w.fail("", "marbles: at least one ferrofluid marble is needed (the magnets move only "
                     "ferrofluid marbles)")
    layout = doc.get("layout")
    steers = 2 if setup == 3 else 1  # ferrofluid marbles the setup steers at once
    if layout is not None:
        if not isinstance(layout, str) or not layout:
            raise w.fail("", f"layout = {layout!r} is invalid: allowed a layout name "
                         "(sandbox array list) or a .toml file")
        if setup != 3:
            raise w.fail("", f"layout = {layout!r}: an actuator array replaces Setup 3's magnets: "
                         f"allowed with setup = 3 (setup = {setup})")
        steers = _layout_states(w, layout)
        if len(fms) > steers:
            raise w.fail("", f"marbles: layout {layout!r} steers at most {steers} ferrofluid "
                         f"marbles (its independent actuator states), {len(fms)} declared")
    elif len(fms) > steers:
        raise w.fail("", f"marbles: Setup {setup} steers {'two' if setup == 3 else 'one'} "
                     f"ferrofluid marble{'s' if setup == 3 else ''}, {len(fms)} declared"
                     + ("" if setup == 3 else " (Setup 3 steers two, Eq 16-18; more with an "
                                              "actuator array: layout = ...)"))
    # needles
    raw_n = doc.get("needles", [])
    if not isinstance(raw_n, list):
        raise w.fail("", "needles must be an array of tables ([[needles]])")
    needles: list[NeedleFixture] = []
    for i, n in enumerate(raw_n, 1):
        where = f"needle {i}"
        if not isinstance(n, dict):
            raise w.fail(where, "must be a table with id, tip_x_m")
        w.keys(where, n, _needle_keys(), "a needle")
        nid = n.get("id")
        if not isinstance(nid, str) or not _ID.match(nid):
            raise w.fail(where, f"id = {nid!r} is invalid: allowed a name of letters, digits, _ -")
        if nid in {x.id for x in marbles} | {x.id for x in needles}:
            raise w.fail(f"needle {nid!r}", "id already used")
        if "tip_x_m" not in n:
            raise w.fail(f"needle {nid!r}", "tip_x_m (the tip's position in m) is missing")
        tip = w.number(f"needle {nid!r}", "tip_x_m", n["tip_x_m"], "m", -1.0, 1.0)
        geom = {k: v for k, v in n.items() if k not in ("id", "tip_x_m")}
        needles.append(NeedleFixture(nid, tip, geom))
    if len(needles) > 1:
        raise w.fail(f"needle {needles[1].id!r}", "the world has one needle: declare at most one")
    # the parameter tree this protocol runs with (its channel bounds the positions)
    needle_params = {f"needle.{k}": v for k, v in (needles[0].geometry.items() if needles else ())}
    if needles:
        needle_params["needle.tip_x_m"] = needles[0].tip_x_m
    try:
        if params is None:
            params = resolve_params({**flat, **needle_params}, preset, controller, sets)
    except ConfigError as e:  # ParameterError is a ValueError, ConfigError a SandboxError
        raise w.fail("params", str(e)) from None
    except ValueError as e:
        raise w.fail("params", str(e)) from None
    half = _channel_half_m(params)
    from sandbox.physics import sphere_radius_m

    def radius(m: Marble) -> float:
        v = m.volume_m3 or (params.marble.volume_m3 if m.kind == "ferrofluid"
                            else params.liquid.volume_m3)
        return sphere_radius_m(v)

    for m in marbles:
        lim = half - radius(m)
        w.number(f"marble {m.id!r}", "x_m", m.x_m, "m", -lim, lim)
    for a, b in zip(sorted(marbles, key=lambda m: m.x_m), sorted(marbles, key=lambda m: m.x_m)[1:],
                    strict=False):
        if b.x_m - a.x_m < radius(a) + radius(b):
            raise w.fail(f"marble {b.id!r}", f"x_m = {b.x_m!r} m overlaps marble {a.id!r} at "
                         f"{a.x_m!r} m: allowed at least {radius(a) + radius(b):.4g} m apart")
    if needles and abs(needles[0].tip_x_m) >= half:
        raise w.fail(f"needle {needles[0].id!r}", f"tip_x_m = {needles[0].tip_x_m!r} m is "
                     f"invalid: allowed ({-half:g}, {half:g}) m (inside the channel)")
    # steps
    raw_s = doc.get("steps")
    if not isinstance(raw_s, list) or not raw_s:
        raise w.fail("", "steps: give at least one step ([[steps]] with do = ...)")
    ctx = _StepCtx(w, setup, {m.id: m for m in marbles}, {n.id: n for n in needles}, half, radius,
                   layout, steers)
    steps = tuple(ctx.step(s, str(i)) for i, s in enumerate(raw_s, 1))
    return Parsed(
        name=str(doc.get("name", Path(source).stem if source != "<python>" else "protocol")),
        description=str(doc.get("description", "")),
        setup=int(setup), preset=preset, seed=seed, controller=controller,
        params={**flat, **needle_params}, marbles=tuple(marbles), needles=tuple(needles),
        steps=steps, layout=layout,
    )


def _layout_states(w: _Where, layout: str) -> int:
    """The independent actuator states of array layout ``layout`` (how many marbles its
    allocation can steer at once); a layout that cannot be read is one line."""
    from sandbox.arrays.layout import load_layout

    try:
        return int(load_layout(layout).n_states)
    except (ConfigError, ValueError) as e:
        raise w.fail("", f"layout = {layout!r}: {e}") from None


def _flatten(d: dict[str, Any], pre: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{pre}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


@dataclass
class _StepCtx:
    w: _Where
    setup: int
    marbles: dict[str, Marble]
    needles: dict[str, NeedleFixture]
    half_m: float
    radius: Any
    layout: str | None = None
    steers: int = 1

    def ref(self, where: str, key: str, v: Any, kind: str | None) -> str:
        if not isinstance(v, str) or v not in self.marbles:
            known = ", ".join(self.marbles)
            raise self.w.fail(where, f"{key} = {v!r} is not a declared marble (declared: {known})")
        m = self.marbles[v]
        if kind == "ferrofluid" and m.kind != "ferrofluid":
            raise self.w.fail(where, f"{key} = {v!r} is a liquid marble: no magnetic force moves "
                              "it (carry it with a ferrofluid marble: do = \"carry\", cargo = "
                              f"{v!r})")
        if kind == "liquid" and m.kind != "liquid":
            raise self.w.fail(where, f"{key} = {v!r} is a ferrofluid marble: allowed a liquid "
                              "marble")
        return v

    def step(self, s: Any, label: str, in_parallel: bool = False) -> Step:
        w = self.w
        if not isinstance(s, dict):
            raise w.fail(f"step {label}", "must be a table with do = ...")
        kind = s.get("do")
        if kind not in STEP_KEYS:
            raise w.fail(f"step {label}", f"do = {kind!r} is not a step: allowed one of "
                         f"{', '.join(STEP_KEYS)}")
        where = f"step {label} ({kind})"
        w.keys(where, s, COMMON + STEP_KEYS[kind], f"a {kind} step")
        if in_parallel and kind not in PARALLEL_OK:
            raise w.fail(where, f"not allowed inside parallel: allowed {', '.join(PARALLEL_OK)}")
        name = s.get("name", "")
        if not isinstance(name, str):
            raise w.fail(where, f"name = {name!r} is invalid: allowed a text")
        timeout = s.get("timeout_s")
        if timeout is not None:
            timeout = w.number(where, "timeout_s", timeout, "s", 0.0, 1e5, lo_open=True)
        on_failure, retries = self.failure(where, s.get("on_failure", "abort"))
        controller = s.get("controller")
        if controller is not None:
            w.controller(where, controller)
        args = {k: v for k, v in s.items() if k not in COMMON}
        if kind == "parallel":
            return self.parallel(s, label, where, timeout, on_failure, retries, name)
        marble = s.get("marble")
        needs_fm = kind in MAGNETIC
        if marble is None and kind in ("move", "fetch", "carry", "push", "dispense", "mix",
                                       "extract"):
            raise w.fail(where, "marble (the ferrofluid marble that does it) is missing")
        if marble is not None:
            self.ref(where, "marble", marble, "ferrofluid" if needs_fm else None)
        for k, v in list(args.items()):
            if k in RANGES:
                unit, lo, hi, lo_o, hi_o = RANGES[k]
                args[k] = w.number(where, k, v, unit, lo, hi, lo_o, hi_o)
            elif k in POSITIONS:
                r = self.radius(self.marbles[marble]) if marble else 0.0
                lim = self.half_m - r
                args[k] = w.number(where, k, v, "m", -lim, lim)
        self.kind_rules(kind, where, args)
        return Step(kind, label, marble, args, timeout, on_failure, retries, controller, name)

    def failure(self, where: str, v: Any) -> tuple[str, int]:
        if v in ("abort", "skip"):
            return v, 0
        m = re.fullmatch(r"retry\s+(\d+)", v) if isinstance(v, str) else None
        if m and 1 <= int(m.group(1)) <= 10:
            return "retry", int(m.group(1))
        raise self.w.fail(where, f"on_failure = {v!r} is invalid: allowed abort, skip or "
                          "'retry N' with N in [1, 10]")

    def parallel(self, s, label, where, timeout, on_failure, retries, name) -> Step:
        w = self.w
        if self.steers < 2:
            raise w.fail(where, f"Setup {self.setup} cannot steer two marbles at once: parallel "
                         "needs setup = 3 (two magnets, Eq 16-18) or an actuator array "
                         "(layout = ...)")
        n_fm = sum(m.kind == "ferrofluid" for m in self.marbles.values())
        if self.layout is None and n_fm != 2:
            raise w.fail(where, "parallel needs two ferrofluid marbles declared (one per branch)")
        if "marble" in s:
            raise w.fail(where, "unknown key 'marble' for a parallel step: its sub-steps name "
                         "their marbles")
        subs = s.get("steps")
        most = min(self.steers, n_fm)
        what = (f"layout {self.layout!r} steers {self.steers} marbles at once"
                if self.layout else "Setup 3 steers two marbles at once")
        if isinstance(subs, list) and len(subs) > most:
            raise w.fail(where, f"steps: {len(subs)} branches, at most {most} ({what}, "
                         f"{n_fm} ferrofluid marbles declared): one branch per FM")
        if not isinstance(subs, list) or not subs:
            raise w.fail(where, f"steps: give 1 to {most} sub-steps ([[steps.steps]]), one per "
                         "FM")
        out = tuple(self.step(x, f"{label}.{j}", True) for j, x in enumerate(subs, 1))
        fms = [x.marble for x in out]
        if any(m is None for m in fms) or len(set(fms)) != len(fms):
            raise w.fail(where, "each sub-step names its own ferrofluid marble (marble = ...), "
                         "a different one each")
        return Step("parallel", label, None, {}, timeout, on_failure, retries, None, name, out)

    def kind_rules(self, kind: str, where: str, a: dict[str, Any]) -> None:
        w = self.w
        if kind == "fetch":
            self.ref(where, "target", a.get("target"), "liquid")
        if kind in ("carry", "push", "dispense"):
            self.ref(where, "cargo", a.get("cargo"), "liquid")
        if kind == "mix" and "cargo" in a:
            self.ref(where, "cargo", a["cargo"], "liquid")
        if kind in ("move", "fetch", "carry", "push"):
            shape = w.choice(where, "shape", a.get("shape", "linear"), SHAPES)
            a["shape"] = shape
            if "clock" in a:
                w.choice(where, "clock", a["clock"], CLOCKS)
            if shape == "sine":
                for k in ("amplitude_m", "period_s"):
                    if k not in a:
                        raise w.fail(where, f"{k} is missing (shape = \"sine\" needs amplitude_m "
                                     "in m and period_s in s)")
                if ("duration_s" in a) == ("until_s" in a) and kind != "fetch":
                    raise w.fail(where, "give one of duration_s or until_s (s) for a sine path")
                if "to_m" in a or "speed_m_s" in a:
                    raise w.fail(where, "to_m/speed_m_s are for shape linear or smooth, not sine")
            else:
                for k in ("amplitude_m", "period_s", "phase_rad", "clock", "until_s"):
                    if k in a:
                        raise w.fail(where, f"{k} is only for shape = \"sine\"")
                if "to_m" not in a and kind != "fetch":
                    raise w.fail(where, "to_m (the end position in m) is missing")
                if ("speed_m_s" in a) == ("duration_s" in a):
                    raise w.fail(where, "give one of speed_m_s (m/s) or duration_s (s)")
        if "on_schedule" in a and not isinstance(a["on_schedule"], bool):
            raise w.fail(where, f"on_schedule = {a['on_schedule']!r} is invalid: allowed true or "
                         "false")
        if kind == "dispense" and "side" in a:
            w.choice(where, "side", a["side"], SIDES)
        if kind == "hold" and "duration_s" not in a:
            raise w.fail(where, "duration_s (s) is missing")
        if kind == "dispense" or kind == "extract":
            fms = sum(m.kind == "ferrofluid" for m in self.marbles.values())
            if self.layout is not None:
                raise w.fail(where, f"{kind} turns Setup 3's two magnets: not with an actuator "
                             f"array (layout = {self.layout!r})")
            if self.setup != 3 or fms != 1:
                raise w.fail(where, f"{kind} turns both magnets: it needs setup = 3 with one "
                             f"ferrofluid marble (Setup {self.setup}, {fms} declared)")
        if kind == "mix":
            if ("frequency_hz" in a) == ("period_s" in a):
                raise w.fail(where, "give one of frequency_hz (Hz) or period_s (s)")
            if ("duration_s" in a) == ("cycles" in a):
                raise w.fail(where, "give one of duration_s (s) or cycles")
        if kind == "extract":
            nid = a.get("needle")
            if not isinstance(nid, str) or nid not in self.needles:
                raise w.fail(where, f"needle = {nid!r} is not a declared needle (declared: "
                             f"{', '.join(self.needles) or 'none'})")
            if "until" in a:
                w.choice(where, "until", a["until"], UNTIL)
            if "approach_s" in a and "approach_speed_m_s" in a:
                raise w.fail(where, "give one of approach_s (s) or approach_speed_m_s (m/s)")
        if kind == "wait":
            if ("duration_s" in a) == ("event" in a):
                raise w.fail(where, "give one of duration_s (s) or event")
            if "event" in a:
                w.choice(where, "event", a["event"], EVENTS)


class Protocol:
    """A protocol: built from a TOML file (:meth:`load`), a dict (:meth:`from_dict`) or step by
    step in Python; every way makes the same document and is checked by the same
    :func:`parse`.

    Examples
    --------
    >>> p = Protocol(setup=3, name="demo")
    >>> p.ferrofluid("fm", x_m=0.0).liquid("lm", x_m=0.02)
    Protocol('demo', setup 3, 2 marbles, 0 steps)
    >>> p.step("fetch", marble="fm", target="lm", speed_m_s=0.002, timeout_s=20)
    Protocol('demo', setup 3, 2 marbles, 1 steps)
    >>> p.check().steps[0].where
    'step 1 (fetch)'
    """

    def __init__(self, setup: int = 3, name: str = "protocol", **top: Any):
        self.doc: dict[str, Any] = {"name": name, "setup": setup, **top}
        self.doc.setdefault("marbles", [])
        self.doc.setdefault("needles", [])
        self.doc.setdefault("steps", [])
        self.source = "<python>"
        self._target: list[Any] = self.doc["steps"]

    def __repr__(self) -> str:
        d = self.doc
        return (f"Protocol({d.get('name')!r}, setup {d.get('setup')}, {len(d['marbles'])} "
                f"marbles, {len(d['steps'])} steps)")

    @classmethod
    def from_dict(cls, doc: dict[str, Any], source: str = "<python>") -> Protocol:
        """The protocol of a document (the TOML's tables as a dict); checked."""
        if not isinstance(doc, dict):
            raise ProtocolError(f"protocol {source}: a protocol is a table (TOML) or a dict")
        p = cls.__new__(cls)
        p.doc, p.source = doc, source
        p._target = doc.get("steps", [])
        p.check()
        return p

    @classmethod
    def load(cls, path: str | Path) -> Protocol:
        """Read and check a TOML protocol file (one-line errors)."""
        from sandbox.errors import parse_tree, read_text_file

        text = read_text_file(path, "protocol")
        doc = parse_tree(text, "toml", f"protocol {path}")
        return cls.from_dict(doc, str(path))

    def ferrofluid(self, id: str, x_m: float, **kw: Any) -> Protocol:  # noqa: A002 - the key
        """Declare a ferrofluid marble ``id`` at ``x_m`` (m); ``volume_m3``, ``label``."""
        self.doc["marbles"].append({"id": id, "kind": "ferrofluid", "x_m": x_m, **kw})
        return self

    def liquid(self, id: str, x_m: float, **kw: Any) -> Protocol:  # noqa: A002
        """Declare a liquid (non-magnetic) marble ``id`` at ``x_m`` (m)."""
        self.doc["marbles"].append({"id": id, "kind": "liquid", "x_m": x_m, **kw})
        return self

    def needle(self, id: str, tip_x_m: float, **geometry: Any) -> Protocol:  # noqa: A002
        """Declare the needle ``id`` with its tip at ``tip_x_m`` (m)."""
        self.doc["needles"].append({"id": id, "tip_x_m": tip_x_m, **geometry})
        return self

    def step(self, do: str, **keys: Any) -> Protocol:
        """Append a step (``do`` = move, hold, fetch, ...; keys as in the TOML)."""
        self._target.append({"do": do, **keys})
        return self

    @contextmanager
    def parallel(self, **keys: Any) -> Iterator[Protocol]:
        """``with p.parallel(): p.step(...); p.step(...)``: the steps inside run at once."""
        block: dict[str, Any] = {"do": "parallel", **keys, "steps": []}
        self._target.append(block)
        outer, self._target = self._target, block["steps"]
        try:
            yield self
        finally:
            self._target = outer

    def check(self, sets: dict[str, Any] | None = None, params: Any = None) -> Parsed:
        """The schema check (:func:`parse`): the typed protocol, or one-line ProtocolError."""
        return parse(self.doc, self.source, sets, params)

    def to_toml(self) -> str:
        """The document as TOML text (what :meth:`load` reads back)."""
        return _to_toml(self.doc)


def _toml_value(v: Any) -> str:
    import json

    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ProtocolError(f"protocol: {v!r} cannot be written as TOML")


def _to_toml(doc: dict[str, Any]) -> str:
    lines = [f"{k} = {_toml_value(v)}" for k, v in doc.items()
             if k not in ("params", "marbles", "needles", "steps")]
    if doc.get("params"):
        lines += ["", "[params]"] + [f'"{k}" = {_toml_value(v)}'
                                     for k, v in _flatten(doc["params"]).items()]
    for table in ("marbles", "needles"):
        for m in doc.get(table, []):
            lines += ["", f"[[{table}]]"] + [f"{k} = {_toml_value(v)}" for k, v in m.items()]

    def steps(items: list[Any], head: str) -> None:
        for s in items:
            lines.extend(["", f"[[{head}]]"])
            lines.extend(f"{k} = {_toml_value(v)}" for k, v in s.items() if k != "steps")
            if "steps" in s:
                steps(s["steps"], head + ".steps")

    steps(doc.get("steps", []), "steps")
    return "\n".join(lines) + "\n"
