"""The controllers' own linear algebra: right (against scipy) and the same bits on every CPU.

Issue 24: the Kalman observer's discretisation (``scipy.linalg.expm``), the LQI gains
(``solve_discrete_are``, ``np.linalg.solve``) and MPC (``@``, ``lsq_linear``) went through
BLAS/LAPACK, whose kernels (``OPENBLAS_CORETYPE``) and numpy's dispatched SIMD loops
(``NPY_DISABLE_CPU_FEATURES``) round differently by CPU. They now use
:mod:`sandbox.detlinalg`. Each CPU setting below runs in a subprocess of its own and hashes
every controller kind's closed loop; all hashes must be equal.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sl
from scipy.optimize import lsq_linear
from test_observer_and_controllers import _Exact  # tests/control is on sys.path (pytest)

from sandbox.control.mpc import MPC
from sandbox.control.observer import discrete_model
from sandbox.control.statefb import lqi_gains

# what a machine of another kind does, simulated on this one (numpy 2.4's feature names)
SETTINGS = {
    "default": {},
    "haswell": {"OPENBLAS_CORETYPE": "Haswell"},
    "prescott": {"OPENBLAS_CORETYPE": "Prescott"},
    "skylakex": {"OPENBLAS_CORETYPE": "SkylakeX"},
    "no-avx2-avx512": {"NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL"},
}
M, C, T = 1.7e-5, 2.8e-5, 1 / 30


# ----------------------------------------------------------------------------- right numbers


@pytest.mark.parametrize("bias", [False, True])
@pytest.mark.parametrize("dt", [1 / 30, 0.1, 1e-3, 2.0])
def test_kalman_discretisation_is_scipy_expm(dt, bias):
    k = 3 if bias else 2
    a = np.zeros((k + 1, k + 1))
    a[0, 1], a[1, 1], a[1, k] = 1.0, -C / M, 1.0 / M
    if bias:
        a[1, 2] = 1.0 / M
    ref = sl.expm(a * dt)
    phi, gam = discrete_model(M, C, dt, bias)
    assert np.allclose(phi, ref[:k, :k], rtol=1e-14, atol=1e-16)
    assert np.allclose(gam, ref[:k, k], rtol=1e-14, atol=1e-15 * np.max(np.abs(gam)))


@pytest.mark.parametrize("weights", [(2.5e5, 1e6, 4e4, 1e14), (1e7, 1e8, 1e3, 1e15)])
def test_lqi_gains_are_scipys(weights):
    phi2, gam2 = discrete_model(M, C, T, bias=False)
    a = np.zeros((3, 3))
    a[0, 0], a[0, 1] = 1.0, T
    a[1:, 1:] = phi2
    b = np.zeros((3, 1))
    b[1:, 0] = gam2
    q, r = np.diag(weights[:3]), np.array([[weights[3]]])
    p = sl.solve_discrete_are(a, b, q, r)
    ref = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)[0]
    got = lqi_gains(M, C, T, *weights)
    assert np.allclose(got, ref, rtol=1e-8, atol=0)


class _Box:
    def __init__(self, lo, hi):
        self.lo, self.hi = lo, hi

    def force_bounds(self, x):
        x = np.atleast_1d(x)
        return np.full(x.shape, self.lo) + 0.1 * self.hi * x, np.full(x.shape, self.hi)


class _Ref:
    def __init__(self, amp):
        self.amp = amp

    def __call__(self, t):
        return (self.amp * t * t, 2 * self.amp * t, 2 * self.amp)


@pytest.mark.parametrize("box", [(-1.0, 1.0), (-3e-8, 3e-8), (-1e-7, 2e-8)])
@pytest.mark.parametrize("horizon", [1, 5, 15, 40, 60])
def test_mpc_plan_is_the_bvls_minimiser(horizon, box):
    """The active-set solve on the normal equations gives the plan scipy's BVLS gave on
    the stacked least-squares problem (the MPC's formulation before issue 24)."""
    amap = _Box(*box)
    mpc = MPC(_Exact(0.002, 1e-3, 2e-9), M, C, T, horizon, 5e-4, 3e-7, 3e-8, amap, [_Ref(0.01)])
    mpc._f_last = np.array([1e-8])
    f, plan = mpc._solve(mpc.observer.update(0.0, [0.0]), *mpc._refs(0.3, [0], [0], [0]))
    N = horizon
    G, P, D = (np.array(v) for v in (mpc._G, mpc._P, mpc._D))
    xr, ff = mpc._refs(0.3, [0], [0], [0])
    free = P @ np.array([0.002, 1e-3]) + 2e-9 * G.sum(axis=1)
    a = np.vstack([G / 5e-4, np.eye(N) / 3e-7, D / 3e-8])
    d0 = np.zeros(N)
    d0[0] = 1e-8
    b = np.concatenate([(xr[0] - free) / 5e-4, ff[0] / 3e-7, d0 / 3e-8])
    lo, hi = amap.force_bounds(xr[0])
    ref = lsq_linear(a, b, bounds=(lo, hi), method="bvls", tol=1e-15)
    scale = max(abs(box[0]), abs(box[1]), 1e-7)
    assert f[0] == pytest.approx(ref.x[0], abs=1e-9 * scale)
    assert np.allclose(plan[0], free + G @ ref.x, rtol=0, atol=1e-12)


@pytest.mark.parametrize(("horizon", "amp", "path"), [
    (1, 0.01, "interior"), (6, 0.002, "interior"), (6, 0.05, "box"), (6, 0.2, "box"),
    (15, 0.01, "box"), (15, 0.2, "box"),
])
def test_two_marble_mpc_plan_is_the_bvls_minimiser(horizon, amp, path):
    """Two marbles: the interior shortcut (each marble's own normal equations) and the
    box-constrained active set give the plan BVLS gave on the stacked problem in cosines."""
    two = _TwoMap()

    class Est:
        x_m, v_m_s, bias_n = np.array([0.002, -0.01]), np.array([1e-3, 0.0]), np.array([0, 1e-9])

        def reset(self):
            pass

    mpc = MPC(Est(), M, C, T, horizon, 5e-4, 3e-7, 3e-8, two, [_Ref(amp), _Ref(-amp)], n=2)
    mpc._f_last = np.array([1e-8, -2e-8])
    xr, ff = mpc._refs(0.5, [0, 0], [0, 0], [0, 0])
    f, plan = mpc._solve(Est, xr, ff)
    # the tick kernel's status: -1 the unconstrained plan, 0/1 the box's active set
    assert ("interior" if mpc._plans.status[0] == -1 else "box") == path
    N = horizon
    G, P, D = (np.array(v) for v in (mpc._G, mpc._P, mpc._D))
    free = (Est.x_m[:, None] * P[:, 0] + Est.v_m_s[:, None] * P[:, 1]
            + Est.bias_n[:, None] * G.sum(1))
    f0, Mm = np.zeros((2, N)), np.zeros((2, N, 2 * N))
    for k in range(N):
        off, R = two.force_matrix(xr[:, k])
        f0[:, k], Mm[:, k, 2 * k : 2 * k + 2] = off, R
    rows, rhs = [], []
    for i in range(2):
        d0 = np.zeros(N)
        d0[0] = mpc._f_last[i]
        rows += [G @ Mm[i] / 5e-4, Mm[i] / 3e-7, D @ Mm[i] / 3e-8]
        rhs += [(xr[i] - free[i] - G @ f0[i]) / 5e-4, (ff[i] - f0[i]) / 3e-7,
                (d0 - D @ f0[i]) / 3e-8]
    ref = lsq_linear(np.vstack(rows), np.concatenate(rhs), bounds=(-1.0, 1.0), method="bvls",
                     tol=1e-15)
    f_ref = f0 + np.einsum("ikj,j->ik", Mm, ref.x)
    assert np.allclose(f, f_ref[:, 0], rtol=0, atol=1e-6 * 3e-7)
    assert np.allclose(plan, free + f_ref @ G.T, rtol=0, atol=1e-10)
    assert np.isclose(np.abs(ref.x), 1.0).any() == (path == "box")  # a bound binds


# ----------------------------------------------------------------------------- same bits


class _Plant:
    """m dv/dt = F - c v on plain floats (semi-implicit Euler, 10 substeps a tick)."""

    def __init__(self, n):
        self.x = [0.001 * (i + 1) for i in range(n)]
        self.v = [0.0] * n

    def step(self, f):
        h = T / 10
        for _ in range(10):
            for i, fi in enumerate(f):
                self.v[i] += h * (fi - C * self.v[i]) / M
                self.x[i] += h * self.v[i]


class _TwoMap:
    """A two-marble map, linear in the cosines with position-dependent gains (plain floats)."""

    angle_min_deg, angle_max_deg = 0.0, 180.0

    def force_matrix(self, x, cosines=None):
        a, b = (float(v) for v in np.asarray(x, float)[:2])
        r = [[3e-7 * (1 + 20 * a), -1e-7 * (1 - 10 * b)], [2e-8 * (1 + a), -3e-7 * (1 + 5 * b)]]
        return np.array([1e-9 * a, -1e-9 * b]), np.array(r)


def _closed_loop(ctl, n, amap, ticks=120):
    """Hash of the forces a controller asks for over ``ticks`` against :class:`_Plant`."""
    plant = _Plant(n)
    h = hashlib.sha256()
    noise = 12345
    refs = [_Ref(0.004 * (i + 1)) for i in range(n)]
    for k in range(ticks):
        t = k * T
        noise = (noise * 1103515245 + 12345) % 2**31  # a plain LCG: no libm in the test
        meas = [x + 1e-5 * (noise / 2**31 - 0.5) for x in plant.x]
        rr = [r(t) for r in refs]
        out = ctl.update(t, meas, [r[0] for r in rr], [r[1] for r in rr], [r[2] for r in rr])
        f = np.asarray(getattr(out, "force_n", out), float).tolist()
        if amap is not None and n == 1:
            lo, hi = amap.force_bounds(np.array(plant.x))
            got = [min(max(f[0], float(lo[0])), float(hi[0]))]
        else:
            got = f
        ctl.saturation(np.array(f), np.array(got), got != f)
        plant.step(got)
        h.update(struct.pack(f"<{2 * n}d", *f, *plant.x))
    return h.hexdigest()[:20]


def _scenario_hash(name, sets, duration_s=1.0):
    from sandbox.tasks import get
    from sandbox.tasks.runner import resolve_params, run_scenario

    mod = get(name)
    p = resolve_params(mod, sets=[*sets, "camera.noise_std_m=2e-4"], duration_s=duration_s,
                       seed=3)
    with tempfile.TemporaryDirectory() as d:
        rows = run_scenario(mod, p, d, screenshots_s=(), plots=False, quiet=True).rows
    cols = sorted(k for k in rows[0]
                  if (k.startswith("x") and k.endswith("_true_m")) or k.startswith("act_"))
    h = hashlib.sha256()
    for r in rows:
        h.update(struct.pack(f"<{len(cols)}d", *(float(r[c]) for c in cols)))
    return h.hexdigest()[:20]


def _hashes(scenarios: bool) -> dict[str, str]:
    """Every controller kind and observer: the closed loop on plain-float stand-ins (the
    controllers' arithmetic alone), and with ``scenarios`` the real scenarios too."""
    from sandbox.control.controller import build_controller
    from sandbox.params import default_params, override

    out: dict[str, str] = {}
    phi, gam = discrete_model(M, C, T, True)
    out["discrete_model"] = hashlib.sha256(phi.tobytes() + gam.tobytes()).hexdigest()[:20]
    out["lqi_gains"] = hashlib.sha256(lqi_gains(M, C, T, 2.5e5, 1e6, 4e4, 1e14).tobytes()
                                      ).hexdigest()[:20]
    base = default_params()
    box = _Box(-4e-7, 4e-7)
    for kind in ("pi_ff", "pid", "lqi", "smc", "mpc"):
        for obs in ("none", "kalman"):
            p = override(base, {"control.kind": kind, "observer.kind": obs,
                                "camera.noise_std_m": 1e-5})
            ctl = build_controller(p, 1, actuation_map=box, trajectories=[_Ref(0.004)])
            out[f"{kind}/{obs}"] = _closed_loop(ctl, 1, box)
    p = override(base, {"control.kind": "mpc", "camera.noise_std_m": 1e-5})
    two = _TwoMap()
    ctl = build_controller(p, 2, actuation_map=two, trajectories=[_Ref(0.004), _Ref(0.008)])
    out["mpc/two"] = _closed_loop(ctl, 2, two, ticks=60)
    if scenarios:
        for kind in ("pi_ff", "pid", "lqi", "smc", "mpc"):
            for obs in ("none", "kalman"):
                out[f"setup1/{kind}/{obs}"] = _scenario_hash(
                    "setup1", [f"control.kind={kind}", f"observer.kind={obs}"])
        out["setup2/mpc"] = _scenario_hash("setup2", ["control.kind=mpc"])
    return out


def _run(setting: str, scenarios: bool) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES")}
    env.update(SETTINGS[setting])
    code = ("import json, sys; sys.path.insert(0, sys.argv[1]); import test_cpu_determinism as t; "
            "print(json.dumps(t._hashes(sys.argv[2] == '1')))")
    out = subprocess.run([sys.executable, "-c", code, str(Path(__file__).parent),
                          "1" if scenarios else "0"], env=env, capture_output=True, text=True,
                         timeout=300, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def reference() -> dict[str, str]:
    return _run("default", True)


# one worker: the reference (a subprocess of every controller and scenario) made once
@pytest.mark.xdist_group("cpu_settings")
@pytest.mark.parametrize("setting", [s for s in SETTINGS if s != "default"])
def test_every_controller_is_bit_identical_under_every_cpu_setting(setting, reference):
    got = _run(setting, True)
    ctl = {k: v for k, v in reference.items() if k in got}
    assert got == ctl, [k for k in got if got[k] != ctl.get(k)]
    assert math.isfinite(len(got)) and len(got) >= 13
