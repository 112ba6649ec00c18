"""Actuator dynamics and energy of the simulated rig.

The coil current follows its command with a first-order lag of time constant ``tau = L / R``
(``coil.inductance_h`` / ``coil.resistance_ohm``), limited by the driver's slew rate
(``coil.slew_a_per_s``) and its current limit (``coil.max_current_a``, the command is clipped
to it). Each servo turns towards its commanded angle at ``magnets.servo_rate_deg_s``.

Energy, accumulated per actuator (keys ``"coil"``, ``"magnet1"``, ``"magnet2"``...):

- coil: ``integral I^2 R dt``, exact for the piecewise-linear current of each step
  (``R dt (I0^2 + I0 I1 + I1^2) / 3``);
- each rotating magnet: ``servo_hold_w * dt`` plus ``servo_move_j_per_deg * |d angle|``.
  A fixed magnet (Setup 1) has no servo and uses no energy: pass ``rotating``.

Non-idealities of a real rig (the ``actuators`` block, issue 17; all off by default):

- at the command (no cost per step, the compiled kernel keeps its fast path): the coil DAC
  rounds the current to ``2 I_max / 2^bits``; a servo rounds the angle to its resolution and
  ignores a new command within its deadband of the current target; a stepper drive rounds to
  ``360 / (steps_per_rev microsteps)`` deg; gear backlash is a play operator of width ``b``
  on the angle (after a reversal the magnet sits ``b / 2`` behind the servo; the take-up time
  ``b / rate``, ms, is neglected);
- per physics step (the actuators then advance in Python, the kernel steps one by one): the
  coil current ripple ``A sin(2 pi f t)`` and white noise (``noise_std_a`` per step, from the
  run's generator) ride on the driver's current; with ``thermal`` the winding's temperature
  rise ``theta`` follows ``tau_th dtheta/dt = P R_th - theta`` (exact step for the step's
  ``P = I^2 R``), ``R = R_20 (1 + alpha theta)``, ``L / R`` follows; a voltage-mode driver
  sets ``V = I_cmd R_20`` so its current settles at ``I_cmd R_20 / R``.

Examples
--------
>>> from sandbox.params import default_params
>>> from sandbox.magnetics.plant_io import ActuatorCommand
>>> a = Actuators(default_params(), n_magnets=1)
>>> a.command(ActuatorCommand(1.0, (0.0,)))
>>> for _ in range(1000):
...     a.advance(1e-3)
>>> round(a.current_a, 6)
1.0
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from sandbox.errors import ParameterError, check_finite, check_range
from sandbox.magnetics.plant_io import ActuatorCommand
from sandbox.world.kernel import ffi as _kffi


def _struct_field(name: str, doc: str, settable: bool = False) -> property:
    """An attribute that reads (and writes) the field ``name`` of ``self.struct``."""

    def get(self: Actuators) -> float:
        return getattr(self.struct, name)

    def put(self: Actuators, v: float) -> None:
        setattr(self.struct, name, v)

    return property(get, put if settable else None, doc=doc)


def energy_total_j(e_coil, e_mag):
    """The actuators' total energy (J): 0, plus the coil's ``e_coil``, plus each magnet's
    ``e_mag[k]`` in order; floats, or arrays over worlds (``e_mag`` rows of ``(N,)``: the
    batched vector env's, :meth:`sandbox.ensemble.WorldBatch.energies`), the same bits."""
    t = 0 + e_coil
    for e in e_mag:
        t = t + e
    return t


def clip_current_a(current_a, max_current_a):
    """The coil set-point(s) the actuator takes: ``current_a`` (A) clipped to
    ``+-max_current_a`` (A); floats or arrays (an ensemble's members), the same bits (a float
    takes Python's min/max: numpy's costs 1.5 us a call on every tick)."""
    if type(current_a) is float:
        return min(max(current_a, -max_current_a), max_current_a)
    return np.minimum(np.maximum(current_a, -max_current_a), max_current_a)

class Actuators:
    """Coil driver and servos: commanded values, actual values, energy.

    Parameters
    ----------
    params : sandbox.params.Params
        Uses the ``coil`` and ``magnets`` blocks.
    n_magnets : int
        Number of permanent magnets (one servo each, unless ``rotating`` says otherwise).
    rotating : sequence of bool, optional
        Which magnets sit on a servo (default: all).
    resistance_ohm : float, optional
        Coil resistance for the energy and the time constant (default ``coil.resistance_ohm``).
    initial : ActuatorCommand, optional
        Starting state: commanded and actual values set at once, without a transient.
    """

    def __init__(
        self,
        params: Any,
        n_magnets: int,
        rotating: Sequence[bool] | None = None,
        resistance_ohm: float | None = None,
        initial: ActuatorCommand | None = None,
        rng: Any = None,
        coils: Sequence[Any] = (),
    ):
        c, m = params.coil, params.magnets
        self.n_magnets = int(n_magnets)
        if rotating is None:
            rotating = [True] * self.n_magnets
        if len(rotating) != self.n_magnets:
            raise ParameterError("rotating", tuple(rotating), "", f"{self.n_magnets} flags")
        self.rotating = tuple(bool(x) for x in rotating)
        self._keys = tuple(f"magnet{k + 1}" for k in range(self.n_magnets))
        r = c.resistance_ohm if resistance_ohm is None else resistance_ohm
        r = check_range("coil.resistance_ohm", r, "ohm", 0.0, None, lo_open=True)
        self.inductance_h = float(c.inductance_h)
        self.max_current_a = float(c.max_current_a)
        # state and constants live in a struct that the compiled step kernel advances as well
        n = max(self.n_magnets, 1)
        a = self.struct = _kffi.new("fm_act *")
        self._angles = _kffi.new("double[]", n)
        self._commanded = _kffi.new("double[]", n)
        self._e_mag = _kffi.new("double[]", n)
        self._rot = _kffi.new("int[]", [1 if r else 0 for r in self.rotating] or [0])
        a.angles, a.commanded_angles, a.e_mag, a.rotating = (
            self._angles,
            self._commanded,
            self._e_mag,
            self._rot,
        )
        a.n_mag = self.n_magnets
        a.resistance = r
        a.tau = self.inductance_h / r
        a.slew = float(c.slew_a_per_s)
        a.servo_rate = float(m.servo_rate_deg_s)
        a.servo_hold = float(m.servo_hold_w)
        a.servo_move = float(m.servo_move_j_per_deg)
        self._setup_errors(getattr(params, "actuators", None), rng)
        # an array's small coils (sandbox.arrays.layout.Coil: current_max_a, slew_a_per_s):
        # each current a state that slews to its command; advanced in Python every step
        self.coils = tuple(coils)
        self.coil_currents_a = [0.0] * len(self.coils)
        self.commanded_coil_currents_a = [0.0] * len(self.coils)
        if self.coils:
            self.per_step = True
        if initial is not None:
            self.command(initial)
            self.current_a = self.commanded_current_a
            self.angles_deg = self.commanded_angles_deg
            self._clean = self.current_a

    # ------------------------------------------------------------------ state
    current_a = _struct_field("current", "Actual coil current in A.", settable=True)
    commanded_current_a = _struct_field(
        "commanded", "Commanded (clipped) coil current in A.", settable=True
    )
    resistance_ohm = _struct_field("resistance", "Coil resistance in ohm.")
    tau_s = _struct_field("tau", "Coil time constant L / R in s.")
    slew_a_per_s = _struct_field("slew", "Driver slew rate in A/s.")
    servo_rate_deg_s = _struct_field("servo_rate", "Servo speed in deg/s.")
    servo_hold_w = _struct_field("servo_hold", "Servo power while holding, W.")
    servo_move_j_per_deg = _struct_field("servo_move", "Servo energy per degree turned, J/deg.")

    @property
    def dac_lsb_a(self) -> float:
        """The coil driver's current step, A (0: a continuous current)."""
        return self._dac_lsb

    @property
    def shapes_angles(self) -> bool:
        """Whether :meth:`command` shapes the angle commands (a drive's resolution, deadband
        or backlash); False: each finite angle is set as it is."""
        return self._angle_errors

    @property
    def angles_deg(self) -> tuple[float, ...]:
        """Actual magnet angles in deg."""
        return tuple(self._angles[0 : self.n_magnets])

    @angles_deg.setter
    def angles_deg(self, v: Sequence[float]) -> None:
        self._angles[0 : self.n_magnets] = list(v)

    @property
    def commanded_angles_deg(self) -> tuple[float, ...]:
        """Commanded magnet angles in deg."""
        return tuple(self._commanded[0 : self.n_magnets])

    @commanded_angles_deg.setter
    def commanded_angles_deg(self, v: Sequence[float]) -> None:
        self._commanded[0 : self.n_magnets] = list(v)

    # ------------------------------------------------------------------ commands
    def command(self, cmd: ActuatorCommand) -> None:
        """Set new set-points. The current is clipped to +-``coil.max_current_a``.

        An empty ``magnet_angles_deg`` keeps the previous angle commands.
        """
        i_c = clip_current_a(check_finite("coil_current_a", cmd.coil_current_a, "A"),
                             self.max_current_a)
        if self._dac_lsb > 0.0:
            i_c = min(max(round(i_c / self._dac_lsb) * self._dac_lsb, -self.max_current_a),
                      self.max_current_a)
        self.commanded_current_a = i_c
        angles = tuple(cmd.magnet_angles_deg)
        if angles:
            if len(angles) != self.n_magnets:
                raise ParameterError(
                    "magnet_angles_deg", angles, "deg", f"{self.n_magnets} angle(s), one per magnet"
                )
            angles = tuple(
                check_finite(f"magnet{k + 1}_angle_deg", a, "deg") for k, a in enumerate(angles)
            )
            if self._angle_errors:
                angles = self._shape_angles(angles)
            self.commanded_angles_deg = angles
        small = tuple(cmd.coil_currents_a)
        if small:  # empty keeps the previous commands
            if len(small) != len(self.coils):
                raise ParameterError("coil_currents_a", small, "A",
                                     f"{len(self.coils)} current(s), one per small coil")
            self.commanded_coil_currents_a = [
                clip_current_a(check_finite(f"coil{k + 1}_current_a", v, "A"), c.current_max_a)
                for k, (v, c) in enumerate(zip(small, self.coils, strict=True))]

    # ------------------------------------------------------------------ non-idealities
    def _setup_errors(self, e: Any, rng: Any) -> None:
        """Resolve the ``actuators`` block (issue 17) once."""
        self._rng = rng
        self._dac_lsb = 0.0
        self._res_deg = self._dead_deg = self._backlash_deg = 0.0
        self._ripple_a = self._noise_a = 0.0
        self._ripple_hz = 100.0
        self._thermal = False
        self._voltage_mode = False
        if e is not None:
            if e.dac_bits > 0:
                self._dac_lsb = 2.0 * self.max_current_a / 2.0**e.dac_bits
            if e.drive == "stepper":
                self._res_deg = 360.0 / (e.stepper_steps_per_rev * e.stepper_microsteps)
            else:
                self._res_deg = float(e.servo_resolution_deg)
                self._dead_deg = float(e.servo_deadband_deg)
            self._backlash_deg = float(e.servo_backlash_deg)
            self._ripple_a, self._ripple_hz = float(e.ripple_a), float(e.ripple_hz)
            self._noise_a = float(e.noise_std_a)
            self._thermal = bool(e.thermal)
            self._voltage_mode = self._thermal and e.driver_mode == "voltage"
            self._alpha = float(e.tempco_per_k)
            self._r_th = float(e.thermal_resistance_k_per_w)
            self._tau_th = float(e.thermal_time_constant_s)
        self._angle_errors = self._res_deg > 0.0 or self._dead_deg > 0.0 or self._backlash_deg > 0
        self._servo_target: list[float | None] = [None] * self.n_magnets
        self._out_target: list[float | None] = [None] * self.n_magnets
        #: the actuators must advance in Python every step (ripple, noise, heating)
        self.per_step = self._ripple_a > 0.0 or self._noise_a > 0.0 or self._thermal
        if self._noise_a > 0.0 and rng is None:
            raise ParameterError("actuators.noise_std_a", self._noise_a, "A",
                                 "0 without the run's generator")
        self._r20 = float(self.struct.resistance)
        self._theta = 0.0  # winding temperature rise, K
        self._clean = 0.0  # the driver's current without ripple and noise, A
        self._t = 0.0  # actuator time for the ripple, s

    def _shape_angles(self, angles: Sequence[float]) -> tuple[float, ...]:
        """Resolution, deadband, backlash: the angle the magnet is driven to, per magnet."""
        out = []
        for k, a in enumerate(angles):
            if self._res_deg > 0.0:
                a = round(a / self._res_deg) * self._res_deg
            prev = self._servo_target[k]
            if prev is not None and abs(a - prev) <= self._dead_deg:
                a = prev  # inside the deadband: the servo does not react
            self._servo_target[k] = a
            o = self._out_target[k]
            h = 0.5 * self._backlash_deg
            if o is None or h == 0.0:
                o = a
            elif a > o + h:
                o = a - h
            elif a < o - h:
                o = a + h
            self._out_target[k] = o
            out.append(o)
        return tuple(out)

    @property
    def coil_temperature_rise_k(self) -> float:
        """Winding temperature above ambient, K (0 unless ``actuators.thermal``)."""
        return self._theta

    def _advance_per_step(self, dt_s: float) -> None:
        """:meth:`advance` with ripple, noise and heating (Python only; see the module doc)."""
        st = self.struct
        i0 = self._clean
        r = self._r20 * (1.0 + self._alpha * self._theta) if self._thermal else self._r20
        ic = st.commanded * (self._r20 / r) if self._voltage_mode else st.commanded
        tau = self.inductance_h / r
        if i0 != ic:
            target = ic + (i0 - ic) * math.exp(-dt_s / tau) if tau > 0.0 else ic
            step = st.slew * dt_s
            d = min(max(target - i0, -step), step)
            i1 = i0 + d
            if (ic - i1) * (ic - i0) < 0.0:
                i1 = ic
        else:
            i1 = i0
        i_seen0 = st.current
        self._t += dt_s
        off = 0.0
        if self._ripple_a > 0.0:
            off += self._ripple_a * math.sin(2.0 * math.pi * self._ripple_hz * self._t)
        if self._noise_a > 0.0:
            off += self._noise_a * float(self._rng.standard_normal())
        i_seen1 = i1 + off
        p_mean = r * (i_seen0 * i_seen0 + i_seen0 * i_seen1 + i_seen1 * i_seen1) / 3.0
        st.e_coil += p_mean * dt_s
        if self._thermal:
            ss = p_mean * self._r_th
            self._theta = ss + (self._theta - ss) * math.exp(-dt_s / self._tau_th)
            st.resistance = self._r20 * (1.0 + self._alpha * self._theta)
            st.tau = self.inductance_h / st.resistance
        self._clean = i1
        st.current = i_seen1
        self._advance_servos(dt_s)
        if self.coils:
            self._advance_small_coils(dt_s)

    def _advance_small_coils(self, dt_s: float) -> None:
        """Each small coil's current one step towards its command at its slew rate."""
        cur, com = self.coil_currents_a, self.commanded_coil_currents_a
        for k, c in enumerate(self.coils):
            step = c.slew_a_per_s * dt_s
            cur[k] += min(max(com[k] - cur[k], -step), step)

    # ------------------------------------------------------------------ dynamics
    def advance(self, dt_s: float) -> None:
        """Advance the actuators by ``dt_s`` and add the energy used over the step.

        ``fm_actuators`` in ``sandbox/world/kernel.c`` is the same arithmetic in C.
        """
        if self.per_step:
            self._advance_per_step(dt_s)
            return
        st = self.struct
        i0 = st.current
        ic = st.commanded
        if i0 != ic:
            if st.tau > 0.0:
                target = ic + (i0 - ic) * math.exp(-dt_s / st.tau)
            else:
                target = ic
            step = st.slew * dt_s
            d = target - i0
            if d > step:
                d = step
            elif d < -step:
                d = -step
            i1 = i0 + d
            if (ic - i1) * (ic - i0) < 0.0:  # never overshoot the command
                i1 = ic
            st.current = i1
        else:
            i1 = i0
        st.e_coil += st.resistance * dt_s * (i0 * i0 + i0 * i1 + i1 * i1) / 3.0
        self._advance_servos(dt_s)

    def _advance_servos(self, dt_s: float) -> None:
        st = self.struct
        n = self.n_magnets
        if n:
            ang, com, e = self._angles, self._commanded, self._e_mag
            if ang[0:n] != com[0:n]:
                step = st.servo_rate * dt_s
                for k in range(n):
                    a, ac = ang[k], com[k]
                    d = ac - a
                    if d > step:
                        a1 = a + step
                    elif d < -step:
                        a1 = a - step
                    else:
                        a1 = ac
                    if self.rotating[k]:
                        e[k] += st.servo_move * abs(a1 - a)
                    ang[k] = a1
            hold = st.servo_hold * dt_s
            for k in range(n):
                if self.rotating[k]:
                    e[k] += hold

    # ------------------------------------------------------------------ reports
    def state(self) -> dict[str, float]:
        """Actual values, units in the keys (``coil_current_a``, ``magnet1_angle_deg``...)."""
        out = {"coil_current_a": self.current_a}
        for k, a in enumerate(self.angles_deg):
            out[f"magnet{k + 1}_angle_deg"] = a
        for k, a in enumerate(self.coil_currents_a):  # small coils (ActuatorCommand's keys)
            out[f"coil{k + 1}_current_a"] = a
        return out

    def commanded(self) -> dict[str, float]:
        """Commanded (clipped) values, same keys as :meth:`state`."""
        out = {"coil_current_a": self.commanded_current_a}
        for k, a in enumerate(self.commanded_angles_deg):
            out[f"magnet{k + 1}_angle_deg"] = a
        for k, a in enumerate(self.commanded_coil_currents_a):
            out[f"coil{k + 1}_current_a"] = a
        return out

    def _energy(self) -> dict[str, float]:
        out = {"coil": self.struct.e_coil}
        for k, key in enumerate(self._keys):
            out[key] = self._e_mag[k]
        return out

    def energy_j(self) -> dict[str, float]:
        """Energy used so far per actuator in J, plus ``"total"``."""
        out = self._energy()
        out["total"] = self.total_energy_j()
        return out

    def total_energy_j(self) -> float:
        """Energy used so far by all actuators in J: the coil's, then each magnet's, summed
        in that order from 0 (``energy_j()["total"]``; the batched vector env reads it a tick
        for every copy, without the dict)."""
        return energy_total_j(self.struct.e_coil, self._e_mag[0:self.n_magnets])

    def snapshot(self) -> dict[str, Any]:
        """State as plain values (see :meth:`restore`)."""
        small = ({"small": (tuple(self.commanded_coil_currents_a), tuple(self.coil_currents_a))}
                 if self.coils else {})
        return dict(
            **small,
            ic=self.commanded_current_a,
            i=self.current_a,
            ac=self.commanded_angles_deg,
            a=self.angles_deg,
            e=self._energy(),
            errors=(self._theta, self._clean, self._t, tuple(self._servo_target),
                    tuple(self._out_target), self.struct.resistance, self.struct.tau),
        )

    def restore(self, s: dict[str, Any]) -> None:
        """Return to a :meth:`snapshot`."""
        self.commanded_current_a, self.current_a = s["ic"], s["i"]
        self.commanded_angles_deg, self.angles_deg = s["ac"], s["a"]
        if "small" in s:
            self.commanded_coil_currents_a = list(s["small"][0])
            self.coil_currents_a = list(s["small"][1])
        self.struct.e_coil = s["e"]["coil"]
        for k, key in enumerate(self._keys):
            self._e_mag[k] = s["e"][key]
        if "errors" in s:
            th, cl, t, st_, ot, r, tau = s["errors"]
            self._theta, self._clean, self._t = th, cl, t
            self._servo_target, self._out_target = list(st_), list(ot)
            self.struct.resistance, self.struct.tau = r, tau


# -- parameter block actuators.* (see sandbox.blocks) ---------------------------------------------

from dataclasses import dataclass  # noqa: E402

from sandbox.params import Block, p, register_block  # noqa: E402


@register_block("actuators")
@dataclass(frozen=True)
class ActuatorErrors(Block):
    """Actuators as a rig has them: quantisation, deadband, backlash, ripple, noise, heating."""

    drive: str = p(
        "servo",
        "",
        "what turns a magnet: a hobby servo, or a stepper motor (angles on its step grid)",
        "rig notes: hobby servo",
        choices=("servo", "stepper"),
    )
    servo_resolution_deg: float = p(
        0.0,
        "deg",
        "servo angle resolution (commands rounded to it; 0 = ideal)",
        "rig preset 0.18 deg: 1 us of a 1000 us pulse span over 180 deg",
        0.0,
        45.0,
    )
    servo_deadband_deg: float = p(
        0.0,
        "deg",
        "servo deadband: a new command within it of the current target is ignored",
        "rig preset 0.9 deg: 5 us deadband of a standard analogue servo (datasheet, e.g. "
        "Hitec HS-422) over 1000 us per 180 deg",
        0.0,
        45.0,
    )
    servo_backlash_deg: float = p(
        0.0,
        "deg",
        "gear backlash: the magnet lags the servo by half of it after a reversal",
        "rig preset 1 deg: plastic-gear hobby servo, order of magnitude",
        0.0,
        45.0,
    )
    stepper_steps_per_rev: int = p(
        200, "1", "full steps per revolution (stepper drive)", "1.8 deg hybrid stepper", 1, 100000
    )
    stepper_microsteps: int = p(
        16, "1", "microsteps per full step (stepper drive)", "A4988/DRV8825 up to 16/32", 1, 256
    )
    dac_bits: int = p(
        0,
        "1",
        "coil driver DAC resolution over +-coil.max_current_a (0 = ideal)",
        "rig preset 12 bit: a common microcontroller DAC / PWM resolution",
        0,
        32,
    )
    ripple_a: float = p(
        0.0,
        "A",
        "amplitude of the coil current ripple (sinusoid at ripple_hz)",
        "rig preset 5 mA: a linear driver fed from a rectified supply, order of magnitude",
        0.0,
        10.0,
    )
    ripple_hz: float = p(
        100.0, "Hz", "ripple frequency", "twice 50 Hz mains (full-wave rectified)", 0.0, 1e6, True
    )
    noise_std_a: float = p(
        0.0,
        "A",
        "white noise on the coil current per physics step (1 sigma)",
        "rig preset 2 mA, order of magnitude of a driver's current noise",
        0.0,
        10.0,
    )
    thermal: bool = p(
        False, "", "coil resistance rises with its temperature (I^2 R heating)", "off: ideal"
    )
    tempco_per_k: float = p(
        0.00393,
        "1/K",
        "temperature coefficient of the winding's resistance",
        "copper at 20 C (CRC Handbook)",
        0.0,
        0.1,
    )
    thermal_resistance_k_per_w: float = p(
        2.0,
        "K/W",
        "coil-to-ambient thermal resistance (steady rise = P R_th)",
        "chosen: an open-air coil pair of a few hundred grams",
        0.0,
        1e4,
        True,
    )
    thermal_time_constant_s: float = p(
        600.0,
        "s",
        "thermal time constant of the coil",
        "chosen: minutes for a coil of a few hundred grams of copper",
        0.0,
        1e7,
        True,
    )
    driver_mode: str = p(
        "current",
        "",
        "current-mode driver (the current follows the command) or voltage-mode "
        "(V = I_cmd R_20, the current falls as R rises)",
        "both are common lab drivers",
        choices=("current", "voltage"),
    )
