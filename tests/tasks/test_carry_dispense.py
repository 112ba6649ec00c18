"""Issue 17 item 3: the carry's one detach comes from the magnets' authority.

The pair is held by its own Cheerios attraction at contact (the unscaled law, 9.25 uN); the
bond breaks once, where the magnets pull the FM hard enough, and it breaks when its tension
does (``capillary.bond_filter_s``). What the liquid marble does after the release is measured
(``lm_drift_after_release_m``). Issue 27 item 4's criteria (``dispense_held``) are met on the rig
preset, where the end wall's meniscus pushes the liquid marble off the captured FM, and not by
the idealised plant (no menisci), which the strict xfail records with the bound behind it: no
dispense with these actuators, however switched, keeps the liquid marble 4 capillary lengths off
there (docs/fidelity.md, "Capillarity and the carry's dispense"). All ten seeds on both plants:
``python -m benchmarks.bench_dispense``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from seeded_runs import ON_ONE_WORKER
from test_reproduction import run_result

from sandbox.magnetics.model import build_field_model
from sandbox.magnetics.plant_io import ActuatorCommand
from sandbox.params import override
from sandbox.tasks import get
from sandbox.tasks.runner import resolve_params, run_scenario
from sandbox.world import World
from sandbox.world.bonds import pull_off_n


def _fm_force_n(params, x_m: float, angles: tuple[float, float]) -> float:
    fm = build_field_model(params, 3)
    fm.set_actuators(params.coil.fixed_current_a, angles)
    pts, vol = np.array([[x_m, 0.0, 0.0]]), np.array([params.marble.volume_m3])
    return float(fm.marble_forces(pts, vol)[0, 0])


def _bond_tension_n(params, f_fm_n: float, v_m_s: float) -> float:
    """Tension of a pull-only bond when the FM alone is pulled with ``f_fm_n`` (N, along
    the pull) and the pair moves at ``v_m_s`` (same sign), Stokes drag on each:
    ``T = (m2 F + v (m1 c2 - m2 c1)) / (m1 + m2)`` (Newton for each marble, one
    acceleration)."""
    m1, c1 = params.marble.mass_kg, params.marble.drag_n_s_per_m
    m2 = params.liquid.density_kg_m3 * params.liquid.volume_m3
    r2 = (3 * params.liquid.volume_m3 / (4 * math.pi)) ** (1 / 3)
    c2 = 6 * math.pi * params.liquid.beta * r2 * params.liquid.viscosity_pa_s
    return (m2 * f_fm_n + v_m_s * (m1 * c2 - m2 * c1)) / (m1 + m2)


def _pair_capillarity(params) -> tuple[float, float, float, float, float]:
    """The capillary length (m), the FM's and the liquid marble's radii (m) and sigmas of
    ``params`` (sandbox.world.capillary_law): ``(lc, r1, r2, s1, s2)``."""
    from sandbox.world.capillary_law import capillary_length_m, sigma

    ch, mk, lq = params.channel, params.marble, params.liquid
    lc = capillary_length_m(ch.surface_tension_n_m, ch.water_density_kg_m3)
    r1, r2 = mk.radius_m, (3 * lq.volume_m3 / (4 * math.pi)) ** (1 / 3)
    s1 = sigma(mk.density_kg_m3 / ch.water_density_kg_m3, mk.contact_angle_deg)
    s2 = sigma(lq.density_kg_m3 / ch.water_density_kg_m3, lq.contact_angle_deg)
    return lc, r1, r2, s1, s2


def _dispense_from_rest(params):
    """The pair at rest at -3 cm, then the dispense command: events and the pair a tick
    before the bond broke."""
    hold = ActuatorCommand(params.coil.fixed_current_a, (90.0, 90.0))
    w = World(params, field_model=build_field_model(params, 3), initial_command=hold)
    a = w.add_ferrofluid_marble(-0.03)
    b = w.add_liquid_marble(-0.03 + 2 * params.marble.radius_m + 1e-6)
    w.step()
    w.apply(ActuatorCommand(params.coil.fixed_current_a, (180.0, 0.0)))
    events: list = []
    while not any(e.kind == "captured" for e in events) and w.t_s < 6.0:
        w.advance_to(w.t_s + 1 / 30)
        events += w.pop_events()
    return w, a, b, events


@pytest.mark.parametrize("law", ["linear", "langevin"])
def test_the_bond_breaks_when_its_tension_crosses_the_pull_off(law):
    """The break follows the pair's own tension law: at the detach the tension from the FM's
    pull and the pair's speed is at the pull-off, a few per cent over it (with the format-1
    0.2 s filter of the tension it was 4.8 times the pull-off)."""
    p = override(resolve_params(get("carry"), seed=0), {"marble.magnetisation": law})
    w, a, b, events = _dispense_from_rest(p)
    kinds = [e.kind for e in events]
    assert kinds[:3] == ["attach", "detach", "captured"], kinds  # the FM then hits the magnet
    det = events[1]
    limit = pull_off_n(w, w.bodies.by_id[a], w.bodies.by_id[b])
    assert det.data["pull_off_n"] == limit == pytest.approx(9.247e-6, rel=1e-3)
    x_fm, v = det.data["x_m"][0], det.data["vx_m_s"][0]
    gap = det.data["x_m"][1] - x_fm  # at contact, within the joint's give under 9 uN
    assert v < 0 and gap == pytest.approx(2 * p.marble.radius_m, abs=3e-4)
    t_now = _bond_tension_n(p, -_fm_force_n(p, x_fm, (180.0, 0.0)), -v)
    assert limit < t_now < 1.2 * limit
    # 2.5 mm earlier on its way in (30 ms at this speed) it was below
    x_early = x_fm - v * 0.03
    assert _bond_tension_n(p, -_fm_force_n(p, x_early, (180.0, 0.0)), -v) < limit


@ON_ONE_WORKER  # seed 0: the seeded run (tests/seeded_runs.py)
@pytest.mark.parametrize("seed", [0, 1])
def test_carry_detaches_once_near_the_magnet_and_measures_the_release(seed, tmp_path_factory):
    mod = get("carry")
    p = resolve_params(mod, seed=seed)
    if seed == 0:  # the run test_reproduction makes too
        res = run_result("carry", tmp_path_factory)
    else:
        res = run_scenario(mod, p, tmp_path_factory.mktemp("c"), plots=False, screenshots_s=())
    m = res.metrics
    det = [e for e in m["events"] if e["kind"] == "detach"]
    assert len(det) == 1 and m["n_detach"] == 1 and det[0]["t"] >= m["dispense_at_s"]
    assert det[0]["force_n"] > det[0]["pull_off_n"] == pytest.approx(9.247e-6, rel=1e-3)
    # where the dispense starts the magnets cannot break the bond; where it broke they can
    rows = res.rows
    t = np.array([r["t_s"] for r in rows])
    x_fm = np.array([r["x0_true_m"] for r in rows])
    x_lm = np.array([r["x1_true_m"] for r in rows])
    x_start = x_fm[np.searchsorted(t, m["dispense_at_s"])]
    assert x_start == pytest.approx(p.task.dispense_x_m, abs=1e-3)
    assert abs(_fm_force_n(p, x_start, (180.0, 0.0))) < 0.1 * 2 * det[0]["pull_off_n"]
    assert abs(_fm_force_n(p, det[0]["x_m"][0], (180.0, 0.0))) > 2 * det[0]["pull_off_n"]
    # the release figures: the liquid marble at the detach, and at the end of the run
    assert m["lm_release_x_m"] == det[0]["x_m"][1]
    i = np.searchsorted(t, det[0]["t"])  # the logged tick just after the detach step
    assert m["lm_release_x_m"] == pytest.approx(x_lm[i], abs=abs(m["lm_release_speed_m_s"]) / 30)
    again = [e["t"] for e in m["events"] if e["kind"] == "attach" and e["t"] > det[0]["t"]]
    t_end = again[0] if again else t[-1]  # the re-attach, or the run's end
    assert m["lm_end_x_m"] == pytest.approx(np.interp(t_end, t, x_lm), abs=1e-12)
    assert m["lm_drift_after_release_m"] == abs(m["lm_end_x_m"] - m["lm_release_x_m"])
    if again:  # the run stops on a re-attach: the pair drawn back together ...
        assert m["stopped_by"] == "reattached" and m["outcome"] == "reattached"
        assert t[-1] == pytest.approx(again[0], abs=0.04)
    else:  # ... or settle_s after the release
        assert m["stopped_by"] == "dispensed" and m["outcome"] == "dispensed"
        assert t[-1] == pytest.approx(det[0]["t"] + p.task.settle_s, abs=0.04)
    assert m["capture_expected"]  # the FM is at the left magnet after the release, by design


@pytest.mark.parametrize(
    "preset",
    [
        pytest.param(None, marks=pytest.mark.xfail(
            strict=True,
            reason="issue 27 item 4 is not reached by the idealised plant, by the paper's "
            "dispense or any other: the bond breaks only where every actuator setting draws the "
            "FM into the left magnet, the escaping FM's attraction throws the liquid marble "
            "after it, and without wall menisci nothing pushes it off the captured FM "
            "(test_no_dispense_design_keeps_the_liquid_marble_4_capillary_lengths_off_on_the_"
            "default_plant; docs/fidelity.md, 'Capillarity and the carry's dispense')",
        )),
        "rig",
    ],
)
@pytest.mark.slow  # several seconds: handed out first (tests/conftest.py)
def test_issue_27_dispense_stays_dispensed(preset, tmp_path):
    """One detach after the dispense command, no re-attach in settle_s, the liquid marble at
    rest in the water (not closing on the FM) at least 4 capillary lengths (surface gap) from
    it (``dispense_held``). On the rig preset the end wall's meniscus pushes it off the FM
    captured beside that wall (seeds 0-9: 6.8-8.2 Lc); with the format-3 11 mm wall cut-off it
    was parked on the cut-off's jump at 2.4 Lc."""
    mod = get("carry")
    p = resolve_params(mod, seed=0, preset=preset)
    m = run_scenario(mod, p, tmp_path, plots=False, screenshots_s=()).metrics
    assert m["dispense_held"], {k: m[k] for k in m if k.startswith("lm_")}
    assert m["n_detach_after_dispense"] == 1 and m["lm_end_gap_lc"] > 6.0


