"""Designing an array: ``sandbox array design`` (issue 29 item 4, in part).

Moves chosen magnets of a base layout along x (each within a range, clear of the channel and
of each other) to maximise the **worst-case margin** over the given marble configurations:
by default (``objective = "allocator"``, :func:`allocator_margin_n`) the smallest force the
allocator itself reaches on any marble alone (capped at a probe force) at any configuration,
0 where a configuration cannot be held; or (``"linear"``, :func:`margin_n`) the map's
linearised independent force (:class:`sandbox.arrays.mapping.Analyser`). The linearised one
is cheap but was found to mislead: a layout it rated at 203 nN (against 2.5 nN for the
default) saturated 97 % of a three-marbles run. The configurations are samples of
trajectories (a scenario's, at ``samples`` times over its duration) or one fixed
configuration.

The optimiser is a deterministic coordinate search: each movable magnet in turn is scanned
over a grid of its range (the others held), the best kept; sweeps repeat until none improves;
then the grid step is halved around the best and the sweeps repeat, ``refine`` times. It
optimises positions only (not counts, moments or the lateral offsets), and a coordinate
search can stop at a local optimum of a multi-modal objective; ``tests/arrays/test_design.py``
checks it on a case with a known optimum (one marble, one weak magnet beside the channel at
lateral distance ``d``: the linear force ``B_H dB_z/dx`` peaks at ``|x - x_k| = d / 2``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from sandbox.arrays.layout import Layout, check_layout
from sandbox.arrays.mapping import Analyser
from sandbox.errors import ParameterError, SandboxError


@dataclass(frozen=True)
class DesignResult:
    """The optimised layout and its margins (N) before and after."""

    layout: Layout
    margin_before_n: float
    margin_after_n: float
    evaluations: int
    positions_m: dict[str, float]


def margin_n(layout: Layout, params: Any, configs: Sequence[Sequence[float]], **kw: Any) -> float:
    """The smallest independent force of any marble over ``configs`` (N); 0 if one cannot be
    controlled (any reason of :mod:`sandbox.arrays.mapping`), -1 for an invalid layout."""
    try:
        an = Analyser(layout, params, len(configs[0]), **kw)
    except SandboxError:
        return -1.0
    worst = math.inf
    for xs in configs:
        pt = an.point(list(xs))
        if pt.reason and pt.reason != "weak":
            return 0.0
        worst = min(worst, min(pt.fmax_n))
    return float(worst)


def allocator_margin_n(layout: Layout, params: Any, configs: Sequence[Sequence[float]],
                       probe_n: float = 3e-7, **kw: Any) -> float:
    """The smallest force the allocator itself reaches on any marble alone, over ``configs``
    (N, at most ``probe_n``); 0 where it cannot hold them all or where moving one marble
    moves another by more than a tenth of the probe; -1 for an invalid layout.

    For each configuration (in order: the allocator warm-starts along the trajectory, no slew
    limit) it first holds every marble, then asks ``+-probe_n`` of each marble alone with the
    others at zero, from the hold state; the achieved force, if the others stay within
    ``probe_n / 10``, is that marble's margin there. Nonlinear and what a run gets (short of
    the slew limit), where :func:`margin_n` is the linearised estimate."""
    from sandbox.arrays.allocation import array_map_for

    n = len(configs[0])
    try:
        check_layout(layout, params, n)
    except SandboxError:
        return -1.0
    am = array_map_for(layout, params, period_s=1e3, max_iter=20)
    worst = probe_n
    for xs in configs:
        hold = am.command([0.0] * n, list(xs))
        if hold.saturated:
            return 0.0
        u0 = list(am._u)
        for i in range(n):
            for sgn in (1.0, -1.0):
                am._u = list(u0)
                f = [0.0] * n
                f[i] = sgn * probe_n
                r = am.command(f, list(xs))
                got = sgn * float(r.force_n[i])
                others = max((abs(float(r.force_n[j])) for j in range(n) if j != i),
                             default=0.0)
                worst = min(worst, 0.0 if others > 0.1 * probe_n else max(min(got, probe_n),
                                                                           0.0))
        am._u = u0
    return float(worst)


def _moved(layout: Layout, xs: dict[str, float]) -> Layout:
    mags = tuple(replace(m, position_m=(xs[m.name], m.position_m[1], m.position_m[2]))
                 if m.name in xs else m for m in layout.magnets)
    return replace(layout, magnets=mags)


def design(layout: Layout, params: Any, configs: Sequence[Sequence[float]],
           move: Sequence[str], x_range_m: tuple[float, float], grid: int = 21,
           refine: int = 3, objective: str = "allocator", **kw: Any) -> DesignResult:
    """Optimise the x positions of the magnets named in ``move`` (module docstring);
    ``objective`` ``"allocator"`` (:func:`allocator_margin_n`) or ``"linear"``
    (:func:`margin_n`)."""
    if objective not in ("allocator", "linear"):
        raise ParameterError("--objective", objective, "", "allocator or linear")
    fn = allocator_margin_n if objective == "allocator" else margin_n
    names = [m.name for m in layout.magnets]
    for nm in move:
        if nm not in names:
            raise ParameterError("--move", nm, "", "a magnet of the layout: " + ", ".join(names))
    if not move:
        raise ParameterError("--move", "", "", "at least one magnet name")
    lo, hi = (float(v) for v in x_range_m)
    if not lo < hi:
        raise ParameterError("--x-range-m", (lo, hi), "m", "lo < hi")
    if not 3 <= int(grid) <= 401:
        raise ParameterError("--grid", grid, "", "[3, 401]")
    check_layout(layout, params, len(configs[0]))
    evals = 0

    def score(xs: dict[str, float]) -> float:
        nonlocal evals
        evals += 1
        return fn(_moved(layout, xs), params, configs, **kw)

    cur = {m.name: float(m.position_m[0]) for m in layout.magnets if m.name in move}
    before = score(cur)
    best = before
    step = (hi - lo) / (int(grid) - 1)
    width = hi - lo  # replaced after the first round
    for rnd in range(int(refine) + 1):
        improved = True
        while improved:
            improved = False
            for nm in move:
                c0 = cur[nm]
                # the first round scans the whole range, the later ones around the best
                a, b = (lo, hi) if rnd == 0 else (max(lo, c0 - width / 2), min(hi, c0 + width / 2))
                n = max(int(round((b - a) / step)) + 1, 2)
                for x in np.linspace(a, b, n).tolist():
                    if x == cur[nm]:
                        continue
                    trial = dict(cur)
                    trial[nm] = x
                    s = score(trial)
                    if s > best * (1 + 1e-9) + 1e-15:
                        best, cur = s, trial
                        improved = True
        width = 4.0 * step
        step /= 2.0
    out = _moved(layout, cur)
    return DesignResult(replace(out, name=f"{layout.name}-designed"), before, best, evals,
                        cur)
