"""The rendered camera (``camera.model = rendered``, issue 17 item 6).

Each exposure is an image: the pool's static background (:mod:`sandbox.world.render`) with
every marble drawn where it is at the exposure time, smeared over its motion during the
exposure (``camera.exposure_s``: the average of sub-images along ``x - v tau``,
``tau`` in ``[0, t_exp]``), converted to grey, then optical blur and sensor noise as the
emulator's synthetic camera applies them (``hardware.camera.SyntheticCamera.make_image``).
The rig's own tracker (``hardware.tracker.Tracker``, one per marble kind, gated as
``sandbox hw run`` gates it) finds the marbles, and the exact inverse of the render's pixel
mapping turns pixels into metres: the sandbox's measurement error is the tracker's own.

Frame-time jitter moves each exposure to ``t_k + delta``, ``delta ~ N(0, jitter_std_s)``
(positions extrapolated with the velocity: delta is ms). A dropped frame
(``camera.drop_prob``) has NaN positions, so the loop holds its command as for a missing
frame on the rig. Every random number comes from the run's generator.

``hardware`` sits above the world in the layers, so the world does not import it: the tracker
comes from a small registry (:func:`register_tracker`), which the installed package fills
through its entry point ``fm_sandbox.trackers`` (``rig = "hardware.tracker:RenderedTracking"``,
in ``pyproject.toml``; looked up the first time a rendered camera tracks). Any object with the
two methods of :class:`TrackerKit` will do.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Protocol

import cv2
import numpy as np

from sandbox.errors import ConfigError
from sandbox.world.camera import CameraModel, Frame

ENTRY_POINT_GROUP = "fm_sandbox.trackers"


class TrackerKit(Protocol):
    """What the rendered camera needs of a tracker (the rig's: ``hardware.tracker``)."""

    def calibration(self, ax_m_per_px: float, bx_m: float, ay_m_per_px: float, by_m: float) -> Any:
        """The pixel-to-metre map ``x = ax u + bx``, ``y = ay v + by`` (``to_px``, ``to_m``,
        ``pixel_size_m``)."""
        ...

    def trackers(
        self, params: Any, calibration: Any, image_shape: tuple[int, ...], n_dark: int, n_light: int
    ) -> list[Any]:
        """One tracker per marble kind present (dark ferrofluid, light liquid), each with
        ``track(image, predicted_px)`` returning ``positions_px`` and ``found``."""
        ...


class Scene(Protocol):
    """What the rendered camera looks at: the world's public side (params, truth, geometry)."""

    params: Any

    @property
    def marble_ids(self) -> list[int]: ...

    def state(self) -> dict[str, Any]: ...

    def geometry(self) -> dict[str, Any]: ...


_tracker: TrackerKit | None = None


def register_tracker(kit: TrackerKit | None) -> None:
    """Use ``kit`` for every rendered camera from now on (None: back to the entry point)."""
    global _tracker
    _tracker = kit


def tracker_kit() -> TrackerKit:
    """The registered tracker, else the one of entry point group ``fm_sandbox.trackers``."""
    global _tracker
    if _tracker is None:
        from importlib.metadata import entry_points

        eps = sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name)
        if not eps:
            raise ConfigError(
                "camera.model = rendered: no tracker registered (install fm-sandbox with its"
                f" entry point {ENTRY_POINT_GROUP}, or call"
                " sandbox.world.camera_rendered.register_tracker)"
            )
        kit = eps[0].load()
        _tracker = kit() if isinstance(kit, type) else kit
    return _tracker


