"""Grey-box estimation of plant parameters from logged runs, by segment-wise shooting.

Formulation
-----------
The open-loop plant is unstable (``(dF/dx) / c`` up to 0.8 /s), so a whole run cannot be
replayed from its first state: model and rig part for reasons that are not model errors. Each
run is cut into segments of ``segment_s`` (default 4 s, about three open-loop e-folding
times); every segment starts from its own position and velocity, estimated together with the
plant parameters, and is replayed through the logged actuator values
(:mod:`sandbox.sysid.replay`). The residuals are the measured positions minus the replayed
ones, ``latency_frames`` ticks earlier (the camera delivers old frames). Longer segments carry
more information on drag (a free velocity per short segment soaks it up), shorter ones are
safer against an unstable, mis-modelled plant.

Continuous parameters are estimated in log space (scale-free, positive) with
``scipy.optimize.least_squares`` (trust-region reflective) inside bounds taken from the
parameter's allowed range (and at most a factor 20 from the base value); the Jacobian is by
forward differences, all variants integrated in one vectorised pass. The latency, a whole
number of frames, is profiled: the fit is repeated for each candidate and the lowest cost wins.

Identifiability
---------------
Along the channel ``m x'' = F - c x'`` with ``F = (chi_eff V / mu0)(M^2 g_mm + M k I g_mc)``:
a trajectory determines only ``c / m``, ``chi_eff M^2 / rho`` and ``chi_eff M k / rho``
(``rho`` the density; the volume cancels from ``F / m``). When more keys are asked for than
these combinations can separate, the keys that add no rank are held at their base values
(in the order chi, volume, density, viscosity, moment, k, beta: the first to go are those
that enter only through the products) and the report gives the identifiable combinations.

Uncertainty: the segment sandwich (:func:`segment_sandwich`: residuals may be correlated and
of changing variance within a segment, as a rig's timing jitter makes them; segments are
independent), 95 % intervals ``exp(log p +- t se)`` with Student's ``t`` on ``G - 1`` degrees
of freedom for ``G`` segments; with fewer than ``SANDWICH_MIN_SEGMENTS`` segments the
white-noise ``s^2 (J^T J)^{-1}`` and 1.96, with a warning. Optionally a segment bootstrap
(segments resampled with replacement, refitted).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import t as student_t

from sandbox.errors import ConfigError
from sandbox.params import Params, override, valid_keys, value_of
from sandbox.sysid.replay import (
    LATENCY_KEY,
    PLANT_KEYS,
    PlantScalars,
    Replayer,
    RunData,
)

Z95 = 1.959963984540054
CHI2_95_1 = 3.841458820694124  # 95 % point of chi-square with one degree of freedom
FD_STEP = 1e-6  # relative step of the finite-difference Jacobian (log parameters)
STATE_STEP_M = 1e-7  # position step for the segment states, m
STATE_STEP_M_S = 1e-7  # velocity step, m/s
# held at the base value first when the products cannot be separated
PIN_ORDER = (
    "marble.chi",
    "marble.volume_m3",
    "marble.density_kg_m3",
    "marble.viscosity_pa_s",
    "magnets.moment_a_m2",
    "coil.k_t_per_a",
    "marble.beta",
)
CORR_WARN = 0.98
RIG_LATE_WARN = 0.02  # warn when more than this fraction of a rig run's ticks were late
FRAC_RANGE = 0.75  # the sub-frame delay of a rig log is fitted within +- this, frames
REL_SE_WARN = 0.2
# fewest segments for the segment sandwich (with fewer, or not more than the parameters + 1,
# its variance is too noisy or singular: the white-noise covariance is used, with a warning)
SANDWICH_MIN_SEGMENTS = 6


def resolve_fit_keys(spec: str, params: Params) -> tuple[list[str], bool]:
    """``"beta,k,latency"`` -> (continuous dotted keys, whether latency is profiled).

    Raises UnknownParameterError for an unknown key, ConfigError for a key that does not
    affect the replayed plant.
    """
    from sandbox.sweep.spec import ALIASES, check_keys, resolve_key

    keys: list[str] = []
    latency = False
    valid = valid_keys(params)
    for raw in spec.split(","):
        if not raw.strip():
            continue
        key = resolve_key(raw)
        if key not in valid:  # the near keys of a sweep's unknown key
            check_keys([key], valid, "fit")
        if key == LATENCY_KEY:
            latency = True
            continue
        if key not in PLANT_KEYS:
            short = ", ".join(sorted({k for k, v in ALIASES.items() if v in PLANT_KEYS}))
            raise ConfigError(
                f"fit: {key} does not affect the plant replayed from the log (fit plant keys: "
                f"{short}, latency, or any of {', '.join(PLANT_KEYS)})"
            )
        if key in keys:
            raise ConfigError(f"fit: {key} is named twice in --fit")
        keys.append(key)
    if not keys and not latency:
        raise ConfigError("fit: --fit names no parameter (e.g. --fit beta,moment,k,latency)")
    return keys, latency


# ----------------------------------------------------------------------------- structure


def combinations(params: Params) -> dict[str, float]:
    """The quantities a trajectory determines (besides the actuator and geometry keys).

    ``drag_rate_1_s`` = c / m; ``self_force`` = chi_eff M^2 / rho (A^2 m^4 per kg/m^3);
    ``coil_force`` = chi_eff M k / rho (A m^2 T/A per kg/m^3).
    """
    s = PlantScalars.of(params)
    mk = params.marble
    rho = mk.density_kg_m3
    m = params.magnets.moment_a_m2
    return {
        "drag_rate_1_s": s.drag_n_s_per_m / s.mass_kg,
        "self_force": mk.chi_eff * m * m / rho,
        "coil_force": mk.chi_eff * m * params.coil.k_t_per_a / rho,
    }


COMBO_TEXT = {
    "drag_rate_1_s": "c/m = 9 beta mu / (2 rho R^2) (1/s)",
    "self_force": "chi_eff moment^2 / density",
    "coil_force": "chi_eff moment k / density",
}


def _structure(params: Params, keys: list[str]) -> np.ndarray:
    """d log(combination or key) / d log(key), shape (n_quantities, n_keys)."""
    from sandbox.sysid.replay import ACTUATOR_KEYS, GEOMETRY_KEYS

    def phi(p: Params) -> np.ndarray:
        c = combinations(p)
        own = [math.log(float(value_of(p, k))) for k in ACTUATOR_KEYS + GEOMETRY_KEYS]
        return np.array([math.log(v) for v in c.values()] + own)

    base = phi(params)
    cols = []
    for k in keys:
        v = float(value_of(params, k))
        q = override(params, {k: v * math.exp(1e-6)})
        cols.append((phi(q) - base) / 1e-6)
    return np.array(cols).T if cols else np.zeros((len(base), 0))


def choose_identifiable(
    params: Params, keys: list[str], saturation: bool = False
) -> tuple[list[str], list[str]]:
    """Split ``keys`` into (fitted, held at base) so that the fitted ones are separable.

    ``saturation``: with a nonlinear magnetisation law, ``marble.chi`` is fitted too (the
    saturation depends on chi and the moment separately, weakly at the identify experiment's
    fields); an experiment's switch (``benchmarks/bench_fit_delay.py``), not the default."""
    if saturation and params.marble.magnetisation != "linear" and "marble.chi" in keys:
        rest = [k for k in keys if k != "marble.chi"]
        fitted, pinned = choose_identifiable(params, rest)
        return [k for k in keys if k in fitted or k == "marble.chi"], pinned
    E = _structure(params, keys)
    order = sorted(
        range(len(keys)),
        key=lambda i: -PIN_ORDER.index(keys[i]) if keys[i] in PIN_ORDER else -len(PIN_ORDER),
    )
    kept: list[int] = []
    for i in order:
        trial = kept + [i]
        if np.linalg.matrix_rank(E[:, trial], tol=1e-6) == len(trial):
            kept = trial
    fitted = [keys[i] for i in range(len(keys)) if i in kept]
    pinned = [keys[i] for i in range(len(keys)) if i not in kept]
    return fitted, pinned