def test_the_end_walls_meniscus_outpushes_the_captured_fms_pull_on_the_liquid_marble():
    """Why the rig preset's dispense holds (issue 27 item 4): the FM captured at the left magnet
    lies against the end wall (PMMA, 70 deg, a rising meniscus), and the liquid marble, heavy
    for the interface (Q > 0), is pushed down that meniscus harder than the FM pulls it at
    every centre distance beyond 3.5 mm (the model's laws: the wall's own meniscus with the
    marble's image, the open-water pair law). Released at rest at the break, with Stokes drag
    (0.5 s relaxation time), it re-attaches without the walls and is pushed away with them."""
    from sandbox.world.capillary_law import (
        capillary_charge_m,
        cheerios_force_n,
        wall_force_n,
        wall_meniscus_height_m,
    )

    p = resolve_params(get("carry"), seed=0, preset="rig")
    ch = p.channel
    lc, r1, r2, s1, s2 = _pair_capillarity(p)
    q2, h0 = capillary_charge_m(r2, s2, lc), wall_meniscus_height_m(p.walls.contact_angle_deg, lc)
    for l_m in np.linspace(3.5e-3, 0.03, 50):  # the FM's centre r1 from the wall
        push = wall_force_n(l_m + r1, q2, h0, ch.surface_tension_n_m, lc)
        pull = cheerios_force_n(l_m, r1, r2, s1, s2, ch.surface_tension_n_m, lc)
        assert push > pull > 0.0
    assert wall_force_n(r1 + r1 + r2, q2, h0, ch.surface_tension_n_m, lc) < cheerios_force_n(
        r1 + r2, r1, r2, s1, s2, ch.surface_tension_n_m, lc)  # at contact the pair still holds
    ends = {}
    for walls in (False, True):
        q = override(resolve_params(get("carry"), seed=0), {"walls.enabled": walls})
        cmd = ActuatorCommand(q.coil.fixed_current_a, (180.0, 0.0))
        w = World(q, field_model=build_field_model(q, 3), initial_command=cmd)
        w.add_ferrofluid_marble(-0.07)
        w.add_liquid_marble(-0.07 + 2 * q.marble.radius_m + 1e-6)
        events: list = []
        while w.t_s < q.task.settle_s and not any(e.kind == "attach" for e in events):
            w.advance_to(w.t_s + 1 / 30)
            events += w.pop_events()
        ends[walls] = ([e.kind for e in events], w.state())
    assert ends[False][0] == ["captured", "attach"]
    kinds, st = ends[True]
    assert kinds == ["captured"]
    gap = st["x_m"][1] - st["x_m"][0] - 2 * q.marble.radius_m
    assert gap > 6 * lc  # 20 mm: where the captured FM's pull moves it under 0.1 mm/s


