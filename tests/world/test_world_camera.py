"""The camera model: latency, quantisation, noise."""

from __future__ import annotations

import numpy as np
import pytest
from _world_helpers import quiet

from sandbox.world import World


def _moving(**kv):
    w = World(quiet(**kv))
    i = w.add_ferrofluid_marble(-0.02)
    w.set_external_force(i, 2e-7)
    return w


@pytest.mark.parametrize("latency", [0, 1, 3])
def test_latency_in_frames(latency):
    w = _moving(**{"camera.latency_frames": latency})
    fps = w.camera.fps
    truth = {}
    for k in range(0, 40):
        w.advance_to(k / fps)
        truth[k] = w.state()["x_m"][0]
        m = w.measure()
        assert m.valid
        src = max(k - latency, 0)  # before t = 0 the pool was still (prefill)
        assert m.x_m[0] == truth[src]
        assert m.t_s == pytest.approx((k - latency) / fps)
    assert truth[39] > truth[0]  # the marble did move


def test_no_prefill_reports_invalid_first_frames():
    w = World(quiet(**{"camera.latency_frames": 2}), camera_prefill=False)
    w.add_ferrofluid_marble(0.0)
    valid = []
    for k in range(4):
        w.advance_to(k / 30)
        valid.append(w.measure().valid)
    assert valid == [False, False, True, True]


def test_quantisation_to_pixels():
    p = 1e-4
    w = _moving(**{"camera.pixel_size_m": p, "camera.latency_frames": 0})
    for k in range(1, 60):
        w.advance_to(k / 30)
        x = w.state()["x_m"][0]
        xm = w.measure().x_m[0]
        assert abs(xm / p - round(xm / p)) < 1e-9
        assert abs(xm - x) <= p / 2 + 1e-12


def test_noise_std_over_many_frames():
    sd = 2e-4
    w = World(quiet(**{"camera.noise_std_m": sd, "camera.latency_frames": 0}))
    w.add_ferrofluid_marble(0.01)
    e = []
    for k in range(1, 3001):
        w.advance_to(k / 30)
        m = w.measure()
        e.append(m.x_m[0] - 0.01)
        e.append(m.y_m[0])
    e = np.array(e)
    assert e.std() == pytest.approx(sd, rel=0.04)
    assert abs(e.mean()) < 4 * sd / np.sqrt(e.size)
