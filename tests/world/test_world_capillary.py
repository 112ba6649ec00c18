"""Cheerios attraction, attachment and pull-off."""

from __future__ import annotations

import math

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


@pytest.mark.parametrize("factor, detaches", [(0.95, False), (1.05, True)])
def test_pull_off_threshold(factor, detaches):
    # two equal liquid marbles, attached; pulling one with F puts F/2 on the bond
    # (m2/(m1+m2) at the start, c2/(c1+c2) at steady speed: both 1/2 for equal marbles)
    p = quiet(**{"capillary.enabled": True})
    w = World(p)
    r = (3 * p.liquid.volume_m3 / (4 * math.pi)) ** (1 / 3)
    a = w.add_liquid_marble(-r - 0.1e-3)
    b = w.add_liquid_marble(r + 0.1e-3)
    while not w.events:
        w.step()
    assert w.pop_events()[0].kind == "attach"
    w.advance_to(w.t_s + 1.0)  # settle
    w.set_external_force(b, 2 * p.capillary.pull_off_n * factor)
    w.advance_to(w.t_s + 5.0)
    kinds = [e.kind for e in w.pop_events()]
    if detaches:
        assert kinds[:1] == ["detach"]
    else:
        assert kinds == []
        s = w.state()
        assert s["attached"] == [(a, b)]
        assert s["vx_m_s"][0] == pytest.approx(s["vx_m_s"][1], rel=3e-2)
        assert s["bond_tension_n"][0] == pytest.approx(factor * p.capillary.pull_off_n, rel=0.03)
        assert s["vx_m_s"][0] > 0  # the pair moves together


def test_pushing_never_detaches():
    p = quiet(**{"capillary.enabled": True})
    w = World(p)
    a = w.add_ferrofluid_marble(-1.6e-3)
    w.add_liquid_marble(1.6e-3)
    while not w.events:
        w.step()
    w.pop_events()
    w.set_external_force(a, 4 * p.capillary.pull_off_n)  # push the LM from behind
    w.advance_to(w.t_s + 1.5)
    assert w.pop_events() == []
    s = w.state()
    assert s["x_m"][0] > 0.005  # both moved, together
    assert s["x_m"][1] - s["x_m"][0] == pytest.approx(3e-3, abs=2 * COLLISION_SLOP_M)
    assert s["bond_tension_n"] == [0.0]  # a push does not load the bond