def test_with_the_pairs_images_in_the_walls_the_fm_would_outpull_the_end_wall():
    """The caveat on the rig preset's held dispense (docs/fidelity.md): the wall law mirrors
    each marble in its nearest wall but the pair law is the open-water one. Mirroring the FM
    as the wall law mirrors a marble (walls that keep their contact angle: images at y = +-n w
    in the two side walls and behind the end wall) makes its pull on the liquid marble 2.5 to
    6.5 times the open-water law at 4-20 mm, and 1.9-2.2 times the end wall's push there."""
    from scipy.special import k1

    from sandbox.world.capillary_law import (
        capillary_charge_m,
        cheerios_prefactor_n,
        wall_force_n,
        wall_meniscus_height_m,
    )

    p = resolve_params(get("carry"), seed=0, preset="rig")
    g, w = p.channel.surface_tension_n_m, p.channel.width_m
    lc, r1, r2, s1, s2 = _pair_capillarity(p)
    pre = cheerios_prefactor_n(r1, r2, s1, s2, g, lc)
    h0 = wall_meniscus_height_m(p.walls.contact_angle_deg, lc)
    q2 = capillary_charge_m(r2, s2, lc)

    def pull_x(dx, dy):
        d = math.hypot(dx, dy)
        return pre * float(k1(d / lc)) * dx / d

    for l_m, ratio in ((4e-3, 2.5), (10e-3, 4.4), (20e-3, 6.5)):
        open_water = pull_x(l_m, 0.0)
        images = sum(pull_x(l_m, n * w) + pull_x(l_m + 2 * r1, n * w) for n in range(-300, 301))
        push = wall_force_n(l_m + r1, q2, h0, g, lc)
        assert images / open_water == pytest.approx(ratio, rel=0.03)
        assert 1.9 < images / push < 2.3 and push > open_water


