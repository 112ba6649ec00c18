"""Issue 25: one control loop for one run and for ten thousand; the options, measured.

``python -m benchmarks.bench_one_loop [--old PATH] [--mc RUNS]``

1. **The tick kernels** (PI + feed-forward update, Setup 1's map and force, the camera's
   measurement: one tick of N entries) as the product runs them, side by side with the
   simplest other ways, N = 1, 250, 10,000:

   * ``python``: the kernels' Python source, uncompiled (the reference);
   * ``numba``: numba's ``njit`` of the same source (``sandbox.jit``), after compilation;
   * ``numpy``: the same arithmetic as whole-array numpy expressions (what the ensemble did
     before, and what a researcher would write): :func:`_numpy_tick` below, a baseline of
     this benchmark only, not on any trajectory's path;

   plus numba's import time and the kernels' compile time (a cold cache) and load time (a
   warm one).
2. **The ensemble** (setup1, the lean loop): CPU per run for N = 1 and N = 250 with the
   kernels uncompiled and compiled; with ``--old PATH`` (a checkout of main before issue 25,
   whose lean loop ran controller, map and camera in C) the same measured there.
3. **Whole processes**: ``sandbox run setup1 --no-plots --quiet`` against the plain scalar
   script (``benchmarks/plain.py``), alternating, median of 5 (and ``--old``'s).
4. **Setups 1-3 in ensembles of 250**: CPU per 50-s run (``--only setups``, and ``--old``'s).
5. **Controller kinds**: CPU per 10-s setup1 run in an ensemble of 50, per ``control.kind``
   (best of 3), and its ratio to PI + FF's; ``--kinds-scenario two-marbles`` (or
   ``three-marbles``) the same on that scenario (a kind the scenario does not take, or whose
   ensemble is refused, is left out).
6. ``--mc RUNS``: ``sandbox robust setup1 --uncertain beta=10% --runs RUNS --ensemble 250``,
   wall and CPU (children included).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
MU0 = 4e-7 * math.pi


def _inputs(n: int) -> dict[str, Any]:
    r = np.random.default_rng(0)
    return {
        "x": r.uniform(-0.03, 0.03, n), "xd": r.uniform(-0.03, 0.03, n),
        "vd": r.normal(0, 1e-3, n), "ad": r.normal(0, 1e-4, n),
        "noise": r.normal(0, 1, n), "std": np.full(n, 1e-5), "pix": np.full(n, 1e-5),
        "kp": np.full(n, -5.6e-5), "ki": np.full(n, -2.8e-6), "c": np.full(n, 2.8e-5),
        "m": np.full(n, 1.7e-5), "ff": np.ones(n, bool), "aw": np.ones(n, bool),
        "bound": np.full(n, 0.36), "integral": np.zeros(n), "t_prev": np.zeros(n),
        "excess": np.zeros(n), "active": np.ones(n, bool), "xm": np.full(n, -0.1),
        "a": np.full(n, 3.0 * 1.0 * 1.4e-8 * 3.25 / (4 * math.pi)), "mom": np.full(n, 3.25),
        "k": np.full(n, 1.817e-3), "imax": np.full(n, 2.0), "rounding": np.zeros(n, bool),
    }


def _kernel_tick(d: dict[str, Any], compiled: bool) -> Any:
    """One tick of N entries through the product's kernels (Python or numba)."""
    from sandbox.control import controller as ctl
    from sandbox.magnetics import actuation as act
    from sandbox.world import camera as cam

    ks = [cam._MEASURED, ctl._PI_TICK, act._SETUP1_COMMAND, act._SETUP1_FORCE,
          ctl._PI_SATURATION]
    fns = [k.compiled() if compiled else k.py for k in ks]
    if any(f is None for f in fns):
        raise SystemExit("numba is not installed: pip install 'fm-sandbox[fast]'")
    meas, pi, cmd, frc, sat = (f for f in fns if f is not None)
    n = d["x"].shape[0]
    x, f, cur, force = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    s, reason = np.empty(n, bool), np.empty(n, np.int8)

    def go() -> None:
        meas(d["x"], d["noise"], d["std"], d["pix"], x)
        pi(0.5, x, d["xd"], d["vd"], d["ad"], d["active"], d["kp"], d["ki"], d["c"], d["m"],
           d["ff"], d["aw"], d["bound"], d["integral"], d["t_prev"], d["excess"], f)
        cmd(f, x, d["xm"], d["a"], d["mom"], d["k"], d["imax"], cur, s, reason)
        frc(cur, x, d["xm"], d["a"], d["mom"], d["k"], force)
        sat(f, force, s, d["active"], d["rounding"], d["excess"])

    return go


