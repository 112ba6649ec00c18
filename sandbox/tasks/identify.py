"""System identification experiment: a closed-loop multi-sine of desired positions.

Run it with ``sandbox run identify [--set task.setup=2]`` in simulation or
``sandbox hw run identify ...`` on the rig, then fit the twin to the log with
``sandbox fit RUN_DIR --fit beta,moment,k,latency`` (see ``docs/calibration.md``).

Design
------
The plant along the channel is ``m x'' = F(x, u) - c x'`` with ``c = 6 pi beta R mu``
(Eq 1, 2) and the magnetic force of Eq 3. Dividing by the (known) mass, a trajectory fixes
the drag rate ``c / m`` and the force per mass ``F / m``; the force itself has two parts of
different shape: the magnet's own field on itself (``chi_eff |m|^2``, no coil) and the
magnet's gradient times the coil field (``chi_eff |m| k I``). Three things must therefore be
told apart from one run: drag, and the two force scales.

* **Drag against the force scale.** Around the operating point the loop sees
  ``x(w) / u(w) = b / (-w^2 + i w c/m - kappa)``. A single frequency fixes only one complex
  ratio, which a larger force with more drag can reproduce as well as a smaller force with
  less. The reference is a sum of sines at periods of 30, 8, 3 and 1.5 s (0.2 - 4.2 rad/s, around
  ``c / m`` = 1.7 /s of the default marble at beta = 1, 2.8 /s at beta = 1.7): at the slow
  component the force mainly balances drag plus the destabilising stiffness (``c w`` against
  ``kappa``, the part in phase with position), at the fast one inertia ``m w^2`` is as large as
  drag (``c w``). The known mass is the yardstick: the phase between force and motion across
  the components fixes ``c / m``, and ``F / m`` follows from the amplitude. One sine at a
  single period would leave ``beta`` and the force scale correlated near -1.
* **The two force scales.** The slow large component moves the marble over 2.5 cm, so the
  shape ``r^-7`` of the magnet-on-itself term and the ``r^-4`` of the coil term differ
  along the path, and (Setup 1) the current changes sign. ``chi``, ``volume`` and ``moment``
  enter only through ``chi_eff |m|^2`` and ``chi_eff |m| k`` (the volume cancels from
  ``F / m`` and is in ``c / m`` only through ``R^-2``): the fit reports these combinations.
* **Latency** is the lag between the applied actuator values (logged) and the measured motion;
  it is found by profiling whole frames. The fastest component (1.5 s) is there for it: a
  frame of delay is a phase of 0.14 rad at 4.2 rad/s, which drag and inertia cannot mimic at
  all four frequencies at once.

Safe region: the centre ``task.center_m`` (default 0) and the summed amplitudes (18.1 mm
times 0.7 in Setups 1 and 2, times 0.4 in Setup 3) keep the marble at least 7 cm from the
magnets, outside the crossover distance (4.5 cm at 2 A for the default magnet). With the
default plant a few % of the ticks touch an actuator limit (``saturated_fraction`` in
``metrics.json``); the fit replays the applied values, so saturation costs excitation, not
correctness. A ``captured`` event means the region was not safe for that plant: lower
``task.scale``. The amplitudes fade in over ``task.ramp_s`` so the first seconds do not ask
for a step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sandbox.control.trajectories import FadeIn, multisine
from sandbox.errors import ParameterError
from sandbox.magnetics.actuation import build_actuation_map
from sandbox.params import Block, Params, p
from sandbox.tasks.base import Scenario, magnets_world, tracking_scenario
from sandbox.tasks.registry import register

NAME = "identify"
DESCRIPTION = "system identification: closed-loop multi-sine of x_d in a safe region, 60 s"

SAFE_MARGIN_M = 0.07  # closest approach to any magnet centre the design allows, m
# Setup 1: 0.7 keeps the coil's I^2 t within the rig firmware's thermal budget (1.2 A
# continuous + 4 A^2 s; 1.0 trips it after about 12 s with beta = 1.7). Setups 2 and 3 have
# less force in the middle of the channel (repulsion only in Setup 3): smaller amplitudes keep
# their actuators off the limits most of the time.
SETUP_SCALE = {1: 0.7, 2: 0.7, 3: 0.4}


@dataclass(frozen=True)
class TaskParams(Block):
    """The experiment's parameters (``task.*`` keys)."""

    _prefix = "task"
    setup: int = p(1, "1", "magnetic setup: 1, 2 or 3", "the paper's three setups", 1, 3)
    duration_s: float = p(60.0, "s", "run length", "issue 12: one 60 s run", 0.0, 1e5, True)
    center_m: float = p(0.0, "m", "centre of the excitation", "workspace centre", -0.03, 0.03)
    scale: float = p(
        1.0,
        "1",
        "multiplier on every amplitude",
        "1: 12 + 4 + 1.5 + 0.6 mm times the setup's factor (SETUP_SCALE)",
        0.0,
        2.0,
        True,
    )
    amp1_m: float = p(0.012, "m", "amplitude of the slow component", "chosen", 0.0, 0.03)
    period1_s: float = p(30.0, "s", "period of the slow component", "chosen", 0.1, 1e4)
    amp2_m: float = p(0.004, "m", "amplitude of the middle component", "chosen", 0.0, 0.03)
    period2_s: float = p(8.0, "s", "period of the middle component", "chosen", 0.1, 1e4)
    amp3_m: float = p(0.0015, "m", "amplitude of the fast component", "chosen", 0.0, 0.03)
    period3_s: float = p(
        3.0, "s", "period of the fast component", "chosen: inertia ~ drag", 0.1, 1e4
    )
    amp4_m: float = p(
        0.0006, "m", "amplitude of the fastest component", "chosen: times the latency", 0.0, 0.03
    )
    period4_s: float = p(1.5, "s", "period of the fastest component", "chosen", 0.1, 1e4)
    ramp_s: float = p(4.0, "s", "fade-in of the amplitudes", "chosen", 0.0, 100.0)


