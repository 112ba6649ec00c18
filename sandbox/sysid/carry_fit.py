"""The carry's two unsourced figures from a recorded run (issue 27 item 5).

After the dispense's release the liquid marble is free: its drag (``liquid.beta``) slows it and
the FM's Cheerios attraction (``capillary.scale`` times the Vella-Mahadevan law, the bond's
strength: the pull-off is the same law at contact) draws it after the FM. Along the channel::

    m2 x2'' = -c2 f(Re) x2' - scale F(x2 - x1),   c2 = 6 pi beta R2 mu

with ``F`` the law (:func:`sandbox.world.capillary_law.cheerios_force_n`, positive = attracting),
``f`` the run's drag law and ``x1`` the FM's logged path (monotone cubic through the log). The
fit replays this from the release (the first detach at or after the dispense, ``metrics.json``)
to the first re-attach (less ``END_MARGIN_S``) or the run's end, with the release position and
speed free, and estimates ``log beta`` and ``log scale`` by least squares on the liquid
marble's measured positions (or, for a check on a simulated run, the true ones, whose residuals
are model error only: their intervals mean nothing).
Intervals: ``s^2 (J^T J)^-1`` with the residual variance ``s^2``, 95 % ``exp(log p +- 1.96 se)``.

The coasting right after the release sets ``c2 / m2`` (``beta``); the creep back towards the FM
sets ``scale F / c2`` (so ``scale``). A run whose liquid marble is drawn back within a few
frames (the default plant: 0.26 s) has too little of either; the fit then warns through its
wide intervals. Other forces on the liquid marble (walls, surface flow, a magnet's pull) are not
in the model: the fit refuses a run with walls or surface flow on.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.optimize import least_squares

from sandbox.errors import ConfigError, SandboxError
from sandbox.params import Params, load_file, override
from sandbox.physics import capillary_length_m, drag_correction, reynolds_number
from sandbox.world.capillary_law import cheerios_force_n, sigma

KEYS = ("liquid.beta", "capillary.scale")
#: frames where the liquid marble is closer to the FM than this many capillary lengths (surface
#: gap) are left out: its last fall into contact amplifies any error of the FM's interpolated
#: path (to 0.4 mm with the planted values, against 0.05 mm outside 3 Lc)
MIN_GAP_LC = 3.0
#: the starting grid of (beta, scale) factors on the base values: the fit is not convex (a
#: liquid marble coasting too far falls into the FM)
GRID = (0.25, 0.5, 1.0, 2.0, 4.0)
Z95 = 1.959963984540054


def _column(rows: list[dict[str, str]], name: str) -> np.ndarray:
    return np.array([float(r[name]) if r.get(name, "") not in ("", None) else math.nan
                     for r in rows])


def load_carry(
    run_dir: str | Path, overrides: dict[str, Any] | None = None, truth: bool = False
) -> dict[str, Any]:
    """The pieces of a carry run the fit needs (params, the two marbles' paths, the release):
    the measured positions, or (``truth``, a simulated run) the true ones."""
    import csv

    d = Path(run_dir)
    for f in ("params.json", "log.csv", "metrics.json"):
        if not (d / f).is_file():
            raise ConfigError(f"fit: {d} has no {f}")
    flat = {k: v for k, v in load_file(d / "params.json").items() if not k.startswith("__")}
    flat.update(overrides or {})
    from sandbox.tasks import get

    try:
        params = override(get("carry").default_params(), flat)
    except SandboxError as e:
        raise ConfigError(f"fit: {d / 'params.json'} is not a carry run's: {e}") from None
    if params.walls.enabled or params.flow.speed_std_m_s > 0.0:
        raise ConfigError(
            "fit: the carry fit models drag and the pair's attraction only: walls.enabled and "
            "flow.speed_std_m_s > 0 are not in it"
        )
    with open(d / "log.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    t = _column(rows, "t_s")
    if truth and not np.isfinite(_column(rows, "x1_true_m")).any():
        raise ConfigError(f"fit: {d / 'log.csv'} has no true positions (a rig log)")
    use = "true" if truth else "meas"
    x1, x2 = _column(rows, f"x0_{use}_m"), _column(rows, f"x1_{use}_m")
    m = json.loads((d / "metrics.json").read_text())
    t_disp = float(m.get("dispense_at_s", math.nan))
    ev = m.get("events", [])
    rel = next((e for e in ev if e.get("kind") == "detach" and e["t"] >= t_disp), None)
    if rel is None:
        raise ConfigError(f"fit: {d} has no release (no detach after the dispense at {t_disp} s)")
    again = [e["t"] for e in ev if e.get("kind") == "attach" and e["t"] > rel["t"]]
    t_end = again[0] if again else float(t[-1])
    return {"params": params, "t": t, "x_fm": x1, "x_lm": x2, "t_release": float(rel["t"]),
            "t_end": t_end, "columns": use, "path": d}


def _replay(theta: np.ndarray, data: dict[str, Any], t_obs: np.ndarray) -> np.ndarray:
    """The liquid marble's position at ``t_obs`` from ``theta = (log beta, log scale, x0, v0)``.

    RK4 at the run's physics step (a last short step onto each observation)."""
    p: Params = data["params"]
    lq, mk, ch = p.liquid, p.marble, p.channel
    beta, scale = math.exp(theta[0]), math.exp(theta[1])
    r2 = (3.0 * lq.volume_m3 / (4.0 * math.pi)) ** (1.0 / 3.0)
    r1 = mk.radius_m
    m2 = lq.density_kg_m3 * lq.volume_m3
    c0 = 6.0 * math.pi * beta * r2 * lq.viscosity_pa_s
    lc = capillary_length_m(ch.surface_tension_n_m, ch.water_density_kg_m3)
    rho = ch.water_density_kg_m3
    s1 = sigma(mk.density_kg_m3 / rho, mk.contact_angle_deg)
    s2 = sigma(lq.density_kg_m3 / rho, lq.contact_angle_deg)
    law, cut = p.drag.law, p.capillary.cutoff_m
    fm_path = data["fm_path"]

    def acc(t_s: float, x: float, v: float) -> float:
        d = x - float(fm_path(t_s))
        f = 0.0
        if r1 + r2 * 0.5 < abs(d) < cut:
            f = scale * cheerios_force_n(abs(d), r1, r2, s1, s2, ch.surface_tension_n_m, lc)
        c = c0 * drag_correction(law, reynolds_number(v, r2, lq.viscosity_pa_s, rho))
        return (-c * v - math.copysign(f, d)) / m2

    x, v, t = float(theta[2]), float(theta[3]), data["t_release"]
    h = p.sim.dt_s
    out = np.empty(len(t_obs))
    for i, to in enumerate(t_obs):
        while t < to - 1e-12:
            dt = min(h, to - t)
            k1x, k1v = v, acc(t, x, v)
            k2x, k2v = v + 0.5 * dt * k1v, acc(t + 0.5 * dt, x + 0.5 * dt * k1x, v + 0.5 * dt * k1v)
            k3x, k3v = v + 0.5 * dt * k2v, acc(t + 0.5 * dt, x + 0.5 * dt * k2x, v + 0.5 * dt * k2v)
            k4x, k4v = v + dt * k3v, acc(t + dt, x + dt * k3x, v + dt * k3v)
            x += dt * (k1x + 2 * k2x + 2 * k3x + k4x) / 6.0
            v += dt * (k1v + 2 * k2v + 2 * k3v + k4v) / 6.0
            t += dt
        out[i] = x
    return out


def fit_carry(data: dict[str, Any]) -> dict[str, Any]:
    """Estimate ``liquid.beta`` and ``capillary.scale`` from the release on (module doc)."""
    t, x_fm, x_lm = data["t"], data["x_fm"], data["x_lm"]
    ok = np.isfinite(t) & np.isfinite(x_fm)
    data["fm_path"] = PchipInterpolator(t[ok], x_fm[ok], extrapolate=True)
    p: Params = data["params"]
    r_sum = p.marble.radius_m + (3.0 * p.liquid.volume_m3 / (4.0 * math.pi)) ** (1.0 / 3.0)
    lc = capillary_length_m(p.channel.surface_tension_n_m, p.channel.water_density_kg_m3)
    far = np.abs(x_lm - x_fm) - r_sum >= MIN_GAP_LC * lc
    sel = (t > data["t_release"]) & (t <= data["t_end"]) & np.isfinite(x_lm)
    if sel.any():  # up to the first frame it comes that close (not again later)
        idx = np.flatnonzero(sel)
        near = idx[~far[idx]]
        near = near[t[near] > t[idx[0]] + 0.2]  # not the release itself, at contact
        if near.size:
            sel &= t < t[near[0]]
    t_obs, y = t[sel], x_lm[sel]
    if len(t_obs) < 8:
        raise ConfigError(
            f"fit: {data['path']}: only {len(t_obs)} frames of the liquid marble between its "
            "release and its re-attach (at least 8 are needed)"
        )
    # the release state from the first two frames after it
    v0 = float((y[1] - y[0]) / (t_obs[1] - t_obs[0]))
    x0 = float(y[0] - v0 * (t_obs[0] - data["t_release"]))
    lb, ls = math.log(p.liquid.beta), math.log(max(p.capillary.scale, 1e-6))

    def res(th: np.ndarray) -> np.ndarray:
        return (_replay(th, data, t_obs) - y) * 1e3  # mm: a well-scaled problem

    grid = [np.array([lb + math.log(a), ls + math.log(b), x0, v0]) for a in GRID for b in GRID]
    theta0 = min(grid, key=lambda th: float(np.sum(res(th) ** 2)))

    scale = np.array([1.0, 1.0, 1e-3, 1e-2])
    sol = least_squares(res, theta0, x_scale=scale, diff_step=1e-6, xtol=1e-12, ftol=1e-12,
                        gtol=1e-12, max_nfev=200)
    r, J = sol.fun, sol.jac
    dof = max(len(r) - len(theta0), 1)
    s2 = float(np.sum(r * r)) / dof
    try:
        cov = np.linalg.inv(J.T @ J) * s2
    except np.linalg.LinAlgError:
        cov = np.full((4, 4), np.inf)
    out: dict[str, Any] = {"keys": list(KEYS), "estimate": {}, "se_log": {}, "ci95": {},
                           "base": {"liquid.beta": p.liquid.beta,
                                    "capillary.scale": p.capillary.scale},
                           "release_x_m": float(sol.x[2]), "release_speed_m_s": float(sol.x[3]),
                           "n_frames": int(len(t_obs)), "columns": data["columns"],
                           "residual_rms_m": float(math.sqrt(np.mean(r * r))) * 1e-3,
                           "window_s": [data["t_release"], float(t_obs[-1])], "warnings": []}
    for i, k in enumerate(KEYS):
        se = float(math.sqrt(cov[i, i])) if np.isfinite(cov[i, i]) else math.inf
        est = math.exp(sol.x[i])
        out["estimate"][k] = est
        out["se_log"][k] = se
        out["ci95"][k] = [math.exp(sol.x[i] - Z95 * se), math.exp(sol.x[i] + Z95 * se)]
        if not se < 0.2:
            out["warnings"].append(
                f"{k} is poorly identified by this release (relative se {se:.2g}): the liquid "
                "marble's free motion after it is too short"
            )
    return out


def fitted_toml(res: dict[str, Any], run: str) -> str:
    """``fitted.toml`` of a carry fit (usable with ``--config``)."""
    lines = [f"# written by `sandbox fit` from the carry run {run} (its release, issue 27)"]
    for k in KEYS:
        b, _, f = k.partition(".")
        lo, hi = res["ci95"][k]
        lines.append(f"\n[{b}]")
        lines.append(f"{f} = {res['estimate'][k]!r}  # 95 % [{lo:.6g}, {hi:.6g}]")
    return "\n".join(lines) + "\n"
