"""Extract (Fig 11): bring the FM to a microneedle, press it on, extract its core.

Setup 3. The FM is brought under control to the needle tip (``needle.tip_x_m``); on contact
the right magnet turns to 180 deg (attracting) and the left one to 0 deg (repelling), the
largest force towards the needle, until the needle penetrates the powder shell; capillary
uptake then drains the core (``needle.mode``) and the run ends when it is complete, or when
the needle is full (``needle.finite_capacity``). The default needle is the paper's pulled
pipette (:mod:`sandbox.world.needle`): a 15 um tip, a 6 mm taper to the 0.86 mm bore of
1.6 mm capillary glass, 5 cm long, holding 26.8 uL; it takes the 14.1 uL core up by the
tapered-bore Washburn law in about 9 min. ``outcome`` in the metrics says which way it ended.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sandbox.control.controller import build_controller
from sandbox.control.loop import Tick
from sandbox.control.plant import Plant
from sandbox.control.trajectories import Ramp
from sandbox.magnetics.actuation import build_actuation_map
from sandbox.magnetics.model import build_field_model
from sandbox.magnetics.plant_io import ActuationResult, ActuatorCommand
from sandbox.params import Block, Params, p
from sandbox.tasks.base import Scenario
from sandbox.tasks.registry import register

NAME = "extract"
DESCRIPTION = "Fig 11: Setup 3, bring the FM to a needle, press it on, extract the core"


@dataclass(frozen=True)
class TaskParams(Block):
    """``task.*`` keys of the extract scenario."""

    _prefix = "task"
    duration_s: float = p(
        900.0,
        "s",
        "longest run (ends 1 s after the extraction)",
        "chosen: the default pipette takes the core up in about 9 min",
        0.0,
        1e5,
        True,
    )
    approach_s: float = p(
        20.0, "s", "time of the controlled approach to the tip", "chosen", 0.1, 1e5
    )
    contact_tol_m: float = p(
        0.5e-3,
        "m",
        "measured distance to the tip that counts as contact",
        "chosen: about 2.5 camera noise sigmas",
        0.0,
        0.01,
    )


def default_params() -> Params:
    return Params(task=TaskParams())


def make_world(params: Params):
    """Setup 3, the FM at the centre and the needle at ``needle.tip_x_m``."""
    from sandbox.world import World

    world = World(params, field_model=build_field_model(params, 3))
    world.add_ferrofluid_marble(0.0)
    world.add_needle()
    return world


class ExtractSupervisor:
    """Approach under control, then press with the largest force towards the needle.

    One definition for the extract scenario and a protocol's ``extract`` step: ``index`` is
    the FM's place in the measurement (0 in the scenario), ``contact_tol_m`` (m) replaces
    ``task.contact_tol_m``.
    """

    def __init__(self, params: Params, index: int = 0, contact_tol_m: float | None = None):
        self.index = index
        self.tip = params.needle.tip_x_m
        self.r = params.marble.radius_m
        self.tol = params.task.contact_tol_m if contact_tol_m is None else contact_tol_m
        self.current_a = params.coil.fixed_current_a
        self.contact_at: float | None = None
        self.completed_at: float | None = None
        self.penetrated_at: float | None = None
        self.full_at: float | None = None  # the needle filled up (needle.finite_capacity)

    def __call__(self, tick: Tick) -> ActuationResult | None:
        for e in tick.events:
            if e.kind == "penetrate" and self.penetrated_at is None:
                self.penetrated_at = e.t_s
            if e.kind == "extraction_complete" and self.completed_at is None:
                self.completed_at = e.t_s
            if e.kind == "needle_full" and self.full_at is None:
                self.full_at = e.t_s
        x = tick.measurement.x_m
        i = self.index
        if self.contact_at is None and len(x) > i and np.isfinite(x[i]):
            if x[i] + self.r >= self.tip - self.tol:
                self.contact_at = tick.t_s
        if self.contact_at is None:
            return None
        sign = 1.0 if self.tip > 0 else -1.0  # press towards the needle's side
        angles = (0.0, 180.0) if sign > 0 else (180.0, 0.0)
        return ActuationResult(
            ActuatorCommand(self.current_a, angles), False, np.full(1, np.nan), "press"
        )

    def stop(self, tick: Tick) -> str:
        if self.completed_at is not None and tick.t_s >= self.completed_at + 1.0:
            return "extraction_complete"
        if self.full_at is not None and tick.t_s >= self.full_at + 1.0:
            return "needle_full"
        return ""


def build(params: Params) -> Scenario:
    t = params.task
    sup = ExtractSupervisor(params)
    target = params.needle.tip_x_m - params.marble.radius_m

    def metrics(rows, events, plant: Plant) -> dict:
        out = {
            "contact_at_s": sup.contact_at if sup.contact_at is not None else math.nan,
            "penetration_at_s": sup.penetrated_at if sup.penetrated_at is not None else math.nan,
            "completed_at_s": sup.completed_at if sup.completed_at is not None else math.nan,
            "needle_full_at_s": sup.full_at if sup.full_at is not None else math.nan,
            # which way the extraction ended: the core drained, or the needle filled first
            "outcome": (
                "extraction_complete"
                if sup.completed_at is not None
                else "needle_full"
                if sup.full_at is not None
                else "none"
            ),
        }
        full = [e for e in events if e.kind == "needle_full"]
        sim = plant.simulated
        # what the needle holds: the simulated world knows; else what it held when it filled
        cap = getattr(sim, "needle_capacity_m3", None)
        if cap is None:
            cap = full[0].data["needle_volume_m3"] if full else math.nan
        out["needle_capacity_m3"] = cap
        if sim is not None:  # the simulated world knows the volumes
            st = sim.state()
            v0 = params.marble.volume_m3
            out["extracted_fraction"] = float(st["needle_volume_m3"]) / v0
            out["volume_conservation_rel_error"] = (
                abs(float(st["volume_m3"][0]) + float(st["needle_volume_m3"]) - v0) / v0
            )
        else:
            out["extracted_fraction"] = math.nan
        return out

    amap = build_actuation_map(params, 3)
    trajs = [Ramp(0.0, target, 0.0, t.approach_s)]
    return Scenario(
        controller=build_controller(params, 1, actuation_map=amap, trajectories=trajs),
        actuation_map=amap,
        trajectories=trajs,
        controlled=[0],
        duration_s=t.duration_s,
        title="Sample extraction with a microneedle, Setup 3 (Fig 11)",
        supervisor=sup,
        stop=sup.stop,
        metrics=metrics,
        screenshots_s=(0.0, t.approach_s, t.approach_s + 10.0),
    )


register(__name__, order=11)  # also ``python -m sandbox.tasks.extract``
