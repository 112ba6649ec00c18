"""A rig session's set-up, shared by ``sandbox hw run``, the rig Gymnasium env and the rendered
camera: the trackers for a channel, the marbles' expected start points, and the pre-flight
check that a calibration's pixels are this channel's and camera's.

No argument parsing and no output here (that is :mod:`hardware.cli`), so code below the
command line can use it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sandbox.errors import ConfigError
from sandbox.physics import sphere_radius_m

LIGHT_MARBLES = {"carry": 1}
"""Scenarios with light (white, non-magnetic) marbles, tracked by a second, light tracker
after the dark ones. Their tracking needs a contrasting (dark) pool background on the rig."""

DEFAULT_CALIBRATION = "camera_calibration.json"


def make_trackers(params: Any, calibration: Any, image_shape: tuple[int, ...],
                  n_dark: int, n_light: int) -> list[Any]:
    """Trackers for the channel strip, their area gate from the marble size and the scale."""
    from hardware.tracker import Tracker

    px = calibration.pixel_size_m
    h = int(image_shape[0])
    half = params.channel.width_m / 2.0 + 2.0 * params.marble.radius_m
    v = np.asarray(calibration.to_px(np.array([[0.0, -half], [0.0, half]])), float)[:, 1]
    y0 = int(max(0, math.floor(v.min())))
    y1 = int(min(h, math.ceil(v.max()) + 1))
    strip = (y0, y1) if 0 <= y0 < y1 <= h and (y1 - y0) < h else None
    out = []
    for n, pol, marble in ((n_dark, "dark", params.marble), (n_light, "light", params.liquid)):
        if n <= 0:
            continue
        r_m = sphere_radius_m(marble.volume_m3)
        area = math.pi * (r_m / px) ** 2
        out.append(Tracker(n, strip=strip, polarity="dark" if pol == "dark" else "light",
                           min_area_px=max(4.0, 0.3 * area),
                           max_area_px=max(20.0, 3.0 * area),
                           min_contrast=30.0 if pol == "dark" else 12.0))
    return out


def initial_positions(scenario: Any) -> np.ndarray:
    """Expected x of each measured marble on the first frame: the trajectories' start
    points for the controlled ones, NaN (anywhere) for the others, m."""
    x0 = np.full(scenario.n_marbles, np.nan)
    for i, tr in zip(scenario.controlled, scenario.trajectories, strict=False):
        x0[i] = float(tr(0.0)[0])
    return x0


def _check_calibration_fits(calibration: Any, image_shape: tuple[int, ...],
                            x0_m: np.ndarray, where: str) -> None:
    """The marbles' start points must land inside the camera image (a scale off by a power
    of ten, or an offset from another rig, puts them outside)."""
    x = x0_m[np.isfinite(x0_m)]
    if x.size == 0:
        return
    px = np.asarray(calibration.to_px(np.column_stack([x, np.zeros_like(x)])), float)
    h, w = int(image_shape[0]), int(image_shape[1])
    inside = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
    if not inside.all():
        u, v = px[~inside][0]
        raise ConfigError(
            f"calibration file {where!r}: a start point maps to pixel ({u:.0f}, {v:.0f}), "
            f"outside the {w}x{h} camera image (wrong scale or offset for this camera?)"
        )


def travel_m(scenario: Any, n_samples: int = 400) -> float:
    """The span of x the run's set-points and start points cover, m (the trajectories
    sampled at ``n_samples`` times over the duration)."""
    xs = [float(x) for x in initial_positions(scenario) if math.isfinite(float(x))]
    dur = float(scenario.duration_s)
    for tr in scenario.trajectories:
        for k in range(n_samples + 1):
            x = float(tr(dur * k / n_samples)[0])
            if math.isfinite(x):
                xs.append(x)
    return max(xs) - min(xs) if xs else 0.0


def check_calibration(calibration: Any, image_shape: tuple[int, ...], params: Any,
                      scenario: Any, n_light: int, where: str) -> None:
    """Pre-flight, on the first frame: the calibration's pixels must be this channel's and
    camera's (:func:`hardware.tracker.check_plausible`; every form, the homography's at the
    image's centre, corners and the start points), and the start points inside the image."""
    from hardware.tracker import check_plausible

    diam = [2.0 * sphere_radius_m(params.marble.volume_m3)]
    if n_light > 0:
        diam.append(2.0 * sphere_radius_m(params.liquid.volume_m3))
    d = min(diam)
    x0 = initial_positions(scenario)
    x = x0[np.isfinite(x0)]
    pts = None
    if x.size:
        with np.errstate(all="ignore"):
            pts = np.asarray(calibration.to_px(np.column_stack([x, np.zeros_like(x)])), float)
    check_plausible(calibration, image_shape, params.channel.width_m,
                    travel_m(scenario) + 2.0 * d, d, where, pts)
    _check_calibration_fits(calibration, image_shape, x0, where)
