"""Rendering: sizes, sub-pixel placement, overlays."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from _world_helpers import quiet

from sandbox.magnetics.model import build_field_model
from sandbox.magnetics.plant_io import ActuatorCommand
from sandbox.world import World, pixel_mapping, render, world_to_px


@pytest.mark.parametrize("x, y, size, view", [
    (0.0123, 0.0002, (1280, 360), None),
    (-0.0471, -0.0003, (640, 360), None),
    (0.00731, 0.0001, (800, 300), (-0.02, 0.03)),
])
def test_dark_blob_centroid_on_true_position(x, y, size, view):
    p = quiet()
    w = World(p, build_field_model(p, 3), initial_command=ActuatorCommand(1.5, (0.0, 40.0)))
    w.add_ferrofluid_marble(x, y)
    w.add_liquid_marble(x + 0.02 if x < 0.05 else x - 0.02)
    img = render(w, *size, view_m=view)
    assert img.shape == (size[1], size[0], 3) and img.dtype == np.uint8
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    _, mask = cv2.threshold(gray, 100, 255, cv2.THRESH_BINARY_INV)
    mom = cv2.moments(mask, binaryImage=True)
    assert mom["m00"] > 0
    u, v = mom["m10"] / mom["m00"], mom["m01"] / mom["m00"]
    from sandbox.world.render import default_view_m

    vw = view if view is not None else default_view_m(w)
    ut, vt = world_to_px(x, y, size[0], size[1], vw)
    assert abs(u - ut) < 1.0 and abs(v - vt) < 1.0
    a, b = pixel_mapping(size[0], size[1], vw)
    assert (u - b) / a == pytest.approx(x, abs=1.0 / a)


def test_mapping_edges():
    a, b = pixel_mapping(640, 360, (-0.1, 0.1))
    assert a * -0.1 + b == pytest.approx(-0.5)
    assert a * 0.1 + b == pytest.approx(639.5)


def test_overlays_and_cache():
    p = quiet(**{"capillary.enabled": True})
    w = World(p, build_field_model(p, 1), initial_command=ActuatorCommand(1.0, (0.0,)))
    w.add_ferrofluid_marble(0.0)
    w.add_liquid_marble(0.004)
    w.add_needle()
    w.step()
    plain = render(w, 640, 360)
    again = render(w, 640, 360)
    assert np.array_equal(plain, again)
    fancy = render(w, 640, 360, overlays={"x_d_m": [0.01, None], "forces": True, "text": True})
    assert fancy.shape == plain.shape and not np.array_equal(fancy, plain)
    # the cached background is not modified by drawing
    assert np.array_equal(render(w, 640, 360), plain)