def test_only_where_every_actuator_setting_captures_the_fm_can_the_bond_break():
    """Why no dispense design with these actuators holds (issue 27 item 4): the bond needs
    ``(m1 + m2) / m2`` times its pull-off on the FM (2.2 x 9.25 uN). Over the coil's whole range
    and both magnets' angles, every x where some setting pulls the FM that hard to the left lies
    at x < -6.4 cm, where no setting pushes it away from the magnet with more than 0.15 uN (the
    zones overlap in a 1 mm strip at -6.45 cm; switching from the breaking to the pushing
    setting takes the coil 0.2 s from -2 to +2 A, or a magnet 0.6 s, in which 20 uN takes the
    17 mg FM 2 cm into the magnet). So the FM cannot be braked or parked off the magnet once
    the bond breaks. (A pull to the right, strong only near the right magnet, presses the pair
    together: the liquid marble is on the FM's right.)"""
    p = resolve_params(get("carry"), seed=0)
    fm = build_field_model(p, 3)
    m1, m2 = p.marble.mass_kg, p.liquid.density_kg_m3 * p.liquid.volume_m3
    need = 9.247e-6 * (m1 + m2) / m2
    xs = np.arange(-0.0885, 0.0885, 0.001)
    pts, vol = np.c_[xs, 0 * xs, 0 * xs], np.full(len(xs), p.marble.volume_m3)
    imax = p.coil.max_current_a
    f = []
    for cur in np.linspace(-imax, imax, 5):
        for a1 in range(0, 181, 30):
            for a2 in range(0, 181, 30):
                fm.set_actuators(float(cur), (float(a1), float(a2)))
                f.append(fm.marble_forces(pts, vol)[:, 0])
    f = np.array(f)
    breaks = f.min(axis=0) < -need  # some setting breaks the bond here
    assert breaks.any() and xs[breaks].max() < -0.064
    assert f[:, breaks].max() < 0.15e-6  # ... and there no setting pushes the FM off


