"""Cheerios attraction, attachment and pull-off."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _world_helpers import quiet
from scipy.integrate import solve_ivp

from sandbox.world import World, capillary_length_m, cheerios_force_n, sigma
from sandbox.world.world import COLLISION_SLOP_M


def test_cheerios_magnitudes_of_the_notes():
    lc = capillary_length_m(0.072, 998.0)
    r10 = (3 * 10e-9 / (4 * math.pi)) ** (1 / 3)
    r20 = (3 * 20e-9 / (4 * math.pi)) ** (1 / 3)
    s = sigma(1.25, 150.0)
    assert cheerios_force_n(2 * r10, r10, r10, s, s, 0.072, lc) == pytest.approx(7.4e-6, rel=0.02)
    assert cheerios_force_n(5e-3, r10, r10, s, s, 0.072, lc) == pytest.approx(2.1e-6, rel=0.05)
    assert cheerios_force_n(2 * r20, r20, r20, s, s, 0.072, lc) == pytest.approx(19e-6, rel=0.03)


def _pair_world(gap_centres_m, **kv):
    p = quiet(**{"capillary.enabled": True, **kv})
    w = World(p)
    a = w.add_ferrofluid_marble(-gap_centres_m / 2)
    b = w.add_liquid_marble(gap_centres_m / 2)
    return p, w, a, b


def test_pair_approaches_and_attaches_on_time():
    p, w, a, b = _pair_world(5e-3)
    mk, lq, ch, cp = p.marble, p.liquid, p.channel, p.capillary
    r1 = mk.radius_m
    r2 = (3 * lq.volume_m3 / (4 * math.pi)) ** (1 / 3)
    m1, m2 = mk.mass_kg, lq.density_kg_m3 * lq.volume_m3
    c1 = mk.drag_n_s_per_m
    c2 = 6 * math.pi * lq.beta * r2 * lq.viscosity_pa_s
    lc = capillary_length_m(ch.surface_tension_n_m, ch.water_density_kg_m3)
    s1 = sigma(mk.density_kg_m3 / ch.water_density_kg_m3, mk.contact_angle_deg)
    s2 = sigma(lq.density_kg_m3 / ch.water_density_kg_m3, lq.contact_angle_deg)

    def rhs(t, s):
        x1, x2, v1, v2 = s
        l = x2 - x1
        f = cp.scale * cheerios_force_n(l, r1, r2, s1, s2, ch.surface_tension_n_m, lc)
        f = f if l < cp.cutoff_m else 0.0
        return [v1, v2, (f - c1 * v1) / m1, (-f - c2 * v2) / m2]

    def touch(t, s):
        return s[1] - s[0] - (r1 + r2)

    touch.terminal = True
    sol = solve_ivp(rhs, (0, 600), [-2.5e-3, 2.5e-3, 0, 0], rtol=1e-10, atol=1e-14,
                    events=touch)
    t_ref = sol.t_events[0][0]
    while not w.events and w.t_s < 2 * t_ref:
        w.step()
    ev = w.pop_events()
    assert [e.kind for e in ev] == ["attach"]
    assert ev[0].data["ids"] == (a, b)
    assert ev[0].t_s == pytest.approx(t_ref, rel=0.10)
    assert w.state()["attached"] == [(a, b)]


def _contact_attraction_n(p, r1, r2, d1, d2, th1, th2):
    ch = p.channel
    lc = capillary_length_m(ch.surface_tension_n_m, ch.water_density_kg_m3)
    s1, s2 = sigma(d1 / ch.water_density_kg_m3, th1), sigma(d2 / ch.water_density_kg_m3, th2)
    return p.capillary.scale * cheerios_force_n(r1 + r2, r1, r2, s1, s2, ch.surface_tension_n_m, lc)


def _liquid_pair(**kv):
    # two equal liquid marbles, attached; pulling one with F puts F/2 on the bond
    # (m2/(m1+m2) at the start, c2/(c1+c2) at steady speed: both 1/2 for equal marbles).
    # beta 10 keeps them slow (the bond is pulled at ~17 uN) without changing the split.
    p = quiet(**{"capillary.enabled": True, "liquid.beta": 10.0, **kv})
    w = World(p)
    r = (3 * p.liquid.volume_m3 / (4 * math.pi)) ** (1 / 3)
    a = w.add_liquid_marble(-r - 0.1e-3)
    b = w.add_liquid_marble(r + 0.1e-3)
    while not w.events:
        w.step()
    assert w.pop_events()[0].kind == "attach"
    w.advance_to(w.t_s + 0.5)  # settle
    return p, w, a, b, r


@pytest.mark.parametrize("factor, detaches", [(0.95, False), (0.98, False), (1.05, True)])
def test_pull_off_threshold_is_the_attraction_at_contact(factor, detaches):
    p, w, a, b, r = _liquid_pair()
    lq = p.liquid
    limit = _contact_attraction_n(
        p, r, r, lq.density_kg_m3, lq.density_kg_m3, lq.contact_angle_deg, lq.contact_angle_deg
    )
    assert limit == pytest.approx(7.67e-6, rel=0.01)  # two 14.1 uL water marbles, unscaled law
    w.set_external_force(b, 2 * limit * factor)
    w.advance_to(w.t_s + 1.5)  # the bond's tension is filtered (capillary.bond_filter_s)
    ev = w.pop_events()
    kinds = [e.kind for e in ev]
    if detaches:
        assert kinds == ["detach"]  # once, and the pair does not snap back
        assert ev[0].data["pull_off_n"] == pytest.approx(limit, rel=1e-12)
        gap0 = np.diff(w.state()["x_m"])[0]
        w.advance_to(w.t_s + 0.3)
        assert w.pop_events() == []
        assert np.diff(w.state()["x_m"])[0] > gap0 + 1e-3  # and keeps separating
    else:
        assert kinds == []
        x0 = w.state()["x_m"].copy()
        w.advance_to(w.t_s + 0.2)
        s = w.state()
        assert s["attached"] == [(a, b)]
        dx = s["x_m"] - x0
        assert dx[0] == pytest.approx(dx[1], rel=1e-2) and dx[0] > 1e-3  # together
        assert s["bond_tension_n"][0] == pytest.approx(factor * limit, rel=0.05)


def test_pull_off_exceeds_the_free_attraction_for_the_default_pair():
    """The bond breaks only above the attraction it stands for, so once apart the pair's free
    attraction (which falls with distance) is weaker than the pull: no snap-back. The
    format-1 figures (law x 0.03, fixed 0.2 uN) fail it, the defaults pass it."""
    from sandbox.world.bonds import pull_off_n

    def check(**kv):
        p = quiet(**{"capillary.enabled": True, **kv})
        w = World(p)
        a = w.add_ferrofluid_marble(-0.02)
        b = w.add_liquid_marble(0.02)
        ma, mb = w.bodies.by_id[a], w.bodies.by_id[b]
        mk, lq = p.marble, p.liquid
        contact = _contact_attraction_n(
            p, ma.radius, mb.radius, mk.density_kg_m3, lq.density_kg_m3,
            mk.contact_angle_deg, lq.contact_angle_deg,
        )
        limit = pull_off_n(w, ma, mb)
        ch = p.channel
        lc = capillary_length_m(ch.surface_tension_n_m, ch.water_density_kg_m3)
        free = max(
            p.capillary.scale
            * cheerios_force_n(d, ma.radius, mb.radius, ma.sigma, mb.sigma,
                               ch.surface_tension_n_m, lc)
            for d in np.linspace(ma.radius + mb.radius, p.capillary.cutoff_m, 200)
        )
        return contact, limit, free

    contact, limit, free = check()
    assert contact == pytest.approx(9.25e-6, rel=0.01)  # the audit's figure (physics notes)
    assert limit >= contact and limit >= free
    old_contact, old_limit, _ = check(
        **{"capillary.scale": 0.03, "capillary.pull_off_model": "fixed",
           "capillary.pull_off_n": 0.2e-6}
    )
    assert old_contact == pytest.approx(0.277e-6, rel=0.01) and old_limit < old_contact


def test_cheerios_law_against_the_vertical_force_balance():
    """An independent evaluation: each marble's capillary charge from its weight less the
    buoyancy of the cap below the contact line (integrated numerically), ``2 pi gamma Q = W - B``
    (Kralchevsky and Nagayama), and ``F = 2 pi gamma Q1 Q2 K1(l/Lc) / Lc`` with scipy's kv."""
    from scipy.integrate import quad
    from scipy.special import kv

    gamma, rho, g = 0.072, 998.0, 9.80665
    lc = math.sqrt(gamma / (rho * g))

    def charge(r, dens, theta_deg):
        zc = r * math.cos(math.radians(theta_deg))  # contact line on the flat interface
        cap, _ = quad(lambda z: math.pi * (r * r - z * z), -r, zc)
        return (dens * 4 / 3 * math.pi * r**3 - rho * cap) * g / (2 * math.pi * gamma)

    for r1, r2, d1, d2, t1, t2, l in [
        (1.5e-3, 1.5e-3, 1200.0, 998.0, 150.0, 150.0, 3.0e-3),
        (1.0e-3, 2.0e-3, 1100.0, 998.0, 120.0, 170.0, 7.0e-3),
    ]:
        q1, q2 = charge(r1, d1, t1), charge(r2, d2, t2)
        want = 2 * math.pi * gamma * q1 * q2 * float(kv(1, l / lc)) / lc
        s1, s2 = sigma(d1 / rho, t1), sigma(d2 / rho, t2)
        got = cheerios_force_n(l, r1, r2, s1, s2, gamma, capillary_length_m(gamma, rho))
        assert got == pytest.approx(want, rel=1e-9)


