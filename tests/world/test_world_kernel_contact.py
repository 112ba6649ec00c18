"""Several marbles on the kernel's whole-step path (issue 25, ``twom2``): ``advance_to`` hands
whole runs of steps to ``fm_run``, bonded or not (the kernel filters a bond's tension); a
contact (pymunk's callback, ``Bonds.on_begin``) stops the run after its step (``FM_CONTACT``)
and Python does that step's bonds. The same bits and events as the Python path, and the steps
took C."""

from __future__ import annotations

import shutil

import pytest
from _world_helpers import params

from sandbox.magnetics.model import build_field_model
from sandbox.magnetics.plant_io import ActuatorCommand
from sandbox.world import World
from sandbox.world import kernel as kmod


@pytest.fixture(autouse=True)
def _need_kernel():
    if shutil.which("cc") is None and kmod.status()["kernel"] != "c":
        pytest.skip("no compiled kernel here")
    assert kmod.status()["kernel"] == "c", kmod.status()["detail"]


def run(kernel: str, attach: bool):
    """An FM pulled onto a liquid marble (they touch at 0.2 s), 3 s in ticks of 1/30 s."""
    p = params(**{"capillary.attach": attach})
    w = World(p, build_field_model(p, 1), kernel=kernel, rotating_magnets=(False,))
    w.add_ferrofluid_marble(-0.004)
    w.add_liquid_marble(0.003)
    w.apply(ActuatorCommand(0.5, (0.0,)))
    contacts = []
    told = getattr(w.bonds, "on_touch", None)
    if told is not None:  # count the contacts the kernel was told of

        def count() -> None:
            contacts.append(1)
            told()

        w.bonds.on_touch = count
    rows = []
    for k in range(1, 91):
        w.advance_to(k / 30)
        st = w.state()
        rows.append((w.t_s, w.n_steps, tuple(st["x_m"]), tuple(st["vx_m_s"]),
                     tuple(w.measure().x_m), tuple(st.get("attached", ()))))
    events = [(e.t_s, e.kind, str(e.data)) for e in w.events]
    return w, rows, events, contacts


@pytest.mark.parametrize("attach", [True, False])
def test_two_marbles_take_whole_kernel_runs_until_a_bond(attach):
    c, rows_c, ev_c, contacts = run("c", attach)
    _, rows_py, ev_py, _ = run("python", attach)
    assert rows_c == rows_py
    assert ev_c == ev_py
    if attach:
        assert [e[1] for e in ev_c] == ["attach"]
        # every step took the kernel (bar a fresh world's first), the bond's too: the
        # kernel's step filters its tension (fm_bond_filter), Python only made the bond
        at = round(ev_c[0][0] / c.dt_s)
        assert 0 < at < c.n_steps
        assert c.n_steps_py == 1
        assert c.kernel == "c"
    else:  # no bond is made: the contact changes nothing, the whole run is the kernel's
        assert ev_c == []
        assert c.n_steps_py == 1
        assert c.kernel == "c"
    assert len(contacts) >= 1  # the marbles did touch, inside a kernel run
