"""Tabulated exact fields for the fast path: the finite cylinder magnet and the finite loops.

The direct finite-size models (``magnets.model = cylinder``, :mod:`sandbox.magnetics.cylinder`,
and ``coil.model = loops``, both through elliptic integrals) cost tens of microseconds per
point in numpy; a step needs one point per marble. Both fields are fixed shapes that the
actuator state only turns and scales, so they are tabulated once at set-up and interpolated in
the step (:mod:`sandbox.magnetics.fastfield` in plain floats, ``forces/magnetic.c`` in C, the same
arithmetic):

- **Cylinder magnet**: its field is axisymmetric about its own axis, so one 2D table in the
  magnet's frame, ``(rho', z')``, holds all of it, per tesla of polarisation: ``B_rho``,
  ``B_z``, ``dB_z/drho`` (= ``dB_rho/dz``, curl-free) and ``dB_z/dz`` (``dB_rho/drho`` follows
  from the divergence). A magnet at angle ``theta`` (and tilted by ``tau``,
  ``placement.magnet_tilt_deg``) is this field rotated by ``R_x(theta) R_y(tau)``, evaluated
  at the rotated point: exact for every angle and tilt. (A cos/sin combination of two fixed
  orientations is exact only for a point dipole: the cylinder's shape turns with it, and its
  octupole part turns with up to 3 theta; for the default 20 x 10 mm magnet the mix is 2e-6
  off in field at x = -5 cm and 6e-4 at the housing, in Setup 3's 20 x 5 mm ones 7e-4.)
  The grid is uniform in ``u = ln rho'`` and ``w = z'/rho'``, so its resolution is a fixed
  fraction ``step_rel`` of the distance; tensor cubic Lagrange interpolation (4 x 4 nodes) of
  each of the four.
- **Loop pair** (coaxial with z, symmetric about the water plane z = 0): in the plane
  ``B_rho = 0``, ``dB_z/dz = 0`` and ``B_z`` depends on ``s = rho^2`` only, so a Chebyshev
  series of ``B_z(s)`` per ampere on ``[0, s_max]`` and its derivative series give B and
  ``dB_z/dx = 2 x dB_z/ds`` (= ``dB_x/dz``) exactly to rounding.

A table is keyed by its geometry and grid and kept for the process (the newest
:data:`MEMO_SIZE`) and on disk in the package's cache directory
(:func:`sandbox.cbuild.cache_dir`, ``fieldtables/``, about 0.4 MB a cylinder geometry, the
newest :data:`DISK_SIZE` kept; delete the folder to clear it), so a sweep or an
ensemble pays the set-up once per geometry.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sandbox.cbuild import cache_dir
from sandbox.errors import ParameterError
from sandbox.magnetics.cylinder import cylinder_derivatives, cylinder_field

#: version of the table layout and its values (part of the disk cache key): 2 since the
#: native closed-form field and exact derivatives replaced magpylib and central differences
TABLE_VERSION = 2
#: stencil margin: nodes beyond the covered range on each side (cubic stencils need 1, plus 1)
PAD = 2


@dataclass(frozen=True)
class TableSpec:
    """What a world's tables must cover (from ``field_table.*`` and the channel), SI units.

    Attributes
    ----------
    half_length_m, half_width_m : float
        The grid covers ``|x| <= half_length_m``, ``|y| <= half_width_m`` in the water plane.
    step_rel : float
        Grid step of the magnet table as a fraction of the distance from the magnet.
    """

    half_length_m: float
    half_width_m: float
    step_rel: float = 0.01


@dataclass(frozen=True)
class CylinderTable:
    """A cylinder magnet's field in its own frame per tesla of polarisation (see module doc).

    ``values`` has shape ``(nu, nw, 4)``: ``B_rho, B_z, dB_z/drho, dB_z/dz`` in T (per T) and
    T/m (per T) at ``u = u0 + i du`` (``rho' = exp(u)`` m), ``w = w0 + j dw`` (``z' = w rho'``).
    """

    diameter_m: float
    length_m: float
    u0: float
    du: float
    w0: float
    dw: float
    values: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        """``(nu, nw)``."""
        return int(self.values.shape[0]), int(self.values.shape[1])


@dataclass(frozen=True)
class LoopTable:
    """Chebyshev series of a loop pair's ``B_z`` in the water plane per ampere (module doc).

    ``B_z(s) = sum_k f[k] T_k(2 s / s_max - 1)`` in T/A with ``s = x^2 + y^2`` in m^2;
    ``fs`` is the series of ``dB_z/ds`` in T/(A m^2).
    """

    s_max_m2: float
    f: np.ndarray
    fs: np.ndarray


def _cover_error(name: str, value: float, need: float) -> ParameterError:
    return ParameterError(name, value, "m", f">= {need:g} (the grid must cover the channel)")


def check_cover(spec: TableSpec, channel_half_length_m: float, channel_half_width_m: float):
    """Raise :class:`ParameterError` if the grid does not cover the channel."""
    if spec.half_length_m < channel_half_length_m:
        raise _cover_error("field_table.half_length_m", spec.half_length_m, channel_half_length_m)
    if spec.half_width_m < channel_half_width_m:
        raise _cover_error("field_table.half_width_m", spec.half_width_m, channel_half_width_m)


#: the largest angle between the water plane's grid directions and a tilted magnet's frame
#: the table covers: ``|tau| + atan(dy_max / dx_min) <= 80 deg``, i.e. ``|z'|/rho' <= 5.7``
#: (a table of ~1000 columns in ``w``; towards 90 deg it grows without bound)
MAX_AXIS_DEG = 80.0


def magnet_ranges(
    spec: TableSpec, position_m: np.ndarray, diameter_m: float, tilt_deg: float = 0.0
) -> tuple[float, float, float]:
    """``(rho_min, rho_max, w_max)`` the magnet at ``position_m`` needs over the grid, at
    every angle theta about x and the tilt ``tilt_deg`` (``placement.magnet_tilt_deg``).

    The magnet's frame is ``R = R_x(theta) R_y(tau)``
    (:func:`sandbox.magnetics.fastfield._cylinder`): an offset ``d = (dx, dy, 0)`` has
    ``z' = d . n`` along the axis
    ``n = (sin tau, -cos tau sin theta, cos tau cos theta)`` and ``rho' = |d x n|``, with
    ``rho'^2 = |d|^2 - z'^2``. Over theta, ``|z'|`` is largest at ``theta = +-90 deg`` (the
    axis in the water plane): ``|dx| sin|tau| + |dy| cos tau``, and then
    ``rho' = |dx| cos tau - |dy| sin|tau|`` (Lagrange's identity). Over the grid
    (``dx_min <= |dx|``, ``|dy| <= dy_max``) so ``rho' >= dx_min cos tau - dy_max sin|tau|``,
    ``|z'|/rho' <= tan(atan(dy_max / dx_min) + |tau|)`` and ``rho' <= |d|``. Untilted this
    is ``|dx| <= rho' <= |(dx, dy)|``, ``|z'| <= |dy|``, to the bit.
    """
    px, py = float(position_m[0]), float(position_m[1])
    lo_x, hi_x = -spec.half_length_m - px, spec.half_length_m - px
    if lo_x <= 0.0 <= hi_x:
        raise ParameterError(
            "field_table.half_length_m",
            spec.half_length_m,
            "m",
            f"< {abs(px):g} (the grid would reach the magnet at x = {px:g} m)",
        )
    dx_min = min(abs(lo_x), abs(hi_x))
    dx_max = max(abs(lo_x), abs(hi_x))
    dy_max = spec.half_width_m + abs(py)
    tilt = float(tilt_deg)
    lim = MAX_AXIS_DEG - math.degrees(math.atan2(dy_max, dx_min))
    if tilt != 0.0 and not abs(tilt) <= lim:  # untilted, any grid as before
        raise ParameterError(
            "placement.magnet_tilt_deg", tilt, "deg",
            f"[{-lim:.3g}, {lim:.3g}]" if lim > 0.0 else "0",
            "with field_table.mode = tabulated the table must cover the grid in the tilted "
            "magnet's frame",
        )
    tau = math.radians(abs(tilt))
    ct, st = math.cos(tau), math.sin(tau)
    rho_min = dx_min * ct - dy_max * st
    rho_max = math.hypot(dx_max, dy_max)
    return rho_min, rho_max, (dy_max * ct + dx_min * st) / rho_min


def _cache_dir() -> Path:
    return cache_dir() / "fieldtables"


def _key(kind: str, **kw) -> str:
    blob = json.dumps({"kind": kind, "v": TABLE_VERSION, **kw}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


_MEMO: dict[str, object] = {}
#: tables kept in the process (a sweep over a geometry key makes one per value; ~0.4 MB each)
MEMO_SIZE = 32
#: tables kept on disk (the newest by modification time; ~0.4 MB each, so about 100 MB)
DISK_SIZE = 256


def _remember(key: str, tab: object) -> None:
    while len(_MEMO) >= MEMO_SIZE:
        _MEMO.pop(next(iter(_MEMO)))  # the oldest
    _MEMO[key] = tab


def _disk_load(key: str) -> dict[str, np.ndarray] | None:
    path = _cache_dir() / f"{key}.npz"
    try:
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError):
        return None


def _disk_save(key: str, values: np.ndarray) -> None:
    d = _cache_dir()
    try:
        d.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(suffix=".npz", dir=d)
        os.close(fd)
        with open(tmp, "wb") as fh:
            np.savez(fh, values=values)
        os.replace(tmp, d / f"{key}.npz")  # parallel workers never read a half-written file
    except OSError:  # a read-only cache only costs the set-up again
        return
    _disk_prune(d)


def _disk_prune(d: Path) -> None:
    """Keep the newest :data:`DISK_SIZE` tables: a long sweep over geometries must not fill
    the disk. A table in use is only ever re-made, never corrupted, if pruned."""
    try:
        files = sorted(d.glob("*.npz"), key=lambda f: f.stat().st_mtime_ns, reverse=True)
        for f in files[DISK_SIZE:]:
            f.unlink(missing_ok=True)
    except OSError:  # another worker pruned the same file first
        pass


def cylinder_table(
    spec: TableSpec, positions_m, diameter_m: float, length_m: float, tilt_deg: float = 0.0
):
    """The :class:`CylinderTable` of one magnet geometry covering the grid for every magnet
    position in ``positions_m`` at the tilt ``tilt_deg`` (cached by geometry and range)."""
    rng = [magnet_ranges(spec, np.asarray(p, float), diameter_m, tilt_deg) for p in positions_m]
    rho_min = min(r[0] for r in rng)
    rho_max = max(r[1] for r in rng)
    w_max = max(r[2] for r in rng)
    du = dw = float(spec.step_rel)
    nu = int(math.ceil(math.log(rho_max / rho_min) / du)) + 1 + 2 * PAD
    nw = int(math.ceil(2.0 * w_max / dw)) + 1 + 2 * PAD
    u0 = math.log(rho_min) - PAD * du
    w0 = -w_max - PAD * dw
    geo = dict(d=diameter_m, L=length_m, u0=u0, du=du, w0=w0, dw=dw, nu=nu, nw=nw)
    key = _key("cylinder", **geo)
    hit = _MEMO.get(key)
    if hit is not None:
        return hit
    arrays = _disk_load(key)
    if arrays is None:
        u = u0 + du * np.arange(nu)
        w = w0 + dw * np.arange(nw)
        rho = np.exp(u)[:, None] * np.ones(nw)[None, :]
        z = w[None, :] * rho
        br, bz = cylinder_field(diameter_m, length_m, 1.0, rho, z)
        bzr, bzz = cylinder_derivatives(diameter_m, length_m, 1.0, rho, z)
        vals = np.stack([br, bz, bzr, bzz], axis=2)
        arrays = {"values": np.ascontiguousarray(vals)}
        _disk_save(key, arrays["values"])
    tab = CylinderTable(diameter_m, length_m, u0, du, w0, dw, arrays["values"])
    _remember(key, tab)
    return tab


def loop_table(spec: TableSpec, coil, tol: float = 1e-15, max_degree: int = 200) -> LoopTable:
    """The :class:`LoopTable` of a ``HelmholtzPair`` over the grid (cached by geometry)."""
    from numpy.polynomial import chebyshev as C

    s_max = 1.02 * (spec.half_length_m**2 + spec.half_width_m**2)
    geo = dict(R=coil.radius_m, N=int(coil.turns), sp=coil.spacing_m, s_max=s_max, tol=tol)
    key = _key("loops", **geo)
    hit = _MEMO.get(key)
    if hit is not None:
        return hit  # type: ignore[return-value]

    def bz(s: np.ndarray) -> np.ndarray:
        pts = np.stack([np.sqrt(s), np.zeros(s.size), np.zeros(s.size)], axis=1)
        return coil.field(pts, current_a=1.0)[:, 2]

    deg = 16
    while True:
        t = np.cos(np.pi * (np.arange(deg + 1) + 0.5) / (deg + 1))  # Chebyshev nodes
        c = C.chebfit(t, bz(0.5 * s_max * (t + 1.0)), deg)
        if np.max(np.abs(c[-4:])) <= tol * np.abs(c[0]) or deg >= max_degree:
            break
        deg *= 2
    c = C.chebtrim(c, tol * abs(c[0]))
    cs = C.chebder(c) * (2.0 / s_max)  # d/ds = (2 / s_max) d/dt
    tab = LoopTable(s_max, np.asarray(c, float), np.asarray(cs, float))
    _remember(key, tab)
    return tab


# -- parameter block field_table.* (see sandbox.blocks) -------------------------------------------

from dataclasses import dataclass  # noqa: E402

from sandbox.params import Block, p, register_block  # noqa: E402


@register_block("field_table")
@dataclass(frozen=True)
class FieldTable(Block):
    """Tabulated exact fields: the fast path of ``magnets.model = cylinder`` and
    ``coil.model = loops`` (issue 17; :mod:`sandbox.magnetics.fieldtable`)."""

    mode: str = p(
        "tabulated",
        "",
        "finite cylinder / loop fields: interpolated from tables made at set-up (C kernel), "
        "or evaluated directly every step (numpy, the reference)",
        "issue 17: the tables agree with the direct fields to 1e-4 in force over "
        "-5 cm <= x <= 5 cm and 1e-3 up to the housings (tests/magnetics/test_mag_fieldtable.py)",
        choices=("tabulated", "direct"),
    )
    half_length_m: float = p(
        0.09,
        "m",
        "the tables cover -L <= x <= L for this L; at least channel.half_length_m",
        "chosen: the default channel",
        0.0,
        10.0,
        True,
    )
    half_width_m: float = p(
        1.8e-3,
        "m",
        "the tables cover -W <= y <= W for this W; at least channel.width_m / 2",
        "chosen: the default channel",
        0.0,
        1.0,
        True,
    )
    step_rel: float = p(
        0.01,
        "1",
        "magnet table step in ln(rho) and z/rho (a fraction of the distance from the magnet)",
        "chosen: cubic interpolation error about (step)^4, 1e-6 in force at 1.5 mm from a housing",
        1e-4,
        0.1,
    )