def test_pushing_never_detaches():
    p = quiet(**{"capillary.enabled": True})
    w = World(p)
    a = w.add_ferrofluid_marble(-1.6e-3)
    w.add_liquid_marble(1.6e-3)
    while not w.events:
        w.step()
    w.pop_events()
    w.set_external_force(a, 0.8e-6)  # push the LM from behind
    w.advance_to(w.t_s + 1.5)
    assert w.pop_events() == []
    s = w.state()
    assert s["x_m"][0] > 0.005  # both moved, together
    assert s["x_m"][1] - s["x_m"][0] == pytest.approx(3e-3, abs=2 * COLLISION_SLOP_M)
    assert s["bond_tension_n"] == [0.0]  # a push does not load the bond


def _cut_drift_bound_m(p) -> float:
    """Upper bound (m) on how far the attraction the cut-off drops can move a marble in a run:
    the strongest pair of the run's marble kinds at the cut-off, over the least drag (Stokes,
    the lowest of the drag laws), for the whole run (terminal speed from t = 0)."""
    mk, lq, ch, cp = p.marble, p.liquid, p.channel, p.capillary
    lc = capillary_length_m(ch.surface_tension_n_m, ch.water_density_kg_m3)
    rho_w = ch.water_density_kg_m3
    r_l = (3 * lq.volume_m3 / (4 * math.pi)) ** (1 / 3)
    kinds = [(mk.radius_m, sigma(mk.density_kg_m3 / rho_w, mk.contact_angle_deg)),
             (r_l, sigma(lq.density_kg_m3 / rho_w, lq.contact_angle_deg))]
    f = max(cp.scale * cheerios_force_n(cp.cutoff_m, a[0], b[0], a[1], b[1],
                                        ch.surface_tension_n_m, lc)
            for a in kinds for b in kinds)
    c = min(mk.drag_n_s_per_m, 6 * math.pi * lq.beta * r_l * lq.viscosity_pa_s)
    t = p.task.duration_s + getattr(p.task, "settle_s", 0.0) if p.task is not None else 600.0
    return f / c * max(t, 600.0)