@pytest.mark.parametrize("law", ["stokes", "schiller_naumann"])
def test_even_from_rest_at_the_break_the_captured_fm_draws_the_liquid_marble_back(law):
    """The bound behind the xfail: the magnets already at 180 / 0 deg (no servo could step
    faster) and the pair at rest, in contact, at x = -7 cm, where the pull (47 uN) breaks the
    bond at once. The FM is captured at the magnet, and the attraction (uncut to 4 cm) draws
    the liquid marble after it: re-attached within settle_s with either drag law (with the
    format-3 16 mm cut-off it stopped 5.5 mm on with Schiller-Naumann drag)."""
    p = override(resolve_params(get("carry"), seed=0), {"drag.law": law})
    cmd = ActuatorCommand(p.coil.fixed_current_a, (180.0, 0.0))
    w = World(p, field_model=build_field_model(p, 3), initial_command=cmd)
    x0 = -0.07 + 2 * p.marble.radius_m + 1e-6  # the liquid marble, at rest
    w.add_ferrofluid_marble(-0.07)
    w.add_liquid_marble(x0)
    assert _bond_tension_n(p, -_fm_force_n(p, -0.07, (180.0, 0.0)), 0.0) > 2 * 9.247e-6
    events: list = []
    while w.t_s < p.task.settle_s and not any(e.kind == "attach" for e in events):
        w.advance_to(w.t_s + 1 / 30)
        events += w.pop_events()
    assert [e.kind for e in events] == ["captured", "attach"]
    if law == "stokes":
        assert events[1].t_s < 2.0
    else:
        assert events[1].t_s > 3.0  # comes nearly to rest first, then creeps in


def test_without_detach_events_the_measured_gap_marks_the_release():
    """The rig has no detach events: the supervisor takes the release from the measured gap
    and the metrics measure the drift from there (measured columns, no truth)."""
    from types import SimpleNamespace

    from sandbox.protocol.steps import Dispense
    from sandbox.tasks.carry import _radii_m, carry_metrics, dispense_time_s

    p = resolve_params(get("carry"), seed=0)
    gap = p.task.dispensed_gap_m
    sup = Dispense(dispense_time_s(p), p.coil.fixed_current_a, gap, p.task.settle_s, _radii_m(p))
    t0, r = sup.t_dispense, sup.radii_m
    t = t0 + np.arange(0.0, 30.0, 1 / 30)
    x_fm = np.where(t < t0 + 1.0, -0.05, -0.085)  # the FM leaves at t0 + 1 s
    x_lm = -0.05 + r - 1e-3 * np.clip(t - t0 - 1.0, 0.0, 1.0)  # then moves 1 mm in 1 s
    why = ""
    for ti, a, b in zip(t, x_fm, x_lm, strict=True):
        why = sup.stop(SimpleNamespace(t_s=ti, events=[], measurement=SimpleNamespace(
            x_m=np.array([a, b]))))
        if why:
            break
    assert sup.t_release == pytest.approx(t0 + 1.0, abs=1 / 30)
    assert b - a - r > gap and why == "dispensed" and ti >= sup.t_release + p.task.settle_s
    n = int(np.searchsorted(t, ti)) + 1
    rows = [{"t_s": a, "x0_true_m": math.nan, "x1_true_m": math.nan, "x0_meas_m": b,
             "x1_meas_m": c} for a, b, c in zip(t[:n], x_fm[:n], x_lm[:n], strict=True)]
    m = carry_metrics(rows, [], None, t0, sup.t_release)
    assert m["outcome"] == "dispensed" and not m["lm_reattached"]
    assert m["lm_drift_after_release_m"] == pytest.approx(1e-3, abs=1e-9)
    assert carry_metrics(rows, [], None, t0)["outcome"] == "not_released"


