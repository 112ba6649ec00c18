"""Where an array can steer N marbles: ``sandbox array map LAYOUT --marbles N``.

At each configuration of marble positions (a grid over ``(x1, x2)`` for N = 2, sampled
configurations for N >= 3) the allocator (:class:`~sandbox.arrays.allocation.ArrayMap`, no
slew limit: a static analysis) first finds the actuator state ``u0`` that *holds* every
marble (zero force on each). At ``u0`` the Jacobian ``G = dF/du`` (scaled by each state's
half range) gives

* the **conditioning** ``sigma_max / sigma_min`` of ``G``;
* the **independent force** of marble i: the largest ``t`` with ``u0 + t G+ e_i`` inside the
  limits in both directions (``G+`` the pseudo-inverse: the least-norm way to move marble i
  alone), in N. This is the linearised answer: exact for a linear map (Eq 16-18's paper
  model), an estimate for the full model; for more states than marbles the least-norm
  direction is not always the one with the most room, so it is a lower bound of the
  linearised optimum.

A configuration where independent control is impossible gets one reason, the first that
applies: ``contact`` (two marbles closer than two radii), ``capture`` (a marble within
``capture_m`` of a housing), ``saturation`` (no state within the limits holds all marbles),
``rank`` (``sigma_min < sigma_max / max_condition``: the marbles cannot be moved
independently, e.g. two marbles at mirror positions of a symmetric layout), ``weak`` (an
independent force below ``need_n``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sandbox.arrays.allocation import array_map_for
from sandbox.arrays.layout import Layout, Magnet, check_layout
from sandbox.errors import ParameterError, check_range
from sandbox.physics import sphere_radius_m

REASONS = ("", "contact", "capture", "saturation", "rank", "weak")
CSV_HEADER_PAIR = "x1_m,x2_m,fmax1_n,fmax2_n,condition,reason"


@dataclass(frozen=True)
class Point:
    """One configuration's figures (forces in N; ``reason`` empty where control is possible)."""

    x_m: tuple[float, ...]
    fmax_n: tuple[float, ...]
    condition: float
    reason: str


def _housing_gap_m(layout: Layout, x: float) -> float:
    """Distance from the marble at ``(x, 0, 0)`` to the nearest housing box, m."""
    best = math.inf
    for it in layout.magnets:
        h = it.housing_half_m if isinstance(it, Magnet) else 0.0
        px, py, pz = it.position_m
        dx = max(abs(x - px) - h, 0.0)
        dy = max(abs(py) - h, 0.0)
        dz = max(abs(pz) - h, 0.0)
        best = min(best, math.sqrt(dx * dx + dy * dy + dz * dz))
    for c in layout.coils:
        px, py, pz = c.position_m
        dx = max(abs(x - px) - c.radius_m, 0.0)
        dy = max(abs(py) - c.radius_m, 0.0)
        dz = max(abs(pz) - 0.5 * c.height_m, 0.0)
        best = min(best, math.sqrt(dx * dx + dy * dy + dz * dz))
    return best


