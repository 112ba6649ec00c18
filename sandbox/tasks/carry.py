"""Carry (Fig 10): a ferrofluid marble fetches, pulls, pushes and dispenses a liquid marble.

Setup 3. The FM starts at the centre, the non-magnetic liquid marble (water in PTFE) to its
right. The FM follows ``x_d = 2 sin(2 pi t / 80)`` cm; capillary attraction pulls the two
together (the attach is a disturbance the controller recovers from), the FM pulls the liquid
marble while moving left and pushes it between 60 and 70 s. At ``task.dispense_s`` the FM
carries the pair at the sine's peak speed to ``task.dispense_x_m``, holds it there for 3 s
(the protocol's ``hold``), and then the left magnet turns to 180 deg (attracting) and the
right one to 0 deg, which pulls the FM away from the liquid marble. The run goes on
``task.settle_s`` after the release (the detach), or stops if the pair attaches again, and
measures where the liquid marble went (``lm_drift_after_release_m``, :func:`carry_metrics`).

Why the dispense moves (issue 17 item 3): the pair is held by its Cheerios attraction at
contact (9.25 uN for the default marbles, the unscaled law), and pulling the FM alone puts
only about half its force on the bond, so the magnets must pull with about 19-20 uN. They reach
that only within about 3.5 cm of the left magnet (x < -6.5 cm); within |x| <= 3 cm they give
at most 0.3-0.8 uN. The FM is then captured by that magnet, and the liquid marble, released at
about 0.09 m/s and thrown after the FM by its attraction, is drawn back to it on the idealised
plant. Issue 27 item 4 (``dispense_held``: one detach, no re-attach, at rest in the water 4
capillary lengths from the FM) is met where the channel's end wall has its meniscus (the rig
preset): the FM is captured against that wall, whose rising meniscus pushes the liquid marble
off harder than the FM pulls it. Without menisci no dispense with these actuators holds, the
paper's or any other (so there is no second one to choose): where the bond can break, no setting
can keep the FM off the magnet, and even released at rest there with the strongest pull switched
in no time, the liquid marble is thrown after the escaping FM to within 7 mm of it, short of
the 4 capillary lengths (docs/fidelity.md, "Capillarity and the carry's dispense", has the
figures and the bound). ``move_to_dispense`` off dispenses where the pair is at ``dispense_s``
(format 1).

The scenario is its protocol (issue 28): ``sandbox/protocol/paper/carry_fig10.toml`` (the
example ``examples/protocols/carry_fig10.toml``) with the ``task.*`` parameters put in
(:func:`protocol`), run by the protocol runtime (:func:`sandbox.protocol.runtime.build_scenario`):
the fetch, carry, hold and dispense steps are the task logic, defined once there
(:class:`sandbox.protocol.steps.Dispense`). What is the scenario's own: its parameters, its
stop reasons and :func:`carry_metrics`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sandbox.control.metrics import column
from sandbox.params import Block, Params, p
from sandbox.physics import capillary_length_m, coast_distance_m, sphere_radius_m
from sandbox.tasks.base import Scenario
from sandbox.tasks.registry import register

NAME = "carry"
DESCRIPTION = "Fig 10: Setup 3, an FM fetches, pulls, pushes and dispenses a liquid marble"


@dataclass(frozen=True)
class TaskParams(Block):
    """``task.*`` keys of the carry scenario."""

    _prefix = "task"
    duration_s: float = p(
        110.0,
        "s",
        "longest run (ends early once dispensed)",
        "chosen: the dispense starts at 83 s and the pair parts about 2 s later",
        0.0,
        1e5,
        True,
    )
    amplitude_m: float = p(0.02, "m", "amplitude of the FM's sine", "paper Fig 10", 0.0, 0.08)
    period_s: float = p(80.0, "s", "period of the FM's sine", "paper Fig 10", 0.1, 1e4)
    liquid_x_m: float = p(
        0.034,
        "m",
        "start position of the liquid marble",
        "chosen: the FM meets it near the sine's first peak (paper: attached at 18 s; the "
        "unscaled attraction reaches about 1 cm, so the marble starts 3.4 cm out: attached at "
        "16.4 s with the format-3 16 mm cut-off, 14.4 s with the 4 cm one, whose weak tail "
        "draws the two together from the start)",
        -0.08,
        0.08,
    )
    dispense_s: float = p(
        70.0, "s", "time of the dispense", "paper: after the push of 60-70 s", 0.0, 1e5
    )
    dispensed_gap_m: float = p(
        0.004,
        "m",
        "surface gap that counts as released when no detach event says so (the rig), and "
        "the stop with settle_s = 0",
        "chosen",
        0.0,
        0.05,
        True,
    )
    settle_s: float = p(
        20.0,
        "s",
        "how long the run goes on after the release; the liquid marble's drift is measured "
        "at its end (0: stop once dispensed_gap_m apart, format 1)",
        "chosen: 40 relaxation times m/c of the liquid marble (0.50 s), so the speed it was "
        "released with is gone, and long enough for a marble left inside the captured FM's "
        "attraction range (capillary.cutoff_m) to be drawn in (5 s was not, on the rig preset)",
        0.0,
        100.0,
    )
    move_to_dispense: bool = p(
        True,
        "",
        "carry the pair to dispense_x_m before the dispense (off: dispense where it is)",
        "issue 17 item 3: only near a magnet do the magnets break the bond; off is format 1",
    )
    dispense_x_m: float = p(
        -0.03,
        "m",
        "where the FM takes the pair before the dispense (move_to_dispense)",
        "chosen: the Setup 3 map holds the pair there (at -5 cm its simplified model loses "
        "it); the dispense then pulls the pair to where the magnets break the bond (issue 17)",
        -0.08,
        0.08,
    )


#: The protocol this scenario is (``sandbox/protocol/paper/``, also
#: ``examples/protocols/carry_fig10.toml``): its steps are the task logic.
PROTOCOL = "carry_fig10.toml"


def protocol(params: Params):
    """The scenario as its protocol: :data:`PROTOCOL` with the ``task.*`` parameters put in.

    The sample starts at ``liquid_x_m``; the fetch and the pull/push follow the sine
    (``amplitude_m``, ``period_s``) until ``dispense_s``; the carry goes to ``dispense_x_m`` at
    the sine's peak speed and the hold follows (both left out without ``move_to_dispense``, and
    the sine's steps with ``dispense_s = 0``); the dispense has ``settle_s`` and
    ``dispensed_gap_m``. Every step's timeout is the longest the format allows: the run's
    length is ``task.duration_s``, as for every scenario.
    """
    from sandbox.protocol import Protocol
    from sandbox.protocol.runtime import paper_protocol

    t = params.task
    doc = paper_protocol(PROTOCOL)
    doc["marbles"][1]["x_m"] = t.liquid_x_m
    fetch, pull, to_point, hold, dispense = doc["steps"]
    for s in (fetch, pull):
        s.update(amplitude_m=t.amplitude_m, period_s=t.period_s, until_s=t.dispense_s)
    to_point.update(to_m=t.dispense_x_m, speed_m_s=2.0 * math.pi * t.amplitude_m / t.period_s)
    dispense.update(settle_s=t.settle_s, gap_m=t.dispensed_gap_m)
    steps = [fetch, pull] if t.dispense_s > 0.0 else []
    steps += [to_point, hold] if t.move_to_dispense else []
    doc["steps"] = [{**s, "timeout_s": 1e5} for s in (*steps, dispense)]
    return Protocol.from_dict(doc, f"{PROTOCOL} (the carry scenario with its task.* parameters)")


def _parsed(params: Params):
    return protocol(params).check(params=params)


def dispense_time_s(params: Params) -> float:
    """When the dispense command starts, s: the protocol's schedule (``dispense_s``, or after
    the carry to ``dispense_x_m`` and the hold)."""
    from sandbox.protocol.runtime import scheduled_start_s

    parsed = _parsed(params)
    return scheduled_start_s(parsed, parsed.steps[-1].label)


def default_params() -> Params:
    return Params(task=TaskParams())


def make_world(params: Params):
    """Setup 3, the FM at the centre and the liquid marble at ``task.liquid_x_m``."""
    from sandbox.protocol.runtime import make_world as protocol_world

    return protocol_world(_parsed(params), params)


@dataclass(frozen=True)
class _Release:
    """A release without a detach event (a :class:`~sandbox.control.plant.PlantEvent`)."""

    t_s: float
    kind: str = "detach"
    data: dict = field(default_factory=dict)


def _at(t: np.ndarray, x: np.ndarray, t_s: float) -> float:
    """``x`` linearly interpolated at ``t_s`` (its last value after the end)."""
    return float(np.interp(t_s, t, x))


#: Issue 27 item 4: a dispensed liquid marble ends at least this many capillary lengths
#: (surface gap) from the FM, about where the attraction has fallen to 1 % of its contact value
MIN_GAP_LC = 4.0
#: ... and at rest: closing on the FM below this speed (m/s), relative to the water, it closes
#: less than 2 mm on the FM over settle_s (moving away, or with the surface flow, is not being
#: drawn back: the rig preset's flow alone moves a marble at 0.2 mm/s)
REST_SPEED_M_S = 1e-4


def _water_speed_m_s(plant, index: int) -> float:
    """The surface flow's x-velocity at marble ``index`` now, m/s (0 without flow or on a
    plant that does not know it, the rig)."""
    sim = getattr(plant, "simulated", None)
    if sim is None or not hasattr(sim, "surface_flow_m_s"):
        return 0.0
    u = sim.surface_flow_m_s()
    return float(u[index, 0]) if len(u) > index else 0.0


def carry_metrics(
    rows,
    events,
    plant,
    t_dispense_s: float,
    t_release_s: float | None = None,
    params: Params | None = None,
) -> dict:
    """The carry's figures (positions from the truth columns when the plant has them).

    ``attached_at_s`` (first attach), ``detached_at_s`` (last detach), ``nm_mae_mm`` (the liquid
    marble's distance from the FM while attached, as it changed from the attach),
    ``n_attach`` / ``n_detach`` (one each for a clean carry and dispense).

    The release is the first detach at or after ``t_dispense_s`` (without detach events, the
    rig: ``t_release_s``, the supervisor's, from the measured gap). ``lm_release_x_m`` and
    ``lm_release_speed_m_s`` are the liquid marble's position and signed speed at it (from the
    detach event's ``x_m`` / ``vx_m_s``; else interpolated in the log). Its end is the first
    attach after the release (the pair drawn back together: ``lm_reattached``) or else the
    run's last tick, ``settle_s`` after the release; ``lm_end_x_m`` is where it is then and
    ``lm_end_speed_m_s`` its mean speed over the last 0.5 s before. The figure of issue 17
    item 3 is ``lm_drift_after_release_m = |lm_end_x_m - lm_release_x_m|``.
    ``outcome``: ``"dispensed"`` (released and not drawn back), ``"reattached"`` or
    ``"not_released"`` (``outcome_text``: the run summary's words for it);
    ``capture_expected``: the FM's capture came after the release (the dispense pulls it to
    the left magnet by design). ``nm_release_x_m``, ``nm_release_speed_m_s`` and
    ``nm_drift_mm`` are the same figures under their format-1 names (the drift in mm).

    Issue 27 item 4: ``lm_carried_x_m`` is the liquid marble at the dispense command (its last
    carried position) and ``lm_drift_from_carried_m`` its end against it;
    ``lm_coast_drift_m`` is how far it would coast from ``lm_release_speed_m_s`` under its drag
    law alone (:func:`sandbox.physics.coast_distance_m`; needs ``params``), so the drift beyond
    it is the attraction's. ``lm_end_gap_m`` is the surface gap to the FM at the end (in
    capillary lengths ``lm_end_gap_lc``); ``n_detach_after_dispense``;
    ``lm_end_closing_speed_m_s``: its end speed towards the FM relative to the water (less the
    surface flow there at the end, ``lm_end_water_speed_m_s``, from ``plant`` when it knows
    it); ``dispense_held``: one detach after the dispense command, no re-attach, and the liquid
    marble at rest in the water, not closing on the FM (``lm_end_closing_speed_m_s <``
    :data:`REST_SPEED_M_S`), at least :data:`MIN_GAP_LC` capillary lengths from it.
    """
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
    rel = next((e for e in events if e.kind == "detach" and e.t_s >= t_dispense_s), None)
    if rel is None and t_release_s is not None and not any(e.kind == "detach" for e in events):
        rel = _Release(t_release_s)  # the rig: no events, the gap said it
    release_x = release_v = end_x = end_v = drift = math.nan
    reattached = False
    t_end = math.nan
    if rel is not None and len(t):
        ok = np.isfinite(x_nm)
        tt, xx = t[ok], x_nm[ok]
        if "x_m" in rel.data:
            release_x, release_v = float(rel.data["x_m"][1]), float(rel.data["vx_m_s"][1])
        elif len(tt) > 1:
            release_x = _at(tt, xx, rel.t_s)
            release_v = float(np.interp(rel.t_s, tt[1:], np.diff(xx) / np.diff(tt)))
        re = [e.t_s for e in events if e.kind == "attach" and e.t_s > rel.t_s]
        reattached = bool(re)
        t_end = re[0] if re else float(t[-1])
        if len(tt):
            end_x = _at(tt, xx, t_end)
            last = (tt >= t_end - 0.5) & (tt <= t_end)
            if last.sum() > 1:
                sl = tt[last]
                end_v = float((_at(tt, xx, sl[-1]) - _at(tt, xx, sl[0])) / (sl[-1] - sl[0]))
        drift = abs(end_x - release_x)
    carried = end_gap = math.nan
    ok_lm = np.isfinite(x_nm)
    if len(t) and ok_lm.any():
        carried = _at(t[ok_lm], x_nm[ok_lm], t_dispense_s)
        ok_fm = np.isfinite(x_fm)
        if rel is not None and ok_fm.any() and math.isfinite(end_x):
            r_sum = math.nan if params is None else _radii_m(params)
            end_gap = end_x - _at(t[ok_fm], x_fm[ok_fm], t_end) - r_sum
    coast = lc = math.nan
    if params is not None:
        lq, ch = params.liquid, params.channel
        r2 = sphere_radius_m(lq.volume_m3)
        lc = capillary_length_m(ch.surface_tension_n_m, ch.water_density_kg_m3)
        if math.isfinite(release_v):
            coast = coast_distance_m(
                release_v, lq.density_kg_m3 * lq.volume_m3, r2, lq.beta, lq.viscosity_pa_s,
                ch.water_density_kg_m3, params.drag.law,
            )
    n_after = sum(1 for e in events if e.kind == "detach" and e.t_s >= t_dispense_s)
    water = _water_speed_m_s(plant, 1) if rel is not None and not reattached else 0.0
    closing = math.nan
    if math.isfinite(end_v) and math.isfinite(end_gap):  # the FM is on its left
        closing = -(end_v - water)
    held = bool(
        rel is not None
        and n_after == 1
        and not reattached
        and end_gap >= MIN_GAP_LC * lc
        and closing < REST_SPEED_M_S
    )
    cap = [e.t_s for e in events if e.kind == "captured"]
    outcome = "not_released" if rel is None else ("reattached" if reattached else "dispensed")
    text = {
        "dispensed": f"DISPENSED (liquid marble {drift * 1e3:.1f} mm from its release)",
        "reattached": f"DISPENSED, then the liquid marble REATTACHED {drift * 1e3:.1f} mm on",
        "not_released": "NOT RELEASED",
    }[outcome]
    return {
        "attached_at_s": t_att,
        "detached_at_s": t_det,
        "nm_mae_mm": nm_mae,
        "dispensed": outcome == "dispensed",
        "dispense_at_s": t_dispense_s,
        "n_attach": len(att),
        "n_detach": sum(1 for e in events if e.kind == "detach"),
        "outcome": outcome,
        "outcome_text": text,
        "capture_expected": bool(cap) and rel is not None and cap[0] >= rel.t_s,
        "lm_release_x_m": release_x,
        "lm_release_speed_m_s": release_v,
        "lm_end_x_m": end_x,
        "lm_end_speed_m_s": end_v,
        "lm_reattached": reattached,
        "lm_drift_after_release_m": drift,
        "nm_release_x_m": release_x,
        "nm_release_speed_m_s": release_v,
        "nm_drift_mm": drift * 1e3,
        "lm_carried_x_m": carried,
        "lm_drift_from_carried_m": abs(end_x - carried),
        "lm_coast_drift_m": coast,
        "lm_end_gap_m": end_gap,
        "lm_end_gap_lc": end_gap / lc,
        "lm_end_water_speed_m_s": water,
        "lm_end_closing_speed_m_s": closing,
        "n_detach_after_dispense": n_after,
        "dispense_held": held,
    }


def _radii_m(params: Params) -> float:
    """The FM's and the liquid marble's radii added, m."""
    return params.marble.radius_m + sphere_radius_m(params.liquid.volume_m3)


def build(params: Params) -> Scenario:
    """The protocol (:func:`protocol`) run by the protocol runtime, with the scenario's
    duration, stop reasons (``dispensed``, ``reattached``) and metrics (:func:`carry_metrics`,
    plus the steps' record ``protocol``)."""
    from sandbox.protocol.runtime import build_scenario, scheduled_start_s

    parsed = _parsed(params)
    t_disp = scheduled_start_s(parsed, parsed.steps[-1].label)
    box: dict = {}

    def metrics(rows, events, plant) -> dict:
        pm = box["seq"].metrics(rows, events, plant)
        release = pm["protocol"]["steps"][-1].get("released_at_s")
        out = carry_metrics(rows, events, plant, t_disp, release, params)
        out.update(protocol=pm["protocol"], step_events=pm["step_events"])
        return out

    # both read the rows through sandbox.control.metrics: dicts or columns (the same bits)
    metrics.__dict__["reads_columns"] = True

    sc = build_scenario(
        parsed, params, duration_s=params.task.duration_s,
        title="Carrying a liquid marble, Setup 3 (Fig 10)", metrics=metrics,
        screenshots_s=(0.0, 10.0, 18.0, 35.0, 65.0, t_disp + 0.5), n_marbles=2,
    )
    box["seq"] = sc.supervisor
    sc.stop = sc.supervisor.outcome_stop  # the sequencer's own (the lean loop knows it)
    return sc


register(__name__, order=10)  # also ``python -m sandbox.tasks.carry``