def _numpy_tick(d: dict[str, Any]) -> Any:
    """The same tick as whole-array numpy expressions (the baseline; powers through libm
    per element, as the product needs them for its bits)."""
    def pw(a: np.ndarray, e: float) -> np.ndarray:
        return np.array([math.pow(v, e) for v in a.tolist()])

    def go() -> None:
        x = np.round((d["x"] + d["noise"] * d["std"]) / d["pix"]) * d["pix"]
        e = x - d["xd"]
        step = e * (0.5 - d["t_prev"])
        step = np.where(d["aw"] & ((d["ki"] * step) * d["excess"] > 0), 0.0, step)
        integ = np.minimum(np.maximum(d["integral"] + step, -d["bound"]), d["bound"])
        integ = np.where(d["active"], integ, d["integral"])
        f = d["kp"] * e + d["ki"] * integ
        f = np.where(d["ff"], (f + d["c"] * d["vd"]) + d["m"] * d["ad"], f)
        rs = x - d["xm"]
        r = np.maximum(np.abs(rs), 1e-4)
        sign = np.where(rs >= 0, 1.0, -1.0)
        r3, r4 = pw(r, 3.0), pw(r, 4.0)
        i = (sign * f * r4 / d["a"] + MU0 * d["mom"] / (4 * math.pi * r3)) / d["k"]
        cur = np.minimum(np.maximum(i, -d["imax"]), d["imax"])
        sat = cur != i
        force = sign * d["a"] * (d["k"] * cur - MU0 * d["mom"] / (4 * math.pi * r3)) / r4
        ex = f - force
        np.where(sat & (np.abs(ex) > 1e-9 * np.abs(f)), ex, 0.0)

    return go


def _per_call_us(fn: Any, n: int) -> float:
    fn()
    reps = max(3, min(2000, int(2e5 / max(n, 1))))
    best = math.inf
    for _ in range(3):
        t = time.perf_counter()
        for _ in range(reps):
            fn()
        best = min(best, (time.perf_counter() - t) / reps)
    return best * 1e6


def kernels() -> dict[str, Any]:
    """us per tick of N entries for each option; numba's import and compile times."""
    out: dict[str, Any] = {}
    code = "import time; t = time.perf_counter(); import numba; print(time.perf_counter() - t)"
    try:
        out["numba_import_s"] = float(subprocess.run(
            [sys.executable, "-c", "import numpy; " + code], capture_output=True, text=True,
            check=True).stdout)
    except (subprocess.CalledProcessError, ValueError):
        out["numba_import_s"] = None
    with tempfile.TemporaryDirectory() as cache:
        compile_code = ("import time, numpy as np; from benchmarks.bench_one_loop import "
                        "_inputs, _kernel_tick; t = time.perf_counter(); "
                        "_kernel_tick(_inputs(8), True)(); print(time.perf_counter() - t)")
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for key in ("numba_compile_cold_s", "numba_load_warm_s"):
            r = subprocess.run([sys.executable, "-c", compile_code], capture_output=True,
                               text=True, cwd=ROOT, env=env)
            out[key] = float(r.stdout) if r.returncode == 0 else None
    from sandbox import jit

    for n in (1, 250, 10000):
        d = _inputs(n)
        row = {"python": _per_call_us(_kernel_tick(dict(d), False), n),
               "numpy": _per_call_us(_numpy_tick(dict(d)), n)}
        if jit._load() is not None:
            row["numba"] = _per_call_us(_kernel_tick(dict(d), True), n)
        out[f"N={n}"] = row
    return out


