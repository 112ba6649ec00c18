"""Extract (Fig 11): bring the FM to a microneedle, press it on, extract its core.

Setup 3. The FM is brought under control to the needle tip (``needle.tip_x_m``); on contact
the right magnet turns to 180 deg (attracting) and the left one to 0 deg (repelling), the
largest force towards the needle, until the needle penetrates the powder shell; capillary
uptake then drains the core (``needle.mode``) and the run ends when it is complete, or when
the needle is full (``needle.finite_capacity``). The default needle is the paper's pulled
pipette (:mod:`sandbox.world.needle`): a 15 um tip, a 6 mm taper to the 0.86 mm bore of
1.6 mm capillary glass, 5 cm long, holding 26.8 uL; it takes the 14.1 uL core up by the
tapered-bore Washburn law in about 9 min. ``outcome`` in the metrics says which way it ended.

The scenario is its protocol (issue 28): ``sandbox/protocol/paper/extract_fig11.toml`` (the
example ``examples/protocols/extract_fig11.toml``), one ``extract`` step, with the scenario's
parameters (:func:`protocol`), run by the protocol runtime; the approach and the press are
the step's (:class:`sandbox.protocol.steps.Press`), defined once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sandbox.control.plant import Plant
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


#: The protocol this scenario is (``sandbox/protocol/paper/``, also
#: ``examples/protocols/extract_fig11.toml``): its ``extract`` step is the task logic.
PROTOCOL = "extract_fig11.toml"


def protocol(params: Params):
    """The scenario as its protocol: :data:`PROTOCOL` with the needle at ``needle.tip_x_m``
    and the step's ``approach_s`` and ``contact_tol_m`` from ``task.*`` (its timeout the
    longest the format allows: the run's length is ``task.duration_s``)."""
    from sandbox.protocol import Protocol
    from sandbox.protocol.runtime import paper_protocol

    t = params.task
    doc = paper_protocol(PROTOCOL)
    doc["needles"][0]["tip_x_m"] = params.needle.tip_x_m
    (step,) = doc["steps"]
    step.update(approach_s=t.approach_s, contact_tol_m=t.contact_tol_m, timeout_s=1e5)
    return Protocol.from_dict(doc, f"{PROTOCOL} (the extract scenario with its parameters)")


def _parsed(params: Params):
    return protocol(params).check(params=params)


def make_world(params: Params):
    """Setup 3, the FM at the centre and the needle at ``needle.tip_x_m``."""
    from sandbox.protocol.runtime import make_world as protocol_world

    return protocol_world(_parsed(params), params)


def build(params: Params) -> Scenario:
    """The protocol (:func:`protocol`) run by the protocol runtime, with the scenario's
    duration, stop reasons (``extraction_complete``, ``needle_full``) and metrics (the
    extract step's times, ``outcome``, the volumes; plus the steps' record ``protocol``)."""
    from sandbox.protocol.runtime import build_scenario

    t = params.task
    box: dict = {}

    def metrics(rows, events, plant: Plant) -> dict:
        pm = box["seq"].metrics(rows, events, plant)
        step = pm["protocol"]["steps"][0]
        out = {k: step.get(k, math.nan) for k in
               ("contact_at_s", "penetration_at_s", "completed_at_s", "needle_full_at_s")}
        # which way the extraction ended: the core drained, or the needle filled first
        out["outcome"] = ("extraction_complete" if math.isfinite(out["completed_at_s"])
                          else "needle_full" if math.isfinite(out["needle_full_at_s"])
                          else "none")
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
        out.update(protocol=pm["protocol"], step_events=pm["step_events"])
        return out

    sc = build_scenario(
        _parsed(params), params, duration_s=t.duration_s,
        title="Sample extraction with a microneedle, Setup 3 (Fig 11)", metrics=metrics,
        screenshots_s=(0.0, t.approach_s, t.approach_s + 10.0), n_marbles=1,
    )
    box["seq"] = sc.supervisor
    sc.stop = sc.supervisor.outcome_stop  # the sequencer's own (the lean loop knows it)
    return sc


register(__name__, order=11)  # also ``python -m sandbox.tasks.extract``
