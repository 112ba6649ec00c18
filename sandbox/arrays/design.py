"""Designing an array: ``sandbox array design`` (issue 29 item 4).

Optimises a base layout for N marbles on given configurations (samples of a scenario's
trajectories, or one fixed configuration) to maximise the **worst-case controllable margin**:

* **positions**: the x position (within ``x_range_m``) and, with ``y_range_m``, the lateral
  offset y (signed, within the range) of each magnet named in ``move``;
* **moments** (optional): each moved magnet's moment from a list of choices (the sizes a lab
  can buy);
* **counts within a budget** (optional): with ``kind`` (a magnet of the base layout, the
  template: its moment, size and limits) and ``budget`` (the most actuators the layout may
  have: magnets, small coils and a controlled coil pair), the magnets of that kind (the same
  but for name, position and rest angle) are taken out of the base and 0 .. ``budget -
  others`` copies of the template are placed (evenly over the x range at the
  template's y, then optimised as moved magnets); the count chosen is the **smallest** whose
  margin is within ``count_tol`` of the best count's (an actuator more that adds nothing is
  not bought).

A position whose housing meets the channel or another housing, or a layout with fewer
independent actuator states than marbles, scores -1.

The margin (``objective = "allocator"``, :func:`allocator_margin_n`): for each configuration
(warm-started along the trajectory, no slew limit) the allocator first holds every marble
(zero force), then asks the probe forces from the hold state; the margin is ``probe_n``
minus the largest error of any marble's force in any of these requests (``probe_n`` when
every request is met; for one marble and a probe beyond reach, the largest force it gets),
negative where a request misses by more than the probe: graded, so that a search from a
layout that cannot even hold the marbles climbs towards one that can. ``probes = "all"``
asks each marble alone (``+-probe_n``) *and* every sign combination on all marbles at once
(what a run asks when every marble is off its reference: the scan that found the scenario's
first layout used the combinations); ``"single"`` the marbles alone only. 0 where a marble is within
``capture_m`` of a housing (captured in closed loop).
``objective = "linear"`` (:func:`margin_n`): the map's linearised independent force, cheap but
misleading (a layout it rated at 203 nN, against 2.5 nN for the default, saturated 97 % of a
three-marbles run).

The optimiser is a deterministic coordinate search: each variable in turn is scanned over a
grid of its range (a moment over its choices), the others held, the best kept; sweeps repeat
until none improves; then the grid step is halved around the best and the sweeps repeat,
``refine`` times. A coordinate search can stop at a local optimum of a multi-modal
objective. Checked (``tests/arrays/test_design.py``, ``test_design_counts.py``) on cases with a
known optimum: the position of one weak magnet beside the channel (the linear force
``B_H dB_z/dx`` peaks at ``|x - x_k| = d / 2``), and the count when one such magnet cannot
reach the probe and two can.

No randomness: the grids are ``np.linspace``, the allocator's arithmetic Python floats and
``math`` (no BLAS / LAPACK): the same layout on every CPU.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from sandbox.arrays.layout import Layout, Magnet, check_layout
from sandbox.arrays.mapping import Analyser, _housing_gap_m
from sandbox.errors import ParameterError, SandboxError

PROBES = ("all", "single")


@dataclass(frozen=True)
class DesignResult:
    """The optimised layout and its margins (N) before and after.

    ``positions_m``: each optimised magnet's x (m); ``values``: every optimised variable
    (``"NAME.x_m"``, ``"NAME.y_m"``, ``"NAME.moment_a_m2"``); ``counts``: with a budget, the
    best margin (N) of each count of the kind tried; ``count``: the count chosen (None
    without a budget).
    """

    layout: Layout
    margin_before_n: float
    margin_after_n: float
    evaluations: int
    positions_m: dict[str, float]
    values: dict[str, float] = field(default_factory=dict)
    counts: dict[int, float] = field(default_factory=dict)
    count: int | None = None


def n_actuators(layout: Layout) -> int:
    """Actuators of a layout that count against a budget: magnets, small coils and a
    controlled coil pair (a fixed-current pair is the rig's, not the array's)."""
    h = layout.helmholtz
    return len(layout.magnets) + len(layout.coils) + (1 if h is not None and h.controlled
                                                      else 0)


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


def probe_set(n: int, probes: str = "all") -> list[tuple[float, ...]]:
    """The probe directions for ``n`` marbles: each marble alone (+-1), and with ``"all"``
    every sign combination on all of them (for n >= 2)."""
    out = []
    for i in range(n):
        for sgn in (1.0, -1.0):
            d = [0.0] * n
            d[i] = sgn
            out.append(tuple(d))
    if probes == "all" and n >= 2:
        out += [tuple(c) for c in itertools.product((1.0, -1.0), repeat=n)]
    return out


def allocator_margin_n(layout: Layout, params: Any, configs: Sequence[Sequence[float]],
                       probe_n: float = 3e-7, probes: str = "all",
                       capture_m: float = 0.005, **kw: Any) -> float:
    """The worst-case margin the allocator itself reaches over ``configs`` (N, at most
    ``probe_n``; the module docstring): the probe force minus the largest force error of any
    marble, over every configuration and every request (the hold and the probes); negative
    where a request misses by more than the probe (graded, so that a search can climb out of
    it); 0 where a marble is within ``capture_m`` of a housing; -1 for an invalid layout."""
    from sandbox.arrays.allocation import array_map_for

    if probes not in PROBES:
        raise ParameterError("--probes", probes, "", " or ".join(PROBES))
    n = len(configs[0])
    try:
        check_layout(layout, params, n)
    except SandboxError:
        return -1.0
    for xs in configs:
        if any(_housing_gap_m(layout, float(x)) < capture_m for x in xs):
            return 0.0
    am = array_map_for(layout, params, period_s=1e3, max_iter=20)
    dirs = probe_set(n, probes)
    worst = probe_n
    for xs in configs:
        am.command([0.0] * n, list(xs))  # the hold: warm-started along the trajectory
        u0 = list(am._u)
        for d in [(0.0,) * n, *dirs]:
            am._u = list(u0)
            r = am.command([probe_n * di for di in d], list(xs))
            err = max(abs(float(r.force_n[j]) - probe_n * d[j]) for j in range(n))
            worst = min(worst, probe_n - err)
        am._u = u0
    return float(worst)


def _apply(layout: Layout, vals: dict[str, float]) -> Layout:
    """``layout`` with the variables ``vals`` (``"NAME.x_m"``, ``"NAME.y_m"``,
    ``"NAME.moment_a_m2"``) set."""
    mags = []
    for m in layout.magnets:
        x, y, z = m.position_m
        x = vals.get(f"{m.name}.x_m", x)
        y = vals.get(f"{m.name}.y_m", y)
        mom = vals.get(f"{m.name}.moment_a_m2", m.moment_a_m2)
        mags.append(replace(m, position_m=(float(x), float(y), float(z)),
                            moment_a_m2=float(mom)))
    return replace(layout, magnets=tuple(mags))


@dataclass
class _Space:
    """The variables of one search: continuous ranges and discrete choices."""

    ranges: dict[str, tuple[float, float]]
    choices: dict[str, tuple[float, ...]]

    @property
    def names(self) -> list[str]:
        return list(self.ranges) + list(self.choices)


def _search(fn, start: dict[str, float], space: _Space, grid: int, refine: int):
    """The coordinate search (module docstring): ``(best, values, evaluations)``."""
    evals = 0
    cur = dict(start)
    seen: dict[tuple[tuple[str, float], ...], float] = {}

    def score(v: dict[str, float]) -> float:
        # a later sweep re-scans points already scored: the objective is deterministic, so
        # each distinct point is evaluated once
        nonlocal evals
        key = tuple(sorted(v.items()))
        if key not in seen:
            evals += 1
            seen[key] = fn(v)
        return seen[key]

    before = best = score(cur)
    steps = {k: (b - a) / (grid - 1) for k, (a, b) in space.ranges.items()}
    widths = {k: b - a for k, (a, b) in space.ranges.items()}
    for rnd in range(refine + 1):
        improved = True
        while improved:
            improved = False
            for nm in space.names:
                if nm in space.choices:
                    cand = list(space.choices[nm])
                else:
                    lo, hi = space.ranges[nm]
                    c0 = cur[nm]
                    # the first round scans the whole range, the later ones around the best
                    a, b = (lo, hi) if rnd == 0 else (max(lo, c0 - widths[nm] / 2),
                                                      min(hi, c0 + widths[nm] / 2))
                    cand = np.linspace(a, b, max(int(round((b - a) / steps[nm])) + 1, 2)).tolist()
                for x in cand:
                    if x == cur[nm]:
                        continue
                    trial = dict(cur)
                    trial[nm] = float(x)
                    s = score(trial)
                    if s > best * (1 + 1e-9) + 1e-15:
                        best, cur = s, trial
                        improved = True
        for k in space.ranges:
            widths[k] = 4.0 * steps[k]
            steps[k] /= 2.0
    return before, best, cur, evals


def _check_range(name: str, r: tuple[float, float] | None, unit: str) -> None:
    if r is None:
        return
    lo, hi = (float(v) for v in r)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ParameterError(name, (lo, hi), unit, "finite lo < hi")


def design(layout: Layout, params: Any, configs: Sequence[Sequence[float]],
           move: Sequence[str], x_range_m: tuple[float, float], grid: int = 21,
           refine: int = 3, objective: str = "allocator", *,
           y_range_m: tuple[float, float] | None = None,
           moments_a_m2: Sequence[float] | None = None, kind: str | None = None,
           budget: int | None = None, count_tol: float = 0.01, **kw: Any) -> DesignResult:
    """Optimise the layout (module docstring): x (and with ``y_range_m`` y, with
    ``moments_a_m2`` the moment) of the magnets in ``move``, and with ``kind`` and ``budget``
    the count of that kind; ``objective`` ``"allocator"`` (:func:`allocator_margin_n`, its
    ``probe_n``, ``probes``, ``capture_m`` in ``kw``) or ``"linear"`` (:func:`margin_n`)."""
    if objective not in ("allocator", "linear"):
        raise ParameterError("--objective", objective, "", "allocator or linear")
    fn = allocator_margin_n if objective == "allocator" else margin_n
    names = [m.name for m in layout.magnets]
    for nm in move:
        if nm not in names:
            raise ParameterError("--move", nm, "", "a magnet of the layout: " + ", ".join(names))
    if kind is not None and kind not in names:
        raise ParameterError("--kind", kind, "", "a magnet of the layout: " + ", ".join(names))
    if (kind is None) != (budget is None):
        raise ParameterError("--budget", budget, "", "given together with --kind")
    if not move and kind is None:
        raise ParameterError("--move", "", "", "at least one magnet name (or --kind and "
                             "--budget)")
    _check_range("--x-range-m", x_range_m, "m")
    _check_range("--y-range-m", y_range_m, "m")
    if not 3 <= int(grid) <= 401:
        raise ParameterError("--grid", grid, "", "[3, 401]")
    choices: tuple[float, ...] = ()
    if moments_a_m2 is not None:
        choices = tuple(float(v) for v in moments_a_m2)
        if not choices or not all(math.isfinite(v) and 0.0 < v <= 100.0 for v in choices):
            raise ParameterError("--moments-a-m2", moments_a_m2, "A m^2",
                                 "one or more values in (0, 100]")
    if not 0.0 <= float(count_tol) < 1.0:
        raise ParameterError("--count-tol", count_tol, "", "[0, 1)")
    n = len(configs[0])
    check_layout(layout, params, n)
    lo, hi = (float(v) for v in x_range_m)

    def space_of(lay: Layout, moved: Sequence[str]) -> tuple[_Space, dict[str, float]]:
        sp = _Space({}, {})
        start: dict[str, float] = {}
        for m in lay.magnets:
            if m.name not in moved:
                continue
            sp.ranges[f"{m.name}.x_m"] = (lo, hi)
            start[f"{m.name}.x_m"] = min(max(float(m.position_m[0]), lo), hi)
            if y_range_m is not None:
                sp.ranges[f"{m.name}.y_m"] = (float(y_range_m[0]), float(y_range_m[1]))
                start[f"{m.name}.y_m"] = min(max(float(m.position_m[1]), y_range_m[0]),
                                             y_range_m[1])
            if choices:
                sp.choices[f"{m.name}.moment_a_m2"] = choices
                start[f"{m.name}.moment_a_m2"] = float(m.moment_a_m2)
        return sp, start

    def run(lay: Layout, moved: Sequence[str]):
        sp, start = space_of(lay, moved)
        return (*_search(lambda v: fn(_apply(lay, v), params, configs, **kw), start, sp,
                         int(grid), int(refine)), lay)

    if kind is None:
        before, best, vals, evals, lay = run(layout, move)
        counts: dict[int, float] = {}
        count = None
    else:
        tmpl = next(m for m in layout.magnets if m.name == kind)
        others = replace(layout, magnets=tuple(m for m in layout.magnets
                                               if not _same_kind(m, tmpl)))
        if any(_same_kind(m, tmpl) for m in layout.magnets if m.name in move):
            raise ParameterError("--move", ",".join(move), "", f"magnets not of the --kind "
                                 f"{kind!r} (its copies move)")
        room = int(budget) - n_actuators(others)  # type: ignore[arg-type]
        if room < 0:
            raise ParameterError("--budget", budget, "", f">= {n_actuators(others)} (the "
                                 "layout's other actuators)")
        before = fn(layout, params, configs, **kw)
        evals = 1
        counts = {}
        found: dict[int, tuple[float, dict[str, float], Layout]] = {}
        for c in range(room + 1):
            copies = tuple(_copy(tmpl, j, c, lo, hi) for j in range(c))
            lay_c = replace(others, magnets=others.magnets + copies)
            if lay_c.n_states < n:  # cannot address the marbles: -1 without a search
                counts[c] = -1.0
                continue
            _, b_c, v_c, e_c, _ = run(lay_c, list(move) + [m.name for m in copies])
            evals += e_c
            counts[c] = b_c
            found[c] = (b_c, v_c, lay_c)
        if not found:
            raise ParameterError("--budget", budget, "", f"room for enough actuators for {n} "
                                 "marble(s)")
        top = max(v[0] for v in found.values())
        count = min(c for c, v in found.items() if v[0] >= top - count_tol * abs(top))
        best, vals, lay = found[count]
    out = _apply(lay, vals)
    pos = {k[:-4]: v for k, v in vals.items() if k.endswith(".x_m")}
    return DesignResult(replace(out, name=f"{layout.name}-designed"), before, best, evals, pos,
                        dict(vals), counts, count)


def _same_kind(m: Magnet, tmpl: Magnet) -> bool:
    """``m`` is of the template's kind: the same but for its name, position and rest angle."""
    return replace(m, name=tmpl.name, position_m=tmpl.position_m,
                   angle_deg=tmpl.angle_deg) == tmpl


def _copy(tmpl: Magnet, j: int, c: int, lo: float, hi: float) -> Magnet:
    """Copy ``j`` of ``c`` of the template magnet: evenly over ``[lo, hi]``, at the
    template's y and (every other one) at its mirror -y, the other side of the channel."""
    x = lo + (j + 0.5) * (hi - lo) / c
    y = tmpl.position_m[1] * (1.0 if j % 2 == 0 else -1.0)
    return replace(tmpl, name=f"{tmpl.name}_{j + 1}", position_m=(x, y, tmpl.position_m[2]))
