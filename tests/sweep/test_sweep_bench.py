"""The sweep benchmark on a tiny case (the numbers themselves are not checked)."""

from __future__ import annotations

import importlib.util
from pathlib import Path


def test_bench_sweep_tiny():
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_sweep.py"
    spec = importlib.util.spec_from_file_location("bench_sweep", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    r = mod.run(n_runs=2, duration_s=1.0, workers=2, dask=False)
    assert r["identical"] == 1.0
    assert r["serial_s_per_run"] > 0 and r["pool_speedup"] > 0