class Analyser:
    """The figures of :func:`analyse` for one layout (the allocator warm-starts from the
    previous configuration, so neighbouring points cost a few iterations)."""

    def __init__(self, layout: Layout, params: Any, n_marbles: int, capture_m: float = 0.005,
                 need_n: float = 1e-8, max_condition: float = 1e3):
        check_layout(layout, params, n_marbles)
        self.layout = layout
        self.n = int(n_marbles)
        mk = params.marble
        self.radius_m = float(sphere_radius_m(mk.volume_m3))
        self.capture_m = check_range("--capture-m", capture_m, "m", 0.0, 1.0)
        self.need_n = check_range("--need-n", need_n, "N", 0.0, 1.0)
        self.max_condition = float(max_condition)
        self.amap = array_map_for(layout, params, period_s=1e3, max_iter=12)
        lo, hi, sc = self.amap.state_bounds()
        self.lo, self.hi, self.sc = np.array(lo), np.array(hi), np.array(sc)

    def point(self, xs: list[float]) -> Point:
        """The figures at marble positions ``xs`` (m)."""
        n = self.n
        zero = tuple(0.0 for _ in xs)
        srt = sorted(xs)
        if any(b - a < 2.0 * self.radius_m for a, b in zip(srt, srt[1:], strict=False)):
            return Point(tuple(xs), zero, math.inf, "contact")
        if any(_housing_gap_m(self.layout, x) < self.capture_m for x in xs):
            return Point(tuple(xs), zero, math.inf, "capture")
        res = self.amap.command([0.0] * n, xs)
        if res.saturated:
            return Point(tuple(xs), zero, math.inf, "saturation")
        u0 = np.array(self.amap._u)
        G = self.amap.jacobian(res.command, xs) * self.sc[None, :]  # N per half range
        s = np.linalg.svd(G, compute_uv=False)  # off the trajectory's path: numpy is fine
        cond = float(s[0] / s[-1]) if s[-1] > 0 else math.inf
        if not cond <= self.max_condition:
            return Point(tuple(xs), zero, cond, "rank")
        pinv = np.linalg.pinv(G)  # (M, N): column i moves marble i alone by 1 N
        room_hi = (self.hi - u0) / self.sc
        room_lo = (u0 - self.lo) / self.sc
        fmax = []
        for i in range(n):
            d = pinv[:, i]
            with np.errstate(divide="ignore", invalid="ignore"):
                up = np.where(d > 0, room_hi / d, np.where(d < 0, room_lo / -d, np.inf))
                down = np.where(d > 0, room_lo / d, np.where(d < 0, room_hi / -d, np.inf))
            fmax.append(float(min(up.min(), down.min())))
        reason = "weak" if min(fmax) < self.need_n else ""
        return Point(tuple(xs), tuple(fmax), cond, reason)


def _x_range(params: Any, x_range_m) -> tuple[float, float]:
    from sandbox.checks import channel_half_length_m

    if x_range_m is not None:
        a, b = (float(v) for v in x_range_m)
        if not a < b:
            raise ParameterError("--x-range-m", (a, b), "m", "lo < hi")
        return a, b
    hl = channel_half_length_m(params)[0]
    r = float(sphere_radius_m(params.marble.volume_m3))
    return -hl + r, hl - r


@dataclass(frozen=True)
class PairMap:
    """The N = 2 map over a grid (``fmax_n[j, i, k]``: marble k with marble 1 at ``x[i]`` and
    marble 2 at ``x[j]``)."""

    x_m: np.ndarray
    fmax_n: np.ndarray  # (n, n, 2)
    condition: np.ndarray  # (n, n)
    reason: np.ndarray  # (n, n) of str

    def rows(self) -> list[tuple]:
        out = []
        for j, x2 in enumerate(self.x_m):
            for i, x1 in enumerate(self.x_m):
                out.append((float(x1), float(x2), float(self.fmax_n[j, i, 0]),
                            float(self.fmax_n[j, i, 1]), float(self.condition[j, i]),
                            str(self.reason[j, i])))
        return out

    def summary(self) -> dict[str, Any]:
        """Share of the grid per reason and the independent force where control is possible."""
        r = self.reason
        tot = r.size
        ok = r == ""
        f = np.minimum(self.fmax_n[..., 0], self.fmax_n[..., 1])
        out: dict[str, Any] = {"points": int(tot), "controllable_share": float(ok.mean())}
        for k in REASONS[1:]:
            out[f"{k}_share"] = float((r == k).mean())
        if ok.any():
            out["fmax_n_median"] = float(np.median(f[ok]))
            out["fmax_n_p10"] = float(np.percentile(f[ok], 10))
            out["condition_median"] = float(np.median(self.condition[ok]))
        return out


def pair_map(layout: Layout, params: Any, n: int = 100, x_range_m=None, **kw: Any) -> PairMap:
    """The N = 2 map on an ``n`` x ``n`` grid (both marbles over the channel, or
    ``x_range_m``). The marbles are alike, so the half ``x1 < x2`` is computed and mirrored."""
    if not 2 <= int(n) <= 1000:
        raise ParameterError("--grid", n, "", "[2, 1000] points per axis")
    an = Analyser(layout, params, 2, **kw)
    lo, hi = _x_range(params, x_range_m)
    x = np.linspace(lo, hi, int(n))
    xl = x.tolist()
    fmax = np.zeros((n, n, 2))
    cond = np.full((n, n), math.inf)
    reason = np.full((n, n), "contact", dtype=object)
    for i in range(n):
        an.amap.reset()
        # along a row the allocator warm-starts from its neighbour
        for j in range(i + 1, n):
            pt = an.point([xl[i], xl[j]])
            # marble 1 at x[i], marble 2 at x[j] (x1 < x2); its mirror swaps the roles
            fmax[j, i] = pt.fmax_n
            fmax[i, j] = pt.fmax_n[::-1]
            cond[j, i] = cond[i, j] = pt.condition
            reason[j, i] = reason[i, j] = pt.reason
    return PairMap(x, fmax, cond, reason)