# ----------------------------------------------------------------------------- problem


@dataclass
class _RunSeg:
    run: RunData
    rep: Replayer
    starts: np.ndarray  # first tick of each segment
    n_ticks: int


def _bounds(params: Params, key: str) -> tuple[float, float]:
    """Log bounds: the parameter's allowed range, within a factor 20 of the base value."""
    from dataclasses import fields

    b, _, f = key.partition(".")
    fd = {x.name: x for x in fields(getattr(params, b))}[f]
    lo, hi = fd.metadata.get("lo"), fd.metadata.get("hi")
    v = float(value_of(params, key))
    lo_v = v / 20.0 if lo is None else max(float(lo), v / 20.0)
    hi_v = v * 20.0 if hi is None else min(float(hi), v * 20.0)
    if lo_v <= 0.0:
        lo_v = v / 20.0
    return math.log(lo_v), math.log(hi_v)


class Problem:
    """The least-squares problem of one latency over one or more runs."""

    def __init__(
        self,
        runs: list[RunData],
        base: Params,
        keys: list[str],
        segment_s: float,
        latency: int,
        max_latency: int,
        reps: list[Replayer] | None = None,
        frac: bool = False,
        frac_fixed: float | None = None,
    ):
        self.base = base
        self.keys = keys
        self.latency = latency
        # fractional latency: one more unknown, the delay beyond ``latency`` frames in frames
        # (+-FRAC_RANGE, overlapping the neighbours' so that a delay near a half frame is not
        # at a bound of both), last in the parameter vector; for a rig whose frames do not
        # arrive on the tick grid. ``frac_fixed``: a known fraction instead (validating a rig
        # fit), no unknown
        self.frac = frac or frac_fixed is not None
        self.frac_fixed = None if frac_fixed is None else float(frac_fixed)
        self._frac_free = self.frac and self.frac_fixed is None
        self.segs: list[_RunSeg] = []
        for i, run in enumerate(runs):
            rep = reps[i] if reps is not None else Replayer(run)
            n_tick = int(round(segment_s / run.period_s))
            usable = len(run.t_s) - 1 - max_latency  # ticks 1 .. n-1-max_latency
            n_seg = usable // max(n_tick, 1)
            if n_tick < 3 or n_seg < 1:
                raise ConfigError(
                    f"fit: {run.path} is too short: {run.duration_s:.3g} s of log for segments "
                    f"of {segment_s:g} s (--segment-s)"
                )
            starts = 1 + n_tick * np.arange(n_seg)
            self.segs.append(_RunSeg(run, rep, starts, n_tick))
        self.n_states = sum(2 * len(s.starts) for s in self.segs) + (1 if self._frac_free else 0)
        self.sigma = max(base.camera.noise_std_m, base.camera.pixel_size_m / math.sqrt(12), 1e-5)
        self.weights = [np.ones(len(s.starts)) for s in self.segs]
        self.anchor: int | None = None  # only the first ``anchor`` ticks count (validation)
        self._cache: tuple[bytes, np.ndarray, np.ndarray] | None = None

    # ---- parameters
    def params_at(self, theta: np.ndarray) -> Params:
        vals: dict[str, Any] = {
            k: float(math.exp(t)) for k, t in zip(self.keys, theta, strict=True)
        }
        return override(self.base, vals) if vals else self.base

    def theta0(self) -> np.ndarray:
        return np.array([math.log(float(value_of(self.base, k))) for k in self.keys])

    def meas(self, s: _RunSeg) -> np.ndarray:
        """Measured positions matched to each segment's ticks, shape (S, n_ticks)."""
        idx = s.starts[:, None] + np.arange(s.n_ticks)[None, :] + self.latency
        return s.run.x_meas_m[idx]

    def initial_states(self) -> np.ndarray:
        """Segment states from a local quadratic fit of the measurements (mm, mm/s)."""
        out = []
        for s in self.segs:
            y = self.meas(s)
            n = min(s.n_ticks, 15)
            tt = np.arange(n) * s.run.period_s
            for row in y:
                ok = np.isfinite(row[:n])
                if ok.sum() >= 3:
                    c = np.polyfit(tt[ok], row[:n][ok], 2)
                    out += [c[2] * 1e3, c[1] * 1e3]
                else:
                    out += [float(np.nanmean(row)) * 1e3 if np.isfinite(row).any() else 0.0, 0.0]
        if self._frac_free:
            out.append(0.0)
        return np.array(out)

    # ---- residuals and Jacobian
    def _eval(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = z.tobytes()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1], self._cache[2]
        P = len(self.keys)
        theta = z[:P]
        nominal = self.params_at(theta)
        trees = [nominal] + [self.params_at(theta + FD_STEP * np.eye(P)[i]) for i in range(P)]
        res_parts, jac_rows = [], []
        off = P
        for s, w in zip(self.segs, self.weights, strict=True):
            S = len(s.starts)
            st = z[off : off + 2 * S].reshape(S, 2)
            x0 = st[:, 0] * 1e-3
            v0 = st[:, 1] * 1e-3
            variants = [s.rep.variant(p) for p in trees] + [s.rep.variant(nominal)] * 2
            V = len(variants)
            X0 = np.repeat(x0[None], V, 0)
            V0 = np.repeat(v0[None], V, 0)
            X0[P + 1] += STATE_STEP_M
            V0[P + 2] += STATE_STEP_M_S
            y = self.meas(s)
            ok = np.isfinite(y)
            if self.frac:
                f = float(z[-1]) if self.frac_fixed is None else self.frac_fixed
                xs, vs = s.rep.integrate(variants, s.starts, s.n_ticks, X0, V0, substeps=True)
                ns = s.rep.n_sub
                pos = np.clip((np.arange(s.n_ticks) - f) * ns, 0, xs.shape[-1] - 1)
                lo = np.minimum(np.floor(pos).astype(int), xs.shape[-1] - 2)
                wf = pos - lo
                pred = xs[..., lo] * (1 - wf) + xs[..., lo + 1] * wf
                dpred_df = -(vs[0][..., lo] * (1 - wf) + vs[0][..., lo + 1] * wf) * s.run.period_s
                ok[:, 0] = ok[:, -1] = False  # the delayed sample may lie outside the segment
            else:
                pred = s.rep.integrate(variants, s.starts, s.n_ticks, X0, V0)
            if self.anchor is not None:
                ok[:, self.anchor :] = False
            sw = np.sqrt(w)[:, None] * ok / self.sigma
            r = np.where(ok, pred[0] - np.nan_to_num(y), 0.0) * sw
            jp = [((pred[1 + i] - pred[0]) / FD_STEP * sw).ravel() for i in range(P)]
            jx = (pred[P + 1] - pred[0]) / STATE_STEP_M * sw * 1e-3  # per mm
            jv = (pred[P + 2] - pred[0]) / STATE_STEP_M_S * sw * 1e-3  # per mm/s
            n = S * s.n_ticks
            J = np.zeros((n, len(z)))
            for i in range(P):
                J[:, i] = jp[i]
            rows = np.arange(n).reshape(S, s.n_ticks)
            for k in range(S):
                J[rows[k], off + 2 * k] = jx[k]
                J[rows[k], off + 2 * k + 1] = jv[k]
            if self._frac_free:
                J[:, -1] = (dpred_df * sw).ravel()
            res_parts.append(r.ravel())
            jac_rows.append(J)
            off += 2 * S
        r = np.concatenate(res_parts)
        J = np.vstack(jac_rows)
        self._cache = (key, r, J)
        return r, J

    def fun(self, z: np.ndarray) -> np.ndarray:
        return self._eval(z)[0]

    def jac(self, z: np.ndarray) -> np.ndarray:
        return self._eval(z)[1]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo = [(_bounds(self.base, k))[0] for k in self.keys] + [-np.inf] * self.n_states
        hi = [(_bounds(self.base, k))[1] for k in self.keys] + [np.inf] * self.n_states
        if self._frac_free:
            lo[-1], hi[-1] = -FRAC_RANGE, FRAC_RANGE
        return np.array(lo), np.array(hi)

    def solve(self, z0: np.ndarray | None = None, max_nfev: int = 100, tol: float = 1e-10):
        if z0 is None:
            z0 = np.concatenate([self.theta0(), self.initial_states()])
        lo, hi = self.bounds()
        z0 = np.clip(z0, lo + 1e-9, hi - 1e-9)
        return least_squares(
            self.fun,
            z0,
            jac=self.jac,
            bounds=(lo, hi),
            method="trf",
            x_scale="jac",
            max_nfev=max_nfev,
            xtol=tol,
            ftol=tol,
            gtol=tol,
        )

    def segment_rows(self) -> list[np.ndarray]:
        """Residual row indices of every segment, over all runs in order."""
        out, off = [], 0
        for s in self.segs:
            for _ in range(len(s.starts)):
                out.append(np.arange(off, off + s.n_ticks))
                off += s.n_ticks
        return out


