"""Force maps over the workspace (Fig 7d) and the zero-force points along the channel axis."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from sandbox.magnetics.model import FieldModel

CSV_HEADER = "x_m,y_m,fx_n,fy_n,fmag_n"


@dataclass(frozen=True)
class ForceMap:
    """Force on one marble over a grid in the water plane.

    Attributes
    ----------
    x_m : numpy.ndarray, shape (nx,)
    y_m : numpy.ndarray, shape (ny,)
    f_n : numpy.ndarray, shape (ny, nx, 3)
        Force in N at each grid point.
    zeros : list of (float, bool)
        Zero-force points on the axis y = 0: (x in m, stable?). Stable means dF_x/dx < 0.
    """

    x_m: np.ndarray
    y_m: np.ndarray
    f_n: np.ndarray
    zeros: list[tuple[float, bool]]

    def rows(self) -> np.ndarray:
        """Array (nx*ny, 5): x_m, y_m, fx_n, fy_n, fmag_n (the CSV columns)."""
        X, Y = np.meshgrid(self.x_m, self.y_m)
        f = self.f_n
        return np.column_stack(
            [
                X.ravel(),
                Y.ravel(),
                f[..., 0].ravel(),
                f[..., 1].ravel(),
                np.linalg.norm(f[..., :2], axis=-1).ravel(),
            ]
        )

    def write_csv(self, path) -> None:
        """Write the map with the header ``x_m,y_m,fx_n,fy_n,fmag_n``."""
        np.savetxt(path, self.rows(), delimiter=",", header=CSV_HEADER, comments="", fmt="%.9g")


def axis_zeros(
    model: FieldModel, volume_m3: float, x0_m: float, x1_m: float, n: int = 2001
) -> list[tuple[float, bool]]:
    """Zeros of F_x along the axis between ``x0_m`` and ``x1_m``, with their stability."""

    def fx(x: float) -> float:
        return float(model.marble_forces(np.array([[x, 0.0, 0.0]]), np.array([volume_m3]))[0, 0])

    xs = np.linspace(x0_m, x1_m, n)
    pts = np.column_stack([xs, np.zeros(n), np.zeros(n)])
    f = model.marble_forces(pts, np.full(n, volume_m3))[:, 0]
    out = []
    s = np.sign(f)
    for i in range(n - 1):
        if s[i] == 0 and 0 < i:
            out.append((float(xs[i]), bool(f[i + 1] < f[i - 1])))
        elif s[i] * s[i + 1] < 0:
            x = brentq(fx, xs[i], xs[i + 1], xtol=1e-12)
            out.append((float(x), bool(f[i + 1] < f[i])))
    return out


def force_map(
    model: FieldModel,
    volume_m3: float,
    x_range_m: tuple[float, float],
    y_range_m: tuple[float, float],
    nx: int = 241,
    ny: int = 41,
) -> ForceMap:
    """Force on a marble of ``volume_m3`` over a grid in the plane z = 0 (full vector model)."""
    x = np.linspace(*x_range_m, nx)
    y = np.linspace(*y_range_m, ny)
    X, Y = np.meshgrid(x, y)
    pts = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    f = model.marble_forces(pts, np.full(X.size, volume_m3)).reshape(ny, nx, 3)
    return ForceMap(x, y, f, axis_zeros(model, volume_m3, x[0], x[-1]))
