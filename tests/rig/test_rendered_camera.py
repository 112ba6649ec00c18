"""Issue 17 item 6: the rendered camera (the world renders, the rig's tracker measures)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("cv2")

from sandbox.world.world import World  # noqa: E402
from tests.world._world_helpers import quiet  # noqa: E402

F_N = 1e-7  # constant push: ~3.5 mm/s with Stokes drag


def _run(t_s: float = 3.0, push: bool = True, **kv):
    w = World(quiet(**{"camera.model": "rendered", "camera.latency_frames": 0, **kv}))
    i = w.add_ferrofluid_marble(-0.03, 0.0002)
    if push:
        w.set_external_force(i, F_N, 0.0)
    xs, xt, vs = [], [], []
    t = 0.0
    while t < t_s:
        t += 1.0 / 30.0
        w.advance_to(t)
        f = w.camera.newest
        xs.append(f.x_m[0])
        xt.append(f.x_true_m[0])
        vs.append(w.state()["vx_m_s"][0])
    return w, np.array(xs), np.array(xt), np.array(vs)


def test_a_still_marble_is_found_to_a_small_fraction_of_a_pixel() -> None:
    w, xs, xt, _ = _run(1.0, push=False)
    px = 1.0 / w.camera._mapping()[0]
    assert np.all(np.isfinite(xs))
    assert np.max(np.abs(xs - xt)) < 0.1 * px
    assert w.camera.measurement(w.marble_ids).valid


def test_exposure_blur_shifts_the_centroid_back_by_half_the_smear() -> None:
    t_exp = 0.1
    w, xs, xt, vs = _run(3.0, **{"camera.exposure_s": t_exp})
    k = slice(60, None)  # at terminal speed
    err = xs[k] - xt[k]
    want = -vs[k] * t_exp / 2.0  # the time average of x - v tau over [0, t_exp]
    assert np.mean(err) == pytest.approx(np.mean(want), rel=0.1)
    _, xs0, xt0, _ = _run(3.0)
    assert abs(np.mean(xs0[k] - xt0[k])) < 0.1 * abs(np.mean(want))


def test_jitter_scatters_a_moving_marble_by_v_sigma() -> None:
    sj = 0.01
    w, xs, xt, vs = _run(4.0, **{"camera.jitter_std_s": sj, "camera.image_noise_std": 0.0})
    k = slice(60, None)
    assert np.std(xs[k] - xt[k]) == pytest.approx(np.mean(vs[k]) * sj, rel=0.25)


def test_dropped_frames_are_invalid_measurements() -> None:
    w, xs, _, _ = _run(4.0, push=False, **{"camera.drop_prob": 0.2})
    frac = np.mean(~np.isfinite(xs))
    assert frac == pytest.approx(0.2, abs=0.06)  # 120 frames: 3.6 sigma
    assert w.camera.n_dropped == int(np.sum(~np.isfinite(xs)))
