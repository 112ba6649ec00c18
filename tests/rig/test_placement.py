"""Issue 17 item 8: placement errors (magnet offset and tilt, channel angle to the coil axis)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sandbox.magnetics.fastfield import fast_kernel_for
from sandbox.magnetics.model import FieldModel, build_field_model
from sandbox.physics import MU0
from tests.world._world_helpers import params

PTS = np.array([[0.0, 0.0, 0.0], [0.03, 0.001, 0.0], [-0.05, -0.0015, 0.0]])


def _dipole_b(r: np.ndarray, pos: np.ndarray, m: np.ndarray) -> np.ndarray:
    d = r - pos
    n = np.linalg.norm(d, axis=1)[:, None]
    u = d / n
    return MU0 / (4 * math.pi) * (3 * u * (u @ m)[:, None] - m) / n**3


def test_defaults_keep_the_fast_dipole_path() -> None:
    fm = build_field_model(params(), 1)
    assert type(fm) is FieldModel and fast_kernel_for(fm) is not None


def test_magnet_offset_translates_the_field() -> None:
    p0 = params()
    p1 = params(**{"placement.magnet_offset_x_m": 0.002, "placement.magnet_offset_y_m": -0.001})
    f0, f1 = build_field_model(p0, 3), build_field_model(p1, 3)
    for f in (f0, f1):
        f.set_actuators(1.2, (30.0, 120.0))
    off = np.array([0.002, -0.001, 0.0])
    np.testing.assert_allclose(f1.field(PTS + off), f0.field(PTS), rtol=1e-12, atol=1e-18)
    assert fast_kernel_for(f1) is not None  # positions only: still the fast path


def test_tilted_magnet_is_the_superposition_of_two_dipoles() -> None:
    tau = 7.0
    p = params(**{"placement.magnet_tilt_deg": tau})
    f = build_field_model(p, 1)
    f.set_actuators(0.0, (25.0,))
    mag = p.magnets.moment_a_m2
    pos = np.array([-p.magnets.distance_m, 0.0, 0.0])
    th = math.radians(25.0)
    m_plane = mag * np.array([0.0, -math.sin(th), math.cos(th)])
    want = math.cos(math.radians(tau)) * _dipole_b(PTS, pos, m_plane) + math.sin(
        math.radians(tau)
    ) * _dipole_b(PTS, pos, np.array([mag, 0.0, 0.0]))
    np.testing.assert_allclose(f.field(PTS), want, rtol=1e-10)


def test_channel_angle_tilts_the_coil_field() -> None:
    a = 3.0
    p = params(**{"placement.channel_angle_deg": a})
    f0, f1 = build_field_model(params(), 2), build_field_model(p, 2)
    for f in (f0, f1):
        f.set_actuators(1.5, (0.0,))
    k = p.coil.k_t_per_a * 1.5
    coil0 = np.array([0.0, 0.0, k])
    coil1 = k * np.array([math.sin(math.radians(a)), 0.0, math.cos(math.radians(a))])
    np.testing.assert_allclose(f1.field(PTS) - coil1, f0.field(PTS) - coil0, rtol=1e-12)
    # the uniform tilted field adds no gradient, but the cross term B_coil . dB_magnet moves
    fx0 = f0.marble_forces(PTS, np.full(3, 1.4e-8))[:, 0]
    fx1 = f1.marble_forces(PTS, np.full(3, 1.4e-8))[:, 0]
    assert np.all(np.abs(fx1 - fx0) > 1e-3 * np.abs(fx0))
    assert fx1 == pytest.approx(fx0, rel=0.2)


PLACED = {
    "placement.magnet_offset_x_m": 0.001,
    "placement.magnet_offset_y_m": 0.001,
    "placement.magnet_tilt_deg": 2.0,
    "placement.channel_angle_deg": 1.0,
}


def test_the_fast_twin_matches_the_numpy_model_with_placement_errors() -> None:
    f = build_field_model(params(**PLACED), 3)
    f.set_actuators(1.3, (40.0, 150.0))
    fast = fast_kernel_for(f)
    assert fast is not None and fast.placed
    fast.set_actuators(1.3, (40.0, 150.0))
    want = f.marble_forces(PTS, np.full(3, 1.4e-8))
    got = np.array([fast.force(*p, 1.4e-8) for p in PTS])
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-20)


@pytest.mark.skipif(__import__("shutil").which("cc") is None, reason="no C compiler")
def test_placement_errors_same_bits_on_the_kernel_and_in_python() -> None:
    from sandbox.magnetics.plant_io import ActuatorCommand
    from sandbox.world.world import World
    from tests.world._world_helpers import quiet

    out = {}
    for k in ("c", "python"):
        p = quiet(**PLACED)
        w = World(p, build_field_model(p, 3), kernel=k)
        w.add_ferrofluid_marble(0.01)
        w.apply(ActuatorCommand(1.2, (35.0, 140.0)))
        w.advance_to(2.0)
        out[k] = w.state()["x_m"].copy(), w.state()["y_m"].copy()
    assert np.array_equal(out["c"][0], out["python"][0])
    assert np.array_equal(out["c"][1], out["python"][1])
