"""Marble tracking on camera frames and the pixel-to-metre calibration.

Pipeline of :class:`Tracker` for each frame:

1. crop the channel strip (rows ``y0:y1``), convert to grey, Gaussian blur;
2. segment: ``method="otsu"`` thresholds the blurred strip at Otsu's level, clamped to the
   half level between background and marble (see below); ``method="background"`` thresholds
   the difference to a median image of the empty pool (:meth:`Tracker.set_background`);
3. morphological open (removes specks), ``cv2.findContours`` (external contours);
4. area gate ``min_area_px <= area <= max_area_px`` (area ~ pixel count of the blob);
5. merged blobs: with ``n_marbles > 1`` a blob of up to ``n_marbles * max_area_px`` whose area
   is a multiple of the usual marble area is split into parts by k-means on its pixel
   coordinates (see :meth:`Tracker.track`);
6. identities: blobs are assigned to marbles by the Hungarian method
   (``scipy.optimize.linear_sum_assignment``) on the distance to the prediction (or the last
   position), rejecting jumps above ``max_jump_px``;
7. sub-pixel centre: intensity-weighted ``cv2.moments`` of the contrast to the local
   background inside the blob mask dilated by 2 px (on synthetic anti-aliased discs with
   noise the error is a few hundredths of a pixel; the plain binary centroid gets ~0.1 px).

Otsu alone fails when a marble is a tiny fraction of a large, unevenly lit image: it then
splits the lighting gradient in two. So the automatic threshold is the more conservative of
Otsu's level and the half level ``(background + extreme) / 2``, where the background is the
median grey level of the blurred strip and the extreme its darkest (``"dark"``) or brightest
(``"light"``) level. The half level lies on the edge of an anti-aliased disc, so the blob
area is the marble's. If the extreme differs from the background by less than
``min_contrast`` grey levels, the frame has no marble and nothing is segmented.

Coordinates: ``(u, v)`` in pixels of the full image, pixel centres at integers (the
``cv2.moments`` convention), u along the channel (x), v across it (y).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from sandbox.errors import (
    ConfigError,
    ParameterError,
    check_range,
    parse_tree,
    read_text_file,
)

__all__ = [
    "TrackResult",
    "Tracker",
    "CameraCalibration",
    "fit_marks",
    "find_marks",
]

_PAD_PX = 3  # ROI padding around a blob for the sub-pixel refinement
_DILATE = np.ones((5, 5), np.uint8)  # refinement mask = blob dilated by 2 px
_NO_REF_COST = 1e9  # cost for a marble without reference position (takes any blob)


@dataclass(frozen=True)
class TrackResult:
    """What :meth:`Tracker.track` returns for one frame.

    Attributes
    ----------
    positions_px : numpy.ndarray
        ``(n, 2)`` float, ``(u, v)`` sub-pixel centre of each marble in pixels of the full
        image; NaN where the marble was not found.
    found : numpy.ndarray
        ``(n,)`` bool.
    areas_px : numpy.ndarray
        ``(n,)`` float, blob area in px^2 (pixel count); 0 where not found.
    merged : numpy.ndarray
        ``(n,)`` bool, the marble was part of a merged blob that was split (its position is
        less precise).
    n_blobs : int
        Number of blobs that passed the area gate.
    threshold : float
        Grey level (or contrast, for the background method) used for segmentation.
    """

    positions_px: np.ndarray
    found: np.ndarray
    areas_px: np.ndarray
    merged: np.ndarray
    n_blobs: int
    threshold: float


@dataclass
class _Blob:
    """A candidate: ROI ``[x0:x1, y0:y1]`` of the strip and the blob's own mask in it."""

    x0: int
    y0: int
    x1: int
    y1: int
    own: np.ndarray  # uint8 mask (255 inside) of shape (y1 - y0, x1 - x0)
    area_px: float
    center: np.ndarray  # (2,) coarse (u, v) in strip coordinates
    merged: bool = False


def _check_polarity(polarity: str) -> str:
    if polarity not in ("dark", "light"):
        raise ParameterError("polarity", polarity, "", "'dark' or 'light'")
    return polarity


def _check_ksize(name: str, k: int) -> int:
    if not isinstance(k, int | np.integer) or k < 0 or (k > 1 and k % 2 == 0):
        raise ParameterError(name, k, "px", "0, 1 or an odd integer >= 3")
    return int(k)


