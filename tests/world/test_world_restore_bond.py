"""World.restore while two marbles are bonded: the run restored from a snapshot taken
mid-bond goes on as the original did, bit for bit, restored into the same world or into
another one built alike (the joint's accumulated impulse, Chipmunk's warm start, is part of
the snapshot)."""

from __future__ import annotations

import math

import pytest
from _world_helpers import params

from sandbox.magnetics.model import build_field_model
from sandbox.world import World
from sandbox.world import kernel as kmod
from sandbox.world.bonds import pull_off_n


def carry_like(kernel: str, pulled: bool = True) -> World:
    """Setup 3 with an FM that picks up a liquid marble at once (0.3 mm apart: they touch
    and bond in the first tick); from 0.1 s the FM is pulled left (an external force of
    0.8 times the pull-off, the carry's pull) and drags the liquid marble by the bond,
    under tension, towards the left magnet, whose pull grows as they near it."""
    p = params(**{"capillary.enabled": True})
    w = World(p, build_field_model(p, 3), kernel=kernel)
    fm = w.add_ferrofluid_marble(0.0)
    r = (3 * p.liquid.volume_m3 / (4 * math.pi)) ** (1 / 3)
    lm = w.add_liquid_marble(w.bodies.by_id[fm].radius + r + 0.3e-3)
    if not pulled:  # as built: never stepped
        return w
    w.advance_to(0.1)
    w.set_external_force(fm, -0.8 * pull_off_n(w, w.bodies.by_id[fm], w.bodies.by_id[lm]))
    return w


def go_on(w: World, n: int = 18) -> list[tuple]:
    """``n`` ticks of 1/30 s: the marbles' positions and velocities (their bytes), the bonds."""
    out = []
    for _ in range(n):
        w.advance_to(w.t_s + 1 / 30)
        s = w.state()
        out.append((s["x_m"].tobytes(), s["y_m"].tobytes(), s["vx_m_s"].tobytes(),
                    tuple(s["attached"]), tuple(s["bond_tension_n"])))
    return out


@pytest.mark.parametrize("kernel", ["python", "c"])
def test_a_run_restored_mid_bond_goes_on_as_the_original(kernel):
    if kernel == "c" and kmod.status()["kernel"] != "c":
        pytest.skip("no compiled kernel here")
    w = carry_like(kernel)
    w.advance_to(0.3)  # bonded, being pulled (no contact: the bond is taut)
    s = w.state()
    assert s["attached"] == [(0, 1)] and s["bond_tension_n"][0] > 1e-6
    assert abs(s["vx_m_s"][1]) > 0.01  # the liquid marble is being dragged
    snap = w.snapshot()
    first = go_on(w)
    assert all(row[3] == ((0, 1),) for row in first)  # bonded throughout
    w.restore(snap)
    assert go_on(w) == first
    # another world as built (its space never stepped: no warm start scale), and one at
    # 0.1 s (its pair just pushed apart by their contact: bias velocities left on the bodies)
    for other in (carry_like(kernel, pulled=False), carry_like(kernel)):
        other.restore(snap)
        assert go_on(other) == first
