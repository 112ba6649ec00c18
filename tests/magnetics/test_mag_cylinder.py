"""The optional finite-cylinder backend (magpylib) against the point dipole."""

import numpy as np
import pytest

from sandbox.magnetics import build_field_model
from sandbox.params import default_params, override

magpylib = pytest.importorskip("magpylib", reason="magpylib extra not installed")


@pytest.mark.parametrize("setup, angles", [(1, [0.0]), (2, [60.0]), (3, [0.0, 45.0])])
def test_cylinder_force_matches_the_dipole_far_away(setup, angles):
    p = default_params()
    dip = build_field_model(p, setup)
    cyl = build_field_model(override(p, {"magnets.model": "cylinder"}), setup)
    for fm in (dip, cyl):
        fm.set_actuators(1.5, angles)
    # 4 diameters (8 cm) and more from every magnet: closer, the force is a small difference
    # of a push and the magnet's own pull and magnifies the near-field difference
    x = np.linspace(-0.02, 0.02, 8)
    pts = np.column_stack([x, np.full_like(x, 0.5e-3), np.zeros_like(x)])
    vol = np.full(len(x), p.marble.volume_m3)
    fd, fc = dip.marble_forces(pts, vol), cyl.marble_forces(pts, vol)
    scale = np.abs(fd[:, 0]).max()
    assert np.all(np.abs(fc[:, 0] - fd[:, 0]) <= 0.05 * np.abs(fd[:, 0]) + 1e-3 * scale)
    # and it is a different model: near a magnet they part by more than rounding
    near = np.array([[-0.06, 0.0, 0.0]])
    assert not np.allclose(cyl.marble_forces(near, vol[:1]), dip.marble_forces(near, vol[:1]),
                           rtol=1e-3)


def test_cylinder_jacobian_is_curl_and_divergence_free():
    cyl = build_field_model(override(default_params(), {"magnets.model": "cylinder"}), 3)
    cyl.set_actuators(1.0, [30.0, 120.0])
    _, J = cyl.field_and_gradient(np.array([[0.01, 0.001, 0.0], [-0.02, 0.0, 0.0005]]))
    for j in J:
        assert abs(np.trace(j)) < 1e-6 * np.abs(j).max()
        assert np.allclose(j, j.T, atol=1e-6 * np.abs(j).max())


def test_world_runs_on_the_cylinder_backend(tmp_path):
    from sandbox.cli import main

    assert main(["run", "setup1", "--duration", "0.5", "--set", "magnets.model=cylinder",
                 "--out", str(tmp_path), "--quiet", "--no-plots"]) == 0