@pytest.mark.slow  # several seconds: handed out first (tests/conftest.py)
def test_the_2_mm_needs_a_drag_at_which_the_fm_cannot_carry_the_liquid_marble(tmp_path):
    """The decision figure of docs/fidelity.md ("What it would take"): with Schiller-Naumann
    drag the liquid marble stays within about 2 mm only at 8 times that drag, and then the FM
    tracks its carry 9.5 mm off (0.68 mm at the sourced drag), against the paper's Fig 10c."""
    mod = get("carry")
    out = {}
    for beta in (1.0, 8.0):
        p = override(
            resolve_params(mod, seed=0), {"drag.law": "schiller_naumann", "liquid.beta": beta}
        )
        res = run_scenario(mod, p, tmp_path / f"b{beta:g}", plots=False, screenshots_s=())
        out[beta] = res.metrics
    sourced, draggy = out[1.0], out[8.0]
    assert sourced["outcome"] == "reattached" and sourced["mae_mm"] < 1.0
    assert draggy["outcome"] == "dispensed" and draggy["n_detach"] == 1
    assert draggy["lm_drift_after_release_m"] == pytest.approx(2.05e-3, abs=0.2e-3)
    assert draggy["mae_mm"] > 5.0


def test_dispense_held_needs_one_detach_no_reattach_a_wide_gap_and_rest():
    """The issue 27 item 4 figures on a made-up log: the liquid marble released at 0.02 m/s
    stops 20 mm (7.4 Lc) from the FM; a creep towards it of 1 mm/s at the end (relative to
    the water), a gap of 3 Lc or a second detach each fail it. The coasting figure is Stokes'
    m v / c."""
    from types import SimpleNamespace

    from sandbox.tasks.carry import carry_metrics

    p = resolve_params(get("carry"), seed=0)
    r = p.marble.radius_m + (3 * p.liquid.volume_m3 / (4 * math.pi)) ** (1 / 3)
    t = np.arange(0.0, 30.0, 1 / 30)

    def metrics(gap_m, creep_m_s=0.0, n_detach=1, water_m_s=None):
        x_fm = np.full_like(t, -0.0885)
        x_lm = -0.0885 + r + gap_m + creep_m_s * (t - 30.0)
        rows = [{"t_s": a, "x0_true_m": b, "x1_true_m": c, "x0_meas_m": b, "x1_meas_m": c}
                for a, b, c in zip(t, x_fm, x_lm, strict=True)]
        ev = [SimpleNamespace(t_s=5.0 + k, kind="detach",
                              data={"x_m": [-0.07, x_lm[0]], "vx_m_s": [-0.1, -0.02]})
              for k in range(n_detach)]
        plant = None if water_m_s is None else SimpleNamespace(simulated=SimpleNamespace(
            surface_flow_m_s=lambda: np.array([[0.0, 0.0], [water_m_s, 0.0]])))
        return carry_metrics(rows, ev, plant, 4.0, params=p)

    m2 = p.liquid.density_kg_m3 * p.liquid.volume_m3
    c2 = 6 * math.pi * p.liquid.beta * (r - p.marble.radius_m) * p.liquid.viscosity_pa_s
    ok = metrics(0.020)
    assert ok["dispense_held"] and ok["n_detach_after_dispense"] == 1
    assert ok["lm_end_gap_m"] == pytest.approx(0.020) and ok["lm_end_gap_lc"] > 7
    assert ok["lm_coast_drift_m"] == pytest.approx(0.02 * m2 / c2, rel=1e-9)
    assert ok["lm_carried_x_m"] == pytest.approx(-0.0885 + r + 0.020)
    assert not metrics(0.020, creep_m_s=-1e-3)["dispense_held"]
    # moving away, or with the water, is not being drawn back (the rig preset's surface flow)
    assert metrics(0.020, creep_m_s=1e-3)["dispense_held"]
    with_water = metrics(0.020, creep_m_s=-1e-3, water_m_s=-1e-3)
    assert with_water["dispense_held"] and with_water["lm_end_closing_speed_m_s"] == (
        pytest.approx(0.0, abs=1e-9))
    assert not metrics(0.020, creep_m_s=-1e-3, water_m_s=1e-3)["dispense_held"]
    assert not metrics(3 * 2.712e-3)["dispense_held"]
    assert not metrics(0.020, n_detach=2)["dispense_held"]