# ----------------------------------------------------------------------------- results


@dataclass
class FitResult:
    """What ``sandbox fit`` reports (values in SI, keys dotted)."""

    keys: list[str]
    pinned: list[str]
    estimate: dict[str, float]
    base: dict[str, float]
    se: dict[str, float]
    #: the white-noise standard errors (``s^2 (J^T J)^-1``), for comparison with ``se``
    se_white: dict[str, float]
    #: how ``se`` and the intervals were made, and the quantile the intervals use
    interval: str
    interval_quantile: float
    ci95: dict[str, tuple[float, float]]
    corr: np.ndarray
    cov_log: np.ndarray
    theta: np.ndarray
    latency_frames: int
    latency_profile: dict[int, float]
    latency_fitted: bool
    latency_fraction: float | None
    combos: dict[str, dict[str, float]]
    residual_rms_m: float
    sigma_m: float
    n_residuals: int
    cost: float
    wall_s: float
    warnings: list[str] = field(default_factory=list)
    bootstrap: dict[str, Any] | None = None
    fitted_params: Params | None = None
    #: what ``marble.beta`` is conditional on (the run determines ``c / m = 9 beta mu /
    #: (2 rho R^2)``): the base values of the volume, density and viscosity it was fitted at
    beta_assumes: dict[str, float] = field(default_factory=dict)
    problem: Problem | None = None
    z: np.ndarray | None = None