class _Segmenter:
    """Grey conversion, blur, threshold, open and contours, with reused buffers."""

    def __init__(
        self,
        strip: tuple[int, int] | None,
        polarity: str,
        method: str,
        blur_ksize: int,
        open_ksize: int,
        threshold: float | None,
        min_contrast: float = 30.0,
    ) -> None:
        self.min_contrast = check_range("min_contrast", min_contrast, "grey levels", 0.0, 255.0)
        if strip is not None:
            try:
                y0, y1 = (int(s) for s in strip)
            except (TypeError, ValueError):
                raise ParameterError("strip", strip, "px", "(y0, y1) with 0 <= y0 < y1") from None
            if not 0 <= y0 < y1:
                raise ParameterError("strip", strip, "px", "(y0, y1) with 0 <= y0 < y1")
            strip = (y0, y1)
        self.strip = strip
        self.polarity = _check_polarity(polarity)
        if method not in ("otsu", "background"):
            raise ParameterError("method", method, "", "'otsu' or 'background'")
        self.method = method
        self.blur_ksize = _check_ksize("blur_ksize", blur_ksize)
        self.open_ksize = _check_ksize("open_ksize", open_ksize)
        self._kernel = (
            cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (self.open_ksize, self.open_ksize))
            if self.open_ksize > 1
            else None
        )
        if threshold is not None:
            threshold = check_range("threshold", threshold, "grey levels", 0.0, 255.0)
        elif method == "background":
            threshold = 30.0
        self.threshold = threshold
        self.background: np.ndarray | None = None  # blurred grey strip of the empty pool
        self.background_raw: np.ndarray | None = None  # unblurred
        self._shape: tuple[int, ...] | None = None

    # -- buffers --------------------------------------------------------------------------
    def _buffers(self, shape: tuple[int, int]) -> None:
        if self._shape != shape:
            self._gray = np.empty(shape, np.uint8)
            self._blur = np.empty(shape, np.uint8)
            self._bin = np.empty(shape, np.uint8)
            self._open = np.empty(shape, np.uint8)
            self._diff = np.empty(shape, np.uint8)
            self._shape = shape

    def crop(self, image: np.ndarray) -> tuple[np.ndarray, int]:
        """The strip of ``image`` (a view) and its first row."""
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
            raise ParameterError("image", type(image).__name__, "", "a uint8 numpy array")
        if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (1, 3, 4)):
            raise ParameterError("image.shape", image.shape, "", "(H, W) or (H, W, 3)")
        if self.strip is None:
            return image, 0
        y0, y1 = self.strip
        if y1 > image.shape[0]:
            raise ParameterError("strip", self.strip, "px", f"rows within [0, {image.shape[0]}]")
        return image[y0:y1], y0

    def gray(self, image: np.ndarray) -> tuple[np.ndarray, int]:
        """Grey strip (uint8, maybe a view of ``image``) and its first row."""
        crop, y0 = self.crop(image)
        self._buffers(crop.shape[:2])
        if crop.ndim == 2:
            return crop, y0
        if crop.shape[2] == 1:
            return crop[:, :, 0], y0
        code = cv2.COLOR_BGR2GRAY if crop.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        cv2.cvtColor(crop, code, dst=self._gray)
        return self._gray, y0

    def blur(self, gray: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        if self.blur_ksize <= 1:
            return gray
        out = self._blur if out is None else out
        k = self.blur_ksize
        return cv2.GaussianBlur(gray, (k, k), 0, dst=out)

    def set_background(self, images: np.ndarray | list[np.ndarray]) -> None:
        arr = np.asarray(images) if not isinstance(images, np.ndarray) else images
        if arr.dtype != np.uint8:
            raise ParameterError("background.dtype", str(arr.dtype), "", "uint8")
        # one image (H, W) / (H, W, 3), or a stack (k, H, W) / (k, H, W, 3)
        stack = arr.ndim == 4 or (arr.ndim == 3 and arr.shape[2] not in (1, 3, 4))
        if stack:
            arr = np.median(arr, axis=0).round().astype(np.uint8)
        gray, _ = self.gray(arr)
        gray = gray.copy()
        self.background_raw = gray
        self.background = self.blur(gray, out=np.empty_like(gray)).copy()

    def _subtract(self, img: np.ndarray, bg: np.ndarray, out: np.ndarray) -> np.ndarray:
        if self.polarity == "dark":
            return cv2.subtract(bg, img, dst=out)
        return cv2.subtract(img, bg, dst=out)

    def segment(self, gray: np.ndarray) -> tuple[np.ndarray, float, list[np.ndarray]]:
        """Binary mask (255 = marble), threshold used and external contours."""
        g = self.blur(gray)
        b = self._bin
        if self.method == "background":
            if self.background is None:
                raise ParameterError("background", None, "", "set with set_background() first")
            if self.background.shape != g.shape:
                raise ParameterError(
                    "background.shape", self.background.shape, "px", f"{g.shape} like the frames"
                )
            d = self._subtract(g, self.background, self._diff)
            assert self.threshold is not None  # method "background" always has one
            thr = float(self.threshold)
            cv2.threshold(d, thr, 255, cv2.THRESH_BINARY, dst=b)
        else:
            dark = self.polarity == "dark"
            kind = cv2.THRESH_BINARY_INV if dark else cv2.THRESH_BINARY
            if self.threshold is not None:
                thr = float(self.threshold)
                cv2.threshold(g, thr, 255, kind, dst=b)
            else:
                auto = _auto_threshold(g, dark, self.min_contrast)
                if auto is None:  # no contrast: no marble
                    return b, math.nan, []
                thr = auto
                cv2.threshold(g, thr, 255, kind, dst=b)
        if self._kernel is not None:
            cv2.morphologyEx(b, cv2.MORPH_OPEN, self._kernel, dst=self._open)
            b = self._open
        contours, _ = cv2.findContours(b, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        return b, thr, list(contours)


def _auto_threshold(g: np.ndarray, dark: bool, min_contrast: float) -> float | None:
    """Threshold of the blurred strip ``g``: Otsu clamped to the half level (module doc)."""
    hist = cv2.calcHist([g], [0], None, [256], [0, 256]).ravel().astype(np.float64)
    total = hist.sum()
    cum = np.cumsum(hist)
    median = float(np.searchsorted(cum, 0.5 * total))
    lo, hi, _, _ = cv2.minMaxLoc(g)
    extreme = lo if dark else hi
    if abs(median - extreme) < max(min_contrast, 1.0):
        return None
    # Otsu from the histogram: maximise the between-class variance over t (class 0: <= t)
    levels = np.arange(256.0)
    omega = cum / total
    mu = np.cumsum(hist * levels) / total
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma_b2 = (mu[-1] * omega - mu) ** 2 / (omega * (1.0 - omega))
    otsu = float(np.argmax(np.nan_to_num(sigma_b2, nan=-1.0, posinf=-1.0)))
    half = 0.5 * (median + extreme)
    return min(otsu, half) if dark else max(otsu, half)


def _blob_from_contour(
    contour: np.ndarray, area_px: float, shape: tuple[int, int], pad: int = _PAD_PX
) -> _Blob:
    x, y, w, h = cv2.boundingRect(contour)
    x0, y0 = max(x - pad, 0), max(y - pad, 0)
    x1, y1 = min(x + w + pad, shape[1]), min(y + h + pad, shape[0])
    own = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.drawContours(own, [contour], -1, 255, cv2.FILLED, offset=(-x0, -y0))
    m = cv2.moments(own, binaryImage=True)
    if m["m00"] > 0:
        center = np.array([m["m10"] / m["m00"] + x0, m["m01"] / m["m00"] + y0])
        area_px = float(m["m00"])
    else:  # pragma: no cover - degenerate contour
        center = np.array([x + 0.5 * (w - 1), y + 0.5 * (h - 1)], float)
    return _Blob(x0, y0, x1, y1, own, area_px, center)


def _gate_contours(
    contours: list[np.ndarray], min_area_px: float, max_area_px: float
) -> list[tuple[np.ndarray, float]]:
    """Contours whose approximate pixel count is in the gate, with that count."""
    out = []
    for c in contours:
        # pixel count of a filled contour ~ polygon area + half the perimeter + 1 (Pick)
        area = cv2.contourArea(c) + 0.5 * cv2.arcLength(c, True) + 1.0
        if min_area_px <= area <= max_area_px:
            out.append((c, area))
    return out


def _refine(
    blob: _Blob,
    gray: np.ndarray,
    binary: np.ndarray,
    background: np.ndarray | None,
    polarity: str,
) -> np.ndarray:
    """Intensity-weighted centre (u, v) in strip coordinates.

    The weight is the contrast to ``background`` (unblurred empty-pool strip) if given,
    else to the median of the ROI border, inside the dilated blob mask.
    """
    sl = np.s_[blob.y0 : blob.y1, blob.x0 : blob.x1]
    mask = cv2.dilate(blob.own, _DILATE)
    # exclude pixels of other blobs (or of the other parts of a split blob)
    others = cv2.subtract(binary[sl], blob.own)
    cv2.subtract(mask, others, dst=mask)
    roi = gray[sl].astype(np.float32)
    if background is not None:
        bg: np.ndarray | float = background[sl].astype(np.float32)
    else:
        border = np.concatenate([roi[0], roi[-1], roi[1:-1, 0], roi[1:-1, -1]])
        bg = float(np.median(border))
    weights = bg - roi if polarity == "dark" else roi - bg
    np.maximum(weights, 0.0, out=weights)
    weights *= mask.astype(np.float32) * (1.0 / 255.0)
    m = cv2.moments(weights)
    if m["m00"] <= 0:
        return blob.center
    return np.array([m["m10"] / m["m00"] + blob.x0, m["m01"] / m["m00"] + blob.y0])


def _split_blob(blob: _Blob, k: int, n_iter: int = 12) -> list[_Blob]:
    """Split a merged blob into ``k`` parts by k-means on its pixel coordinates.

    Seeds lie along the blob's major axis. For two touching equal discs the boundary found is
    the common tangent, so each part is one disc and its centroid is exact; overlapping
    discs bias the parts slightly outwards.
    """
    vv, uu = np.nonzero(blob.own)
    pts = np.column_stack([uu, vv]).astype(np.float64)
    mean = pts.mean(axis=0)
    cov = np.cov(pts, rowvar=False) if len(pts) > 2 else np.eye(2)
    evals, evecs = np.linalg.eigh(cov)
    axis = evecs[:, -1] * math.sqrt(max(evals[-1], 1e-12))
    centers = mean + np.linspace(-0.9, 0.9, k)[:, None] * axis[None, :]
    labels = np.zeros(len(pts), np.intp)
    for _ in range(n_iter):
        d2 = ((pts[:, None, :] - centers[None, :, :]) ** 2).sum(axis=2)
        new = d2.argmin(axis=1)
        if np.array_equal(new, labels) and _ > 0:
            break
        labels = new
        for j in range(k):
            sel = labels == j
            if sel.any():
                centers[j] = pts[sel].mean(axis=0)
    parts = []
    for j in range(k):
        sel = labels == j
        if not sel.any():
            continue
        own = np.zeros_like(blob.own)
        own[vv[sel], uu[sel]] = 255
        c = centers[j] + (blob.x0, blob.y0)
        parts.append(_Blob(blob.x0, blob.y0, blob.x1, blob.y1, own, float(sel.sum()), c, True))
    return parts


class Tracker:
    """Find ``n_marbles`` marbles in each frame and keep their identities.

    Parameters
    ----------
    n_marbles : int
        Number of marbles to track.
    strip : (int, int), optional
        Rows ``(y0, y1)`` of the channel strip; the rest of the image is ignored.
    polarity : {"dark", "light"}
        ``"dark"`` for ferrofluid marbles on a bright pool, ``"light"`` for white marbles.
    method : {"otsu", "background"}
        Automatic threshold of the strip, or the contrast to a background image.
    min_area_px, max_area_px : float
        Area gate for one marble, in px^2 (pixel count).
    max_jump_px : float, optional
        Largest distance from the prediction (or the last position) in px; farther blobs are
        not accepted for that marble. Default: no limit.
    blur_ksize : int
        Gaussian blur kernel in px before segmentation (0 or 1: none).
    open_ksize : int
        Kernel of the morphological open in px (0 or 1: none).
    threshold : float, optional
        Fixed threshold: a grey level for ``"otsu"`` (instead of the automatic one) or the
        contrast to the background for ``"background"`` (default 30 grey levels).
    min_contrast : float
        For the automatic threshold: least difference in grey levels between the background
        and the darkest (brightest) blurred pixel for a frame to contain a marble.

    Examples
    --------
    >>> import numpy as np
    >>> img = np.full((60, 100), 200, np.uint8)
    >>> img[25:36, 40:51] = 30
    >>> tr = Tracker(1, min_area_px=20, max_area_px=500)
    >>> res = tr.track(img)
    >>> bool(res.found[0]), np.round(res.positions_px[0], 2).tolist()
    (True, [45.0, 30.0])
    """

    def __init__(
        self,
        n_marbles: int = 1,
        *,
        strip: tuple[int, int] | None = None,
        polarity: Literal["dark", "light"] = "dark",
        method: Literal["otsu", "background"] = "otsu",
        min_area_px: float = 10.0,
        max_area_px: float = 5000.0,
        max_jump_px: float | None = None,
        blur_ksize: int = 5,
        open_ksize: int = 3,
        threshold: float | None = None,
        min_contrast: float = 30.0,
    ) -> None:
        if not isinstance(n_marbles, int | np.integer) or n_marbles < 1:
            raise ParameterError("n_marbles", n_marbles, "", "an integer >= 1")
        self.n_marbles = int(n_marbles)
        self.min_area_px = check_range("min_area_px", min_area_px, "px^2", lo=0.0)
        self.max_area_px = check_range("max_area_px", max_area_px, "px^2", lo=self.min_area_px)
        if max_jump_px is None:
            self.max_jump_px = math.inf
        else:
            self.max_jump_px = check_range("max_jump_px", max_jump_px, "px", lo=0, lo_open=True)
        self._seg = _Segmenter(
            strip, polarity, method, blur_ksize, open_ksize, threshold, min_contrast
        )
        self.polarity = self._seg.polarity
        self.method = self._seg.method
        self.strip = self._seg.strip
        # here, before any frame, not at the module's import: scipy.optimize takes 0.3-0.8 s
        # to import, and the emulator and the calibration commands use this module without it
        from scipy.optimize import linear_sum_assignment

        self._lsa = linear_sum_assignment
        self.reset()

    def reset(self) -> None:
        """Forget the last positions and the learnt marble area."""
        self._last = np.full((self.n_marbles, 2), np.nan)
        self._area_ref: float | None = None

    @property
    def last_positions_px(self) -> np.ndarray:
        """``(n, 2)`` last known position of each marble in px (NaN if never found)."""
        return self._last.copy()

    def set_background(self, image: np.ndarray) -> None:
        """Set the empty-pool background for ``method="background"``.

        Parameters
        ----------
        image : numpy.ndarray
            One uint8 image ``(H, W)`` / ``(H, W, 3)`` or a stack ``(k, H, W)`` /
            ``(k, H, W, 3)`` of empty-pool frames, whose per-pixel median is used.
        """
        self._seg.set_background(image)

    # -- the hot path ---------------------------------------------------------------------
    def track(self, image: np.ndarray, predicted_px: np.ndarray | None = None) -> TrackResult:
        """Locate the marbles in one frame.

        Parameters
        ----------
        image : numpy.ndarray
            ``(H, W, 3)`` uint8 BGR or ``(H, W)`` uint8 grey frame.
        predicted_px : numpy.ndarray, optional
            ``(n, 2)`` predicted ``(u, v)`` of each marble in px of the full image (NaN rows
            allowed); default the last positions found.

        Returns
        -------
        TrackResult

        Notes
        -----
        Identities: blobs are assigned to marbles with the Hungarian method on the distance
        to the reference (prediction or last position). Marbles without any reference (first
        frame) take the largest remaining blobs, numbered in order of increasing u.

        Merged blobs: when fewer blobs than marbles pass the gate, blobs of area up to
        ``n_marbles * max_area_px`` that are at least 1.5 times the usual marble area (learnt
        from unmerged detections; before any, only blobs above ``max_area_px``) are split into
        as many parts as marbles are missing by k-means on their pixel coordinates. Each part
        is reported as a found marble with ``merged=True``; a blob above ``max_area_px`` that
        is not split is rejected.
        """
        n = self.n_marbles
        gray, y_off = self._seg.gray(image)
        binary, thr, contours = self._seg.segment(gray)
        shape = gray.shape[:2]
        max_merged = self.max_area_px * n if n > 1 else self.max_area_px
        gated = _gate_contours(contours, self.min_area_px, max_merged)
        blobs = [_blob_from_contour(c, a, shape) for c, a in gated]
        singles = [b for b in blobs if b.area_px <= self.max_area_px]
        big = [b for b in blobs if b.area_px > self.max_area_px]
        if n > 1 and len(singles) + len(big) < n or big:
            blobs = self._split_merged(singles, big)
        else:
            blobs = singles
        n_blobs = len(blobs)

        ref = self._reference(predicted_px, y_off)
        assign = self._assign(ref, blobs)

        positions = np.full((n, 2), np.nan)
        found = np.zeros(n, bool)
        areas = np.zeros(n)
        merged = np.zeros(n, bool)
        bg_raw = self._seg.background_raw if self.method == "background" else None
        for i, j in enumerate(assign):
            if j < 0:
                continue
            b = blobs[j]
            c = _refine(b, gray, binary, bg_raw, self.polarity)
            positions[i] = (c[0], c[1] + y_off)
            found[i] = True
            areas[i] = b.area_px
            merged[i] = b.merged
        self._last[found] = positions[found]
        single_areas = areas[found & ~merged]
        if single_areas.size:
            a = float(np.median(single_areas))
            self._area_ref = a if self._area_ref is None else 0.8 * self._area_ref + 0.2 * a
        return TrackResult(positions, found, areas, merged, n_blobs, float(thr))

    def _split_merged(self, singles: list[_Blob], big: list[_Blob]) -> list[_Blob]:
        n = self.n_marbles
        cand = singles + big
        if not cand:
            return []
        parts = [1] * len(cand)
        missing = n - len(cand)
        while missing > 0:
            # k parts need an area of at least (k - 1/2) usual marbles, or without a learnt
            # marble area, more than (k - 1) * max_area_px
            ref, need = (self._area_ref, 1.5) if self._area_ref else (self.max_area_px, 1.0)
            ratio = [c.area_px / (ref * p) for c, p in zip(cand, parts, strict=True)]
            j = int(np.argmax(ratio))
            if ratio[j] < need or (need == 1.0 and ratio[j] == 1.0):
                break
            parts[j] += 1
            missing -= 1
        out: list[_Blob] = []
        for c, p in zip(cand, parts, strict=True):
            if p > 1:
                out.extend(_split_blob(c, p))
            elif c.area_px <= self.max_area_px:
                out.append(c)
        return out

    def _reference(self, predicted_px: np.ndarray | None, y_off: int) -> np.ndarray:
        if predicted_px is None:
            ref = self._last.copy()
        else:
            ref = np.array(predicted_px, dtype=np.float64, copy=True)
            if ref.shape != (self.n_marbles, 2):
                raise ParameterError(
                    "predicted_px.shape", ref.shape, "px", f"({self.n_marbles}, 2)"
                )
        ref[:, 1] -= y_off
        return ref

    def _assign(self, ref: np.ndarray, blobs: list[_Blob]) -> list[int]:
        """Blob index for each marble (-1: not found)."""
        n, m = self.n_marbles, len(blobs)
        if m == 0:
            return [-1] * n
        centers = np.array([b.center for b in blobs])
        areas = np.array([b.area_px for b in blobs])
        known = np.isfinite(ref).all(axis=1)
        cost = np.empty((n, m))
        if known.any():
            d = np.hypot(
                centers[None, :, 0] - ref[known, None, 0], centers[None, :, 1] - ref[known, None, 1]
            )
            cost[known] = d
        # unknown marbles take any blob, preferring large ones (tiny tie-break)
        cost[~known] = _NO_REF_COST - areas[None, :] * 1e-3
        rows, cols = self._lsa(cost)
        out = [-1] * n
        for r, c in zip(rows, cols, strict=True):
            if known[r] and cost[r, c] > self.max_jump_px:
                continue
            out[r] = int(c)
        # marbles without reference: number them by increasing u
        unk = [r for r in range(n) if not known[r] and out[r] >= 0]
        if len(unk) > 1:
            cols_sorted = sorted((out[r] for r in unk), key=lambda c: centers[c, 0])
            for r, c in zip(unk, cols_sorted, strict=True):
                out[r] = c
        return out


# --------------------------------------------------------------------------- marks


def find_marks(
    image: np.ndarray,
    *,
    strip: tuple[int, int] | None = None,
    polarity: Literal["dark", "light"] = "dark",
    min_area_px: float = 3.0,
    max_area_px: float = 500.0,
    blur_ksize: int = 3,
    open_ksize: int = 3,
    threshold: float | None = None,
    min_contrast: float = 30.0,
) -> np.ndarray:
    """Detect calibration dots with the tracker's blob pipeline.

    Parameters
    ----------
    image : numpy.ndarray
        ``(H, W, 3)`` uint8 BGR or ``(H, W)`` uint8 grey image of the marks.
    strip : (int, int), optional
        Rows ``(y0, y1)`` to search.
    polarity : {"dark", "light"}
        Dots darker or brighter than their surroundings.
    min_area_px, max_area_px : float
        Area gate in px^2.
    blur_ksize, open_ksize, threshold, min_contrast
        As for :class:`Tracker` (``method="otsu"``).

    Returns
    -------
    numpy.ndarray
        ``(k, 2)`` sub-pixel ``(u, v)`` centres in px of the full image, sorted by u.
    """
    min_area_px = check_range("min_area_px", min_area_px, "px^2", lo=0.0)
    max_area_px = check_range("max_area_px", max_area_px, "px^2", lo=min_area_px)
    seg = _Segmenter(strip, polarity, "otsu", blur_ksize, open_ksize, threshold, min_contrast)
    gray, y_off = seg.gray(image)
    binary, _, contours = seg.segment(gray)
    pts = []
    for c, a in _gate_contours(contours, min_area_px, max_area_px):
        b = _blob_from_contour(c, a, gray.shape[:2])
        pts.append(_refine(b, gray, binary, None, seg.polarity))
    if not pts:
        return np.zeros((0, 2))
    out = np.array(pts)
    out[:, 1] += y_off
    return out[np.argsort(out[:, 0], kind="stable")]


# --------------------------------------------------------------------------- calibration

_CAL_KIND = "fm-camera-calibration"
_CAL_VERSION = 1
CAL_SCALE_RANGE_M_PER_PX = (1e-6, 1e-3)
"""Plausible pixel size of a calibration file, m/px: 1 um to 1 mm per pixel (a 3 mm marble
from 3000 px down to 3 px). A scale outside is a unit error (mm or px/m written as m/px),
not a camera."""


@dataclass(frozen=True)
class CameraCalibration:
    """Pixel to metre map of the camera: ``x_m = ax*u + bx``, ``y_m = ay*v + by``.

    With a homography (an oblique camera), ``(x, y, 1) ~ H (u, v, 1)`` replaces the affine
    maps.

    Attributes
    ----------
    ax_m_per_px, bx_m : float
        Scale (m/px) and offset (m) of x along the channel versus the image column u.
    ay_m_per_px, by_m : float
        Scale (m/px) and offset (m) of y across the channel versus the image row v.
    homography : tuple of 3 tuples of 3 floats, optional
        Pixel-to-metre homography; ``None`` for the affine maps.
    residual_rms_m : float
        RMS distance between the marks and their fitted positions, in m.
    n_marks : int
        Number of marks used in the fit.
    """

    ax_m_per_px: float
    bx_m: float = 0.0
    ay_m_per_px: float | None = None
    by_m: float = 0.0
    homography: tuple[tuple[float, float, float], ...] | None = None
    residual_rms_m: float = 0.0
    n_marks: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.ax_m_per_px) and self.ax_m_per_px != 0):
            raise ParameterError("ax_m_per_px", self.ax_m_per_px, "m/px", "finite and != 0")
        if self.ay_m_per_px is None:
            object.__setattr__(self, "ay_m_per_px", abs(self.ax_m_per_px))
        elif not (math.isfinite(self.ay_m_per_px) and self.ay_m_per_px != 0):
            raise ParameterError("ay_m_per_px", self.ay_m_per_px, "m/px", "finite and != 0")
        if self.homography is not None:
            h = np.asarray(self.homography, dtype=float)
            if h.shape != (3, 3) or not np.isfinite(h).all() or abs(np.linalg.det(h)) < 1e-300:
                raise ParameterError("homography", self.homography, "", "an invertible 3x3")
            object.__setattr__(self, "homography", tuple(tuple(map(float, r)) for r in h))

    @property
    def pixel_size_m(self) -> float:
        """Size of one pixel along the channel, in m."""
        return abs(self.ax_m_per_px)

    def local_pixel(self, u_px: float, v_px: float) -> tuple[float, float, float]:
        """What one pixel at ``(u_px, v_px)`` is on the pool, from the map's Jacobian
        ``d(x, y) / d(u, v)`` (exact for every form: scale, affine, homography).

        Returns
        -------
        along_m, across_m, tilt_deg : float
            Length in m of one image column step and of one image row step, and the angle in
            deg between the channel's x axis and the image's u axis (0: the channel is
            horizontal in the image; mirrored images count the same). NaN for a map that is
            degenerate there (a homography's horizon).
        """
        if self.homography is None:
            ay = float(self.ay_m_per_px or 0.0)
            j00, j01, j10, j11 = self.ax_m_per_px, 0.0, 0.0, ay
        else:
            (h00, h01, h02), (h10, h11, h12), (h20, h21, h22) = self.homography
            w = h20 * u_px + h21 * v_px + h22
            if not (math.isfinite(w) and w != 0.0):
                return math.nan, math.nan, math.nan
            x = (h00 * u_px + h01 * v_px + h02) / w
            y = (h10 * u_px + h11 * v_px + h12) / w
            j00, j01 = (h00 - x * h20) / w, (h01 - x * h21) / w
            j10, j11 = (h10 - y * h20) / w, (h11 - y * h21) / w
        if j00 * j11 - j01 * j10 == 0.0:
            return math.nan, math.nan, math.nan
        # the channel's +x in pixels is J^-1 (1, 0), along (j11, -j10)
        tilt = math.degrees(math.atan2(abs(j10), abs(j11)))
        return math.hypot(j00, j10), math.hypot(j01, j11), tilt

    def to_m(self, positions_px: np.ndarray) -> np.ndarray:
        """Pixels to metres.

        Parameters
        ----------
        positions_px : numpy.ndarray
            ``(n, 2)`` or ``(2,)`` ``(u, v)`` in px, or ``(n,)`` u only.

        Returns
        -------
        numpy.ndarray
            Same shape: ``(x, y)`` in m, or x only (affine calibration only).
        """
        p = np.asarray(positions_px, dtype=float)
        if p.ndim == 1 and p.shape != (2,) or p.ndim == 0:
            if self.homography is not None:
                raise ParameterError(
                    "positions_px.shape", p.shape, "px", "(n, 2) with a homography"
                )
            return self.ax_m_per_px * p + self.bx_m
        pts = np.atleast_2d(p)
        if pts.shape[-1] != 2:
            raise ParameterError("positions_px.shape", p.shape, "px", "(n, 2), (2,) or (n,)")
        if self.homography is not None:
            out = _apply_h(np.asarray(self.homography), pts)
        else:
            out = np.column_stack(
                [self.ax_m_per_px * pts[:, 0] + self.bx_m, self.ay_m_per_px * pts[:, 1] + self.by_m]
            )
        return out.reshape(p.shape)

    def to_px(self, positions_m: np.ndarray) -> np.ndarray:
        """Metres to pixels, the inverse of :meth:`to_m` (same shapes)."""
        p = np.asarray(positions_m, dtype=float)
        if p.ndim == 1 and p.shape != (2,) or p.ndim == 0:
            if self.homography is not None:
                raise ParameterError("positions_m.shape", p.shape, "m", "(n, 2) with a homography")
            return (p - self.bx_m) / self.ax_m_per_px
        pts = np.atleast_2d(p)
        if pts.shape[-1] != 2:
            raise ParameterError("positions_m.shape", p.shape, "m", "(n, 2), (2,) or (n,)")
        if self.homography is not None:
            out = _apply_h(np.linalg.inv(np.asarray(self.homography)), pts)
        else:
            ay = self.ay_m_per_px
            assert ay is not None  # __post_init__ sets it
            out = np.column_stack(
                [
                    (pts[:, 0] - self.bx_m) / self.ax_m_per_px,
                    (pts[:, 1] - self.by_m) / ay,
                ]
            )
        return out.reshape(p.shape)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the calibration as JSON to ``path``."""
        d = {"kind": _CAL_KIND, "version": _CAL_VERSION, **asdict(self)}
        if self.homography is not None:
            d["homography"] = [list(r) for r in self.homography]
        Path(path).write_text(json.dumps(d, indent=2) + "\n", encoding="utf-8")

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> CameraCalibration:
        """Read a calibration written by :meth:`save`.

        Raises
        ------
        ConfigError
            If the file is missing, not JSON, or lacks or has invalid fields (one line that
            names the file and the problem).
        """
        p = Path(path)
        text = read_text_file(p, "calibration file", "utf-8")
        d = parse_tree(text, "json", f"calibration file {str(p)!r}")  # bounded depth, digits
        if not isinstance(d, dict):
            raise ConfigError(f"calibration file {str(p)!r}: expected a JSON object")
        if d.get("kind") != _CAL_KIND:
            got = f"kind {d['kind']!r}" if "kind" in d else "no 'kind'"
            raise ConfigError(
                f"calibration file {str(p)!r}: {got}, expected kind {_CAL_KIND!r} "
                "(written by `sandbox hw calibrate-camera`)"
            )
        version = d.get("version")
        if isinstance(version, bool) or version != _CAL_VERSION:
            got = f"version {version!r}" if "version" in d else "no 'version'"
            raise ConfigError(
                f"calibration file {str(p)!r}: {got}, this program reads version {_CAL_VERSION}"
            )
        if "ax_m_per_px" not in d:
            raise ConfigError(f"calibration file {str(p)!r}: missing key 'ax_m_per_px'")
        fields = {
            "ax_m_per_px": float,
            "bx_m": float,
            "ay_m_per_px": float,
            "by_m": float,
            "residual_rms_m": float,
            "n_marks": int,
        }
        kw: dict[str, object] = {}
        for key, typ in fields.items():
            if key not in d or (key == "ay_m_per_px" and d[key] is None):
                continue
            v = d[key]
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ConfigError(
                    f"calibration file {str(p)!r}: {key} = {v!r} is not a finite number"
                )
            kw[key] = typ(v)
        if d.get("homography") is not None:
            kw["homography"] = d["homography"]
        unknown = set(d) - set(fields) - {"kind", "version", "homography"}
        if unknown:
            raise ConfigError(f"calibration file {str(p)!r}: unknown keys {sorted(unknown)}")
        try:
            cal = cls(**kw)  # type: ignore[arg-type]
        except (ParameterError, TypeError, ValueError) as exc:
            raise ConfigError(f"calibration file {str(p)!r}: {exc}") from None
        lo, hi = CAL_SCALE_RANGE_M_PER_PX
        scales = [("ax_m_per_px", abs(cal.ax_m_per_px))]
        if cal.homography is None:
            scales.append(("ay_m_per_px", abs(float(cal.ay_m_per_px or 0.0))))
        else:  # what the homography itself implies, at pixel (0, 0), not the stored scale
            along, across, _ = cal.local_pixel(0.0, 0.0)
            scales += [("the homography's pixel along u at (0, 0)", along),
                       ("the homography's pixel along v at (0, 0)", across)]
        for key, v in scales:
            if not lo <= v <= hi:  # (NaN: a degenerate map, refused too)
                raise ConfigError(
                    f"calibration file {str(p)!r}: |{key}| = {v:.3g} m/px, allowed "
                    f"{lo:g}..{hi:g} m/px (1 um to 1 mm per pixel)"
                )
        return cal


MAX_TILT_DEG = 45.0
"""Largest angle between the channel and the image rows a calibration may imply: the
tracker searches a strip of rows, so the channel must run roughly along the image's u."""


