"""Issue 25: the tick kernels compiled by numba give the bits of their Python source.

Each kernel is run on the same inputs through its Python source (``Kernel.py``) and through
numba's compilation of it (``Kernel.compiled()``), with edge cases mixed in (NaN, inf, a
marble on the magnet, saturation, masked entries), and compared with ``==`` entry by entry
(NaN where NaN). Skipped without numba (``pip install 'fm-sandbox[fast]'``).
"""

from __future__ import annotations

import numpy as np
import pytest

from sandbox import jit
from sandbox.control import controller as ctl
from sandbox.control import observer as obs
from sandbox.control import statefb as sf
from sandbox.magnetics import actuation as act
from sandbox.magnetics.onaxis import prefactor
from sandbox.world import camera as cam

pytestmark = pytest.mark.skipif(jit._load() is None, reason=jit.status() or "numba missing")

N = 64


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.array_equal(a, b, equal_nan=True)) and a.dtype == b.dtype


def _both(kernel: jit.Kernel, make):
    """Run ``kernel`` uncompiled and compiled on fresh copies of ``make()``'s arguments;
    every argument afterwards (outputs and updated state)."""
    c = kernel.compiled()
    assert c is not None
    a, b = make(), make()
    kernel.py(*a)
    c(*b)
    return a, b


def test_pi_tick_compiled_is_the_python_source():
    rng = np.random.default_rng(1)

    def make():
        r = np.random.default_rng(2)
        x = r.normal(0, 0.01, N)
        x[3] = np.nan
        t_prev = np.where(r.random(N) > 0.2, 0.4, np.nan)
        bound = np.where(r.random(N) > 0.5, 1e-3, np.inf)
        return (0.5, x, r.normal(0, 0.01, N), r.normal(0, 0.01, N), r.normal(0, 0.01, N),
                r.random(N) > 0.2, -r.uniform(1e-5, 1e-4, N), -r.uniform(1e-6, 1e-5, N),
                r.uniform(1e-5, 1e-4, N), r.uniform(1e-5, 1e-4, N), r.random(N) > 0.3,
                r.random(N) > 0.3, bound, r.normal(0, 1e-3, N), t_prev,
                r.normal(0, 1e-6, N), np.zeros(N))

    del rng
    a, b = _both(ctl._PI_TICK, make)
    for u, v in zip(a[1:], b[1:], strict=True):
        assert _same(np.asarray(u), np.asarray(v))


def test_pi_saturation_compiled_is_the_python_source():
    def make():
        r = np.random.default_rng(3)
        d = r.normal(0, 1e-6, N)
        a = d * np.where(r.random(N) > 0.5, 1.0, r.uniform(0.5, 1, N))
        a[5] = d[5] * (1 + 1e-12)  # a rounding-level difference
        return (d, a, r.random(N) > 0.5, r.random(N) > 0.2, r.random(N) > 0.8,
                r.normal(0, 1, N))

    a, b = _both(ctl._PI_SATURATION, make)
    assert _same(a[-1], b[-1])


def test_setup1_map_kernels_compiled_are_the_python_source():
    def make():
        r = np.random.default_rng(4)
        x = r.uniform(-0.09, 0.09, N)
        x[0] = -0.1  # on the magnet: singular
        x[1] = np.nan
        f = r.normal(0, 2e-6, N)
        f[2] = 1e-3  # beyond the current limit
        f[3] = np.inf
        xm = np.full(N, -0.1)
        a = prefactor(1.0, 1.4e-8 * (1 + 0.1 * r.random(N)), 3.25)
        return (f, x, xm, a, np.full(N, 3.25), np.full(N, 1.8e-3), np.full(N, 2.0),
                np.zeros(N), np.zeros(N, bool), np.zeros(N, np.int8))

    a, b = _both(act._SETUP1_COMMAND, make)
    for u, v in zip(a[-3:], b[-3:], strict=True):
        assert _same(u, v)
    cur, x, xm, pre, mom, k = a[7], a[1], a[2], a[3], a[4], a[5]
    f1, f2 = np.zeros(N), np.zeros(N)
    act._SETUP1_FORCE.py(cur, x, xm, pre, mom, k, f1)
    act._SETUP1_FORCE.compiled()(cur, x, xm, pre, mom, k, f2)
    assert _same(f1, f2)
    assert a[-1][0] == 1 and a[-1][2] == 2  # the edge cases are there