def _exp(x: float) -> float:
    """exp without overflow (an interval of a barely identified key can be huge)."""
    return math.exp(x) if x < 700 else math.inf


def segment_sandwich(J: np.ndarray, r: np.ndarray, segments: list[np.ndarray]) -> np.ndarray:
    """Covariance robust to residuals correlated within a segment (a cluster sandwich).

    ``(J^T J)^+ (sum_g J_g^T r_g r_g^T J_g) (J^T J)^+ G / (G - 1)`` over the ``G`` segments
    (``segments``: each one's residual rows), in the units of ``r`` (weighted residuals) and of
    the columns of ``J``. It assumes nothing about the residuals inside a segment (their
    variance may change along it, they may be correlated over all of it) and only that
    different segments are independent. Why: through the rig path the residuals are not the
    camera's white noise alone. A frame exposed or a command applied a little off its time
    (the rig's timing jitter: the emulator's world advances on its physics-step grid, the host
    answers each frame late by a varying amount) puts an error ``v(t) * dt`` on the position
    and a force impulse on the marble that the plant carries on for about ``m / c`` (0.36 s,
    11 frames): through the emulator the residuals' autocorrelation is 0.3 at 1-5 frames and
    gone by 20, and ``s^2 (J^T J)^-1`` is 2-3.5 times too small (issue 27 item 6). A segment's
    own state is fitted, so its score in those directions is zero and the sandwich is the
    fixed-effects cluster estimator (Cameron & Miller 2015, small-sample factor ``G/(G-1)``).
    """
    U, sv, Vt = np.linalg.svd(J, full_matrices=False)
    tol = sv[0] * 1e-9 if sv.size else 0.0
    inv = np.where(sv > tol, 1.0 / np.maximum(sv, tol) ** 2, 0.0)
    bread = (Vt.T * inv) @ Vt
    scores = np.array([J[rows].T @ r[rows] for rows in segments])
    G = len(segments)
    meat = scores.T @ scores * (G / max(G - 1, 1))
    return bread @ meat @ bread


