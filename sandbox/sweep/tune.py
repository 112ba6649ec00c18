"""Controller gains by optimisation over sweep runs.

``sandbox tune SCENARIO --params kp,ki`` searches the gains ``control.kp_per_c`` and
``control.ki_per_c`` (short names ``kp``, ``ki``; any numeric key with a non-zero default
works) in log space, ``x = log10(|gain|)`` with the sign of the default kept (the gains of
Eq 14 are negative). Each evaluation runs the scenario for ``--seeds`` seeds and averages the
objective:

* ``mae``: ``mae_mm``;
* ``mae+energy``: ``mae_mm + w * energy_j`` with ``w = --energy-weight`` in mm per J
  (default 0.01: one joule of actuator energy costs as much as 0.01 mm of mean error; Setup 1
  uses ~37 J and reaches ~0.15 mm with the default gains, so the two terms are comparable).

A failed run (an invalid gain, a crash) scores :data:`PENALTY`.

The search is bounded by ``--budget`` runs in total (evaluations x seeds): first the defaults
(the "before"), then, if the budget allows, a coarse grid of 3 points per gain over the search
box (evaluated in parallel), then Nelder-Mead (scipy, bounded) from the best point so far with
what is left. The search box is ``--bounds KEY=lo:hi`` or 1.5 decades either side of the
default, clipped to the parameter's allowed range. The "after" is the best evaluation seen,
so it is never worse than the defaults on these seeds.

Every run is a row of ``DIR/results.csv`` (same table as ``sandbox sweep``); ``tune.json``
holds the keys, bounds, objective, before, after and every evaluation.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sandbox.errors import ConfigError
from sandbox.params import value_of
from sandbox.sweep.spec import make_run_id, resolve_key, with_base
from sandbox.sweep.sweep import ResultTable, RunTask, execute_run, leading_columns

PENALTY = 1e3
OBJECTIVES = ("mae", "mae+energy")
DEFAULT_ENERGY_WEIGHT = 0.01  # mm of MAE per J of energy
SPAN_DECADES = 1.5


class _BudgetExhausted(Exception):
    pass


def parse_bounds(specs: Sequence[str]) -> dict[str, tuple[float, float]]:
    """``["kp=-20:-0.1"]`` -> ``{"control.kp_per_c": (-20.0, -0.1)}``."""
    out = {}
    for expr in specs:
        key, sep, rhs = expr.partition("=")
        parts = rhs.split(":")
        try:
            if not sep or len(parts) != 2:
                raise ValueError
            a, b = float(parts[0]), float(parts[1])
        except ValueError:
            raise ConfigError(f"--bounds {expr!r}: expected key=lo:hi, e.g. kp=-20:-0.1") from None
        if not (math.isfinite(a) and math.isfinite(b)) or a == b or a * b <= 0:
            raise ConfigError(
                f"--bounds {expr!r}: lo and hi must differ, be finite and have "
                "the same sign (the search is in log |gain|)"
            )
        out[resolve_key(key)] = (min(a, b), max(a, b))
    return out


def _box(params, key: str, user: tuple[float, float] | None) -> tuple[float, float, float]:
    """``(sign, log_lo, log_hi)`` of the search over ``log10(|value|)``."""
    from dataclasses import fields

    bname, _, fname = key.partition(".")
    blk = getattr(params, bname)
    meta: Mapping[str, Any] = {f.name: f.metadata for f in fields(blk)}[fname] or {}
    default = getattr(blk, fname)
    if isinstance(default, bool) or not isinstance(default, (int, float)):
        raise ConfigError(f"tune: {key} is not a number")
    if user is not None:
        sign = math.copysign(1.0, user[0])
        lo, hi = sorted((math.log10(abs(user[0])), math.log10(abs(user[1]))))
    else:
        if default == 0:
            raise ConfigError(f"tune: {key} defaults to 0; give --bounds {key}=lo:hi")
        sign = math.copysign(1.0, default)
        c = math.log10(abs(default))
        lo, hi = c - SPAN_DECADES, c + SPAN_DECADES
    # clip to the allowed range of the parameter, in |value| on the side of the sign
    plo, phi = meta.get("lo"), meta.get("hi")
    mag_hi = phi if sign > 0 else (-plo if plo is not None else None)
    mag_lo = plo if sign > 0 else (-phi if phi is not None else None)
    if mag_hi is not None:
        if mag_hi <= 0:
            raise ConfigError(f"tune: {key} cannot take the sign of its default")
        hi = min(hi, math.log10(mag_hi))
    if mag_lo is not None and mag_lo > 0:
        lo = max(lo, math.log10(mag_lo))
    if not lo < hi:
        raise ConfigError(f"tune: empty search range for {key}")
    return sign, lo, hi


def tune(
    scenario: str,
    keys: Sequence[str],
    out_dir: str | Path,
    executor,
    *,
    objective: str = "mae",
    energy_weight: float = DEFAULT_ENERGY_WEIGHT,
    budget: int = 60,
    n_seeds: int = 2,
    seed_base: int = 0,
    base: dict[str, Any] | None = None,
    duration_s: float | None = None,
    bounds: dict[str, tuple[float, float]] | None = None,
    resume: bool = False,
    progress: Callable[[int, int, int, int], None] | None = None,
) -> dict[str, Any]:
    """Tune ``keys`` of ``scenario``; write ``tune.json``; return its content."""
    from scipy.optimize import minimize

    from sandbox.tasks import get

    if objective not in OBJECTIVES:
        raise ConfigError(f"--objective {objective!r}: choose from {', '.join(OBJECTIVES)}")
    if not (math.isfinite(energy_weight) and energy_weight >= 0):
        raise ConfigError(f"--energy-weight {energy_weight}: must be >= 0")
    keys = [resolve_key(k) for k in keys]
    if not keys or len(set(keys)) != len(keys):
        raise ConfigError("tune: --params needs one or more distinct keys, e.g. kp,ki")
    if n_seeds < 1:
        raise ConfigError(f"--seeds {n_seeds}: need at least 1")
    max_evals = budget // n_seeds
    if max_evals < 1:
        raise ConfigError(f"--budget {budget}: too small for one evaluation of {n_seeds} seeds")
    module = get(scenario)
    params = with_base(module.default_params(), base, keys + list(bounds or {}), "tune")
    boxes = [_box(params, k, (bounds or {}).get(k)) for k in keys]
    defaults = [value_of(params, k) for k in keys]

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table = ResultTable(out / "results.csv", leading_columns(keys), resume=resume)
    cached: dict[str, dict[str, Any]] = {}
    if resume:
        from sandbox.sweep.sweep import read_results

        cached = {str(r["run_id"]): r for r in read_results(table.path)}
    evals: list[dict[str, Any]] = []
    memo: dict[tuple[float, ...], float] = {}
    runs_used = 0

    def to_values(x: Sequence[float] | np.ndarray) -> dict[str, float]:
        v = {}
        for k, xi, (sign, lo, hi) in zip(keys, x, boxes, strict=True):
            v[k] = float(sign * 10.0 ** float(np.clip(xi, lo, hi)))
        return v

    def score(row: dict[str, Any]) -> float:
        if row.get("status") != "ok":
            return PENALTY
        mae = row.get("mae_mm")
        val = mae if isinstance(mae, (int, float)) else math.nan
        if objective == "mae+energy":
            e = row.get("energy_j")
            val = val + energy_weight * (e if isinstance(e, (int, float)) else math.nan)
        return float(val) if math.isfinite(val) else PENALTY

    def evaluate_many(points: list[dict[str, float]]) -> list[float]:
        nonlocal runs_used
        tasks: list[RunTask] = []
        for values in points:
            e = len(evals) + len(tasks) // n_seeds
            for s in range(seed_base, seed_base + n_seeds):
                rid = make_run_id(e * n_seeds + s - seed_base, values, s, prefix="eval")
                tasks.append(
                    RunTask(
                        scenario,
                        rid,
                        e * n_seeds + s - seed_base,
                        s,
                        values=dict(values),
                        base=dict(base or {}),
                        duration_s=duration_s,
                    )
                )
        todo = [t for t in tasks if t.run_id not in cached]
        rows = {t.run_id: cached[t.run_id] for t in tasks if t.run_id in cached}
        for row in executor.map_unordered(execute_run, todo):
            table.append(row)
            rows[row["run_id"]] = row
            if progress is not None:
                progress(table.n_ok + table.n_failed, table.n_failed, budget, 0)
        runs_used += len(tasks)
        scores = []
        for j, values in enumerate(points):
            rs = [rows[t.run_id] for t in tasks[j * n_seeds : (j + 1) * n_seeds]]
            sc = float(np.mean([score(r) for r in rs]))
            ok = [r for r in rs if r.get("status") == "ok"]
            evals.append(
                dict(
                    values=values,
                    objective=sc,
                    mae_mm=_mean(r.get("mae_mm") for r in ok),
                    energy_j=_mean(r.get("energy_j") for r in ok),
                    failed=len(rs) - len(ok),
                )
            )
            scores.append(sc)
            memo[_memo_key(values)] = sc
        return scores

    # 1. the defaults
    evaluate_many([dict(zip(keys, map(float, defaults), strict=True))])
    # 2. coarse grid, 3 points per key, if it leaves at least as much for the refinement
    n_grid = 3 ** len(keys)
    if 1 + 2 * n_grid <= max_evals:
        axes = [np.linspace(lo, hi, 3) for _, lo, hi in boxes]
        evaluate_many([to_values(x) for x in itertools.product(*axes)])
    # 3. Nelder-Mead on log10 |gain| from the best so far
    left = max_evals - len(evals)
    if left > 0:
        best = min(evals, key=lambda e: e["objective"])
        x0 = np.array(
            [
                float(np.clip(math.log10(abs(best["values"][k])), lo, hi))
                for k, (_, lo, hi) in zip(keys, boxes, strict=True)
            ]
        )
        step = 0.3
        simplex = [x0] + [
            x0 + step * np.eye(len(keys))[i] * (1 if x0[i] + step <= hi else -1)
            for i, (_, lo, hi) in enumerate(boxes)
        ]

        def f(x: np.ndarray) -> float:
            values = to_values(x)
            seen = memo.get(_memo_key(values))
            if seen is not None:  # Nelder-Mead starts at x0, already evaluated: no new run
                return seen
            if len(evals) >= max_evals:
                raise _BudgetExhausted
            return evaluate_many([values])[0]

        try:
            minimize(
                f,
                x0,
                method="Nelder-Mead",
                bounds=[(lo, hi) for _, lo, hi in boxes],
                options=dict(
                    maxfev=left, initial_simplex=np.array(simplex), xatol=0.02, fatol=1e-4
                ),
            )
        except _BudgetExhausted:
            pass
    before = evals[0]
    after = min(evals, key=lambda e: e["objective"])
    result = dict(
        scenario=scenario,
        keys=keys,
        objective=objective,
        energy_weight=energy_weight if objective == "mae+energy" else None,
        seeds=list(range(seed_base, seed_base + n_seeds)),
        budget_runs=budget,
        runs_used=runs_used,
        evaluations_used=len(evals),
        bounds={
            k: sorted([sign * 10**lo, sign * 10**hi])
            for k, (sign, lo, hi) in zip(keys, boxes, strict=True)
        },
        before=dict(before),
        after=dict(after),
        improvement=(before["objective"] - after["objective"]),
        evaluations=evals,
    )
    (out / "tune.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


def _memo_key(values: dict[str, float]) -> tuple[float, ...]:
    return tuple(float(f"{v:.10g}") for v in values.values())


def _mean(values) -> float | None:
    a = [v for v in values if isinstance(v, (int, float)) and math.isfinite(v)]
    return float(np.mean(a)) if a else None