def plausible_pixel_m(image_shape: tuple[int, ...], channel_width_m: float, travel_m: float,
                      marble_diameter_m: float) -> tuple[float, float, float, str]:
    """The pixel sizes a calibration may imply for this channel and camera, in m.

    Returns
    -------
    lo_along_m, lo_across_m, hi_m : float
        Smallest pixel along the channel (the run's ``travel_m`` must fit in the image's
        width), smallest across it (the channel's width must fit in the image's height) and
        largest either way (the smallest marble at least 3 px across, as the tracker's area
        gate needs).
    why : str
        The reasons, for a one-line error.
    """
    h, w = int(image_shape[0]), int(image_shape[1])
    why = (f"the run's {travel_m * 1e3:.3g} mm of travel within the image's {w} columns, "
           f"the channel's {channel_width_m * 1e3:.3g} mm width within its {h} rows, the "
           f"{marble_diameter_m * 1e3:.3g} mm marble at least 3 px across")
    return travel_m / w, channel_width_m / h, marble_diameter_m / 3.0, why


def check_plausible(calibration: CameraCalibration, image_shape: tuple[int, ...],
                    channel_width_m: float, travel_m: float, marble_diameter_m: float,
                    where: str, points_px: np.ndarray | None = None) -> None:
    """Refuse a calibration (any form) whose pixels are not this rig's: at the image's
    centre, corners and ``points_px`` (e.g. the start points), the pixel size along and
    across the channel must be within :func:`plausible_pixel_m` and the channel no more
    than :data:`MAX_TILT_DEG` off the image rows.

    Raises
    ------
    ConfigError
        One line: what the map implies where, the allowed range and why.
    """
    h, w = int(image_shape[0]), int(image_shape[1])
    lo_u, lo_v, hi, why = plausible_pixel_m(image_shape, channel_width_m, travel_m,
                                            marble_diameter_m)
    pts = [((w - 1) / 2.0, (h - 1) / 2.0), (0.0, 0.0), (w - 1.0, 0.0), (0.0, h - 1.0),
           (w - 1.0, h - 1.0)]
    if points_px is not None:
        pts += [(float(u), float(v)) for u, v in np.asarray(points_px, float).reshape(-1, 2)
                if math.isfinite(u) and math.isfinite(v)]

    def um(v: float) -> str:
        return f"{v * 1e3:.3g} mm" if v >= 1e-3 else f"{v * 1e6:.3g} um"

    for u, v in pts:
        along, across, tilt = calibration.local_pixel(u, v)
        at = f"at pixel ({u:.0f}, {v:.0f})"
        for name, size, lo in (("wide (along u)", along, lo_u), ("tall (along v)", across, lo_v)):
            if not lo <= size <= hi:  # NaN too
                raise ConfigError(
                    f"calibration file {where!r}: a pixel {at} is {um(size)} {name}, allowed "
                    f"{um(lo)} .. {um(hi)} for this channel and camera ({why})")
        if not tilt <= MAX_TILT_DEG:
            raise ConfigError(
                f"calibration file {where!r}: the channel runs {tilt:.0f} deg off the image "
                f"rows {at}, allowed up to {MAX_TILT_DEG:g} deg (the camera turned, or the "
                "map's x and y swapped)")


