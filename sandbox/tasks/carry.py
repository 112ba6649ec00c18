"""Carry (Fig 10): a ferrofluid marble fetches, pulls, pushes and dispenses a liquid marble.

Setup 3. The FM starts at the centre, the non-magnetic liquid marble (water in PTFE) to its
right. The FM follows ``x_d = 2 sin(2 pi t / 80)`` cm; capillary attraction pulls the two
together (the attach is a disturbance the controller recovers from), the FM pulls the liquid
marble while moving left and pushes it between 60 and 70 s; at ``task.dispense_s`` the left
magnet turns to 180 deg (attracting) and the right one to 0 deg, which pulls the FM away
from the liquid marble. The run ends once they are ``task.dispensed_gap_m`` apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sandbox.control.controller import build_controller
from sandbox.control.loop import Tick
from sandbox.control.metrics import column
from sandbox.control.trajectories import Sine
from sandbox.magnetics.actuation import build_actuation_map
from sandbox.magnetics.commands import ActuationResult, ActuatorCommand
from sandbox.magnetics.model import build_field_model
from sandbox.params import Block, Params, p
from sandbox.tasks.base import Scenario
from sandbox.tasks.registry import register

NAME = "carry"
DESCRIPTION = "Fig 10: Setup 3, an FM fetches, pulls, pushes and dispenses a liquid marble"


@dataclass(frozen=True)
class TaskParams(Block):
    """``task.*`` keys of the carry scenario."""

    _prefix = "task"
    duration_s: float = p(
        90.0, "s", "longest run (ends early once dispensed)", "chosen", 0.0, 1e5, True
    )
    amplitude_m: float = p(0.02, "m", "amplitude of the FM's sine", "paper Fig 10", 0.0, 0.08)
    period_s: float = p(80.0, "s", "period of the FM's sine", "paper Fig 10", 0.1, 1e4)
    liquid_x_m: float = p(
        0.028,
        "m",
        "start position of the liquid marble",
        "chosen: the FM meets it near the sine's first peak (paper: attached at 18 s)",
        -0.08,
        0.08,
    )
    dispense_s: float = p(
        70.0, "s", "time of the dispense", "paper: after the push of 60-70 s", 0.0, 1e5
    )
    dispensed_gap_m: float = p(
        0.004, "m", "surface gap that counts as dispensed", "chosen", 0.0, 0.05, True
    )


def default_params() -> Params:
    return Params(task=TaskParams())


def make_world(params: Params):
    """Setup 3, the FM at the centre and the liquid marble at ``task.liquid_x_m``."""
    from sandbox.world import World

    world = World(params, field_model=build_field_model(params, 3))
    world.add_ferrofluid_marble(0.0)
    world.add_liquid_marble(params.task.liquid_x_m)
    return world


class CarrySupervisor:
    """Switches from tracking to the dispense command at ``dispense_s``."""

    def __init__(self, params: Params):
        self.t_dispense = params.task.dispense_s
        self.current_a = params.coil.fixed_current_a
        self.gap_m = params.task.dispensed_gap_m
        self.radii_m = params.marble.radius_m + (3 * params.liquid.volume_m3 / (4 * math.pi)) ** (
            1 / 3
        )

    def __call__(self, tick: Tick) -> ActuationResult | None:
        if tick.t_s < self.t_dispense - 1e-9:
            return None
        cmd = ActuatorCommand(self.current_a, (180.0, 0.0))
        return ActuationResult(cmd, False, np.full(1, np.nan), "dispense")

    def stop(self, tick: Tick) -> str:
        x = tick.measurement.x_m
        if tick.t_s >= self.t_dispense and len(x) > 1 and np.all(np.isfinite(x[:2])):
            if x[1] - x[0] - self.radii_m > self.gap_m:
                return "dispensed"
        return ""


def carry_metrics(rows, events, plant, t_dispense_s: float) -> dict:
    """``attached_at_s``, ``detached_at_s`` and ``nm_mae_mm`` (see the module docstring)."""
    t = column(rows, "t_s")
    use = "true" if np.isfinite(column(rows, "x0_true_m")).any() else "meas"
    x_fm, x_nm = column(rows, f"x0_{use}_m"), column(rows, f"x1_{use}_m")
    att = [e.t_s for e in events if e.kind == "attach"]
    t_att = att[0] if att else math.nan
    det = [e.t_s for e in events if e.kind == "detach" and e.t_s >= (t_att if att else 0)]
    t_det = det[-1] if det else math.nan
    nm_mae = math.nan
    if att:
        i0 = int(np.searchsorted(t, t_att))
        sel = (t >= t_att) & (t < t_dispense_s)
        if i0 < len(t) and sel.any():
            d = (x_nm[sel] - x_nm[i0]) - (x_fm[sel] - x_fm[i0])
            nm_mae = float(np.nanmean(np.abs(d)) * 1e3)
    return {
        "attached_at_s": t_att,
        "detached_at_s": t_det,
        "nm_mae_mm": nm_mae,
        "dispensed": any(e.kind == "detach" for e in events if e.t_s >= t_dispense_s),
    }


def build(params: Params) -> Scenario:
    t = params.task
    sup = CarrySupervisor(params)
    amap = build_actuation_map(params, 3)
    trajs = [Sine(t.amplitude_m, t.period_s)]
    return Scenario(
        controller=build_controller(params, 1, actuation_map=amap, trajectories=trajs),
        actuation_map=amap,
        trajectories=trajs,
        controlled=[0],
        duration_s=t.duration_s,
        title="Carrying a liquid marble, Setup 3 (Fig 10)",
        supervisor=sup,
        stop=sup.stop,
        metrics=lambda rows, events, plant: carry_metrics(rows, events, plant, t.dispense_s),
        screenshots_s=(0.0, 10.0, 18.0, 35.0, 65.0, t.dispense_s + 2.0),
        n_marbles=2,
    )


register(__name__, order=10)  # also ``python -m sandbox.tasks.carry``
