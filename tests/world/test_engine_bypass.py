"""The kernel's step skips pymunk's ``cpSpaceStep`` when it would only integrate (issue 25,
``sandbox/world/engine_skip.c``): the same bits as calling it, step by step.

Each scenario runs twice from the same start, the skip on and off (``fm_skip.on``), and
compares after every tick the marbles' state (bytes of every double) and Chipmunk's own
state the skip must leave as the real step would: the space's and the BB tree's stamps, the
contact buffer ring, each leaf's fat box, stamp and pairs (their order decides the solver's
order in later multi-contact steps). The scenarios go near and into walls, a corner, a magnet
housing, another marble and a bond; each must take both branches (skipped steps and steps the
rule sent to ``cpSpaceStep``) and touch something. A loosened rule (the box tests dropped)
must move bits.
"""

from __future__ import annotations

import shutil
import struct

import pytest
from _world_helpers import params, quiet

from sandbox.magnetics.model import build_field_model
from sandbox.magnetics.plant_io import ActuatorCommand
from sandbox.world import World
from sandbox.world import engine_adapter as ea
from sandbox.world import kernel as kmod

_FIELDS = ("x", "y", "px", "py", "vx", "vy", "vmx", "vmy", "fmx", "fmy", "fcx", "fcy")


@pytest.fixture(autouse=True)
def _need_skip():
    if shutil.which("cc") is None and kmod.status()["kernel"] != "c":
        pytest.skip("no compiled kernel here")
    if ea.skip_pointers(kmod.ffi) is None:
        pytest.skip(ea.status()["fallbacks"])


def _engine(w: World) -> tuple:
    """Chipmunk's state that a skipped step must leave as cpSpaceStep would."""
    f = kmod.ffi
    sp = f.cast("fm_cp_space *", ea.c_address(w.bodies.space))
    tree = f.cast("fm_cp_tree *", sp.dynamicShapes)
    head = sp.contactBuffersHead
    from pymunk._chipmunk_cffi import ffi as pffi

    # shapes by their order in the space (addresses differ between the two worlds)
    index = {int(pffi.cast("uintptr_t", s._shape)): i for i, s in enumerate(w.bodies.space.shapes)}
    leaves = []
    for i in range(tree.leafArray.num):
        leaf = f.cast("fm_cp_node *", tree.leafArray.arr[i])
        pairs, pr = [], leaf.ownedPairs
        while pr != f.NULL:
            pairs.append((index[int(f.cast("uintptr_t", pr.a.leaf.obj))], pr.id))
            pr = pr.b.next
        bb = leaf.bb
        me = index[int(f.cast("uintptr_t", leaf.obj))]
        leaves.append((me, struct.pack("<4d", bb.l, bb.b, bb.r, bb.t), leaf.stamp, tuple(pairs)))
    bodies = []
    for i in range(sp.dynamicBodies.num):
        b = f.cast("fm_cp_body *", sp.dynamicBodies.arr[i])
        bodies.append(struct.pack("<9d", b.p.x, b.p.y, b.v.x, b.v.y, b.f.x, b.f.y, b.a,
                                  b.ttx, b.tty))
    return (sp.stamp, struct.pack("<d", sp.curr_dt), tree.stamp, head.stamp, head.numContacts,
            sp.arbiters.num, sp.cachedArbiters.entries, sp.constraints.num, tuple(leaves),
            tuple(bodies))


def _run(build, ticks: int, on: int, boxes: int = 1):
    """Rows per tick (marble bytes, Chipmunk state), the world, and ticks with a contact."""
    w = build()
    k = w.backend.kw.skip
    assert k != kmod.ffi.NULL
    k.on, k.boxes = on, boxes
    rows, touching = [], 0
    for t in range(1, ticks + 1):
        w.advance_to(t / 30)
        ms = [m.s for m in w.bodies.marbles]
        marbles = tuple(struct.pack(f"<{len(_FIELDS)}d", *(getattr(s, a) for a in _FIELDS))
                        for s in ms)
        eng = _engine(w)
        touching += eng[5] > 0
        rows.append((w.n_steps, marbles, eng, tuple((e.kind, e.t_s) for e in w.events)))
    return rows, w, touching


def _wall():  # a marble thrown at the top wall, sliding along it
    p = quiet()
    w = World(p, build_field_model(p, 1), kernel="c", rotating_magnets=(False,))
    w.add_ferrofluid_marble(0.0, -0.00025, vx_m_s=0.004, vy_m_s=0.003)
    return w


def _corner():  # into the corner at the channel's +x end
    p = quiet()
    w = World(p, build_field_model(p, 1), kernel="c", rotating_magnets=(False,))
    w.add_ferrofluid_marble(0.08, -0.0001, vx_m_s=0.03, vy_m_s=0.004)
    return w