def latency_rise_t(r_other: np.ndarray, r_best: np.ndarray, segments: list[np.ndarray]) -> float:
    """How much worse another latency fits than the best, robust to correlated residuals.

    The segments' differences of sums of squares ``d_g = |r_other,g|^2 - |r_best,g|^2`` are
    treated as G independent draws (residuals may be correlated within a segment, not across
    segments, as for :func:`segment_sandwich`); the statistic is their mean over its standard
    error, ``t = mean(d) / (sd(d) / sqrt(G))``, to be compared with Student's t on G - 1
    degrees of freedom. White residuals give the likelihood-ratio test's verdict; correlated
    ones no longer make a latency look determined when it is not.

    Parameters
    ----------
    r_other, r_best : ndarray, shape (M,)
        Weighted residuals (dimensionless) of the two latencies' fits, same rows.
    segments : list of ndarray
        Row indices of each segment (:meth:`Problem.segment_rows`), G >= 2 of them.

    Returns
    -------
    float
        The t statistic; ``inf`` when every segment's difference is the same positive value.

    Examples
    --------
    >>> import numpy as np
    >>> seg = [np.array([0, 1]), np.array([2, 3]), np.array([4, 5])]
    >>> latency_rise_t(np.array([1., 1, 2, 0, 1, 1]), np.zeros(6), seg)  # d = 2, 4, 2
    4.0
    """
    d = np.array([math.fsum(r_other[g] ** 2) - math.fsum(r_best[g] ** 2) for g in segments])
    G = len(d)
    mean = math.fsum(d) / G
    var = math.fsum((d - mean) ** 2) / (G - 1)
    if var <= 0.0:
        return math.inf if mean > 0.0 else (0.0 if mean == 0.0 else -math.inf)
    return mean / math.sqrt(var / G)


