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

Examples
--------
>>> from sandbox.params import default_params
>>> from sandbox.magnetics.commands import ActuatorCommand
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

from sandbox.errors import ParameterError, check_finite, check_range
from sandbox.magnetics.commands import ActuatorCommand
from sandbox.world.kernel import ffi as _kffi


def _struct_field(name: str, doc: str, settable: bool = False) -> property:
    """An attribute that reads (and writes) the field ``name`` of ``self.struct``."""

    def get(self: Actuators) -> float:
        return getattr(self.struct, name)

    def put(self: Actuators, v: float) -> None:
        setattr(self.struct, name, v)

    return property(get, put if settable else None, doc=doc)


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
        if initial is not None:
            self.command(initial)
            self.current_a = self.commanded_current_a
            self.angles_deg = self.commanded_angles_deg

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
        i_c = check_finite("coil_current_a", cmd.coil_current_a, "A")
        self.commanded_current_a = min(max(i_c, -self.max_current_a), self.max_current_a)
        angles = tuple(cmd.magnet_angles_deg)
        if angles:
            if len(angles) != self.n_magnets:
                raise ParameterError(
                    "magnet_angles_deg", angles, "deg", f"{self.n_magnets} angle(s), one per magnet"
                )
            self.commanded_angles_deg = tuple(
                check_finite(f"magnet{k + 1}_angle_deg", a, "deg") for k, a in enumerate(angles)
            )

    # ------------------------------------------------------------------ dynamics
    def advance(self, dt_s: float) -> None:
        """Advance the actuators by ``dt_s`` and add the energy used over the step.

        ``fm_actuators`` in ``sandbox/world/kernel.c`` is the same arithmetic in C.
        """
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
        return out

    def commanded(self) -> dict[str, float]:
        """Commanded (clipped) values, same keys as :meth:`state`."""
        out = {"coil_current_a": self.commanded_current_a}
        for k, a in enumerate(self.commanded_angles_deg):
            out[f"magnet{k + 1}_angle_deg"] = a
        return out

    def _energy(self) -> dict[str, float]:
        out = {"coil": self.struct.e_coil}
        for k, key in enumerate(self._keys):
            out[key] = self._e_mag[k]
        return out

    def energy_j(self) -> dict[str, float]:
        """Energy used so far per actuator in J, plus ``"total"``."""
        out = self._energy()
        out["total"] = sum(out.values())
        return out

    def snapshot(self) -> dict[str, Any]:
        """State as plain values (see :meth:`restore`)."""
        return dict(
            ic=self.commanded_current_a,
            i=self.current_a,
            ac=self.commanded_angles_deg,
            a=self.angles_deg,
            e=self._energy(),
        )

    def restore(self, s: dict[str, Any]) -> None:
        """Return to a :meth:`snapshot`."""
        self.commanded_current_a, self.current_a = s["ic"], s["i"]
        self.commanded_angles_deg, self.angles_deg = s["ac"], s["a"]
        self.struct.e_coil = s["e"]["coil"]
        for k, key in enumerate(self._keys):
            self._e_mag[k] = s["e"][key]