def test_camera_kernel_compiled_is_the_python_source():
    def make():
        r = np.random.default_rng(5)
        xt = r.uniform(-0.05, 0.05, N)
        xt[4] = np.nan
        pix = np.where(r.random(N) > 0.5, 1e-4, 0.0)
        pix[7] = 1e-4
        xt[7] = 2.5e-4  # a half pixel: round half to even
        std = np.where(r.random(N) > 0.3, 1e-5, 0.0)
        return xt, r.normal(0, 1, N), std, pix, np.zeros(N)

    a, b = _both(cam._MEASURED, make)
    assert _same(a[-1], b[-1])
    assert a[-1][7] == 2e-4


def test_state_feedback_tick_compiled_is_the_python_source():
    """PID, LQI and sliding mode mixed over the entries (the law is per entry), the integral
    clamped or not, anti-windup excess of either sign, masked and first-tick entries."""

    def make():
        r = np.random.default_rng(8)
        xe = r.normal(0, 0.01, N)
        xe[3] = np.nan
        law = r.integers(0, 3, N).astype(np.int64)
        g0 = np.where(law == 0, -r.uniform(1e-5, 1e-4, N), r.uniform(1e-6, 1e-5, N))
        g1 = np.where(law == 0, -r.uniform(1e-6, 1e-5, N), r.uniform(1e-6, 2e-4, N))
        g2 = np.where(law == 2, r.uniform(1e-4, 1e-2, N), r.uniform(1e-6, 1e-4, N))
        bound = np.where(r.random(N) > 0.5, 1e-3, np.inf)
        return (0.5, xe, r.normal(0, 0.01, N), r.normal(0, 1e-8, N), r.normal(0, 0.01, N),
                r.normal(0, 0.01, N), r.normal(0, 0.01, N), r.random(N) > 0.2, law, g0, g1,
                g2, r.uniform(1e-5, 1e-4, N), r.uniform(1e-5, 1e-4, N),
                r.normal(0, 1e-5, N), bound, law != 2, r.random(N) > 0.3,
                r.normal(0, 1e-3, N), r.random(N) > 0.2, np.full(N, 0.4),
                r.normal(0, 1e-6, N), np.zeros(N))

    a, b = _both(sf._SF_TICK, make)
    for u, v in zip(a[1:], b[1:], strict=True):
        assert _same(np.asarray(u), np.asarray(v))
    assert np.isnan(a[-1][3]) and not np.isnan(a[-1]).all()


def test_observer_kernels_compiled_are_the_python_source():
    def raw():
        r = np.random.default_rng(9)
        x = r.normal(0, 0.01, N)
        x[2] = np.nan
        t_prev = np.where(r.random(N) > 0.2, 0.4, 0.5)  # dt = 0 on some: v unchanged
        return (0.5, x, r.random(N) > 0.2, r.uniform(0, 0.2, N), r.random(N) > 0.3, t_prev,
                r.normal(0, 0.01, N), r.normal(0, 0.1, N), np.zeros(N))

    a, b = _both(obs._RAW_TICK, raw)
    for u, v in zip(a[4:], b[4:], strict=True):
        assert _same(u, v)

    def pred():
        r = np.random.default_rng(10)
        z = r.normal(0, 0.01, (N, 3))
        z[1, 2] = np.inf
        return r.normal(0, 1, 12), r.normal(0, 1e-6, N), z, np.zeros((N, 3))

    a, b = _both(obs._KF_PREDICT, pred)
    assert _same(a[-1], b[-1])

    def corr():
        r = np.random.default_rng(11)
        return r.uniform(0, 1, 3), r.normal(0, 0.01, N), r.normal(0, 0.01, (N, 3))

    a, b = _both(obs._KF_CORRECT, corr)
    assert _same(a[-1], b[-1])


@pytest.mark.parametrize("sets", [{"control.kind": "lqi"},
                                  {"control.kind": "smc", "observer.kind": "none"}])
