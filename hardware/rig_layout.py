"""The rig's calibration file: which actuator of the layout is on which channel (issue 29).

A scenario's layout (:mod:`sandbox.arrays.layout`) says what the actuators are and where;
the rig's file says how they are wired and calibrated: each rotating magnet on a servo
channel, the coil pair (and any small coils) on a coil channel, each with its own limits and
calibration, and the board the firmware runs on (:data:`hardware.commands.BOARDS`: its pins
bound the channel counts). TOML, SI units in every key::

    board = "uno"                 # uno (8 servos, 4 coils), mega2560 (8, 8)

    [[servo]]
    actuator = "left"             # a rotating magnet of the layout, by name
    channel = 1                   # servo channel 1..8 (SET/SETA/SETV)
    angle_min_deg = 0.0           # this magnet's own limits on the rig, deg: the host
    angle_max_deg = 180.0         # clamps every command to them
    offset_deg = 0.0              # calibration: servo angle = offset_deg + scale * angle
    scale = 1.0                   # (a horn mounted off by some degrees, a reversed servo)

    [[coil]]
    actuator = "coil"             # the coil pair ("coil", or the layout's helmholtz name)
    channel = 1                   # coil channel 1..8 (SET/SETI/SETC)
    current_max_a = 2.0           # its own current limit, A (within the firmware's 2 A)
    k_t_per_a = 0.001817          # its fitted coil constant (`sandbox hw calibrate-coil`):
                                  # the host sends I * k_layout / k_t_per_a

Without a file (:func:`default_rig_layout`) every rotating magnet is on servo channel 1, 2,
... in the layout's order with the layout's limits and no offset, the coil pair on coil
channel 1 at the layout's coil constant: the paper's wiring for its setups.

Bad input is refused before any port is opened, in one line naming the actuator and the key
(:class:`~sandbox.errors.ParameterError`, exit 2): two actuators on one channel, more
actuators than the board's pins drive, a channel beyond them, a limit out of range (an angle
whose servo angle leaves the firmware's 0..180 deg, a current above the firmware's limit),
an actuator the layout does not have, a rotating magnet without a servo. After the port is
open and before ENABLE, :meth:`RigLayout.check_firmware` refuses a firmware that drives
fewer channels than the file uses (the same one line, exit 2): nothing is ever energised
for a layout the rig cannot drive.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hardware.commands import BY_BOARD, LIMIT_DEFAULTS, MAX_COILS, MAX_SERVOS
from sandbox.errors import ConfigError, ParameterError, check_range, parse_tree, read_text_file
from sandbox.magnetics.plant_io import ActuatorCommand

__all__ = ["CoilChannel", "RigLayout", "ServoChannel", "default_rig_layout", "load_rig_layout",
           "scenario_actuators"]

SERVO_KEYS = ("actuator", "channel", "angle_min_deg", "angle_max_deg", "offset_deg", "scale")
COIL_KEYS = ("actuator", "channel", "current_max_a", "k_t_per_a")
SERVO_HOME_DEG = 90.0
"""What an unused servo channel is sent (the firmware's boot angle)."""


@dataclass(frozen=True)
class Actuators:
    """What the scenario commands: its magnets (name, rotating, limits, deg) in the order of
    ``ActuatorCommand.magnet_angles_deg``, its coil pair (name, current limit in A, coil
    constant in T/A) and its small coils (names, in ``coil_currents_a``'s order)."""

    magnets: tuple[tuple[str, bool, float, float], ...]
    coil: tuple[str, float, float]
    small_coils: tuple[str, ...] = ()


@dataclass(frozen=True)
class ServoChannel:
    """A rotating magnet on a servo channel (see the module docstring for the keys)."""

    actuator: str
    magnet_index: int
    channel: int
    angle_min_deg: float
    angle_max_deg: float
    offset_deg: float = 0.0
    scale: float = 1.0

    def servo_deg(self, magnet_deg: float) -> float:
        """The servo angle for a magnet angle (clamped to this magnet's limits), deg."""
        a = min(max(float(magnet_deg), self.angle_min_deg), self.angle_max_deg)
        return self.offset_deg + self.scale * a

    def magnet_deg(self, servo_deg: float) -> float:
        """The magnet angle a servo angle means, deg (the calibration inverted)."""
        return (float(servo_deg) - self.offset_deg) / self.scale


@dataclass(frozen=True)
class CoilChannel:
    """A coil on a coil channel: ``coil_index`` -1 for the coil pair (the command's
    ``coil_current_a``), else its index in ``coil_currents_a``; ``gain`` amperes sent per
    ampere commanded (the layout's coil constant over this coil's fitted one)."""

    actuator: str
    coil_index: int
    channel: int
    current_max_a: float
    gain: float = 1.0

    def sent_a(self, current_a: float) -> float:
        """The current sent for a commanded one (clamped to this coil's limit), A."""
        i = float(current_a) if math.isfinite(float(current_a)) else 0.0
        i *= self.gain
        return min(max(i, -self.current_max_a), self.current_max_a)


@dataclass(frozen=True)
class RigLayout:
    """The rig's channels (see the module docstring)."""

    board: str
    servos: tuple[ServoChannel, ...]
    coils: tuple[CoilChannel, ...]
    n_magnets: int = 0
    source: str = field(default="", compare=False)

    @property
    def n_servo_channels(self) -> int:
        """Servo channels the firmware must drive (the highest one used; 2 at least, as
        protocol 3's SET addresses two)."""
        return max([2, *(s.channel for s in self.servos)])

    @property
    def n_coil_channels(self) -> int:
        """Coil channels the firmware must drive (the highest one used, 1 at least)."""
        return max([1, *(c.channel for c in self.coils)])

    @property
    def needs_caps(self) -> bool:
        """More than protocol 3's channels (servos 1, 2 and coil 1): the firmware is asked
        what it drives (``CAPS``) before ENABLE. Otherwise nothing new is sent, so a
        protocol-3 firmware without the N-channel commands still runs the paper's layouts."""
        return self.n_servo_channels > 2 or self.n_coil_channels > 1

    def check_firmware(self, n_servos: int, n_coils: int, port: str = "the port") -> None:
        """ParameterError (one line naming the actuator and the key) if an actuator's channel
        is beyond what the firmware drives (``CAPS``)."""
        for s in self.servos:
            if s.channel > n_servos:
                raise ParameterError(f"rig.servo.{s.actuator}.channel", s.channel, "",
                                     f"<= {n_servos}", f"the firmware on {port} drives "
                                     f"{n_servos} servos: build it with -DRIG_N_SERVOS="
                                     f"{self.n_servo_channels}")
        for c in self.coils:
            if c.channel > n_coils:
                raise ParameterError(f"rig.coil.{c.actuator}.channel", c.channel, "",
                                     f"<= {n_coils}", f"the firmware on {port} drives "
                                     f"{n_coils} coil channels: build it with -DRIG_N_COILS="
                                     f"{self.n_coil_channels}")

    def channel_values(self, command: ActuatorCommand, held_deg: Sequence[float],
                       n_servos: int, n_coils: int) -> tuple[list[float], list[float]]:
        """The set-points of every channel for a command: ``(currents_a, angles_deg)`` of
        lengths ``n_coils`` and ``n_servos`` (the firmware's). A channel no actuator uses gets
        0 A / its held angle; a non-finite angle keeps the held one."""
        angles = [float(held_deg[k]) if k < len(held_deg) else SERVO_HOME_DEG
                  for k in range(n_servos)]
        cmd_angles = tuple(command.magnet_angles_deg)
        for s in self.servos:
            if s.magnet_index < len(cmd_angles):
                a = float(cmd_angles[s.magnet_index])
                if math.isfinite(a):
                    angles[s.channel - 1] = s.servo_deg(a)
        currents = [0.0] * n_coils
        small = tuple(command.coil_currents_a)
        for c in self.coils:
            if c.coil_index < 0:
                currents[c.channel - 1] = c.sent_a(command.coil_current_a)
            elif c.coil_index < len(small):
                currents[c.channel - 1] = c.sent_a(small[c.coil_index])
        return currents, angles

    def actuator_state(self, currents_a: Sequence[float], angles_deg: Sequence[float],
                       commanded_deg: Sequence[float]) -> dict[str, float]:
        """The world's keys (``coil_current_a``, ``magnet1_angle_deg``...) from the channels'
        acknowledged values: each actuator's own value in the layout's units (the
        calibration inverted); a magnet without a servo (fixed) keeps ``commanded_deg``."""
        out = {"coil_current_a": 0.0}
        small: dict[int, float] = {}
        for c in self.coils:
            i = float(currents_a[c.channel - 1]) / c.gain
            if c.coil_index < 0:
                out["coil_current_a"] = i
            else:
                small[c.coil_index] = i
        mags = [float(a) for a in commanded_deg[: self.n_magnets]]
        mags += [0.0] * (self.n_magnets - len(mags))
        for s in self.servos:
            mags[s.magnet_index] = s.magnet_deg(angles_deg[s.channel - 1])
        for k, a in enumerate(mags):
            out[f"magnet{k + 1}_angle_deg"] = a
        for k in sorted(small):
            out[f"coil{k + 1}_current_a"] = small[k]
        return out


# ----------------------------------------------------------------------------- building


def scenario_actuators(module: Any, params: Any, n_angles: int) -> Actuators:
    """The actuators a scenario commands: its layout's (a module with ``layout_of``, as
    ``three-marbles``), else ``n_angles`` rotating magnets ``magnet1``.. over the firmware's
    angle range and the coil pair at ``coil.max_current_a`` and ``coil.k_t_per_a``."""
    layout_of = getattr(module, "layout_of", None)
    if layout_of is not None:
        lay = layout_of(params)
        h = lay.helmholtz
        coil = (h.name, max(abs(h.current_min_a), abs(h.current_max_a), abs(h.current_a)),
                h.k_t_per_a) if h is not None else ("coil", 0.0, params.coil.k_t_per_a)
        return Actuators(tuple((m.name, bool(m.rotating), float(m.angle_min_deg),
                                float(m.angle_max_deg)) for m in lay.magnets),
                         coil, tuple(c.name for c in lay.coils))
    lo, hi = LIMIT_DEFAULTS["angle_min_deg"], LIMIT_DEFAULTS["angle_max_deg"]
    return Actuators(tuple((f"magnet{k + 1}", True, lo, hi) for k in range(n_angles)),
                     ("coil", float(params.coil.max_current_a), float(params.coil.k_t_per_a)))


def default_rig_layout(acts: Actuators, board: str = "uno") -> RigLayout:
    """Every rotating magnet on servo channel 1, 2, ... in the layout's order, the coil pair
    on coil channel 1, the small coils on 2, 3, ...; the layout's limits, no calibration."""
    servos: list[dict[str, Any]] = []
    for name, rotating, lo, hi in acts.magnets:
        if rotating:
            servos.append({"actuator": name, "channel": len(servos) + 1,
                           "angle_min_deg": lo, "angle_max_deg": hi})
    cur = min(acts.coil[1], LIMIT_DEFAULTS["current_limit_a"]) or LIMIT_DEFAULTS[
        "current_limit_a"]
    coils = [{"actuator": acts.coil[0], "channel": 1, "current_max_a": cur}]
    for k, name in enumerate(acts.small_coils):
        coils.append({"actuator": name, "channel": k + 2,
                      "current_max_a": LIMIT_DEFAULTS["current_limit_a"]})
    return build_rig_layout({"board": board, "servo": servos, "coil": coils}, acts,
                            "the layout's default wiring")


def load_rig_layout(path: str | Path, acts: Actuators) -> RigLayout:
    """The rig's calibration file (TOML, see the module docstring), checked against the
    scenario's actuators.

    Raises
    ------
    ConfigError
        The file cannot be read or parsed.
    ParameterError
        A bad key or value: one line naming the actuator and the key.
    """
    p = Path(path)
    data = parse_tree(read_text_file(p, "rig file"), "toml", f"rig file {str(p)!r}")
    return build_rig_layout(data, acts, str(p))


def _index(where: str, v: Any, lo: int, hi: int, why: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise ParameterError(where, v, "", f"an integer in [{lo}, {hi}]", why)
    return int(v)


def build_rig_layout(data: Any, acts: Actuators, source: str = "") -> RigLayout:
    """A :class:`RigLayout` from parsed TOML ``data`` (see :func:`load_rig_layout`)."""
    if not isinstance(data, dict):
        raise ConfigError(f"rig file {source!r}: expected a table")
    for key in data:
        if key not in ("board", "servo", "coil"):
            raise ParameterError(f"rig.{key}", data[key], "", "the keys board, servo, coil")
    board_name = data.get("board", "uno")
    if board_name not in BY_BOARD:
        raise ParameterError("rig.board", board_name, "", ", ".join(BY_BOARD))
    board = BY_BOARD[board_name]
    max_s, max_c = min(board.max_servos, MAX_SERVOS), min(board.max_coils, MAX_COILS)
    fw_lo, fw_hi = LIMIT_DEFAULTS["angle_min_deg"], LIMIT_DEFAULTS["angle_max_deg"]
    fw_i = LIMIT_DEFAULTS["current_limit_a"]
    magnets = {m[0]: (k, m) for k, m in enumerate(acts.magnets)}
    tables = {}
    for kind in ("servo", "coil"):
        t = data.get(kind, [])
        if not isinstance(t, list) or not all(isinstance(x, dict) for x in t):
            raise ParameterError(f"rig.{kind}", type(t).__name__, "", f"an array of [[{kind}]] "
                                 "tables")
        tables[kind] = t
    if len(tables["servo"]) > max_s:
        raise ParameterError("rig.servo", f"{len(tables['servo'])} servos", "",
                             f"at most {max_s}", f"board {board.name}'s pins: {board.pins}")
    if len(tables["coil"]) > max_c:
        raise ParameterError("rig.coil", f"{len(tables['coil'])} coils", "",
                             f"at most {max_c}", f"board {board.name}'s pins: {board.pins}")
    servos: list[ServoChannel] = []
    used: dict[tuple[str, int], str] = {}
    seen: set[str] = set()
    for k, t in enumerate(tables["servo"]):
        name = t.get("actuator")
        w = f"rig.servo.{name}" if isinstance(name, str) and name else f"rig.servo[{k}]"
        if not isinstance(name, str) or name not in magnets:
            raise ParameterError(f"{w}.actuator", name, "", "a magnet of the layout: "
                                 + ", ".join(magnets))
        for key in t:
            if key not in SERVO_KEYS:
                raise ParameterError(f"{w}.{key}", t[key], "", "the keys " + ", ".join(SERVO_KEYS))
        if name in seen:
            raise ParameterError(f"{w}.actuator", name, "", "each magnet on one servo")
        seen.add(name)
        idx, (_, rotating, lay_lo, lay_hi) = magnets[name]
        if not rotating:
            raise ParameterError(f"{w}.actuator", name, "", "a rotating magnet (this one is "
                                 "fixed in the layout)")
        ch = _index(f"{w}.channel", t.get("channel", len(servos) + 1), 1, max_s,
                    f"board {board.name} drives {max_s} servos")
        if ("servo", ch) in used:
            raise ParameterError(f"{w}.channel", ch, "", "a channel no other actuator uses",
                                 f"{used[('servo', ch)]} is on servo channel {ch}")
        used[("servo", ch)] = name
        lo = check_range(f"{w}.angle_min_deg", t.get("angle_min_deg", lay_lo), "deg",
                         -360.0, 360.0)
        hi = check_range(f"{w}.angle_max_deg", t.get("angle_max_deg", lay_hi), "deg", lo, 360.0)
        scale = check_range(f"{w}.scale", t.get("scale", 1.0), "1", -10.0, 10.0)
        if scale == 0.0:
            raise ParameterError(f"{w}.scale", scale, "", "non-zero, within [-10, 10]")
        off = check_range(f"{w}.offset_deg", t.get("offset_deg", 0.0), "deg", -360.0, 360.0)
        for key, a in (("angle_min_deg", lo), ("angle_max_deg", hi)):
            sv = off + scale * a
            if not fw_lo - 1e-9 <= sv <= fw_hi + 1e-9:
                raise ParameterError(f"{w}.{key}", a, "deg", "an angle whose servo angle "
                                     f"offset_deg + scale * angle is within [{fw_lo:g}, "
                                     f"{fw_hi:g}]", f"the firmware's range; this one gives "
                                     f"{sv:g} deg")
        servos.append(ServoChannel(name, idx, ch, lo, hi, off, scale))
    missing = [m[0] for m in acts.magnets if m[1] and m[0] not in seen]
    if missing:
        raise ParameterError(f"rig.servo.{missing[0]}", "missing", "", "a [[servo]] for every "
                             "rotating magnet of the layout")
    coil_names = {acts.coil[0]: -1, "coil": -1}
    coil_names.update({n: k for k, n in enumerate(acts.small_coils)})
    coils: list[CoilChannel] = []
    seen_coils: set[int] = set()
    for k, t in enumerate(tables["coil"]):
        name = t.get("actuator")
        w = f"rig.coil.{name}" if isinstance(name, str) and name else f"rig.coil[{k}]"
        if not isinstance(name, str) or name not in coil_names:
            raise ParameterError(f"{w}.actuator", name, "", "a coil of the layout: "
                                 + ", ".join(dict.fromkeys([acts.coil[0], *acts.small_coils])))
        for key in t:
            if key not in COIL_KEYS:
                raise ParameterError(f"{w}.{key}", t[key], "", "the keys " + ", ".join(COIL_KEYS))
        ci = coil_names[name]
        if ci in seen_coils:
            raise ParameterError(f"{w}.actuator", name, "", "each coil on one channel")
        seen_coils.add(ci)
        ch = _index(f"{w}.channel", t.get("channel", len(coils) + 1), 1, max_c,
                    f"board {board.name} drives {max_c} coil channels")
        if ("coil", ch) in used:
            raise ParameterError(f"{w}.channel", ch, "", "a channel no other actuator uses",
                                 f"{used[('coil', ch)]} is on coil channel {ch}")
        used[("coil", ch)] = name
        imax = check_range(f"{w}.current_max_a", t.get("current_max_a", fw_i), "A", 0.0, fw_i,
                           lo_open=True)
        gain = 1.0
        if "k_t_per_a" in t:
            if ci >= 0:
                raise ParameterError(f"{w}.k_t_per_a", t["k_t_per_a"], "T/A", "only for the "
                                     "coil pair (a small coil's field is its loop model's)")
            from hardware.calibration import check_coil_constant

            try:
                k_fit = check_coil_constant(t["k_t_per_a"])
            except ParameterError as exc:
                raise ParameterError(f"{w}.k_t_per_a", exc.value, "T/A", exc.allowed) from None
            gain = float(acts.coil[2]) / k_fit
        coils.append(CoilChannel(name, ci, ch, imax, gain))
    if -1 not in seen_coils:
        raise ParameterError(f"rig.coil.{acts.coil[0]}", "missing", "", "a [[coil]] for the "
                             "coil pair")
    return RigLayout(board.name, tuple(servos), tuple(coils), len(acts.magnets), source)
