"""The bonds' tension filter and pull-off test in the kernel's step (``fm_bond_filter``, the C
twin of ``Bonds.check_detach``): a bond made, held and broken inside whole kernel runs gives
the Python path's bits, tensions and events, and the bonded steps take the kernel."""

from __future__ import annotations

import math
import shutil

import pytest
from _world_helpers import quiet

from sandbox.world import World
from sandbox.world import kernel as kmod
from sandbox.world.bonds import pull_off_n


@pytest.fixture(autouse=True)
def _need_kernel():
    if shutil.which("cc") is None and kmod.status()["kernel"] != "c":
        pytest.skip("no compiled kernel here")
    assert kmod.status()["kernel"] == "c", kmod.status()["detail"]


def run(kernel: str, pull: float):
    """Two liquid marbles that attach, then one pulled with ``pull`` times twice the bond's
    pull-off (half of it on the bond) from 0.5 s; 2 s in ticks of 1/30 s."""
    p = quiet(**{"capillary.enabled": True, "liquid.beta": 10.0})
    w = World(p, kernel=kernel)
    r = (3 * p.liquid.volume_m3 / (4 * math.pi)) ** (1 / 3)
    a = w.add_liquid_marble(-r - 0.1e-3)
    b = w.add_liquid_marble(r + 0.1e-3)
    limit = pull_off_n(w, w.bodies.by_id[a], w.bodies.by_id[b])
    rows = []
    pulled = False
    for k in range(1, 61):
        w.advance_to(k / 30)
        st = w.state()
        if st["attached"] and not pulled and w.t_s >= 0.5:
            w.set_external_force(b, 2 * limit * pull)
            pulled = True
        rows.append((w.t_s, w.n_steps, tuple(st["x_m"]), tuple(st["vx_m_s"]),
                     tuple(st["attached"]), tuple(st["bond_tension_n"])))
    events = [(e.t_s, e.kind, repr(e.data)) for e in w.events]
    return w, rows, events, limit


@pytest.mark.parametrize(("pull", "kinds"), [(1.3, ["attach", "detach"]), (0.9, ["attach"])])
def test_a_bond_held_and_broken_in_the_kernel_is_the_python_paths(pull, kinds):
    c, rows_c, ev_c, limit = run("c", pull)
    _, rows_py, ev_py, _ = run("python", pull)
    assert [e[1] for e in ev_py] == kinds
    assert rows_c == rows_py  # the tensions too, bit for bit
    assert ev_c == ev_py  # the detach's force_n is the C filter's
    if "detach" in kinds:  # broken by the C filter's tension
        d = [e for e in c.events if e.kind == "detach"][0].data
        assert d["force_n"] > d["pull_off_n"] > 0.0
    else:  # held, the C filter's tension near the pull on it
        assert rows_c[-1][5][0] == pytest.approx(pull * limit, rel=0.05)
    # every step took the kernel's whole step (bar a fresh world's first one): Python made
    # and broke the bond after the kernel's steps that said so (FM_CONTACT, FM_BOND)
    assert c.n_steps_py == 1
    assert c.kernel == "c"


def test_the_kernel_hands_a_step_of_another_dt_to_pythons_filter():
    """A step of a dt other than the one Python's alpha is for: the kernel does not filter
    (fm_bonds.done 0) and Python does; the bits stay the Python path's."""
    out = []
    for kernel in ("c", "python"):
        p = quiet(**{"capillary.enabled": True, "liquid.beta": 10.0})
        w = World(p, kernel=kernel)
        r = (3 * p.liquid.volume_m3 / (4 * math.pi)) ** (1 / 3)
        w.add_liquid_marble(-r - 0.1e-3)
        b = w.add_liquid_marble(r + 0.1e-3)
        w.advance_to(0.5)
        assert w.state()["attached"]
        w.set_external_force(b, 1e-5)
        for _ in range(5):
            w.step(0.5 * w.dt_s)  # an explicit dt: Stepper._step, Python's filter
        w.advance_to(w.t_s + 0.1)
        out.append((w.state()["bond_tension_n"], w.state()["x_m"].tolist()))
    assert out[0] == out[1]


def test_a_bonded_world_restored_from_a_snapshot_is_the_python_paths():
    """World.restore while a bond holds: the kernel filters the restored bond's tension (its
    struct rebound, the pull-off recomputed) and breaks it with the Python path's bits (a
    restored joint gets its warm start back, on both paths alike)."""
    out = {}
    for kernel in ("c", "python"):
        p = quiet(**{"capillary.enabled": True, "liquid.beta": 10.0})
        w = World(p, kernel=kernel)
        r = (3 * p.liquid.volume_m3 / (4 * math.pi)) ** (1 / 3)
        a = w.add_liquid_marble(-r - 0.1e-3)
        b = w.add_liquid_marble(r + 0.1e-3)
        w.advance_to(0.5)
        w.set_external_force(b, 2.6 * pull_off_n(w, w.bodies.by_id[a], w.bodies.by_id[b]))
        w.advance_to(0.51)
        assert w.state()["attached"] and w.state()["bond_tension_n"][0] > 0.0
        snap = w.snapshot()
        n_py = w.n_steps_py

        def on(w=w) -> tuple:
            w.advance_to(w.t_s + 0.3)
            s = w.state()
            return (s["x_m"].tolist(), s["attached"],
                    [(e.t_s, e.kind, repr(e.data)) for e in w.events])

        first = on()
        assert "detach" in [e[1] for e in first[2]]
        w.restore(snap)
        out[kernel] = (first, on())
        if kernel == "c":
            # the kernel's steps, bar the first after the restore (Backend.bind: new bodies)
            assert w.n_steps_py == n_py + 1
    assert out["c"] == out["python"]