def test_no_dispense_design_keeps_the_liquid_marble_4_capillary_lengths_off_on_the_default_plant():
    """The bound for any dispense with these actuators (issue 27 item 4, the idealised plant):
    the pair at rest in contact anywhere in the break zone (the most favourable release: no
    speed towards the magnet), and at every x the strongest pull to the left that any coil
    current and magnet angles give (switching in no time, faster than the coil's 20 A/s or the
    servos' 300 deg/s allow): the FM leaves as fast as it can and the liquid marble feels only
    the pair law. When the FM reaches the housing the liquid marble is already moving towards
    it, and the Stokes coasting from that speed alone (the attraction only adds to it) leaves
    it nearer than 4 capillary lengths (10.8 mm): 7.0 mm at best (released at -7.3 cm), -8.2 mm
    (drawn into contact) from the zone's edge at -6.45 cm. (With 8 times the drag, or a tenth
    of the attraction, both unsourced, it would stop 8-30 mm off.) Parking the FM short of the
    housing does not help: to leave 4 Lc it must go at least 11 mm further left than the break,
    into the zone where no setting pushes it back
    (``test_only_where_every_actuator_setting_captures_the_fm_can_the_bond_break``); and breaking
    the bond while the pair moves right (the liquid marble leaving away from the FM) would need
    the FM moving right inside that zone."""
    from sandbox.world.capillary_law import cheerios_force_n

    p = resolve_params(get("carry"), seed=0)
    assert p.drag.law == "stokes" and not p.walls.enabled
    ch, mk, lq = p.channel, p.marble, p.liquid
    lc, r1, r2, s1, s2 = _pair_capillarity(p)

    def pull(l_m):
        return p.capillary.scale * cheerios_force_n(
            max(l_m, r1 + r2), r1, r2, s1, s2, ch.surface_tension_n_m, lc)

    m1, c1 = mk.mass_kg, mk.drag_n_s_per_m
    m2 = lq.density_kg_m3 * lq.volume_m3
    c2 = 6 * math.pi * lq.beta * r2 * lq.viscosity_pa_s
    need = pull(r1 + r2) * (m1 + m2) / m2  # 20.4 uN on the FM breaks the bond
    x_cap = -p.magnets.distance_m + p.magnets.housing_half_m + r1  # the FM at the housing
    fm = build_field_model(p, 3)
    xs = np.arange(x_cap, -0.055, 0.0005)
    pts, vol = np.c_[xs, 0 * xs, 0 * xs], np.full(len(xs), mk.volume_m3)
    left = np.full(len(xs), np.inf)
    for cur in np.linspace(-p.coil.max_current_a, p.coil.max_current_a, 5):
        for a1 in range(0, 360, 30):
            for a2 in range(0, 360, 30):
                fm.set_actuators(float(cur), (float(a1), float(a2)))
                left = np.minimum(left, fm.marble_forces(pts, vol)[:, 0])
    edge = xs[left < -need].max()
    assert -0.066 < edge < -0.064
    gaps = []
    for x_b in (edge, -0.066, -0.068, -0.070, -0.073, -0.076, -0.080):
        x1, x2, v1, v2, dt = x_b, x_b + r1 + r2, 0.0, 0.0, 2e-5
        while x1 > x_cap:  # semi-implicit Euler to the FM's capture
            a = pull(x2 - x1)
            v1 += dt * (float(np.interp(x1, xs, left)) + a - c1 * v1) / m1
            v2 += dt * (-a - c2 * v2) / m2
            x1, x2 = x1 + dt * v1, x2 + dt * v2
        assert v2 < 0  # the liquid marble follows the FM
        gaps.append(x2 - x_cap - r1 - r2 + m2 * v2 / c2)  # at most this far when it stops
    assert max(gaps) < 0.7 * 4 * lc, [round(g * 1e3, 1) for g in gaps]
    assert gaps[0] < 0  # from the zone's edge it is drawn into contact
