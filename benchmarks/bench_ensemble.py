"""Issue 15: ensembles. Cost per member-step against N, and the Monte Carlo of setup1.

* ``curve``: setup1 ensembles of N = 1, 10, 100, 1000 members (own seeds), ``duration_s``
  simulated; us per member-step (a member-step is one 1/300 s physics step of one member,
  with its share of the control ticks) in wall time and in this process's CPU time, the
  ensemble's construction timed apart.
* ``monte_carlo``: ``sandbox robust setup1 --runs R --ensemble E --workers W`` (randomised
  plant: marble volume and beta 10 %, coil constant and magnet moment 5 %), whole command
  timed from process start.

``python -m benchmarks.bench_ensemble [--mc RUNS] [--ensemble E] [--workers W]``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
UNCERTAIN = (
    "marble.volume_m3=10%",
    "marble.beta=10%",
    "coil.k_t_per_a=5%",
    "magnets.moment_a_m2=5%",
)


def curve(ns=(1, 10, 100, 1000), duration_s: float = 3.0, repeats: int = 3) -> dict[str, Any]:
    """us per member-step (wall and CPU, best of ``repeats``) for each ensemble size."""
    from sandbox.ensemble import Ensemble
    from sandbox.params import override
    from sandbox.tasks import get

    module = get("setup1")
    base = override(module.default_params(), {"task.duration_s": duration_s})
    out: dict[str, Any] = {"duration_s": duration_s, "wall_us": {}, "cpu_us": {}, "build_s": {}}
    for n in ns:
        ps = [override(base, {"sim.seed": s}) for s in range(n)]
        steps = n * round(duration_s / base.sim.dt_s)
        best_w = best_c = float("inf")
        for _ in range(max(1, repeats)):
            t0 = time.perf_counter()
            ens = Ensemble(module, ps)
            out["build_s"][n] = time.perf_counter() - t0
            w, c = time.perf_counter(), time.process_time()
            ens.run()
            best_w = min(best_w, time.perf_counter() - w)
            best_c = min(best_c, time.process_time() - c)
        out["wall_us"][n] = best_w / steps * 1e6
        out["cpu_us"][n] = best_c / steps * 1e6
    out["load_1min"] = os.getloadavg()[0]
    return out


def monte_carlo(runs: int = 1000, ensemble: int = 100, workers: int = 2) -> dict[str, Any]:
    """Wall time of ``sandbox robust setup1`` over ``runs`` randomised plants, s."""
    with tempfile.TemporaryDirectory(prefix="bench-mc-") as tmp:
        cmd = [
            sys.executable,
            "-m",
            "sandbox",
            "robust",
            "setup1",
            "--runs",
            str(runs),
            "--ensemble",
            str(ensemble),
            "--workers",
            str(workers),
            "--out",
            tmp,
            "--no-plot",
            "--quiet",
        ]
        for u in UNCERTAIN:
            cmd += ["--uncertain", u]
        load0 = os.getloadavg()[0]
        t0 = time.perf_counter()
        subprocess.run(cmd, cwd=ROOT, check=True)
        wall = time.perf_counter() - t0
        n_rows = sum(1 for _ in open(Path(tmp) / "results.csv")) - 1
    return {
        "runs": runs,
        "ensemble": ensemble,
        "workers": workers,
        "wall_s": wall,
        "rows": n_rows,
        "load_1min_before": load0,
        "load_1min_after": os.getloadavg()[0],
    }


def run(repeats: int = 3, quick: bool = False) -> dict[str, Any]:
    """The curve (what ``python -m benchmarks`` reports)."""
    if quick:
        return curve((1, 2), duration_s=0.1, repeats=1)
    return curve(repeats=repeats)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_ensemble")
    ap.add_argument("--mc", type=int, default=0, help="also the Monte Carlo of this many runs")
    ap.add_argument("--ensemble", type=int, default=100)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration", type=float, default=3.0)
    a = ap.parse_args()
    c = curve(duration_s=a.duration)
    for n in c["wall_us"]:
        print(
            f"N={n:5d}  {c['wall_us'][n]:7.2f} us wall  {c['cpu_us'][n]:7.2f} us CPU per "
            f"member-step  (build {c['build_s'][n]:.2f} s)"
        )
    print(f"load {c['load_1min']:.1f}")
    if a.mc:
        print(monte_carlo(a.mc, a.ensemble, a.workers))
