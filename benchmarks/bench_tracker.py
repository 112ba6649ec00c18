"""Speed of :class:`hardware.tracker.Tracker` on synthetic camera frames.

Run ``python benchmarks/bench_tracker.py`` (from the repository root) or call :func:`run`.
Frames are BGR, rendered once with the synthetic camera (noise, blur, lighting gradient);
the marbles move a little from frame to frame so the tracker does real work.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from hardware.camera import SyntheticCamera
from hardware.tracker import Tracker

CASES = (((480, 640), 1), ((480, 640), 2), ((720, 1280), 1), ((720, 1280), 2))
RADIUS_PX = 8
N_DISTINCT = 16


def _frames(shape: tuple[int, int], n_marbles: int, rng: np.random.Generator,
            n_distinct: int = N_DISTINCT) -> list[np.ndarray]:
    h, w = shape

    def render(t_s: float) -> np.ndarray:
        img = np.full((h, w, 3), 200, np.uint8)
        for j in range(n_marbles):
            u = w * (0.3 + 0.4 * j) + 40.0 * t_s
            v = h * 0.5 + 12.0 * j
            c = (int(round(u * 16)), int(round(v * 16)))
            cv2.circle(img, c, RADIUS_PX * 16, (40, 40, 40), -1, cv2.LINE_AA, shift=4)
        return img

    cam = SyntheticCamera(render, fps=30.0, rng=rng)
    frames = [cam.read() for _ in range(n_distinct)]
    return [f.image for f in frames if f is not None]


def run(repeats: int = 5, frames_per_repeat: int = 300,
        n_distinct: int = N_DISTINCT) -> dict[str, float]:
    """Median ms per ``Tracker.track`` call for each frame size and marble count.

    Parameters
    ----------
    repeats : int
        Timed repetitions per case; the median is reported.
    frames_per_repeat : int
        Frames tracked in each repetition.
    n_distinct : int
        Distinct frames rendered per case (the synthetic camera's noise and blur take most of
        a quick run: ``python -m benchmarks --quick`` renders 2).

    Returns
    -------
    dict
        ``{"640x480_1marble_ms": ..., "640x480_2marbles_ms": ..., "1280x720_...": ...}``;
        every value in ms per frame.
    """
    rng = np.random.default_rng(0)
    out: dict[str, float] = {}
    for shape, n in CASES:
        frames = _frames(shape, n, rng, n_distinct)
        tracker = Tracker(n, min_area_px=30, max_area_px=2000)
        for f in frames:  # warm up buffers and caches
            tracker.track(f)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            for k in range(frames_per_repeat):
                res = tracker.track(frames[k % len(frames)])
            times.append((time.perf_counter() - t0) / frames_per_repeat * 1e3)
            if not res.found.all():
                raise RuntimeError(f"benchmark frames lost a marble ({shape}, {n})")
        name = f"{shape[1]}x{shape[0]}_{n}marble{'s' if n > 1 else ''}_ms"
        out[name] = float(np.median(times))
    return out


if __name__ == "__main__":
    for key, ms in run().items():
        print(f"{key:28s} {ms:7.3f} ms/frame  ({1e3 / ms:7.0f} frames/s)")