_ENSEMBLE = """
import sys, time, json
from sandbox.tasks import get
from sandbox.params import override
from sandbox.ensemble import Ensemble
m = get("setup1"); base = m.default_params(); out = {}
for n in (1, 250):
    ps = [override(base, {"sim.seed": s}) for s in range(n)]
    Ensemble(m, ps[:8]).run()  # warm: the kernel built, numba compiled
    best = 1e9
    for _ in range(3 if n > 1 else 7):
        ens = Ensemble(m, ps)
        t = time.process_time(); ens.run(); best = min(best, time.process_time() - t)
    out[n] = best / n * 1e3
print(json.dumps(out))
"""


def ensemble(old: str | None) -> dict[str, Any]:
    """CPU ms per setup1 run on the lean loop, N = 1 and 250: numba, Python, old."""
    out: dict[str, Any] = {}
    cases = [("numba", {}, ROOT), ("python", {"FM_SANDBOX_JIT": "python"}, ROOT)]
    if old:
        cases.append(("old (C lockstep)", {"PYTHONPATH": old}, Path(old)))
    for name, env, cwd in cases:
        r = subprocess.run([sys.executable, "-c", _ENSEMBLE], capture_output=True, text=True,
                           cwd=cwd, env={**os.environ, **env}, check=True)
        out[name] = {f"N={k}": v for k, v in json.loads(r.stdout).items()}
    return out


_SETUPS = """
import time, json
from sandbox.tasks import get
from sandbox.params import override
from sandbox.ensemble import Ensemble
out = {}
for name in ("setup1", "setup2", "setup3"):
    m = get(name)
    ps = [override(m.default_params(), {"sim.seed": s}) for s in range(250)]
    Ensemble(m, ps[:8]).run()  # warm
    best = 1e9
    for _ in range(2):
        t = time.process_time(); Ensemble(m, ps).run(); best = min(best, time.process_time() - t)
    out[name] = best / 250 * 1e3
print(json.dumps(out))
"""


def setups(old: str | None) -> dict[str, Any]:
    """CPU ms per 50-s run of setup1, setup2 and setup3 in ensembles of 250 (and ``--old``'s)."""
    out: dict[str, Any] = {}
    cases: list[tuple[str, dict[str, str], Path]] = [("now", {}, ROOT)]
    if old:
        cases.append(("old", {"PYTHONPATH": old}, Path(old)))
    for name, env, cwd in cases:
        r = subprocess.run([sys.executable, "-c", _SETUPS], capture_output=True, text=True,
                           cwd=cwd, env={**os.environ, **env}, check=True)
        out[name] = json.loads(r.stdout)
    return out