def _housing():  # pulled onto the magnet's housing at the -x end (and the end wall)
    p = quiet()
    w = World(p, build_field_model(p, 1), kernel="c", rotating_magnets=(False,))
    w.add_ferrofluid_marble(-0.06, 0.0001)
    w.apply(ActuatorCommand(0.0, (0.0,)))
    return w


def _marbles(attach: bool):  # an FM pulled onto a liquid marble; with attach, a bond
    def build():
        p = params(**{"capillary.attach": attach})
        w = World(p, build_field_model(p, 1), kernel="c", rotating_magnets=(False,))
        w.add_ferrofluid_marble(-0.004)
        w.add_liquid_marble(0.003, 0.0001)
        w.apply(ActuatorCommand(0.5, (0.0,)))
        return w

    return build


@pytest.mark.parametrize(
    "build, ticks",
    [(_wall, 30), (_corner, 30), (_housing, 45), (_marbles(False), 30), (_marbles(True), 30)],
    ids=["wall", "corner", "housing", "marbles", "bond"],
)
def test_skipped_steps_leave_the_same_bits_as_cpSpaceStep(build, ticks):
    on, w_on, touching = _run(build, ticks, 1)
    off, w_off, _ = _run(build, ticks, 0)
    for a, b in zip(on, off, strict=True):
        assert a == b
    k = w_on.backend.kw.skip
    assert k.skipped > 0 and k.stepped > 0  # both branches taken
    assert touching > 0  # something was touched (contacts in cpSpaceStep's hands)
    assert w_off.backend.kw.skip.skipped == 0


def test_the_switch_turns_it_off(monkeypatch):
    monkeypatch.setenv(kmod.SKIP_ENV, "0")
    w = _wall()
    w.advance_to(0.1)
    assert w.backend.kw.skip.on == 0 and w.backend.kw.skip.skipped == 0
    monkeypatch.setenv(kmod.SKIP_ENV, "yes")
    with pytest.raises(kmod.ConfigError, match="FM_SANDBOX_ENGINE_SKIP"):
        _wall()


def test_a_loosened_rule_moves_bits():
    # without the box tests the skip steps through contacts it never sees
    ref, _, _ = _run(_wall, 20, 0)
    loose, _, _ = _run(_wall, 20, 1, boxes=0)
    assert loose != ref


@pytest.mark.parametrize("turning", [False, True])  # turning: Chipmunk's own function
def test_the_written_out_integration_is_chipmunks_on_any_values(turning):
    import random

    import pymunk
    from pymunk._chipmunk_cffi import lib as plib

    f = kmod.ffi
    lib = kmod.load()
    world = _wall()  # kept alive: k points into its backend's memory
    k = world.backend.kw.skip
    rnd = random.Random(25)

    def u() -> float:
        return rnd.uniform(-3.0, 3.0)

    def state(cb, c):
        cs = f.cast("fm_cp_circle *", _shape(c))
        return struct.pack("<24d", cb.p.x, cb.p.y, cb.v.x, cb.v.y, cb.f.x, cb.f.y, cb.a, cb.w,
                           cb.t, cb.ta, cb.tb, cb.tc, cb.td, cb.ttx, cb.tty, cb.v_bias.x,
                           cb.v_bias.y, cb.w_bias, cs.tc.x, cs.tc.y, cs.shape.bb.l,
                           cs.shape.bb.b, cs.shape.bb.r, cs.shape.bb.t)

    for _ in range(200):
        vals = [u() for _ in range(16)]
        mass, r, dt, damping = rnd.uniform(0.1, 5.0), rnd.uniform(0.1, 2.0), 1 / 300, 0.875
        g = (u(), u())
        out = []
        for own in (False, True):
            b = pymunk.Body(mass, 3.5)
            b.position, b.velocity, b.angle = vals[0:2], vals[2:4], vals[4]
            b.angular_velocity = vals[5] if turning else 0.0
            b.center_of_gravity, b.force, b.torque = vals[6:8], vals[8:10], vals[10]
            c = pymunk.Circle(b, r, vals[11:13])
            cb = f.cast("fm_cp_body *", ea.c_address(b))
            cb.v_bias.x, cb.v_bias.y = vals[13:15]  # the solver's bias
            cb.w_bias = vals[15] if turning else 0.0
            if own:
                plib.cpBodyUpdatePosition(b._body, dt)
                plib.cpShapeCacheBB(c._shape)
                plib.cpBodyUpdateVelocity(b._body, g, damping, dt)
            else:
                lib.fm_skip_integrate(k, cb, _shape(c), g, damping, dt)
            out.append(state(cb, c))
        assert out[0] == out[1]
    assert world.backend.kw.skip == k


def _shape(c):
    from pymunk._chipmunk_cffi import ffi as pffi

    return kmod.ffi.cast("void *", int(pffi.cast("uintptr_t", c._shape)))
