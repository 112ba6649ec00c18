"""Issue 26 item 1: the world is parts that own their state, composed by the World facade."""

from __future__ import annotations

import ast
import importlib.metadata
from pathlib import Path

import numpy as np
import pytest

from sandbox.errors import ConfigError, ParameterError
from sandbox.world import World
from sandbox.world import camera_rendered as cr
from tests.world._world_helpers import quiet

WORLD = Path(__file__).resolve().parents[2] / "sandbox" / "world"
PARTS = ("bodies", "bonds", "needle", "stepper", "backend", "snapshot", "world", "camera",
         "camera_rendered", "render")


@pytest.mark.parametrize("name", PARTS)
def test_no_part_reads_another_objects_private_attributes(name: str) -> None:
    """``x._name`` only for ``x`` = self (or a module's own private helpers, capitalised
    classes): a part reaches another only through what world/parts.py declares."""
    tree = ast.parse((WORLD / f"{name}.py").read_text())

    def own(v: ast.expr) -> bool:  # self, or a module-level name (_kffi, _kernel, Class)
        return isinstance(v, ast.Name) and (v.id == "self" or v.id[0] == "_" or v.id[0].isupper())

    bad = [
        f"{name}.py:{n.lineno} {ast.unparse(n)}"
        for n in ast.walk(tree)
        if isinstance(n, ast.Attribute)
        and n.attr.startswith("_")
        and not n.attr.startswith("__")
        and not own(n.value)
    ]
    assert bad == []


def test_the_facade_keeps_its_public_api() -> None:
    want = {
        "actuator_state", "add_ferrofluid_marble", "add_liquid_marble", "add_needle",
        "advance_to", "apply", "dt_max_s", "energy_j", "for_setup", "forces", "geometry",
        "has_needle", "kernel", "kinds", "log_columns", "marble_ids", "measure",
        "needle_capacity_m3", "pop_events", "render", "restore", "set_external_force",
        "simulated", "snapshot", "state", "step", "surface_flow_m_s", "t_s", "true_x_m",
    }
    assert want <= {n for n in dir(World) if not n.startswith("_")}
    w = World(quiet())
    for attr in ("actuators", "camera", "dt_s", "events", "field_model", "half_length_m",
                 "half_width_m", "magnet_positions_m", "n_steps", "n_steps_py",
                 "needle_volume_m3", "params", "rng"):
        assert hasattr(w, attr), attr


def test_each_part_owns_its_state_and_the_facade_keeps_no_copy() -> None:
    w = World(quiet(**{"capillary.enabled": True}), kernel="python")
    a = w.add_ferrofluid_marble(0.0)
    b = w.add_liquid_marble(0.0035)
    w.set_external_force(b, -2e-7)
    w.advance_to(0.5)
    assert w.bonds.joints and sorted(w.bonds.joints) == w.state()["attached"]
    assert w.bodies.marbles[0].id == a
    assert w.stepper.t == w.t_s
    assert [e.kind for e in w.events] == ["attach"] and w.events is w.event_log.log
    assert [e.kind for e in w.pop_events()] == ["attach"] and w.event_log.popped == 1
    # the old private names are gone: every reader goes through the part
    assert not any(hasattr(w, n) for n in ("_marbles", "_t", "_n_since", "_kw", "_klib"))


def test_restore_puts_every_part_back() -> None:
    w = World(quiet(**{"capillary.enabled": True}), kernel="python")
    w.add_ferrofluid_marble(0.0)
    b = w.add_liquid_marble(0.0035)
    w.set_external_force(b, -2e-7)
    w.advance_to(0.2)
    snap = w.snapshot()
    w.advance_to(0.6)
    x1 = w.state()["x_m"].copy()
    n1 = len(w.events)
    w.add_liquid_marble(0.02)
    w.restore(snap)
    assert len(w.bodies.marbles) == 2 and w.t_s == pytest.approx(0.2)
    w.advance_to(0.6)
    np.testing.assert_allclose(w.state()["x_m"], x1, rtol=0, atol=1e-9)
    assert len(w.events) == n1