def sampled_table(layout: Layout, params: Any, n_marbles: int, samples: int = 500,
                  seed: int = 0, x_range_m=None, **kw: Any) -> list[Point]:
    """``samples`` configurations of ``n_marbles`` marbles, sorted positions drawn uniformly
    over the channel (one seeded generator), and their figures."""
    if not 1 <= int(samples) <= 100000:
        raise ParameterError("--samples", samples, "", "[1, 100000]")
    an = Analyser(layout, params, n_marbles, **kw)
    lo, hi = _x_range(params, x_range_m)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(int(samples)):
        xs = sorted(rng.uniform(lo, hi, n_marbles).tolist())
        an.amap.reset()
        out.append(an.point(xs))
    return out


def table_summary(points: list[Point]) -> list[tuple[str, str]]:
    """Rows of (quantity, value) for the N >= 3 table."""
    n = len(points)
    ok = [p for p in points if not p.reason]
    rows = [("configurations", str(n)),
            ("controllable", f"{len(ok)} ({100.0 * len(ok) / max(n, 1):.1f} %)")]
    for k in REASONS[1:]:
        cnt = sum(p.reason == k for p in points)
        rows.append((f"impossible: {k}", f"{cnt} ({100.0 * cnt / max(n, 1):.1f} %)"))
    if ok:
        f = np.array([min(p.fmax_n) for p in ok])
        c = np.array([p.condition for p in ok])
        rows += [
            ("independent force, smallest marble: median", f"{np.median(f) * 1e9:.1f} nN"),
            ("  10th percentile", f"{np.percentile(f, 10) * 1e9:.1f} nN"),
            ("  worst", f"{f.min() * 1e9:.1f} nN"),
            ("condition: median", f"{np.median(c):.3g}"),
            ("  90th percentile", f"{np.percentile(c, 90):.3g}"),
        ]
    return rows


def plot_pair_map(pm: PairMap, layout: Layout, path: Path) -> None:
    """Heat map of the smaller of the two independent forces over ``(x1, x2)``, with the
    impossible regions coloured by reason."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    x = pm.x_m * 100
    f = np.minimum(pm.fmax_n[..., 0], pm.fmax_n[..., 1])
    ok = pm.reason == ""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), dpi=110)
    ax = axes[0]
    fv = np.where(ok, f * 1e9, np.nan)
    im = ax.pcolormesh(x, x, fv, cmap="viridis", shading="nearest")
    fig.colorbar(im, ax=ax, label="independent force, smaller marble (nN)")
    colours = {"contact": "0.6", "capture": "firebrick", "saturation": "darkorange",
               "rank": "black", "weak": "plum"}
    for k, c in colours.items():
        m = np.where(pm.reason == k, 1.0, np.nan)
        if np.isfinite(m).any():
            ax.pcolormesh(x, x, m, cmap=ListedColormap([c]), shading="nearest")
    ax.legend(handles=[Patch(color=c, label=k) for k, c in colours.items()
                       if (pm.reason == k).any()], loc="upper left", fontsize=7)
    ax.set_xlabel("x1 (cm)")
    ax.set_ylabel("x2 (cm)")
    ax.set_title(f"{layout.name}: where two marbles can be steered independently", fontsize=9)
    ax = axes[1]
    cv = np.where(ok, np.log10(np.maximum(pm.condition, 1.0)), np.nan)
    im = ax.pcolormesh(x, x, cv, cmap="magma_r", shading="nearest")
    fig.colorbar(im, ax=ax, label="log10 condition of the allocation")
    ax.set_xlabel("x1 (cm)")
    ax.set_ylabel("x2 (cm)")
    ax.set_title("conditioning (white: impossible)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
