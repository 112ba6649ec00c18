"""Issue 27 item 2: contact with a magnet's housing (or an end wall) is a contact.

With the rig preset's placement errors a housing face came 1 mm inside the channel, and the
magnetic force, evaluated at the unclamped mid-step point ``x + v dt / 2``, was taken inside
the magnet, where it flips sign: the FM at -8.733 cm moving at -1.38 m/s got +18.7 mN and was
thrown back at +2.17 m/s. Now the channel's ends move to the faces (``checks.
channel_half_length_m``, one line) and the evaluation point is clamped to where the centre can
be (``forces.registry.mid_x_m``, the kernel's ``fm_mid_x``).

The conservation check: in every scenario's world under the rig preset, seeds 0-9, every
marble thrown at either end (the traced 1.38 m/s among the throws) arrives and never leaves
faster than it arrived. Near a housing every magnet angle attracts (inside the crossover
distance), so a marble that leaves it at all was thrown back by the step; at a plain end wall
the forces are micronewtons. The throws start 0.2-3 mm from contact and run 0.2 s: the
scenarios themselves reach the ends only after tens of seconds of the (rendered-camera)
preset, a minute each.
"""

from __future__ import annotations

import copy

import pytest

from sandbox.checks import channel_half_length_m, check_layout
from sandbox.params import override
from sandbox.presets import load as load_preset
from sandbox.tasks import SCENARIOS, get
from sandbox.tasks.runner import resolve_params
from sandbox.world.bodies import FERROFLUID
from sandbox.world.units import _TO_E

SEEDS = range(10)
THROWS = ((1.2e-3, 1.38), (0.2e-3, 0.5), (3e-3, 0.05))  # (gap to contact m, speed m/s)


def _throw(world, marble_id, side, gap, speed):
    """Put the marble ``gap`` short of the end on ``side`` (-1 left, +1 right), moving at it
    with ``speed``; step 0.2 s. Returns (whether it touched the end, its speed away when it
    came back through the start point (0: it did not), its final gap m and speed m/s)."""
    snap = world.snapshot()
    thrown = copy.deepcopy(snap)
    m = thrown["marbles"][marble_id]
    x = side * (world.half_length_m - m["radius"] - gap)
    m.update(x=x, px=x * _TO_E, vx=side * speed, y=0.0, py=0.0, vy=0.0)
    world.restore(thrown)
    i = [k for k, mm in enumerate(world.bodies.marbles) if mm.id == marble_id][0]
    touched, back = False, 0.0
    for _ in range(60):
        world.step()
        s = world.bodies.marbles[i].s
        g = world.half_length_m - s.radius - side * s.x
        touched = touched or g <= 1e-6
        if not back and g >= gap and side * s.vx < 0.0:
            back = -side * s.vx
    v = abs(s.vx)
    world.restore(snap)
    return touched, back, g, v


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_no_marble_leaves_an_end_faster_than_it_arrived(name):
    mod = get(name)
    for seed in SEEDS:
        p = resolve_params(mod, seed=seed, preset="rig")
        p = override(p, {"camera.model": "ideal"})  # the frames do not touch the contact
        world = mod.make_world(p)
        magnet_sides = {1 if x > 0 else -1 for x, _ in world.stepper.magnet_xy}
        for mid, ferro in [(m.id, m.kind == FERROFLUID) for m in world.bodies.marbles]:
            for side in (-1, 1):
                if side > 0 and world.has_needle:
                    continue  # the needle runs to the right end (tip at 4 cm, 5 cm long)
                for gap, speed in THROWS:
                    case = (name, seed, mid, side, gap, speed)
                    touched, back, g, v = _throw(world, mid, side, gap, speed)
                    # drag, an inelastic contact and a conservative wall meniscus: it comes
                    # back through its start point no faster than it was thrown
                    assert back <= speed, (*case, back)
                    if ferro and side in magnet_sides:  # a housing: every angle attracts an FM
                        assert touched and not back, (*case, back)
                        assert g <= 1e-6 and v <= 1e-9, (*case, g, v)  # at rest against it


def test_the_rig_presets_housing_face_is_the_channels_end():
    p = override(resolve_params(get("setup1")), load_preset("rig"))
    hl, line = channel_half_length_m(p)
    assert p.channel.half_length_m == 0.09 and hl < 0.09
    # 10 cm - 1 mm offset - 10 mm / cos(2 deg): the housing's section at the water plane
    assert hl == pytest.approx(0.1 - 0.001 - 0.01 / 0.9993908270190958, rel=1e-12)
    assert line == check_layout(p) and len(line.splitlines()) == 1
    assert "placement.magnet_offset_x_m" in line and "8.899" in line
    assert channel_half_length_m(resolve_params(get("setup1"))) == (0.09, "")
    world = get("setup1").make_world(p)
    assert world.half_length_m == hl