class _FakeTracker:
    def __init__(self, kit: _Kit) -> None:
        self.kit = kit

    def track(self, img, pred):
        self.kit.calls += 1
        n = 1

        class R:
            positions_px = np.zeros((n, 2))
            found = np.ones(n, bool)

        return R()


class _Cal:
    pixel_size_m = 1e-4

    def to_px(self, p):
        return np.asarray(p, float) * 0.0

    def to_m(self, p):
        return np.full((len(p), 2), 0.123)


class _Kit:
    def __init__(self) -> None:
        self.calls = 0

    def calibration(self, ax, bx, ay, by):
        return _Cal()

    def trackers(self, params, calibration, image_shape, n_dark, n_light):
        return [_FakeTracker(self)]


def test_the_rendered_camera_tracks_with_the_registered_tracker() -> None:
    pytest.importorskip("cv2")
    kit = _Kit()
    cr.register_tracker(kit)
    try:
        w = World(quiet(**{"camera.model": "rendered", "camera.latency_frames": 0}))
        w.add_ferrofluid_marble(0.0)
        w.advance_to(0.1)
        assert kit.calls >= 3 and w.camera.newest.x_m[0] == 0.123
    finally:
        cr.register_tracker(None)


def test_no_tracker_anywhere_is_one_line_naming_the_camera_model(monkeypatch) -> None:
    pytest.importorskip("cv2")
    cr.register_tracker(None)
    monkeypatch.setattr(importlib.metadata, "entry_points", lambda group: [])
    w = World(quiet(**{"camera.model": "rendered", "camera.latency_frames": 0}))
    w.add_ferrofluid_marble(0.0)
    with pytest.raises(ConfigError, match="camera.model = rendered: no tracker") as e:
        w.advance_to(0.1)
    assert "\n" not in str(e.value)


def test_bonds_and_needle_work_on_bodies_alone_without_a_world() -> None:
    """The parts are usable apart: Bodies, Bonds and Needle wired by hand, as World does."""
    from sandbox.checks import channel_half_length_m
    from sandbox.physics import capillary_length_m
    from sandbox.world.bodies import Bodies, Events, make_pool
    from sandbox.world.bonds import Bonds
    from sandbox.world.needle import Microneedle

    p = quiet(**{"capillary.enabled": True})
    hw, hl = p.channel.width_m / 2.0, channel_half_length_m(p)[0]
    space, _ = make_pool(p, hw, hl, 0.0, np.zeros((0, 3)))
    bodies = Bodies(p, space, np.random.default_rng(0), hw, hl, p.sim.dt_s, 0.0)
    ev = Events()
    changes = []
    lc = capillary_length_m(p.channel.surface_tension_n_m, p.channel.water_density_kg_m3)
    bonds = Bonds(p, lc, bodies, ev, on_change=lambda: changes.append("bonds"))
    needle = Microneedle(p, hl, bodies, ev, on_change=lambda: changes.append("needle"))
    bodies.clearance, bodies.on_resize = needle, bonds.resize
    a = bodies.add("ferrofluid", p.marble, "marble", 0.0, 0.0, 0.0, 0.0, {})
    b = bodies.add("liquid", p.liquid, "liquid", 0.003, 0.0, 0.0, 0.0, {})
    bonds.touch.append((a, b))  # what pymunk's begin callback records
    bonds.after_step(p.sim.dt_s, 0.01)
    assert list(bonds.joints) == [(a, b)] and [e.kind for e in ev.pop()] == ["attach"]
    assert changes == ["bonds"]
    r0 = bodies.by_id[a].radius
    bodies.set_volume(bodies.by_id[a], 0.5 * bodies.by_id[a].volume)  # the joint follows
    ma, mb = bodies.by_id[a], bodies.by_id[b]
    assert bonds.joints[(a, b)].max * 1e-3 == pytest.approx(ma.radius + mb.radius)
    assert bodies.by_id[a].radius < r0
    bodies.by_id[b].x = p.needle.tip_x_m  # a marble where the tip would go
    with pytest.raises(ParameterError, match="inside marble 1"):  # the needle asks the bodies
        needle.add()
    assert not needle.present and changes == ["bonds"]
