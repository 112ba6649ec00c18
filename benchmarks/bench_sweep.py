"""Throughput of sweeps: 1 worker vs a local pool of 2, and the Dask path's overhead.

Run ``python benchmarks/bench_sweep.py [N_RUNS] [DURATION_S]`` from the repository root, or
call :func:`run`. Every case runs the same ``N`` setup1 runs (seeds 0..N-1, no per-run
folders) through :func:`sandbox.sweep.sweep.run_sweep`; executor start-up (spawning the pool,
starting the LocalCluster) is timed apart from the runs.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from sandbox.sweep.executors import DaskExecutor, InProcessExecutor, LocalPoolExecutor
from sandbox.sweep.spec import build_runs
from sandbox.sweep.sweep import MACHINE_COLUMNS, run_sweep


def _time(make, runs, duration_s: float, root: Path, name: str):
    t0 = time.perf_counter()
    ex = make()
    t1 = time.perf_counter()
    with ex:
        res = run_sweep("setup1", runs, root / name, ex, duration_s=duration_s, run_dirs=False)
    t2 = time.perf_counter()
    if res.n_ok != len(runs):
        raise RuntimeError(f"{name}: {res.n_failed} of {len(runs)} runs failed")
    table = [{k: v for k, v in r.items() if k not in MACHINE_COLUMNS} for r in res.rows]
    return t1 - t0, t2 - t1, table


def run(
    n_runs: int = 1000, duration_s: float = 50.0, workers: int = 2, dask: bool = True
) -> dict[str, float]:
    """Seconds per run for each executor, the pool's speed-up and Dask's overhead per run.

    Returns
    -------
    dict
        ``serial_s_per_run``, ``pool_s_per_run``, ``pool_speedup`` (serial / pool),
        ``pool_startup_s``; with Dask installed and ``dask``: ``dask_s_per_run``,
        ``dask_startup_s``, ``dask_overhead_s_per_run`` (dask - pool, per run; negative means
        Dask was faster), ``dask_speedup``; ``identical`` is 1.0 when every executor gave the
        same table (machine columns aside).
    """
    runs = build_runs(n_seeds=n_runs)
    out: dict[str, float] = {
        "n_runs": float(n_runs),
        "duration_s": duration_s,
        "workers": float(workers),
    }
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        _, t_serial, ref = _time(InProcessExecutor, runs, duration_s, root, "serial")
        up, t_pool, pool = _time(lambda: LocalPoolExecutor(workers), runs, duration_s, root, "pool")
        out.update(
            serial_s_per_run=t_serial / n_runs,
            pool_s_per_run=t_pool / n_runs,
            pool_speedup=t_serial / t_pool,
            pool_startup_s=up,
        )
        same = pool == ref
        if dask:
            try:  # (``import dask.distributed`` would rebind the flag to the module)
                from dask import distributed  # noqa: F401
            except ImportError:
                dask = False
        if dask:
            up, t_dask, dtab = _time(
                lambda: DaskExecutor("local", workers), runs, duration_s, root, "dask"
            )
            out.update(
                dask_s_per_run=t_dask / n_runs,
                dask_startup_s=up,
                dask_overhead_s_per_run=(t_dask - t_pool) / n_runs,
                dask_speedup=t_serial / t_dask,
            )
            same = same and dtab == ref
        out["identical"] = 1.0 if same else 0.0
    return out


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 40
    d = float(sys.argv[2]) if len(sys.argv) > 2 else 50.0
    for key, v in run(n, d).items():
        print(f"{key:26s} {v:10.4f}")