def _apply_h(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    q = np.column_stack([pts, np.ones(len(pts))]) @ h.T
    return q[:, :2] / q[:, 2:3]


def _line_fit(x: np.ndarray, y: np.ndarray, name: str) -> tuple[float, float]:
    """Least squares ``y = a x + b``."""
    if np.ptp(x) <= 0:
        raise ParameterError(name, "all equal", "px", ">= 2 distinct mark positions")
    a, b = np.polyfit(x, y, 1)
    return float(a), float(b)


def fit_marks(
    pixels: np.ndarray,
    positions_m: np.ndarray,
    *,
    homography: bool = False,
) -> CameraCalibration:
    """Fit a :class:`CameraCalibration` to marks at known positions (least squares).

    Parameters
    ----------
    pixels : numpy.ndarray
        ``(k,)`` image columns u of marks along the channel, or ``(k, 2)`` ``(u, v)`` in px.
    positions_m : numpy.ndarray
        ``(k,)`` positions x of the marks along the channel, or ``(k, 2)`` ``(x, y)``, in m.
    homography : bool
        Fit a homography (needs ``(k, 2)`` for both and ``k >= 4``) instead of affine maps.

    Returns
    -------
    CameraCalibration
        With only x known, pixels are taken as square (``ay = |ax|``) and y is 0 on the mean
        row of the marks (or at row 0 when only u is given). ``residual_rms_m`` is the RMS
        distance between the marks and the fit.

    Examples
    --------
    >>> cal = fit_marks([100.0, 300.0, 500.0], [0.0, 0.01, 0.02])
    >>> round(cal.ax_m_per_px * 1e6, 3), round(cal.residual_rms_m, 12)
    (50.0, 0.0)
    """
    px = np.asarray(pixels, dtype=float)
    pm = np.asarray(positions_m, dtype=float)
    k = px.shape[0] if px.ndim >= 1 else 0
    if px.ndim not in (1, 2) or (px.ndim == 2 and px.shape[1] != 2):
        raise ParameterError("pixels.shape", px.shape, "px", "(k,) or (k, 2)")
    if pm.ndim not in (1, 2) or (pm.ndim == 2 and pm.shape[1] != 2) or pm.shape[0] != k:
        raise ParameterError("positions_m.shape", pm.shape, "m", f"({k},) or ({k}, 2)")
    if k < 2:
        raise ParameterError("pixels", k, "marks", ">= 2")
    if not (np.isfinite(px).all() and np.isfinite(pm).all()):
        raise ParameterError("pixels", "non-finite", "", "finite positions")
    if homography:
        if px.ndim != 2 or pm.ndim != 2 or k < 4:
            raise ParameterError(
                "pixels", k, "marks", ">= 4 (u, v) marks with (x, y) for a homography"
            )
        h, _ = cv2.findHomography(px, pm, 0)
        if h is None:
            raise ParameterError("pixels", "degenerate", "", "marks not all on one line")
        res = np.linalg.norm(_apply_h(h, px) - pm, axis=1)
        rms = float(np.sqrt(np.mean(res**2)))
        ax = float(np.linalg.norm(h[:2, 0]) / h[2, 2])
        return CameraCalibration(ax, homography=tuple(map(tuple, h)), residual_rms_m=rms, n_marks=k)
    u = px if px.ndim == 1 else px[:, 0]
    x = pm if pm.ndim == 1 else pm[:, 0]
    ax, bx = _line_fit(u, x, "pixels")
    res2 = (ax * u + bx - x) ** 2
    if pm.ndim == 2 and px.ndim == 2:
        ay, by = _line_fit(px[:, 1], pm[:, 1], "pixels[:, 1]")
        res2 = res2 + (ay * px[:, 1] + by - pm[:, 1]) ** 2
    else:
        ay = abs(ax)
        by = -ay * float(np.mean(px[:, 1])) if px.ndim == 2 else 0.0
    rms = float(np.sqrt(np.mean(res2)))
    return CameraCalibration(ax, bx, ay, by, residual_rms_m=rms, n_marks=k)


class RenderedTracking:
    """The rig's tracking for the sandbox's rendered camera (``camera.model = rendered``):
    entry point ``rig`` of group ``fm_sandbox.trackers``, what
    :class:`sandbox.world.camera_rendered.TrackerKit` declares (the world does not import
    ``hardware``)."""

    @staticmethod
    def calibration(ax_m_per_px: float, bx_m: float, ay_m_per_px: float, by_m: float) -> Any:
        """A :class:`CameraCalibration` of the render's exact pixel mapping (no residual)."""
        return CameraCalibration(ax_m_per_px, bx_m, ay_m_per_px, by_m, residual_rms_m=0.0,
                                 n_marks=0)

    @staticmethod
    def trackers(params: Any, calibration: Any, image_shape: tuple[int, ...], n_dark: int,
                 n_light: int) -> list[Any]:
        """``hardware.session.make_trackers``: the trackers ``sandbox hw run`` uses."""
        from hardware.session import make_trackers

        return make_trackers(params, calibration, image_shape, n_dark, n_light)
