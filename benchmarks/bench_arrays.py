"""Issue 29: force allocation per tick for 3 marbles and 5 actuators, and ``array map``.

``python -m benchmarks.bench_arrays``: the median time of :meth:`ArrayMap.command` over a run
of ticks along the ``three-marbles`` trajectories at 30 Hz (warm-started as in a run; forces
of up to 100 nN per marble), target <= 200 us; the same ticks for an ensemble's members in
one :meth:`StackedArrayMap.command_batch` (the allocator's tick kernel over 250 members,
numba's compilation of it), CPU us a member a tick; and the 100 x 100 ``array map`` of Setup
3's two-marble layout, target <= 10 s.
"""

from __future__ import annotations

import math
import statistics
import time
from typing import Any

import numpy as np

from sandbox.arrays.allocation import ArrayMap, array_map_for
from sandbox.arrays.layout import load_layout
from sandbox.params import default_params

PERIOD_S = 1.0 / 30.0


def allocation(ticks: int = 3000) -> dict[str, Any]:
    """Median and 90th percentile of one allocation (us), and how many ticks saturated."""
    p = default_params()
    amap = array_map_for(load_layout("three-marbles-designed"), p)
    times = []
    cpus: list[int] = []  # CPU time per tick, ns: the median less inflated by a shared machine
    sat = 0
    iters = []
    cpu0 = time.process_time()
    for k in range(ticks):
        t = k * PERIOD_S
        x = [-0.04 + 0.01 * math.sin(2 * math.pi * t / 40), 0.01 * math.sin(2 * math.pi * t / 30),
             0.04 + 0.01 * math.sin(2 * math.pi * t / 50)]
        f = [1e-7 * math.sin(0.7 * t + j) for j in range(3)]
        t0, c0 = time.perf_counter(), time.process_time_ns()
        r = amap.command(f, x)
        times.append(time.perf_counter() - t0)
        cpus.append(time.process_time_ns() - c0)
        sat += r.saturated
        iters.append(r.iterations)
    cpu = (time.process_time() - cpu0) / ticks
    times.sort()
    return {
        "cpu_mean_us": cpu * 1e6,  # CPU time: less inflated than wall time on a loaded machine
        "marbles": 3, "actuators": amap.n_states,
        "median_us": statistics.median(times) * 1e6,
        "cpu_median_us": statistics.median(cpus) * 1e-3,
        "p90_us": times[int(0.9 * len(times))] * 1e6,
        "mean_iterations": sum(iters) / len(iters),
        "saturated_ticks": sat, "ticks": ticks,
    }


def batched(ticks: int = 600, members: int = 250) -> dict[str, Any]:
    """CPU us a member a tick of :meth:`StackedArrayMap.command_batch` over ``members`` members
    along :func:`allocation`'s ticks (the first call, numba's compile or its disk cache's load,
    timed apart)."""
    p = default_params()
    lay = load_layout("three-marbles-designed")
    stack = ArrayMap.stack([array_map_for(lay, p) for _ in range(members)])

    def tick(k: int) -> None:
        t = k * PERIOD_S
        x = [-0.04 + 0.01 * math.sin(2 * math.pi * t / 40), 0.01 * math.sin(2 * math.pi * t / 30),
             0.04 + 0.01 * math.sin(2 * math.pi * t / 50)]
        f = [1e-7 * math.sin(0.7 * t + j) for j in range(3)]
        stack.command_batch(np.tile(f, members), np.tile(x, members))

    c0 = time.process_time()
    tick(0)
    first = time.process_time() - c0
    c0 = time.process_time()
    for k in range(1, ticks):
        tick(k)
    cpu = (time.process_time() - c0) / (ticks - 1) / members
    return {"members": members, "cpu_us_member_tick": cpu * 1e6, "first_call_cpu_s": first}


def array_map(n: int = 100) -> dict[str, Any]:
    """Wall time (s) of the N = 2 map of Setup 3's two-marble layout on an n x n grid."""
    from sandbox.arrays.mapping import pair_map

    p = default_params()
    from sandbox.arrays.layout import layout_from_setup

    t0, c0 = time.perf_counter(), time.process_time()
    pair_map(layout_from_setup(p, "two-marbles"), p, n)
    return {"grid": f"{n}x{n}", "wall_s": time.perf_counter() - t0,
            "cpu_s": time.process_time() - c0}


def run(repeats: int = 1, quick: bool = False) -> dict[str, Any]:
    """Both figures (``quick``: a short run and a 20 x 20 map)."""
    out = {"allocation": allocation(200 if quick else 3000),
           "batched": batched(50 if quick else 600, 20 if quick else 250)}
    try:
        out["map"] = array_map(20 if quick else 100)
    except ImportError:
        pass
    return out


if __name__ == "__main__":
    for k, v in run().items():
        print(k, v)