def test_state_feedback_ensemble_on_compiled_ticks_is_on_python_ticks(monkeypatch, sets):
    from sandbox.ensemble import Ensemble
    from sandbox.params import override
    from sandbox.tasks import get

    module = get("setup1")
    base = override(module.default_params(), {"task.duration_s": 1.0, **sets})
    ps = [override(base, {"sim.seed": s}) for s in range(jit.THRESHOLD)]
    fast = Ensemble(module, ps).run()
    monkeypatch.setattr(jit, "THRESHOLD", 10**9)
    slow = Ensemble(module, ps).run()
    drop = {"wall_s", "realtime_factor"}
    assert fast[0].metrics["kernel"] == "lean"
    for a, b in zip(fast, slow, strict=True):
        assert {k: v for k, v in a.metrics.items() if k not in drop} == {
            k: v for k, v in b.metrics.items() if k not in drop}


def test_an_ensemble_on_compiled_ticks_is_the_ensemble_on_python_ticks(monkeypatch):
    """The whole lean loop: an ensemble of THRESHOLD members takes the compiled kernels;
    with the threshold out of reach the same members run the Python source."""
    from sandbox.ensemble import Ensemble
    from sandbox.params import override
    from sandbox.tasks import get

    module = get("setup1")
    base = override(module.default_params(), {"task.duration_s": 2.0})
    n = jit.THRESHOLD
    ps = [override(base, {"sim.seed": s, "control.kp_per_c": -2.0 - 0.1 * s}) for s in range(n)]
    fast = Ensemble(module, ps).run()
    monkeypatch.setattr(jit, "THRESHOLD", 10**9)
    slow = Ensemble(module, ps).run()
    drop = {"wall_s", "realtime_factor"}
    for a, b in zip(fast, slow, strict=True):
        assert {k: v for k, v in a.metrics.items() if k not in drop} == {
            k: v for k, v in b.metrics.items() if k not in drop}


def test_setup2_and_setup3_kernels_compiled_are_the_python_source():
    def make2():
        r = np.random.default_rng(6)
        x = r.uniform(-0.09, 0.09, N)
        x[0], x[1] = -0.1, np.nan  # on the magnet; no measurement
        f = r.normal(0, 2e-6, N)
        f[2] = 1e-3  # beyond the angle range
        bh = np.full(N, 3e-3)
        bh[3] = 0.0  # no coil field: singular
        return (f, x, np.full(N, -0.1), np.full(N, 2e-9), bh, np.full(N, -1.0),
                np.full(N, 1.0), np.zeros((N, 1)), np.zeros(N, bool), np.zeros(N, np.int8))

    a, b = _both(act._SETUP2_COMMAND, make2)
    for u, v in zip(a[-3:], b[-3:], strict=True):
        assert _same(u, v)
    assert {1, 3} <= set(a[-1].tolist())
    f1, f2 = np.zeros(N), np.zeros(N)
    act._SETUP2_FORCE.py(a[-3], *a[1:5], f1)
    act._SETUP2_FORCE.compiled()(a[-3], *a[1:5], f2)
    assert _same(f1, f2)

    def make3():
        r = np.random.default_rng(7)
        x = r.uniform(-0.09, 0.09, N)
        x[0] = 0.1  # on magnet 2
        f = r.normal(0, 2e-6, N)
        f[1] = -1e-3
        return (f, x, np.full(N, -0.1), np.full(N, 0.1), np.full(N, 2e-9 * 3e-3),
                np.full(N, 0.0), np.full(N, 1.0), np.zeros((N, 2)), np.zeros(N, bool),
                np.zeros(N, np.int8))

    a, b = _both(act._SETUP3_COMMAND, make3)
    for u, v in zip(a[-3:], b[-3:], strict=True):
        assert _same(u, v)
    f1, f2 = np.zeros(N), np.zeros(N)
    act._SETUP3_FORCE.py(a[-3], a[1], a[2], a[3], a[4], f1)
    act._SETUP3_FORCE.compiled()(a[-3], a[1], a[2], a[3], a[4], f2)
    assert _same(f1, f2)