class RenderedCameraModel(CameraModel):
    """:class:`CameraModel` whose frames are rendered and tracked (see the module doc).

    Parameters
    ----------
    camera : sandbox.params.Camera
    rng : numpy.random.Generator
    world : Scene
        The world it looks at (geometry, marbles, velocities), through its public side.
    prefill : bool
    """

    def __init__(
        self, camera: Any, rng: np.random.Generator, world: Scene, prefill: bool = True
    ):
        super().__init__(camera, rng, prefill=prefill)
        self.world = world
        self.cam = camera
        self.size = (int(camera.image_width_px), int(camera.image_height_px))
        self._trackers: list[Any] | None = None
        self._kinds: tuple[str, ...] = ()
        self._view: tuple[float, float] | None = None
        self._grey_bg: np.ndarray | None = None
        self.n_dropped = 0
        self.n_lost = 0  # frames where the tracker missed a marble that was there

    # ------------------------------------------------------------------ image
    def _mapping(self) -> tuple[float, float, float]:
        from sandbox.world.render import default_view_m, pixel_mapping

        if self._view is None:
            self._view = default_view_m(self.world)
        w, h = self.size
        a, b = pixel_mapping(w, h, self._view)
        return a, b, (h - 1) / 2.0

    def image(
        self,
        x: np.ndarray,
        y: np.ndarray,
        vx: np.ndarray,
        vy: np.ndarray,
        r: np.ndarray,
        kinds: Sequence[str],
    ) -> np.ndarray:
        """The grey ``(H, W)`` uint8 image of marbles at ``(x, y)`` (m) moving at ``v`` (m/s)."""
        import importlib

        rd = importlib.import_module("sandbox.world.render")  # the module, not render()

        w, h = self.size
        a, b, vc = self._mapping()
        assert self._view is not None
        bg = rd.background(self.world, w, h, self._view)
        # only the channel strip changes from frame to frame (and only it is tracked): draw,
        # smear, blur and add noise there; the rest is the static background in grey
        y0, y1 = self._strip(a, vc, h)
        if self._grey_bg is None or self._grey_bg.shape != (h, w):
            self._grey_bg = cv2.cvtColor(bg, cv2.COLOR_BGR2GRAY)
        t_exp = float(self.cam.exposure_s)
        speed_px = float(np.max(np.hypot(vx, vy), initial=0.0)) * t_exp * a
        n_sub = 1 if t_exp <= 0.0 else max(2, min(16, int(math.ceil(speed_px * 2)) + 1))
        acc = np.zeros((y1 - y0, w), np.float32)
        vs = vc - y0  # row of y = 0 in the strip
        for j in range(n_sub):
            tau = 0.0 if n_sub == 1 else t_exp * j / (n_sub - 1)
            img = bg[y0:y1].copy()
            for xi, yi, vxi, vyi, ri, k in zip(x, y, vx, vy, r, kinds, strict=True):
                u, v = a * (xi - vxi * tau) + b, vs - a * (yi - vyi * tau)
                c, rr = (rd.fixed_px(u), rd.fixed_px(v)), rd.fixed_px(ri * a)
                if k == "ferrofluid":
                    cv2.circle(img, c, rr, rd.FM_COLOUR, -1, cv2.LINE_AA, rd.SHIFT)
                else:
                    cv2.circle(img, c, rr, rd.LM_FILL, -1, cv2.LINE_AA, rd.SHIFT)
                    cv2.circle(img, c, rr, rd.LM_EDGE, 1, cv2.LINE_AA, rd.SHIFT)
            acc += cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
        acc /= n_sub
        if self.cam.optics_blur_px > 0:
            acc = np.asarray(
                cv2.GaussianBlur(acc, (0, 0), float(self.cam.optics_blur_px)), np.float32
            )
        if self.cam.image_noise_std > 0:
            acc += float(self.cam.image_noise_std) * self.rng.standard_normal(
                acc.shape, dtype=np.float32
            )
        np.clip(acc, 0.0, 255.0, out=acc)
        out = self._grey_bg.copy()
        out[y0:y1] = np.rint(acc).astype(np.uint8)
        return out

    def _strip(self, a: float, vc: float, h: int) -> tuple[int, int]:
        """Rows of the channel strip plus a margin of two marble radii and the blur, px."""
        p = self.world.params
        half = p.channel.width_m / 2.0 + 2.0 * p.marble.radius_m
        m = int(math.ceil(3.0 * float(self.cam.optics_blur_px))) + 2
        y0 = max(0, int(math.floor(vc - a * half)) - m)
        y1 = min(h, int(math.ceil(vc + a * half)) + 1 + m)
        return y0, y1

    # ------------------------------------------------------------------ tracking
    def _calibration(self) -> Any:
        a, b, vc = self._mapping()
        return tracker_kit().calibration(1.0 / a, -b / a, -1.0 / a, vc / a)

    def _make_trackers(self, kinds: tuple[str, ...]) -> None:
        w, h = self.size
        n_dark = sum(k == "ferrofluid" for k in kinds)
        n_light = len(kinds) - n_dark
        self._cal = self._calibration()
        self._trackers = tracker_kit().trackers(
            self.world.params, self._cal, (h, w), n_dark, n_light
        )
        self._kinds = kinds
        self._first = True

    def _measure(
        self, img: np.ndarray, kinds: tuple[str, ...], xt: np.ndarray, yt: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        if self._trackers is None or kinds != self._kinds:
            self._make_trackers(kinds)
        assert self._trackers is not None
        n = len(kinds)
        xm, ym = np.full(n, np.nan), np.full(n, np.nan)
        groups = [
            [i for i, k in enumerate(kinds) if k == "ferrofluid"],
            [i for i, k in enumerate(kinds) if k != "ferrofluid"],
        ]
        groups = [g for g in groups if g]
        for tr, idx in zip(self._trackers, groups, strict=True):
            pred = None
            if self._first:  # the first frame: where the marbles were put (as hw run does)
                pred = self._cal.to_px(np.column_stack([xt[idx], yt[idx]]))
            res = tr.track(img, pred)
            pos = self._cal.to_m(res.positions_px)
            for j, i in enumerate(idx):
                if res.found[j]:
                    xm[i], ym[i] = pos[j, 0], pos[j, 1]
                else:
                    self.n_lost += 1
        self._first = False
        return xm, ym

    # ------------------------------------------------------------------ frames
    def expose(self, index: int, ids: tuple[int, ...], xt: list, yt: list) -> Frame:
        w = self.world
        st = w.state()
        pos = {i: k for k, i in enumerate(w.marble_ids)}
        sel = [pos[i] for i in ids]
        x, y = np.array(xt, float), np.array(yt, float)
        vx = np.asarray(st["vx_m_s"], float)[sel] if sel else np.zeros(0)
        vy = np.asarray(st["vy_m_s"], float)[sel] if sel else np.zeros(0)
        r = np.asarray(st["radius_m"], float)[sel] if sel else np.zeros(0)
        kinds = tuple(str(st["kind"][k]) for k in sel)
        if self.cam.jitter_std_s > 0.0 and len(ids):
            d = float(self.cam.jitter_std_s) * float(self.rng.standard_normal())
            x, y = x + vx * d, y + vy * d
        dropped = self.cam.drop_prob > 0.0 and bool(self.rng.random() < self.cam.drop_prob)
        xt_a, yt_a = np.array(xt, float), np.array(yt, float)
        if dropped or not len(ids):
            self.n_dropped += int(dropped)
            xm, ym = np.full(len(ids), np.nan), np.full(len(ids), np.nan)
        else:
            xm, ym = self._measure(self.image(x, y, vx, vy, r, kinds), kinds, xt_a, yt_a)
        return Frame(index, index / self.fps, ids, xt, yt, None, 0.0, 0.0, measured=(xm, ym))