def _covariance(prob: Problem, z: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """The white-noise covariance ``s^2 (J^T J)^-1`` of ``z``, the residual variance ``s^2``
    (in units of ``prob.sigma^2``) and the weighted residuals."""
    r, J = prob._eval(z)
    n = int(np.count_nonzero(r))
    dof = max(n - len(z), 1)
    s2 = float(r @ r) / dof
    U, sv, Vt = np.linalg.svd(J, full_matrices=False)
    tol = sv[0] * 1e-9 if sv.size else 0.0
    inv = np.where(sv > tol, 1.0 / np.maximum(sv, tol) ** 2, 0.0)
    cov = (Vt.T * inv) @ Vt * s2
    # a direction the data do not see at all has no finite variance: say so, not 0
    null = Vt[sv <= tol]
    for i in range(prob_keys := len(prob.keys)):
        if null.size and np.any(np.abs(null[:, i]) > 1e-3):
            cov[i, :prob_keys] = cov[:prob_keys, i] = np.nan
            cov[i, i] = np.inf
    return cov, s2, r


def fit_runs(
    runs: list[RunData],
    base: Params,
    keys: list[str],
    fit_latency: bool,
    *,
    segment_s: float = 4.0,
    latency_range: tuple[int, int] | None = None,
    bootstrap: int = 0,
    seed: int = 0,
    fractional_latency: bool | None = None,
    clock=time.perf_counter,
    saturation: bool = False,
) -> FitResult:
    """Fit ``keys`` (and the latency when ``fit_latency``) to ``runs``; see the module doc.
    ``saturation``: see :func:`choose_identifiable`."""
    t_wall = clock()
    fitted, pinned = choose_identifiable(base, keys, saturation)
    warnings: list[str] = []
    if pinned:
        warnings.append(
            f"not separately identifiable: {', '.join(pinned)} held at the base value(s) "
            f"{', '.join(f'{value_of(base, k):.6g}' for k in pinned)}; chi, volume and moment "
            "enter only as chi_eff*moment^2/density and chi_eff*moment*k/density (and the volume "
            "with beta as c/m): the estimates of the other keys are conditional on them, "
            "the combinations below are what the data determine"
        )
    for run in runs:
        if run.skipped_ticks:
            warnings.append(
                f"{run.path}: {run.skipped_ticks} tick(s) skipped by the rig loop (no log row), "
                "put back on the tick grid with no frame and the last command held"
            )
        rc = run.rig_counters or {}
        n_t, n_late = rc.get("ticks") or 0, rc.get("overruns") or 0
        if n_t and n_late > RIG_LATE_WARN * n_t:
            warnings.append(
                f"{run.path}: {n_late} of {n_t} ticks were late (max "
                f"{rc.get('max_late_s') or 0:.3g} s): the replay takes every command as sent on "
                "its tick; a loaded host biases the estimates (through the emulator: a few % at "
                "6 % late ticks)"
            )
    L0 = int(base.camera.latency_frames)
    if fit_latency:
        lo, hi = latency_range if latency_range else (0, max(L0 + 3, 5))
        cands = list(range(max(lo, 0), hi + 1))
    else:
        cands = [L0]
    max_l = max(cands)
    reps = [Replayer(r) for r in runs]
    if fractional_latency is None:  # a rig's frames do not arrive on the tick grid
        fractional_latency = fit_latency and any(r.from_rig for r in runs)
    # a key the residuals do not depend on at all is not fitted (it would only cost time)
    unseen: list[str] = []
    if fitted:
        probe = Problem(runs, base, fitted, segment_s, L0 if L0 <= max_l else max_l, max_l, reps)
        J = probe.jac(np.concatenate([probe.theta0(), probe.initial_states()]))
        norms = np.linalg.norm(J[:, : len(fitted)], axis=0)
        unseen = [
            k for k, n in zip(fitted, norms, strict=True) if n <= 1e-9 * max(norms.max(), 1e-300)
        ]
        if unseen:
            fitted = [k for k in fitted if k not in unseen]
            warnings.append(
                f"{', '.join(unseen)}: not excited by these runs at all (the residuals do not "
                "depend on it); held at the base value, no interval"
            )
    profile: dict[int, float] = {}
    resid: dict[int, np.ndarray] = {}  # each latency's weighted residuals at its solution
    delay: dict[int, float] = {}  # and its whole delay in frames (with a fitted fraction)
    best = None
    z_prev = None
    for L in sorted(cands, key=lambda v: abs(v - L0)):
        prob = Problem(runs, base, fitted, segment_s, L, max_l, reps, fractional_latency)
        sol = prob.solve(z_prev)
        profile[L] = float(2.0 * sol.cost)
        resid[L] = np.asarray(sol.fun)
        delay[L] = L + (float(sol.x[-1]) if prob._frac_free else 0.0)
        if best is None or sol.cost < best[1].cost:
            best = (prob, sol)
        if z_prev is None:
            z_prev = sol.x
    assert best is not None
    prob, sol = best
    L = prob.latency
    frac_out = None
    if prob._frac_free:  # report the nearest whole frames and the rest (|rest| <= 0.5)
        total = L + float(sol.x[-1])
        L = max(int(math.floor(total + 0.5)), 0)
        frac_out = total - L
    if fit_latency and len(cands) > 1 and L in (min(cands), max(cands)) and L != 0:
        warnings.append(
            f"latency {L} frames is at the edge of the profiled range {min(cands)}..{max(cands)}: "
            "widen it with --latency-range"
        )
    z = sol.x
    cov, s2, r = _covariance(prob, z)
    cov_white = cov
    n_seg = sum(len(sg.starts) for sg in prob.segs)
    if n_seg >= max(SANDWICH_MIN_SEGMENTS, len(fitted) + 2):
        # the intervals: the segment sandwich, with Student's t on G - 1 degrees of freedom
        # (the few-clusters correction: its variance is estimated from G segment scores)
        r_w, J_w = prob._eval(z)
        cov = segment_sandwich(J_w, r_w, prob.segment_rows())
        unseen_dir = ~np.isfinite(np.diag(cov_white))
        cov[unseen_dir, :] = cov_white[unseen_dir, :]
        cov[:, unseen_dir] = cov_white[:, unseen_dir]
        quantile = float(student_t.ppf(0.975, n_seg - 1))
        interval = f"segment sandwich over {n_seg} segments, t({n_seg - 1})"
    else:
        quantile = Z95
        interval = "white residuals (s^2 (J^T J)^-1), normal"
        warnings.append(
            f"only {n_seg} segment(s): the intervals assume white residuals (s^2 (J^T J)^-1); "
            f"residuals correlated by a rig's timing make them too narrow (2-3.5x through the "
            f"emulator); with at least {max(SANDWICH_MIN_SEGMENTS, len(fitted) + 2)} segments "
            "the fit uses the segment sandwich (a longer run or a shorter --segment-s)"
        )
    # the latencies to compare with: a delay at least half a frame from the best one (with a
    # fitted fraction, a neighbour's range overlaps the best's, and its fit may end at the
    # same delay: equal costs that say nothing about how well the delay is determined)
    others = [k for k in profile if k != prob.latency
              and abs(delay[k] - delay[prob.latency]) >= 0.5]
    if fit_latency and others and s2 > 0.0:
        runner_up = min(others, key=lambda k: profile[k])
        if n_seg >= max(SANDWICH_MIN_SEGMENTS, len(fitted) + 2):
            # residuals correlated within a segment (a rig's timing) make the white statistic
            # below too large: compare the two latencies segment by segment instead
            t_stat = latency_rise_t(resid[runner_up], resid[prob.latency], prob.segment_rows())
            t_crit = float(student_t.ppf(0.95, n_seg - 1))
            if t_stat < t_crit:
                warnings.append(
                    f"latency profile is flat: over {n_seg} segments the next-best latency "
                    f"({delay[runner_up]:.3g} frames) fits worse by only t = {t_stat:.2g} "
                    f"(< {t_crit:.2f}, the one-sided 95 % level of t({n_seg - 1})), so these "
                    "runs do not "
                    f"determine the latency ({L} frames reported): excite faster or fix it with "
                    "--set camera.latency_frames"
                )
        else:
            # the profile's cost is the residuals' sum of squares: its rise over the best, in
            # units of the residual variance, is the likelihood-ratio statistic of the latency
            rise = (profile[runner_up] - profile[prob.latency]) / s2
            if rise < CHI2_95_1:
                warnings.append(
                    f"latency profile is flat: the next-best latency costs only {rise:.2g} "
                    f"residual variances more (< {CHI2_95_1:.2f}, the 95 % level), so these runs "
                    f"do not determine the latency ({L} frames reported): excite faster or fix "
                    "it with --set camera.latency_frames"
                )
    P = len(fitted)
    cov_t = cov[:P, :P]
    theta = z[:P]
    est = {k: float(math.exp(t)) for k, t in zip(fitted, theta, strict=True)}
    se_log = np.sqrt(np.maximum(np.diag(cov_t), 0.0)) if P else np.zeros(0)
    se = {k: est[k] * float(se_log[i]) for i, k in enumerate(fitted)}
    se.update({k: math.inf for k in unseen})
    cov_wt = cov_white[:P, :P]
    se_white = {
        k: est[k] * float(math.sqrt(max(cov_wt[i, i], 0.0))) for i, k in enumerate(fitted)
    }
    ci = {
        k: (
            float(_exp(theta[i] - quantile * se_log[i])),
            float(_exp(theta[i] + quantile * se_log[i])),
        )
        for i, k in enumerate(fitted)
    }
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.sqrt(np.diag(cov_t))
        corr = cov_t / np.outer(d, d) if P else np.zeros((0, 0))
    lo_b, hi_b = prob.bounds()
    for i, k in enumerate(fitted):
        if theta[i] - lo_b[i] < 1e-4 or hi_b[i] - theta[i] < 1e-4:
            warnings.append(
                f"{k} = {est[k]:.6g} is at its bound [{math.exp(lo_b[i]):.6g}, "
                f"{math.exp(hi_b[i]):.6g}]: the estimate is not interior and its interval is "
                "not meaningful (a model error, or a base value far off)"
            )
        elif not math.isfinite(se_log[i]):
            warnings.append(
                f"{k} is not excited by these runs at all (the residuals do not depend on it): "
                "its estimate is the start value and has no interval"
            )
        elif se_log[i] > REL_SE_WARN:
            warnings.append(
                f"{k} is poorly identified by these runs: relative standard error "
                f"{se_log[i] * 100:.0f} % (the run does not excite it enough: longer runs, larger "
                "amplitudes, or more components in the identify experiment)"
            )
    for i in range(P):
        for j in range(i + 1, P):
            if abs(corr[i, j]) > CORR_WARN:
                warnings.append(
                    f"{fitted[i]} and {fitted[j]} are correlated (r = {corr[i, j]:+.3f}): "
                    "the runs do not excite them separately"
                )
    fitted_params = override(prob.params_at(theta), {LATENCY_KEY: L})
    # the identifiable combinations with delta-method errors
    combos = {}
    E = _structure(fitted_params, fitted)[:3]
    cvals = combinations(fitted_params)
    true_base = combinations(base)
    for j, (name, v) in enumerate(cvals.items()):
        if P and np.any(np.abs(E[j]) > 1e-9):
            s_log = float(math.sqrt(max(E[j] @ cov_t @ E[j], 0.0)))
            combos[name] = {
                "value": v,
                "se": v * s_log,
                "lo95": v * _exp(-quantile * s_log),
                "hi95": v * _exp(quantile * s_log),
                "base": true_base[name],
                "se_white": v * float(math.sqrt(max(E[j] @ cov_wt @ E[j], 0.0))),
            }
    boot = None
    if bootstrap > 0:
        boot = _bootstrap(prob, z, fitted, bootstrap, seed)
        if n_seg < 8:
            warnings.append(
                f"segment bootstrap over only {n_seg} segments: its intervals are not reliable "
                "(longer or more runs, or shorter --segment-s)"
            )
    n_nz = max(int(np.count_nonzero(r)), 1)
    rms = math.sqrt(float(r @ r) / n_nz) * prob.sigma
    assumes = {}
    if "marble.beta" in fitted:
        assumes = {k: float(value_of(base, k)) for k in
                   ("marble.volume_m3", "marble.density_kg_m3", "marble.viscosity_pa_s")
                   if k not in fitted}
    return FitResult(
        beta_assumes=assumes,
        keys=fitted,
        pinned=pinned + unseen,
        estimate=est,
        base={k: float(value_of(base, k)) for k in keys},
        se=se,
        se_white=se_white,
        interval=interval,
        interval_quantile=quantile,
        ci95=ci,
        corr=corr,
        cov_log=cov_t,
        theta=theta,
        latency_frames=L,
        latency_profile=profile,
        latency_fitted=fit_latency,
        latency_fraction=frac_out,
        combos=combos,
        residual_rms_m=rms,
        sigma_m=math.sqrt(s2) * prob.sigma,
        n_residuals=int(np.count_nonzero(r)),
        cost=float(2 * sol.cost),
        wall_s=clock() - t_wall,
        warnings=warnings,
        bootstrap=boot,
        fitted_params=fitted_params,
        problem=prob,
        z=z,
    )


def _bootstrap(prob: Problem, z: np.ndarray, keys: list[str], n: int, seed: int) -> dict:
    """Segment bootstrap: resample segments with replacement, refit, percentile intervals."""
    rng = np.random.default_rng(seed)
    sizes = [len(s.starts) for s in prob.segs]
    total = sum(sizes)
    draws = []
    for _ in range(n):
        pick = rng.integers(0, total, total)
        counts = np.bincount(pick, minlength=total).astype(float)
        off = 0
        for i, sz in enumerate(sizes):
            prob.weights[i] = counts[off : off + sz]
            off += sz
        prob._cache = None
        # a resample moves the optimum by about one se: a few Gauss-Newton steps reach it
        sol = prob.solve(z, max_nfev=40, tol=1e-8)
        draws.append(np.exp(sol.x[: len(keys)]))
    for i, sz in enumerate(sizes):
        prob.weights[i] = np.ones(sz)
    prob._cache = None
    a = np.array(draws)
    return {
        "n": n,
        "se": {k: float(np.std(a[:, i], ddof=1)) for i, k in enumerate(keys)},
        "ci95": {
            k: (float(np.percentile(a[:, i], 2.5)), float(np.percentile(a[:, i], 97.5)))
            for i, k in enumerate(keys)
        },
    }


# ----------------------------------------------------------------------------- validation


def noise_floor_m(x_m: np.ndarray) -> float:
    """The measurement noise of a logged position series, from the data alone (m).

    For white noise of standard deviation ``s`` the second difference has variance ``6 s^2``;
    the motion's own second difference over one frame is far smaller (the fastest identify
    component, 0.4 mm at 4.2 rad/s, moves 8 um per frame^2 against 0.5 mm for 0.2 mm noise).
    No parameter set can predict this part of the measurements: it is the floor every replay
    error shares.
    """
    d2 = np.diff(np.asarray(x_m, float), 2)
    d2 = d2[np.isfinite(d2)]
    return float(np.sqrt(np.mean(d2**2) / 6.0)) if d2.size else math.nan


def own_delay_frames(run: RunData, params: Params, segment_s: float = 4.0) -> float:
    """A run's own sub-frame delay beyond ``camera.latency_frames``, frames: fitted with the
    plant parameters held at ``params`` (the segment states and the delay free; within
    +-FRAC_RANGE). A rig's delay is its timing's, not the plant's, so a held-out run is
    validated at its own delay, not at the fitted run's (issue 27 item 6)."""
    L = int(params.camera.latency_frames)
    prob = Problem([run], params, [], segment_s, L, L, frac=True)
    return float(prob.solve().x[-1])


def replay_error(
    run: RunData,
    params: Params,
    segment_s: float = 4.0,
    anchor_s: float = 0.5,
    fraction_frames: float | None = None,
) -> dict[str, float]:
    """Prediction error of ``params`` on a held-out run.

    The run is cut into segments of ``segment_s`` (the fit's own horizon: its segments are
    as long); each segment's state is fitted to its first ``anchor_s`` of measurements only
    (the parameters fixed), then the segment is replayed open loop through the logged
    actuators and compared with the rest. Every segment counts (none is dropped).
    ``fraction_frames``: a fitted sub-frame delay on top of ``camera.latency_frames`` (a rig
    log), else whole frames.

    Returns, in m, over the predicted part of every segment:

    * ``rms_m``, ``mae_m``: against the measurements; they include the camera noise;
    * ``noise_floor_m``: that noise, estimated from the run's measurements alone
      (:func:`noise_floor_m`, the same for any parameters);
    * ``model_rms_m``: ``sqrt(rms_m^2 - noise_floor_m^2)`` (0 if negative), the part of the
      error the parameters are responsible for (the noise in the predicted part is
      independent of the anchor window's, so the two add in quadrature);
    * for a simulated log, ``rms_true_m``, ``mae_true_m`` against the true positions (the
      model error alone, which ``model_rms_m`` estimates without the truth).
    """
    L = int(params.camera.latency_frames)
    frac = fraction_frames is not None
    prob = Problem([run], params, [], segment_s, L, L, frac_fixed=fraction_frames)
    n_anchor = max(3, int(round(anchor_s / run.period_s)))
    prob.anchor = n_anchor
    sol = prob.solve()
    prob.anchor = None
    prob._cache = None
    r, _ = prob._eval(sol.x)
    s = prob.segs[0]
    ok = np.isfinite(prob.meas(s))
    if frac:
        ok[:, 0] = ok[:, -1] = False
    r = r.reshape(len(s.starts), s.n_ticks)[:, n_anchor:] * prob.sigma
    e = r[ok[:, n_anchor:]]
    rms = float(np.sqrt(np.mean(e**2)))
    floor = noise_floor_m(run.x_meas_m)
    out = {
        "rms_m": rms,
        "mae_m": float(np.mean(np.abs(e))),
        "noise_floor_m": floor,
        "model_rms_m": float(math.sqrt(max(rms**2 - floor**2, 0.0))),
        "segments": len(s.starts),
        "predicted_s": (s.n_ticks - n_anchor) * run.period_s,
    }
    idx = s.starts[:, None] + np.arange(s.n_ticks)[None, :]
    xt = run.x_true_m[idx][:, n_anchor:]
    if np.isfinite(xt).all() and not frac:
        S = len(s.starts)
        st = sol.x[: 2 * S].reshape(S, 2) * 1e-3
        var = s.rep.variant(params)
        pred = s.rep.integrate([var], s.starts, s.n_ticks, st[None, :, 0], st[None, :, 1])[0]
        d = (pred[:, n_anchor:] - xt).ravel()
        out["rms_true_m"] = float(np.sqrt(np.mean(d**2)))
        out["mae_true_m"] = float(np.mean(np.abs(d)))
    return out