@pytest.mark.parametrize("name", ["setup1", "setup2", "setup3", "two-marbles", "mixing-a",
                                  "mixing-b", "carry", "extract", "identify"])
def test_the_cut_off_drops_nothing_that_moves_a_marble_a_tenth_of_a_mm(name):
    """Issue 27 item 3: the attraction beyond ``capillary.cutoff_m`` moves no marble of the
    scenario's defaults 0.1 mm over 600 s (or its run, if longer). The format-3 cut-off,
    16 mm, dropped 33 nN: 0.13 m over 110 s."""
    from sandbox.params import override as ov
    from sandbox.tasks import get
    from sandbox.tasks.runner import resolve_params

    p = resolve_params(get(name), seed=0)
    assert _cut_drift_bound_m(p) < 1e-4
    assert _cut_drift_bound_m(ov(p, {"capillary.cutoff_m": 0.016})) > 0.05


def test_a_pair_just_beyond_the_cut_off_moves_as_with_the_full_law():
    """The bound above, in the world: an FM and a liquid marble 1 mm beyond the cut-off (no
    magnets) end 110 s later within 0.1 mm of where the uncut law (cut-off 1 m) takes them."""
    ends = []
    for cut in (None, 1.0):
        kv = {} if cut is None else {"capillary.cutoff_m": cut}
        p, w, a, b = _pair_world(quiet().capillary.cutoff_m + 1e-3, **kv)
        w.advance_to(110.0)
        ends.append(w.state()["x_m"][:2].copy())
    assert np.abs(ends[0] - ends[1]).max() < 1e-4
