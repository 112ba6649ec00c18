"""Tracking, actuator and energy metrics of a run, computed from the log rows.

Every function takes the rows as a list of dicts (the loop's rows) or as columns: a mapping
of column name to a 1-D float array of one value per row (booleans 0/1; the live viewer's
running copy of the log, :class:`sandbox.view.live.LiveMetrics`). Both give the same bits:
the columnar path only skips making the arrays from dicts.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from typing import Any, TypeAlias

import numpy as np

Rows: TypeAlias = Sequence[dict[str, Any]] | Mapping[str, np.ndarray]
"""A run's log rows: one dict per tick, or one array per column (same length)."""


def _n_rows(rows: Rows) -> int:
    if isinstance(rows, Mapping):
        return len(rows["t_s"]) if "t_s" in rows else len(next(iter(rows.values()), ()))
    return len(rows)


def _keys(rows: Rows) -> list[str]:
    """The log's columns (the first row's keys), [] without rows."""
    if isinstance(rows, Mapping):
        return list(rows) if _n_rows(rows) else []
    return list(rows[0]) if rows else []


def column(rows: Rows, key: str) -> np.ndarray:
    """One log column as a float array (NaN where missing)."""
    if isinstance(rows, Mapping):
        if key in rows:
            return np.array(rows[key], dtype=float)
        return np.full(_n_rows(rows), math.nan)
    return np.array([float(r.get(key, math.nan)) for r in rows], dtype=float)


def cell_float(v: Any) -> float:
    """A ``log.csv`` cell read back as a float: NaN where it is empty, missing (None) or not
    a number."""
    try:
        return float(v) if v not in ("", None) else math.nan
    except ValueError:
        return math.nan


def _flag(rows: Rows, key: str) -> np.ndarray:
    """A boolean log column (``supervised``, ``saturated``), False where missing."""
    if isinstance(rows, Mapping):
        if key not in rows:
            return np.zeros(_n_rows(rows), dtype=bool)
        return np.asarray(rows[key], dtype=float) != 0
    return np.array([bool(r.get(key, False)) for r in rows], dtype=bool)


def tracking(rows: Rows, controlled: Sequence[int], skip_s: float = 0.0):
    """MAE, RMSE and max |error| in mm over the controlled marbles, and per marble.

    The error is the true position minus the desired one where the plant knows the truth
    (simulation), else the measured position (the rig, and the paper's own figures).
    Ticks before ``skip_s`` are left out (start-up transient), and so are ticks without a
    valid error and ticks on which task logic replaced the controller (``supervised``: the
    dispense of ``carry``, the press of ``extract``), where there is nothing to track.
    """
    t = column(rows, "t_s")
    sup = _flag(rows, "supervised")
    keep = (t >= skip_s) & ~sup
    per: dict[str, dict[str, float]] = {}
    errs = []
    for i in controlled:
        e = column(rows, f"err{i}_m")[keep]
        e = e[np.isfinite(e)]
        errs.append(e)
        per[str(i)] = _stats(e)
        em = (column(rows, f"x{i}_meas_m") - column(rows, f"xd{i}_m"))[keep]
        em = em[np.isfinite(em)]
        per[str(i)]["mae_measured_mm"] = float(np.mean(np.abs(em)) * 1e3) if em.size else math.nan
    allerr = np.concatenate(errs) if errs else np.zeros(0)
    return _stats(allerr), per


def _stats(e: np.ndarray) -> dict[str, float]:
    if e.size == 0:
        return {"mae_mm": math.nan, "rmse_mm": math.nan, "max_error_mm": math.nan}
    return {
        "mae_mm": float(np.mean(np.abs(e)) * 1e3),
        "rmse_mm": float(np.sqrt(np.mean(e * e)) * 1e3),
        "max_error_mm": float(np.max(np.abs(e)) * 1e3),
    }




def percentiles(v: np.ndarray, ps: Sequence[float]) -> list[Any]:
    """``np.percentile(v, ps, axis=0)`` (its default ``linear`` method) for finite ``v``, the
    same bits, without its ``np.unique`` call, which imports ``numpy.ma`` (45 ms: 8 % of a
    whole ``sandbox run setup1`` process).

    Parameters
    ----------
    v : (T,) or (T, M) array
        Finite values; the percentiles are taken over axis 0.
    ps : sequence of float
        Percentiles in [0, 100].

    Returns
    -------
    list
        One value (a NumPy scalar for 1-D ``v``) or (M,) array per percentile.
    """
    s = np.sort(v, axis=0)
    n = s.shape[0]
    out = []
    for p in ps:
        vi = (n - 1) * (p / 100)  # numpy's virtual index for "linear": (n - 1) q
        if vi >= n - 1:  # numpy takes the last value and its gamma from the index -1
            lo = hi = n - 1
            g = vi - -1.0
        else:
            lo = math.floor(vi)
            hi = lo + 1
            g = vi - lo
        a, b = s[lo], s[hi]
        d = b - a
        # numpy's _lerp: a + d t, or b - d (1 - t) from t = 0.5 on
        out.append(b - d * (1 - g) if g >= 0.5 else a + d * g)
    return out


def actuator_ranges(rows: Rows) -> dict[str, dict[str, float]]:
    """``{"coil_current_a": {"min": .., "max": .., "p2": .., "p98": ..}, ...}``.

    From the *commanded* values (what the controller asked for, as the paper plots). ``p2``
    and ``p98`` are the 2nd and 98th percentiles: the range the actuator "mostly" covers, as
    the paper describes Setup 2's angle, without the odd saturated tick.
    """
    out: dict[str, dict[str, float]] = {}
    for key in _keys(rows):
        if key.startswith("cmd_"):
            v = column(rows, key)
            v = v[np.isfinite(v)]
            if v.size:
                p2, p98 = percentiles(v, (2.0, 98.0))
                out[key[4:]] = {
                    "min": float(v.min()),
                    "max": float(v.max()),
                    "p2": float(p2),
                    "p98": float(p98),
                }
    return out


def energy_from_rows(
    rows: Rows, resistance_ohm: float, hold_w: float, move_j_per_deg: float
) -> dict[str, float]:
    """Energy estimate from the actual actuator values at the tick rate, in J.

    Coil: ``I^2 R dt``; each servo: ``hold_w dt + move_j_per_deg |d angle|``. Used on the rig;
    the simulated world integrates the same model at every physics step.
    """
    t = column(rows, "t_s")
    dt = np.diff(t, prepend=t[0]) if t.size else t
    out: dict[str, float] = {}
    keys = _keys(rows)
    if "act_coil_current_a" in keys:
        i = column(rows, "act_coil_current_a")
        out["coil"] = float(np.nansum(i * i * resistance_ohm * dt))
    for key in keys:
        m = re.match(r"act_(magnet\d+)_angle_deg", key)
        if m:
            a = column(rows, key)
            out[m.group(1)] = float(
                np.nansum(hold_w * dt)
                + move_j_per_deg * np.nansum(np.abs(np.diff(a, prepend=a[0])))
            )
    out["total"] = float(sum(out.values()))
    return out


def saturated_fraction(rows: Rows) -> float:
    """Fraction of the controlled ticks on which the actuation map saturated."""
    sat = _flag(rows, "saturated")[~_flag(rows, "supervised")]
    return float(np.mean(sat)) if sat.size else math.nan