def default_params() -> Params:
    """Defaults of this scenario: the common tree plus ``TaskParams``."""
    return Params(task=TaskParams())


def trajectory(params: Params) -> FadeIn:
    """The reference of the experiment (:func:`~sandbox.control.trajectories.multisine`);
    ParameterError if it leaves the safe region."""
    t = params.task
    amps = tuple(
        t.scale * SETUP_SCALE[int(t.setup)] * a for a in (t.amp1_m, t.amp2_m, t.amp3_m, t.amp4_m)
    )
    # Schroeder-like phases keep the peak of the sum below the sum of the amplitudes
    phases = tuple(math.pi * i * i / 4.0 for i in range(4))
    reach = abs(t.center_m) + sum(amps)
    limit = params.magnets.distance_m - SAFE_MARGIN_M
    if t.setup != 3 and t.center_m - sum(amps) < -limit:
        raise ParameterError(
            "task.center_m",
            t.center_m,
            "m",
            f">= {-limit + sum(amps):.4g} (safe region)",
            hint="the excitation would come within 7 cm of the magnet",
        )
    if reach > min(limit, params.channel.half_length_m - params.marble.radius_m - 0.01):
        raise ParameterError(
            "task.scale",
            t.scale,
            "1",
            "a smaller value (safe region)",
            hint=f"the excitation reaches |x| = {reach:.4g} m",
        )
    return multisine(
        amps, (t.period1_s, t.period2_s, t.period3_s, t.period4_s), phases, t.center_m, t.ramp_s
    )


def make_world(params: Params):
    """The setup's world with one ferrofluid marble at the centre, at rest."""
    world = magnets_world(params, int(params.task.setup))
    world.add_ferrofluid_marble(params.task.center_m)
    return world


def build(params: Params) -> Scenario:
    """PI + feed-forward (Eq 14) with the setup's map, tracking the multi-sine."""
    setup = int(params.task.setup)
    traj = trajectory(params)  # its range check first
    return tracking_scenario(params, build_actuation_map(params, setup), [traj],
                             f"Identification, Setup {setup}")


register(__name__, order=20)  # also ``python -m sandbox.tasks.identify``
