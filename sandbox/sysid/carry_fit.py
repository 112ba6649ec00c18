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
Intervals (:func:`carry_covariance`), two parts added in quadrature: the noise, through a
Newey-West sandwich of the residuals (Bartlett weights over a bandwidth set by their lag-1
autocorrelation, Andrews' AR(1) rule: correlated residuals widen it, white ones leave it at
``s^2 (J^T J)^-1``); and the camera's systematic error of the gap between the two marbles
(``position_bias_m``, the standard deviation of a constant offset of the liquid marble's
measured position against the FM's), propagated through the fit's sensitivity to it. 95 %
``exp(log p +- t se)``, Student's ``t`` on the residuals' degrees of freedom. Why the second
part: on rendered frames the residuals are white (lag 1-10 autocorrelation within +-0.15) and
7 um small, but the rig tracker puts the dark FM 56 um off at the magnet (it rests there
after the release) and the light liquid marble 1 um off, and an offset of the gap is nearly a
change of ``scale`` (the law falls off as ``exp(-d / Lc)``): 2.4 % in ``scale`` for those 56
um, 20 white-noise standard errors, which no residual shows. See docs/calibration.md
("The carry fit's intervals").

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
from scipy.stats import t as student_t

from sandbox.errors import ConfigError, SandboxError
from sandbox.params import Params, load_file, override
from sandbox.physics import (
    capillary_length_m,
    drag_coefficient_n_s_per_m,
    drag_correction,
    reynolds_number,
    sphere_radius_m,
)
from sandbox.world.capillary_law import cheerios_force_n, sigma

KEYS = ("liquid.beta", "capillary.scale")
#: frames where the liquid marble is closer to the FM than this many capillary lengths (surface
#: gap) are left out: its last fall into contact amplifies any error of the FM's interpolated
#: path (to 0.4 mm with the planted values, against 0.05 mm outside 3 Lc)
MIN_GAP_LC = 3.0
#: the starting grid of (beta, scale) factors on the base values: the fit is not convex (a
#: liquid marble coasting too far falls into the FM)
GRID = (0.25, 0.5, 1.0, 2.0, 4.0)
#: the camera's systematic error of the gap (m, 1 sigma) by ``camera.model``: the ideal camera's
#: error is zero-mean noise (quantisation dithered by it); the rendered camera's is the rig
#: tracker's, measured on the carry run's rendered frames (seed 0, planted beta 3, scale 0.8;
#: measured minus true positions, the latency taken out): the FM -56 um at the magnet (-23 um
#: in contact), the liquid marble +1 um free (+15 um in contact), so 60 um. A rig log's
#: ``params.json`` says ``ideal``: give the rig camera's own figure (``position_bias_m``).
POSITION_BIAS_M = {"ideal": 0.0, "rendered": 60e-6}
#: relative step of the FM path's offset for the sensitivity to it, m
BIAS_STEP_M = 1e-5


def _column(rows: list[dict[str, str]], name: str, path: Path) -> np.ndarray:
    """Column ``name`` of the log's ``rows`` as floats (an empty or missing cell: NaN); a cell
    that is not a number is a :class:`ConfigError` naming the file, the column and the row."""
    out = np.full(len(rows), math.nan)
    for i, r in enumerate(rows):
        cell = r.get(name)
        if cell in ("", None):
            continue
        try:
            out[i] = float(cell)
        except (TypeError, ValueError):  # a list: extra cells of a short header's row
            raise ConfigError(f"fit: {path}: column {name}, row {i + 1} (line {i + 2}): "
                              f"{str(cell)[:40]!r} is not a number") from None
    return out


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
    log = d / "log.csv"
    t = _column(rows, "t_s", log)
    if truth and not np.isfinite(_column(rows, "x1_true_m", log)).any():
        raise ConfigError(f"fit: {log} has no true positions (a rig log)")
    use = "true" if truth else "meas"
    x1, x2 = _column(rows, f"x0_{use}_m", log), _column(rows, f"x1_{use}_m", log)
    try:
        m = json.loads((d / "metrics.json").read_text())
    except ValueError as e:
        raise ConfigError(f"fit: {d / 'metrics.json'}: not JSON ({e})") from None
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
    r2 = sphere_radius_m(lq.volume_m3)
    r1 = mk.radius_m
    m2 = lq.density_kg_m3 * lq.volume_m3
    c0 = drag_coefficient_n_s_per_m(beta, r2, lq.viscosity_pa_s)
    lc = capillary_length_m(ch.surface_tension_n_m, ch.water_density_kg_m3)
    rho = ch.water_density_kg_m3
    s1 = sigma(mk.density_kg_m3 / rho, mk.contact_angle_deg)
    s2 = sigma(lq.density_kg_m3 / rho, lq.contact_angle_deg)
    law, cut = p.drag.law, p.capillary.cutoff_m
    # the step grid depends on the observation times only: the FM's path at every stage time
    # (step start, middle, end) is read once per grid, not at every stage of every replay
    h = p.sim.dt_s
    key = (t_obs.tobytes(), float(data["t_release"]), h)
    cached = data.get("_steps")
    if cached is None or cached[0] != key:
        steps, t = [], data["t_release"]
        for to in t_obs:
            while t < to - 1e-12:
                dt = min(h, to - t)
                steps.append((t, dt))
                t += dt
            steps.append((math.nan, -1.0))  # an observation
        tt = np.array([(a, a + 0.5 * b, a + b) for a, b in steps if b > 0.0]).reshape(-1, 3)
        fm = data["fm_path"](tt.ravel()).reshape(-1, 3) if len(tt) else np.zeros((0, 3))
        cached = data["_steps"] = (key, [b for _, b in steps], fm.tolist())
    dts, fm = cached[1], cached[2]
    off = float(data.get("fm_offset_m", 0.0))

    def acc(x_fm: float, x: float, v: float) -> float:
        d = x - x_fm - off
        f = 0.0
        if r1 + r2 * 0.5 < abs(d) < cut:
            f = scale * cheerios_force_n(abs(d), r1, r2, s1, s2, ch.surface_tension_n_m, lc)
        c = c0 * drag_correction(law, reynolds_number(v, r2, lq.viscosity_pa_s, rho))
        return (-c * v - math.copysign(f, d)) / m2

    x, v = float(theta[2]), float(theta[3])
    out = np.empty(len(t_obs))
    i = j = 0
    for dt in dts:
        if dt < 0.0:
            out[i] = x
            i += 1
            continue
        f0, fh, f1 = fm[j]
        j += 1
        k1x, k1v = v, acc(f0, x, v)
        k2x, k2v = v + 0.5 * dt * k1v, acc(fh, x + 0.5 * dt * k1x, v + 0.5 * dt * k1v)
        k3x, k3v = v + 0.5 * dt * k2v, acc(fh, x + 0.5 * dt * k2x, v + 0.5 * dt * k2v)
        k4x, k4v = v + dt * k3v, acc(f1, x + dt * k3x, v + dt * k3v)
        x += dt * (k1x + 2 * k2x + 2 * k3x + k4x) / 6.0
        v += dt * (k1v + 2 * k2v + 2 * k3v + k4v) / 6.0
    return out


def andrews_bandwidth(r: np.ndarray) -> tuple[int, float]:
    """Newey-West bandwidth (frames) from the residuals' lag-1 autocorrelation ``rho``
    (Andrews 1991, Bartlett kernel, AR(1) plug-in: ``1.1447 (a n)^(1/3)``,
    ``a = 4 rho^2 / ((1 - rho)^2 (1 + rho)^2)``), at most ``n / 4``; and ``rho``."""
    n = len(r)
    rc = r - r.mean()
    den = float(np.dot(rc, rc))
    rho = float(np.dot(rc[1:], rc[:-1]) / den) if den > 0 and n > 2 else 0.0
    rho = min(max(rho, -0.97), 0.97)
    a = 4.0 * rho * rho / ((1.0 - rho) ** 2 * (1.0 + rho) ** 2)
    return int(min(math.ceil(1.1447 * (a * n) ** (1.0 / 3.0)), n // 4)), rho


def carry_covariance(
    J: np.ndarray, r: np.ndarray, dr_db: np.ndarray, bias_m: float
) -> dict[str, Any]:
    """The carry fit's covariance (in the units of ``J``'s columns; module doc).

    ``J``: the residuals' Jacobian (n x p) at the optimum, ``r`` the residuals, ``dr_db`` the
    residuals' change per metre of a constant offset of the gap, ``bias_m`` that offset's
    standard deviation (m). Returns ``cov`` (noise + bias), its parts ``noise`` (the
    white-noise covariance, each parameter's variance raised to the Newey-West one where that
    is larger: Bartlett weights ``1 - l / (b + 1)``, small-sample factor ``n / (n - p)``), ``bias``
    (``sens sens^T bias_m^2`` with ``sens = -(J^T J)^-1 J^T dr_db``, how the estimates move
    per metre of offset) and ``white`` (``s^2 (J^T J)^-1``), ``sens``, the bandwidth ``b``, the
    lag-1 autocorrelation, the autocorrelation at lags 1-10 and the degrees of freedom."""
    n, k = J.shape
    dof = max(n - k, 1)
    bread = np.linalg.pinv(J.T @ J)
    b, rho = andrews_bandwidth(r)
    g = J * r[:, None]
    meat = g.T @ g
    for lag in range(1, b + 1):
        c = g[lag:].T @ g[:-lag]
        meat = meat + (1.0 - lag / (b + 1.0)) * (c + c.T)
    nw = bread @ meat @ bread * (n / dof)
    white = bread * float(np.dot(r, r)) / dof
    # Newey-West only widens: white residuals' sample autocorrelations (sd 1/sqrt(n), 0.09 at
    # 130 frames) are as often negative, and would narrow it by noise
    d = np.sqrt(np.maximum(1.0, np.divide(np.diag(nw), np.diag(white),
                                          out=np.ones(k), where=np.diag(white) > 0)))
    noise = white * np.outer(d, d)
    sens = -(bread @ (J.T @ dr_db))
    bias = np.outer(sens, sens) * bias_m * bias_m
    rc = r - r.mean()
    den = float(np.dot(rc, rc)) or 1.0
    acf = [float(np.dot(rc[lag:], rc[:-lag]) / den) for lag in range(1, min(11, n))]
    return {"cov": noise + bias, "noise": noise, "bias": bias, "white": white, "nw": nw,
            "sens": sens,
            "bandwidth": b, "rho1": rho, "acf": acf, "dof": dof}


def fit_carry(data: dict[str, Any], position_bias_m: float | None = None) -> dict[str, Any]:
    """Estimate ``liquid.beta`` and ``capillary.scale`` from the release on (module doc).

    ``position_bias_m``: the standard deviation of the camera's constant offset of the gap
    between the marbles, m (None: :data:`POSITION_BIAS_M` of the run's ``camera.model``)."""
    if position_bias_m is not None and not 0.0 <= position_bias_m <= 1e-2:
        raise ConfigError(f"fit: position_bias_m {position_bias_m!r}: allowed 0 .. 0.01 m")
    t, x_fm, x_lm = data["t"], data["x_fm"], data["x_lm"]
    ok = np.isfinite(t) & np.isfinite(x_fm)
    data["fm_path"] = PchipInterpolator(t[ok], x_fm[ok], extrapolate=True)
    p: Params = data["params"]
    r_sum = p.marble.radius_m + sphere_radius_m(p.liquid.volume_m3)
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
    bias_m = POSITION_BIAS_M.get(p.camera.model, 0.0) if position_bias_m is None else float(
        position_bias_m)
    # the residuals' change per metre of an offset of the FM path (the gap shrinks by it)
    data["fm_offset_m"] = BIAS_STEP_M
    dr_db = (res(sol.x) - r) / BIAS_STEP_M
    data["fm_offset_m"] = 0.0
    cv = carry_covariance(J, r, dr_db, bias_m)
    cov, dof = cv["cov"], cv["dof"]
    tq = float(student_t.ppf(0.975, dof))
    out: dict[str, Any] = {"keys": list(KEYS), "estimate": {}, "se_log": {}, "ci95": {},
                           "base": {"liquid.beta": p.liquid.beta,
                                    "capillary.scale": p.capillary.scale},
                           "release_x_m": float(sol.x[2]), "release_speed_m_s": float(sol.x[3]),
                           "n_frames": int(len(t_obs)), "columns": data["columns"],
                           "residual_rms_m": float(math.sqrt(np.mean(r * r))) * 1e-3,
                           "window_s": [data["t_release"], float(t_obs[-1])], "warnings": [],
                           "interval": (f"Newey-West over {cv['bandwidth']} frame(s) (lag-1 "
                                        f"autocorrelation {cv['rho1']:+.2f}) + gap offset "
                                        f"{bias_m * 1e6:.3g} um, t({dof}) ({tq:.3f})"),
                           "position_bias_m": bias_m, "t_quantile": tq,
                           "residual_autocorrelation": cv["acf"],
                           "se_log_white": {}, "se_log_noise": {}, "se_log_bias": {},
                           "d_log_per_m_bias": {}}
    for i, k in enumerate(KEYS):
        se = float(math.sqrt(cov[i, i])) if np.isfinite(cov[i, i]) else math.inf
        est = math.exp(sol.x[i])
        out["estimate"][k] = est
        out["se_log"][k] = se
        for name in ("white", "noise", "bias"):
            c = cv[name][i, i]
            out[f"se_log_{name}"][k] = float(math.sqrt(c)) if np.isfinite(c) else math.inf
        out["d_log_per_m_bias"][k] = float(cv["sens"][i])
        out["ci95"][k] = [math.exp(sol.x[i] - tq * se), math.exp(sol.x[i] + tq * se)]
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
