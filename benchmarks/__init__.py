"""Benchmarks of the sandbox (issue 6): run them all with ``python -m benchmarks``.

Each ``bench_*.py`` module has ``run(repeats=..., quick=False) -> dict`` (figures in the units
named by their keys); :mod:`benchmarks.__main__` collects them into ``benchmarks.json`` and a
markdown table. Timings are medians over ``repeats`` runs of :func:`time.perf_counter`.
Benchmarks are not tests: ``tests/benchmarks`` only checks that the code runs on a tiny case.
"""

from __future__ import annotations

import platform
import statistics
import time
from collections.abc import Callable
from typing import Any


def median_time_s(fn: Callable[[], Any], repeats: int, warmup: int = 1) -> float:
    """Median wall time of ``fn()`` in s over ``repeats`` calls, after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def machine() -> dict[str, Any]:
    """The machine the figures were taken on: cores, CPU, Python and library versions."""
    import os

    import numpy
    import pymunk
    import scipy

    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "nproc": os.cpu_count(),
        "cpu": cpu,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "pymunk": pymunk.version,
    }
