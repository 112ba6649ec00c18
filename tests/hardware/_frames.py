"""Test helpers: draw anti-aliased discs at exact sub-pixel positions.

Pixel ``(row i, column j)`` covers ``[j - 0.5, j + 0.5] x [i - 0.5, i + 0.5]`` in (u, v), the
convention of ``cv2.moments``; the coverage of each pixel is estimated by supersampling a
small window around the disc, so the intensity centroid of a drawn disc is its centre.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

BACKGROUND = 200.0
DARK = 40.0
LIGHT = 250.0


def draw_disc(
    img: np.ndarray, center_px: Sequence[float], radius_px: float, level: float, ss: int = 8
) -> np.ndarray:
    """Blend a disc of grey ``level`` into the float image ``img`` (in place) and return it."""
    u0, v0 = float(center_px[0]), float(center_px[1])
    h, w = img.shape[:2]
    j0, j1 = max(int(np.floor(u0 - radius_px)) - 1, 0), min(int(np.ceil(u0 + radius_px)) + 2, w)
    i0, i1 = max(int(np.floor(v0 - radius_px)) - 1, 0), min(int(np.ceil(v0 + radius_px)) + 2, h)
    if j0 >= j1 or i0 >= i1:
        return img
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    uu = (np.arange(j0, j1)[:, None] + offs[None, :]).ravel()
    vv = (np.arange(i0, i1)[:, None] + offs[None, :]).ravel()
    inside = ((uu[None, :] - u0) ** 2 + (vv[:, None] - v0) ** 2) <= radius_px**2
    cov = inside.reshape(i1 - i0, ss, j1 - j0, ss).mean(axis=(1, 3))
    roi = img[i0:i1, j0:j1]
    if roi.ndim == 3:
        cov = cov[:, :, None]
    roi *= 1.0 - cov
    roi += level * cov
    return img


def scene(
    shape: tuple[int, ...],
    centers_px: Sequence[Sequence[float]],
    radius_px: float = 8.0,
    level: float = DARK,
    background: float = BACKGROUND,
) -> np.ndarray:
    """A float32 image of ``shape`` with discs at ``centers_px`` ((n, 2) u, v)."""
    img = np.full(shape, background, dtype=np.float32)
    for c in centers_px:
        draw_disc(img, c, radius_px, level)
    return img


def moving_render(
    shape: tuple[int, ...],
    trajectory: Callable[[float], np.ndarray],
    radius_px: float = 8.0,
    level: float = DARK,
) -> Callable[[float], np.ndarray]:
    """A ``render(t_s)`` for :class:`SyntheticCamera`: discs at ``trajectory(t_s)`` (n, 2)."""

    def render(t_s: float) -> np.ndarray:
        return scene(shape, np.atleast_2d(trajectory(t_s)), radius_px, level)

    return render
