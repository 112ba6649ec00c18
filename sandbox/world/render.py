"""Headless rendering of the pool seen from above (OpenCV, BGR uint8 images).

The mapping from metres to pixels is isotropic and affine::

    u = a x + b,        v = (H - 1) / 2 - a y

with ``(a, b) = pixel_mapping(W, H, view_m)``. Pixel column ``j`` covers ``u`` in
``[j - 0.5, j + 0.5]`` (the convention of ``cv2.moments``), so the view's left edge ``x0`` is at
``u = -0.5`` and its right edge at ``u = W - 0.5``. The synthetic camera of hardware mode
inverts it: ``x = (u - b) / a``.

Marbles are drawn with sub-pixel precision (``shift`` = 4 fractional bits, ``LINE_AA``), so a
ferrofluid marble's dark-blob centroid lies where the state says. The static background
(water, channel, walls, housings, coil outline, needle, scale bar) is drawn once per
geometry and size and cached; each frame copies it and draws the moving parts.

Examples
--------
>>> from sandbox.params import default_params
>>> from sandbox.world.world import World
>>> w = World(default_params())
>>> _ = w.add_ferrofluid_marble(0.01)
>>> img = render(w, 640, 360)
>>> img.shape, img.dtype.name
((360, 640, 3), 'uint8')
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sandbox.errors import ParameterError


class _LazyCv2:
    """OpenCV, imported when the first frame is drawn (about 0.1 s of every run's start-up)."""

    def __getattr__(self, name: str) -> Any:
        import cv2 as _cv2

        globals()["cv2"] = _cv2
        return getattr(_cv2, name)


cv2: Any = _LazyCv2()

SHIFT = 4
_S = 1 << SHIFT

WATER = (236, 222, 200)
CHANNEL = (244, 234, 216)
WALL = (175, 150, 120)
COIL = (120, 170, 215)
HOUSING_FILL = (215, 215, 230)
HOUSING_EDGE = (110, 110, 200)
MAGNET_ARROW = (60, 60, 200)
NEEDLE = (150, 175, 150)
FM_COLOUR = (28, 28, 28)
LM_FILL = (255, 255, 255)
LM_EDGE = (150, 150, 150)
SCALE = (110, 110, 110)
TEXT = (40, 40, 40)
DESIRED = (0, 150, 0)
FORCE_COLOURS = {
    "magnetic": (200, 60, 60),
    "capillary": (40, 140, 230),
    "drag": (120, 120, 120),
    "disturbance": (180, 80, 180),
    "external": (0, 120, 0),
}

_CACHE: OrderedDict[tuple, np.ndarray] = OrderedDict()
_CACHE_SIZE = 8


def default_view_m(world: Any) -> tuple[float, float]:
    """The whole channel, plus the magnet housings, with a 5 % margin (m)."""
    g = world.geometry()
    ext = g["half_length_m"]
    for p in g["magnet_positions_m"]:
        ext = max(ext, abs(float(p[0])) + g["housing_half_m"])
    ext *= 1.05
    return (-ext, ext)


def pixel_mapping(
    width_px: int, height_px: int, view_m: tuple[float, float]
) -> tuple[float, float]:
    """``(a, b)`` with ``u = a x + b`` (px, x in m) for a view ``(x0, x1)`` over the width.

    Examples
    --------
    >>> a, b = pixel_mapping(100, 50, (0.0, 0.1))
    >>> a, b
    (1000.0, -0.5)
    """
    x0, x1 = float(view_m[0]), float(view_m[1])
    if not (math.isfinite(x0) and math.isfinite(x1) and x1 > x0):
        raise ParameterError("view_m", view_m, "m", "(x0, x1) with x1 > x0")
    if int(width_px) < 2 or int(height_px) < 2:
        raise ParameterError("width_px, height_px", (width_px, height_px), "px", ">= 2 each")
    a = width_px / (x1 - x0)
    return a, -a * x0 - 0.5


def world_to_px(
    x_m: Any, y_m: Any, width_px: int, height_px: int, view_m: tuple[float, float]
) -> tuple[Any, Any]:
    """Pixel coordinates ``(u, v)`` (floats, sub-pixel) of points in m."""
    a, b = pixel_mapping(width_px, height_px, view_m)
    return a * np.asarray(x_m) + b, (height_px - 1) / 2.0 - a * np.asarray(y_m)


def fixed_px(u: float) -> int:
    """Pixel coordinate ``u`` in OpenCV's fixed point (``SHIFT`` fractional bits)."""
    return int(round(u * _S))


def background(world: Any, w: int, h: int, view: tuple[float, float]) -> np.ndarray:
    """The static pool of ``world`` (channel, magnets, needle) as a ``(h, w, 3)`` BGR image
    of ``view`` (m), cached per geometry: do not draw on it, copy it."""
    g = world.geometry()
    key = (
        w,
        h,
        view,
        g["half_width_m"],
        g["half_length_m"],
        tuple(map(tuple, np.round(g["magnet_positions_m"], 12))),
        g["housing_half_m"],
        g["needle"],
        g["coil_radius_m"],
    )
    img = _CACHE.get(key)
    if img is not None:
        _CACHE.move_to_end(key)
        return img
    a, b = pixel_mapping(w, h, view)
    vc = (h - 1) / 2.0

    def px(x: float, y: float) -> tuple[int, int]:
        return fixed_px(a * x + b), fixed_px(vc - a * y)

    img = np.empty((h, w, 3), np.uint8)
    img[:] = WATER
    hw, hl = g["half_width_m"], g["half_length_m"]
    cv2.rectangle(img, px(-hl, hw), px(hl, -hw), CHANNEL, -1, cv2.LINE_AA, SHIFT)
    # coil outline: the coil pair around the workspace
    rc = g["coil_radius_m"]
    yc = min(rc, 0.8 * vc / a)
    cv2.rectangle(img, px(-rc, yc), px(rc, -yc), COIL, 1, cv2.LINE_AA, SHIFT)
    for y in (-hw, hw):
        cv2.line(img, px(-hl, y), px(hl, y), WALL, 1, cv2.LINE_AA, SHIFT)
    for x in (-hl, hl):
        cv2.line(img, px(x, -hw), px(x, hw), WALL, 1, cv2.LINE_AA, SHIFT)
    hh = g["housing_half_m"]
    for p in g["magnet_positions_m"]:
        cx, cy = float(p[0]), float(p[1])
        cv2.rectangle(
            img, px(cx - hh, cy + hh), px(cx + hh, cy - hh), HOUSING_FILL, -1, cv2.LINE_AA, SHIFT
        )
        cv2.rectangle(
            img, px(cx - hh, cy + hh), px(cx + hh, cy - hh), HOUSING_EDGE, 1, cv2.LINE_AA, SHIFT
        )
    if g["needle"] is not None:
        x0, x1 = g["needle"]
        cv2.line(img, px(x0, 0.0), px(x1, 0.0), NEEDLE, 2, cv2.LINE_AA, SHIFT)
    # scale bar: a round length about a tenth of the view
    span = w / a
    bar = 10 ** math.floor(math.log10(span / 8))
    for mult in (5, 2):
        if mult * bar <= span / 8:
            bar *= mult
            break
    u0, v0 = 12, h - 14
    cv2.line(img, (u0, v0), (u0 + int(round(bar * a)), v0), SCALE, 2, cv2.LINE_8)
    label = f"{bar * 1e3:g} mm"
    cv2.putText(img, label, (u0, v0 - 6), cv2.FONT_HERSHEY_PLAIN, 1.0, SCALE, 1, cv2.LINE_8)
    img.flags.writeable = False
    _CACHE[key] = img
    if len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return img


def render(
    world: Any,
    width_px: int = 1280,
    height_px: int = 360,
    view_m: tuple[float, float] | None = None,
    overlays: Mapping[str, Any] | None = None,
) -> np.ndarray:
    """Draw the world from above; returns an ``(H, W, 3)`` BGR uint8 image.

    Parameters
    ----------
    world : World
        The world to draw (true state).
    width_px, height_px : int
        Image size.
    view_m : (x0, x1), optional
        Range of x over the width, in m (default: the whole channel and the magnets).
    overlays : dict, optional
        ``"x_d_m"``: desired x per marble (sequence in id order, or ``{id: x}``), drawn as
        green ticks; ``"forces"``: True (all) or a sequence of names from
        :meth:`World.forces`, drawn as arrows of ``"force_scale_m_per_n"`` m per N (default
        5 mm per uN); ``"text"``: True for a line with t, I and the angles, or a string.
    """
    w, h = int(width_px), int(height_px)
    view = default_view_m(world) if view_m is None else (float(view_m[0]), float(view_m[1]))
    img = background(world, w, h, view).copy()
    a, b = pixel_mapping(w, h, view)
    vc = (h - 1) / 2.0
    # magnets: moment projected on the plane (arrow along y) and its z part (dot or cross)
    act = world.actuators
    hh = world.params.magnets.housing_half_m
    for k, p in enumerate(world.magnet_positions_m):
        ang = act.angles_deg[k] if k < len(act.angles_deg) else 0.0
        t = math.radians(ang)
        my, mz = -math.sin(t), math.cos(t)  # moment (0, -sin, cos), as sandbox.magnetics
        cu, cv = a * float(p[0]) + b, vc - a * float(p[1])
        L = 0.8 * hh * a
        if abs(my) > 1e-3:
            cv2.arrowedLine(
                img,
                (fixed_px(cu), fixed_px(cv + L * my)),
                (fixed_px(cu), fixed_px(cv - L * my)),
                MAGNET_ARROW,
                2,
                cv2.LINE_AA,
                SHIFT,
                0.3,
            )
        rz = max(2.0, 0.35 * hh * a * abs(mz))
        c = (fixed_px(cu), fixed_px(cv))
        cv2.circle(img, c, fixed_px(rz), MAGNET_ARROW, 1, cv2.LINE_AA, SHIFT)
        if mz > 1e-3:
            cv2.circle(
                img,
                (fixed_px(cu), fixed_px(cv)),
                fixed_px(max(1.0, 0.3 * rz)),
                MAGNET_ARROW,
                -1,
                cv2.LINE_AA,
                SHIFT,
            )
        elif mz < -1e-3:
            d = rz * 0.7
            cv2.line(
                img,
                (fixed_px(cu - d), fixed_px(cv - d)),
                (fixed_px(cu + d), fixed_px(cv + d)),
                MAGNET_ARROW,
                1,
                cv2.LINE_AA,
                SHIFT,
            )
            cv2.line(
                img,
                (fixed_px(cu - d), fixed_px(cv + d)),
                (fixed_px(cu + d), fixed_px(cv - d)),
                MAGNET_ARROW,
                1,
                cv2.LINE_AA,
                SHIFT,
            )
        cv2.putText(
            img,
            f"{ang:.0f} deg",
            (int(cu - 0.9 * hh * a), int(cv - hh * a) - 4),
            cv2.FONT_HERSHEY_PLAIN,
            0.9,
            MAGNET_ARROW,
            1,
            cv2.LINE_8,
        )
    # marbles
    st = world.state()
    xs, ys, rs, kinds = st["x_m"], st["y_m"], st["radius_m"], st["kind"]
    us = a * xs + b
    vs = vc - a * ys
    for u, v, r, kind in zip(us.tolist(), vs.tolist(), rs.tolist(), kinds, strict=True):
        c, rr = (fixed_px(u), fixed_px(v)), fixed_px(r * a)
        if kind == "ferrofluid":
            cv2.circle(img, c, rr, FM_COLOUR, -1, cv2.LINE_AA, SHIFT)
        else:
            cv2.circle(img, c, rr, LM_FILL, -1, cv2.LINE_AA, SHIFT)
            cv2.circle(img, c, rr, LM_EDGE, 1, cv2.LINE_AA, SHIFT)
    if overlays:
        _overlays(img, world, overlays, a, b, vc, st, us, vs)
    return img


def _overlays(
    img: np.ndarray,
    world: Any,
    ov: Mapping[str, Any],
    a: float,
    b: float,
    vc: float,
    st: dict[str, Any],
    us: np.ndarray,
    vs: np.ndarray,
) -> None:
    ids = list(st["id"])
    xd = ov.get("x_d_m")
    if xd is not None:
        if isinstance(xd, Mapping):
            pairs = list(xd.items())
        else:
            pairs = list(zip(ids, np.asarray(xd, float).reshape(-1).tolist(), strict=False))
        hw = world.half_width_m * a
        for _i, x in pairs:
            if x is None or not math.isfinite(float(x)):
                continue
            u = a * float(x) + b
            cv2.line(
                img,
                (fixed_px(u), fixed_px(vc - hw - 6)),
                (fixed_px(u), fixed_px(vc - hw - 1)),
                DESIRED,
                2,
                cv2.LINE_AA,
                SHIFT,
            )
            cv2.line(
                img,
                (fixed_px(u), fixed_px(vc + hw + 1)),
                (fixed_px(u), fixed_px(vc + hw + 6)),
                DESIRED,
                2,
                cv2.LINE_AA,
                SHIFT,
            )
    fo = ov.get("forces")
    if fo:
        forces = world.forces()
        names: Sequence[str] = list(forces) if fo is True else list(fo)
        scale = float(ov.get("force_scale_m_per_n", 5e-3 / 1e-6)) * a
        for name in names:
            f = forces.get(name)
            if f is None or len(f) != len(us):
                continue
            col = FORCE_COLOURS.get(name, TEXT)
            for (fx, fy), u, v in zip(f.tolist(), us.tolist(), vs.tolist(), strict=True):
                du, dv = fx * scale, -fy * scale
                if du * du + dv * dv < 1.0:
                    continue
                cv2.arrowedLine(
                    img,
                    (fixed_px(u), fixed_px(v)),
                    (fixed_px(u + du), fixed_px(v + dv)),
                    col,
                    1,
                    cv2.LINE_AA,
                    SHIFT,
                    0.2,
                )
    txt = ov.get("text")
    if txt:
        if txt is True:
            s = world.actuator_state()
            parts = [f"t = {world.t_s:6.2f} s", f"I = {s['coil_current_a']:+.3f} A"]
            parts += [
                f"{k.split('_')[0]} = {v:5.1f} deg"
                for k, v in s.items()
                if k.endswith("_angle_deg")
            ]
            txt = "   ".join(parts)
        cv2.putText(img, str(txt), (10, 18), cv2.FONT_HERSHEY_PLAIN, 1.0, TEXT, 1, cv2.LINE_8)
