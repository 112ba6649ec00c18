"""Tracker on synthetic frames, pixel-to-metre calibration and mark detection."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hardware.camera import SyntheticCamera
from hardware.tracker import CameraCalibration, Tracker, find_marks, fit_marks
from sandbox.errors import ConfigError, ParameterError

try:  # tests/hardware may become a package
    from ._frames import DARK, draw_disc, scene
except ImportError:
    from _frames import DARK, draw_disc, scene

SHAPE = (480, 640, 3)
R_PX = 8.0  # a 3 mm marble at ~0.19 mm/px


def camera_frame(centers, rng, *, shape=SHAPE, radius_px=R_PX, level=DARK, **kw):
    """One noisy, blurred, unevenly lit frame with discs at ``centers`` (n, 2)."""
    cam = SyntheticCamera(lambda t: scene(shape, centers, radius_px, level), rng=rng, **kw)
    return cam.read().image


def error_px(result, truth):
    return np.hypot(*(result.positions_px - np.asarray(truth)).T)


# --------------------------------------------------------------------------- accuracy


@pytest.mark.parametrize("shape", [SHAPE, SHAPE[:2]], ids=["bgr", "gray"])
def test_subpixel_accuracy_on_noisy_antialiased_discs(shape):
    rng = np.random.default_rng(11)
    tracker = Tracker(1, min_area_px=30, max_area_px=1000)
    errs = []
    for _ in range(12):
        c = rng.uniform([20, 20], [620, 460])
        tracker.reset()
        res = tracker.track(camera_frame([c], rng, shape=shape))
        assert res.found[0]
        assert res.positions_px.shape == (1, 2) and res.areas_px.shape == (1,)
        errs.append(error_px(res, [c])[0])
    assert max(errs) < 0.1, errs
    # the area is the pixel count of a disc of radius ~R_PX
    assert res.areas_px[0] == pytest.approx(np.pi * R_PX**2, rel=0.15)


def test_light_marble_polarity():
    rng = np.random.default_rng(12)
    c = np.array([[321.37, 240.81]])
    img = (255 - camera_frame(c, rng, shape=SHAPE[:2])).astype(np.uint8)  # bright on dark
    res = Tracker(1, polarity="light", min_area_px=30, max_area_px=1000).track(img)
    assert res.found[0]
    assert error_px(res, c)[0] < 0.1
    # the wrong polarity does not see it
    assert not Tracker(1, polarity="dark", min_area_px=30, max_area_px=1000).track(img).found[0]


def test_small_marble_in_large_unevenly_lit_frame():
    """Otsu alone splits the lighting gradient here; the clamped threshold does not."""
    rng = np.random.default_rng(13)
    c = np.array([[100.2, 300.6]])
    img = camera_frame(c, rng, shape=(720, 1280), radius_px=5.0, lighting_gradient=0.2)
    res = Tracker(1, min_area_px=20, max_area_px=400).track(img)
    assert res.found[0] and error_px(res, c)[0] < 0.15


def test_background_method():
    rng = np.random.default_rng(14)
    empty = np.stack([camera_frame([], rng, lighting_gradient=0.3) for _ in range(5)])
    tracker = Tracker(1, method="background", min_area_px=30, max_area_px=1000)
    with pytest.raises(ParameterError, match="background"):
        tracker.track(empty[0])
    tracker.set_background(empty)
    c = np.array([[401.6, 122.3]])
    res = tracker.track(camera_frame(c, rng, lighting_gradient=0.3))
    assert res.found[0] and error_px(res, c)[0] < 0.1
    assert not tracker.track(empty[1]).found[0]


def test_strip_limits_the_search_and_keeps_full_image_coordinates():
    rng = np.random.default_rng(15)
    inside, outside = [300.4, 250.2], [500.0, 60.0]
    img = camera_frame([inside, outside], rng)
    tracker = Tracker(1, strip=(200, 300), min_area_px=30, max_area_px=1000)
    res = tracker.track(img)
    assert res.found[0] and res.n_blobs == 1
    assert error_px(res, [inside])[0] < 0.1
    with pytest.raises(ParameterError, match="strip"):
        Tracker(1, strip=(200, 600)).track(img)
    with pytest.raises(ParameterError, match="strip"):
        Tracker(1, strip=(300, 200))


# --------------------------------------------------------------------------- gates


def test_area_gate_rejects_specks_and_giant_blobs():
    rng = np.random.default_rng(16)
    img = scene(SHAPE[:2], [[400.3, 240.7]], radius_px=R_PX)
    draw_disc(img, [200.0, 240.0], 2.0, DARK)  # a speck, area ~13 px^2
    frame = SyntheticCamera(lambda t: img, rng=rng).read().image
    res = Tracker(1, min_area_px=30, max_area_px=1000).track(frame)
    assert res.found[0] and res.n_blobs == 1
    assert error_px(res, [[400.3, 240.7]])[0] < 0.1
    # with a lax gate the speck is a candidate too
    assert Tracker(1, min_area_px=1, max_area_px=1000).track(frame).n_blobs == 2
    # only a speck: nothing found
    speck = camera_frame([[200.0, 240.0]], rng, radius_px=2.0)
    res = Tracker(1, min_area_px=30, max_area_px=1000).track(speck)
    assert not res.found[0] and np.isnan(res.positions_px).all() and res.areas_px[0] == 0
    # a blob larger than max_area_px is rejected
    big = camera_frame([[300.0, 240.0]], rng, radius_px=30.0)
    assert not Tracker(1, min_area_px=30, max_area_px=1000).track(big).found[0]


def test_empty_pool_finds_nothing():
    rng = np.random.default_rng(17)
    res = Tracker(2, min_area_px=30, max_area_px=1000).track(camera_frame([], rng))
    assert not res.found.any() and res.n_blobs == 0


def test_max_jump_rejects_far_blobs():
    rng = np.random.default_rng(18)
    tracker = Tracker(1, min_area_px=30, max_area_px=1000, max_jump_px=10.0)
    assert tracker.track(camera_frame([[300.0, 240.0]], rng)).found[0]
    assert tracker.track(camera_frame([[306.0, 240.0]], rng)).found[0]
    res = tracker.track(camera_frame([[360.0, 240.0]], rng))
    assert not res.found[0]
    # the last position is kept, so coming back near it is accepted again
    assert tracker.last_positions_px[0] == pytest.approx([306.0, 240.0], abs=0.1)
    assert tracker.track(camera_frame([[310.0, 240.0]], rng)).found[0]


# --------------------------------------------------------------------------- identities


def test_first_frame_numbers_marbles_by_increasing_u():
    rng = np.random.default_rng(19)
    truth = np.array([[150.3, 230.0], [450.8, 250.0]])
    res = Tracker(2, min_area_px=30, max_area_px=1000).track(camera_frame(truth[::-1], rng))
    assert res.found.all()
    assert error_px(res, truth).max() < 0.1


def test_prediction_decides_identity():
    rng = np.random.default_rng(20)
    truth = np.array([[150.3, 230.0], [450.8, 250.0]])
    tracker = Tracker(2, min_area_px=30, max_area_px=1000)
    frame = camera_frame(truth, rng)
    for order in ([0, 1], [1, 0]):
        res = tracker.track(frame, predicted_px=truth[order] + 5.0)
        assert error_px(res, truth[order]).max() < 0.1
    with pytest.raises(ParameterError, match="predicted_px"):
        tracker.track(camera_frame(truth, rng), predicted_px=np.zeros((3, 2)))


def test_two_marbles_crossing_close_keep_identities():
    """A moves right, B left, with a small offset across the channel; they pass at 4 px gap."""
    rng = np.random.default_rng(21)
    tracker = Tracker(2, min_area_px=30, max_area_px=1000)
    gap_v = 2 * R_PX + 4.0
    for k in range(25):
        a = [250.0 + 6.0 * k, 240.0]
        b = [394.0 - 6.0 * k, 240.0 + gap_v]
        res = tracker.track(camera_frame([b, a], rng))  # draw order must not matter
        assert res.found.all(), k
        assert error_px(res, [a, b]).max() < 0.2, k
        assert not res.merged.any()
    assert a[0] > b[0]  # they did cross


def test_single_marble_is_not_split_when_more_are_expected():
    rng = np.random.default_rng(24)
    c = [[300.4, 240.2]]
    tracker = Tracker(2, min_area_px=30, max_area_px=400)
    for _ in range(2):  # first frame (no learnt area) and later
        res = tracker.track(camera_frame(c, rng))
        assert res.found.tolist() == [True, False] and not res.merged.any()
        assert error_px(res, c)[0] < 0.1


def test_merged_blob_on_first_frame_is_split_when_too_big_for_one():
    rng = np.random.default_rng(25)
    truth = np.array([[300.0, 240.0], [316.0, 240.0]])  # touching
    res = Tracker(2, min_area_px=30, max_area_px=300).track(camera_frame(truth, rng))
    assert res.found.all() and res.merged.all()
    assert error_px(res, truth).max() < 0.5


def test_touching_marbles_are_split_and_keep_identities():
    """A approaches a resting B along the channel, touches it (one blob) and backs off."""
    rng = np.random.default_rng(22)
    tracker = Tracker(2, min_area_px=30, max_area_px=400)
    b = [330.0, 240.0]
    path = [250.0, 270.0, 290.0, 305.0, 314.0, 314.0, 305.0, 290.0, 270.0]
    seen_merged = False
    for u in path:
        a = [u, 240.0]
        res = tracker.track(camera_frame([a, b], rng))
        assert res.found.all(), u
        err = error_px(res, [a, b])
        if res.merged.any():
            seen_merged = True
            assert res.merged.all() and res.n_blobs == 2
            assert err.max() < 0.5, (u, err)  # split blob: coarser but right identities
        else:
            assert err.max() < 0.15, (u, err)
    assert seen_merged, "the touching frames should give one merged blob"


# --------------------------------------------------------------------------- calibration


def marks_image(rng, u_px, v_px=240.0, radius_px=3.0):
    centers = [[u, v_px] for u in u_px]
    return camera_frame(centers, rng, radius_px=radius_px)


def test_find_marks_and_fit_recover_known_spacing():
    rng = np.random.default_rng(23)
    pixel_size_m = 52e-6
    spacing_m = 5e-3
    x_m = np.arange(6) * spacing_m + 2e-3
    u_true = 37.3 + (x_m - x_m[0]) / pixel_size_m
    marks = find_marks(marks_image(rng, u_true), min_area_px=5, max_area_px=200)
    assert marks.shape == (6, 2)
    np.testing.assert_allclose(marks[:, 0], u_true, atol=0.1)
    cal = fit_marks(marks, x_m)
    assert cal.pixel_size_m == pytest.approx(pixel_size_m, rel=1e-4)
    assert cal.n_marks == 6 and cal.residual_rms_m < 0.1 * pixel_size_m
    # y is zero on the row of the marks, with square pixels
    x_y = cal.to_m([u_true[2], 240.0 + 10.0])
    assert x_y == pytest.approx([x_m[2], 10 * pixel_size_m], abs=0.05 * pixel_size_m)


def test_fit_from_u_only_and_residual():
    cal = fit_marks([100.0, 300.0, 500.0], [0.0, 0.01, 0.02])
    assert cal.ax_m_per_px == pytest.approx(5e-5) and cal.bx_m == pytest.approx(-5e-3)
    assert cal.residual_rms_m == pytest.approx(0.0, abs=1e-15)
    noisy = fit_marks([100.0, 300.0, 500.0], [0.0, 0.0101, 0.02])
    assert noisy.residual_rms_m == pytest.approx(np.sqrt((2 * 3.33333e-5**2 + 6.66667e-5**2) / 3))


def test_calibration_round_trip_and_save_load(tmp_path):
    cal = fit_marks(
        np.array([[10.0, 20.0], [610.0, 30.0], [300.0, 400.0]]),
        np.array([[0.0, 0.0], [0.03, 0.0005], [0.0145, 0.019]]),
    )
    px = np.array([[12.5, 33.0], [600.1, 470.2], [0.0, 0.0]])
    np.testing.assert_allclose(cal.to_px(cal.to_m(px)), px, atol=1e-9)
    assert cal.to_m(px[0]).shape == (2,)
    assert cal.to_m(np.array([1.0, 2.0, 3.0])).shape == (3,)  # u only -> x
    path = tmp_path / "cal.json"
    cal.save(path)
    assert CameraCalibration.load(path) == cal
    assert json.loads(path.read_text())["ax_m_per_px"] == cal.ax_m_per_px


def test_homography_fit_for_an_oblique_camera(tmp_path):
    h_true = np.array([[5e-5, 2e-6, 1e-3], [1e-6, 4.8e-5, -2e-3], [2e-5, 1e-5, 1.0]])
    px = np.array([[u, v] for u in (50.0, 320.0, 600.0) for v in (60.0, 240.0, 420.0)])
    q = np.column_stack([px, np.ones(len(px))]) @ h_true.T
    pos = q[:, :2] / q[:, 2:]
    cal = fit_marks(px, pos, homography=True)
    assert cal.homography is not None and cal.residual_rms_m < 1e-9
    test_px = np.array([[100.0, 100.0], [500.0, 300.0]])
    np.testing.assert_allclose(cal.to_px(cal.to_m(test_px)), test_px, atol=1e-6)
    # the affine fit cannot represent it
    assert fit_marks(px, pos).residual_rms_m > 1e-5
    cal.save(tmp_path / "h.json")
    assert CameraCalibration.load(tmp_path / "h.json") == cal


@pytest.mark.parametrize(
    ("pixels", "positions"),
    [([100.0], [0.0]), ([100.0, 100.0], [0.0, 0.01]), ([1.0, 2.0, 3.0], [0.0, 1.0])],
)
def test_fit_marks_rejects_degenerate_input(pixels, positions):
    with pytest.raises(ParameterError):
        fit_marks(pixels, positions)


_CAL = '{"kind": "fm-camera-calibration", "version": 1, '


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        (None, "not found"),
        ("{not json", "not valid JSON at line 1"),
        ("[1, 2]", "JSON object"),
        (_CAL + '"bx_m": 0.0}', "missing key 'ax_m_per_px'"),
        (_CAL + '"ax_m_per_px": "big"}', "ax_m_per_px"),
        (_CAL + '"ax_m_per_px": 0.0}', "ax_m_per_px"),
        (_CAL + '"ax_m_per_px": 1e-5, "colour": 1}', "unknown keys"),
        (_CAL + '"ax_m_per_px": 1e-5, "homography": [[1, 0], [0, 1]]}', "homography"),
        # issue 18: no kind, a future version, an absurd or a non-finite scale
        ('{"version": 1, "ax_m_per_px": 1e-4}', "no 'kind'"),
        ('{"kind": "fm-forcemap", "version": 1, "ax_m_per_px": 1e-4}', "kind 'fm-forcemap'"),
        ('{"kind": "fm-camera-calibration", "ax_m_per_px": 1e-4}', "no 'version'"),
        ('{"kind": "fm-camera-calibration", "version": 99, "ax_m_per_px": 1e-4}', "version 99"),
        (_CAL + '"ax_m_per_px": 1e300}', "allowed 1e-06..0.001 m/px"),
        (_CAL + '"ax_m_per_px": 1e-4, "ay_m_per_px": 2.0}', "|ay_m_per_px| = 2 m/px"),
        (_CAL + '"ax_m_per_px": 1e-9}', "allowed 1e-06..0.001 m/px"),
        (_CAL + '"ax_m_per_px": Infinity}', "not a finite number"),
        (_CAL + '"ax_m_per_px": NaN}', "not a finite number"),
    ],
)
def test_bad_calibration_file_raises_config_error(tmp_path, content, fragment):
    path = tmp_path / "cal.json"
    if content is not None:
        path.write_text(content)
    with pytest.raises(ConfigError) as err:
        CameraCalibration.load(path)
    msg = str(err.value)
    assert fragment in msg and "cal.json" in msg and "\n" not in msg


def test_the_emulator_and_the_calibration_do_not_import_scipy_optimize():
    """Only a Tracker needs the assignment (scipy.optimize, 0.3-0.8 s to import): the
    emulator and the command line start without it."""
    import subprocess
    import sys

    code = ("import sys, hardware.emulator, hardware.cli, hardware.tracker\n"
            "assert 'scipy.optimize' not in sys.modules\n"
            "hardware.tracker.Tracker(2)\n"
            "assert 'scipy.optimize' in sys.modules\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