def processes(old: str | None, repeats: int = 5) -> dict[str, Any]:
    """Median whole-process wall s: the plain script and ``sandbox run setup1``."""
    runs: dict[str, tuple[list[str], Path, dict[str, str]]] = {
        "plain script": ([sys.executable, "benchmarks/plain.py"], ROOT, {}),
        "sandbox run setup1": ([sys.executable, "-m", "sandbox", "run", "setup1",
                                "--no-plots", "--quiet"], ROOT, {}),
    }
    if old:
        runs["old sandbox run setup1"] = (runs["sandbox run setup1"][0], Path(old),
                                          {"PYTHONPATH": old})
    times: dict[str, list[float]] = {k: [] for k in runs}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(repeats + 1):  # alternating; the first round warms the caches
            for name, (argv, cwd, env) in runs.items():
                a = argv + (["--out", f"{tmp}/{k}-{len(times[name])}", "--overwrite"]
                            if "sandbox" in argv else [])
                t = time.perf_counter()
                subprocess.run(a, cwd=cwd, env={**os.environ, **env}, check=True,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                if k:
                    times[name].append(time.perf_counter() - t)
    med = {k: float(np.median(v)) for k, v in times.items()}
    out: dict[str, Any] = dict(med)
    out["ratio (sandbox / plain)"] = med["sandbox run setup1"] / med["plain script"]
    if old:
        out["old ratio"] = med["old sandbox run setup1"] / med["plain script"]
    return out


def kinds(members: int = 50, duration_s: float = 10.0, repeats: int = 3,
          scenario: str = "setup1") -> dict[str, float]:
    """CPU ms per ``scenario`` run of ``duration_s`` in an ensemble of ``members``, per
    controller kind (and PI + FF with the Kalman observer, PID on the raw observer), best of
    ``repeats`` (building the members included: it is part of a run's cost). A kind the
    scenario refuses (three-marbles' MPC) or whose ensemble is not made is left out."""
    from sandbox.ensemble import Ensemble
    from sandbox.errors import ConfigError, ParameterError
    from sandbox.params import override
    from sandbox.tasks import get

    m = get(scenario)
    out: dict[str, float] = {}
    for kind, extra in (("pi_ff", {}), ("pi_ff+kalman", {"observer.kind": "kalman"}),
                        ("pid", {"control.kind": "pid"}),
                        ("pid+raw", {"control.kind": "pid", "observer.kind": "none"}),
                        ("lqi", {"control.kind": "lqi"}), ("smc", {"control.kind": "smc"}),
                        ("mpc", {"control.kind": "mpc"})):
        try:
            base = override(m.default_params(), {"task.duration_s": duration_s, **extra})
            ps = [override(base, {"sim.seed": s}) for s in range(members)]
            Ensemble(m, ps[:8]).run()  # warm (numba's cache, imports)
        except (ConfigError, ParameterError) as e:
            print(f"{scenario} {kind}: left out ({str(e).splitlines()[0]})", file=sys.stderr)
            continue
        best = math.inf
        for _ in range(repeats):
            t = time.process_time()
            Ensemble(m, ps).run()
            best = min(best, time.process_time() - t)
        out[kind] = best / members * 1e3
    return out


def monte_carlo(runs: int) -> dict[str, Any]:
    """``sandbox robust setup1 ... --runs RUNS --ensemble 250``: wall and CPU s."""
    with tempfile.TemporaryDirectory() as tmp:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "sandbox", "robust", "setup1", "--uncertain",
                        "beta=10%", "--runs", str(runs), "--ensemble", "250", "--no-plot",
                        "--quiet", "--out", tmp + "/mc"], cwd=ROOT, check=True,
                       stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"runs": runs, "wall_s": wall, "cpu_s": cpu, "ms_cpu_per_run": cpu / runs * 1e3}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_one_loop")
    ap.add_argument("--old", help="a checkout of main before issue 25, for the old figures")
    ap.add_argument("--mc", type=int, default=0, help="also the robust Monte Carlo of N runs")
    ap.add_argument("--only", choices=("kernels", "ensemble", "processes", "mc", "kinds",
                                           "setups"))
    ap.add_argument("--kinds-scenario", default="setup1",
                    help="the scenario of the controller kinds' figures (default setup1)")
    a = ap.parse_args(argv)
    res: dict[str, Any] = {}
    if a.only in (None, "kernels"):
        res["kernels"] = kernels()
    if a.only in (None, "ensemble"):
        res["ensemble_ms_cpu_per_run"] = ensemble(a.old)
    if a.only in (None, "processes"):
        res["whole_process_s"] = processes(a.old)
    if a.only in (None, "setups"):
        res["setups_ms_cpu_per_run"] = setups(a.old)
    if a.only in (None, "kinds"):
        res["kinds_ms_cpu_per_10s_run"] = ks = kinds(scenario=a.kinds_scenario)
        if "pi_ff" in ks:  # the issue's figure: each kind's cost against PI + FF's
            res["kinds_ratio_to_pi_ff"] = {k: v / ks["pi_ff"] for k, v in ks.items()}
    if a.mc and a.only in (None, "mc"):
        res["monte_carlo"] = monte_carlo(a.mc)
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
