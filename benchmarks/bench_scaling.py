"""Item 3: how the cost grows with the simulated duration and the number of marbles.

Duration: Setup 1 (closed loop, no rendering) for 10, 50 and 200 s. Marbles: N ferrofluid
marbles 8 mm apart on the axis of a channel made long enough for them (the magnet beyond its
end), induced marble-marble force (``sim.interaction_cutoff_m`` = 4 cm) and capillarity on,
a held coil current, stepped for a fixed simulated time (10 s; building the world is timed
apart). 64 and 128 marbles are stepped too, to show what the cut-offs buy beyond the issue's
range. The exponents are least-squares slopes of log(wall time) on log(size).
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from benchmarks import median_time_s
from benchmarks.bench_realtime import run_sandbox
from sandbox.magnetics.model import build_field_model
from sandbox.magnetics.plant_io import ActuatorCommand
from sandbox.params import default_params, override
from sandbox.tasks import setup1
from sandbox.world import World

DURATIONS_S = (10.0, 50.0, 200.0)
MARBLES = (1, 2, 4, 8, 16, 32)
MARBLES_LARGE = (64, 128)
SPACING_M = 0.008
INTERACTION_CUTOFF_M = 0.04  # the induced force is < 5e-4 of the magnet's force beyond it


def fit_exponent(sizes, times) -> float:
    """Least-squares slope of ``log(times)`` against ``log(sizes)``."""
    return float(
        np.polyfit(np.log(np.asarray(sizes, float)), np.log(np.asarray(times, float)), 1)[0]
    )


def marble_world(n: int) -> World:
    """A channel with ``n`` ferrofluid marbles ``SPACING_M`` apart, interactions on."""
    half = n * SPACING_M / 2.0 + 0.01
    p = override(
        default_params(),
        {
            "channel.half_length_m": half,
            "magnets.distance_m": half + 0.02,
            "sim.marble_interaction": True,
            "sim.interaction_cutoff_m": INTERACTION_CUTOFF_M,
        },
    )
    w = World(p, build_field_model(p, 1), initial_command=ActuatorCommand(0.5, (0.0,)))
    for k in range(n):
        w.add_ferrofluid_marble((k - (n - 1) / 2.0) * SPACING_M)
    return w


def run(
    repeats: int = 5,
    durations_s=DURATIONS_S,
    marbles=MARBLES,
    sim_s: float = 10.0,
    marbles_large=MARBLES_LARGE,
) -> dict[str, Any]:
    """Median wall times (s) per duration and per marble count, and the fitted exponents."""
    out: dict[str, Any] = {}
    t_dur = []
    for d in durations_s:
        params = override(setup1.default_params(), {"task.duration_s": d})
        t_dur.append(median_time_s(functools.partial(run_sandbox, params), repeats, warmup=0))
    out["duration_wall_s"] = dict(zip((f"{d:g}" for d in durations_s), t_dur, strict=True))
    sizes = tuple(marbles) + tuple(marbles_large)
    t_n, t_build = [], []
    for n in sizes:
        worlds: list[World] = []

        def build(n: int = n, worlds: list[World] = worlds) -> None:
            worlds.append(marble_world(n))

        t_build.append(median_time_s(build, repeats, warmup=0))

        def go(worlds: list[World] = worlds) -> None:
            worlds.pop().advance_to(sim_s)

        t_n.append(median_time_s(go, repeats, warmup=0))
    steps = round(sim_s / default_params().sim.dt_s)
    out["marbles_sim_s"] = sim_s
    out["marbles_wall_s"] = dict(zip((str(n) for n in sizes), t_n, strict=True))
    out["marbles_build_s"] = dict(zip((str(n) for n in sizes), t_build, strict=True))
    out["marbles_us_per_marble_step"] = {
        str(n): t / n / steps * 1e6 for n, t in zip(sizes, t_n, strict=True)
    }
    k = len(marbles)
    out["duration_exponent"] = fit_exponent(durations_s, t_dur) if len(durations_s) > 1 else 1.0
    out["marbles_exponent"] = fit_exponent(marbles, t_n[:k]) if k > 1 else 1.0
    big = [i for i, n in enumerate(sizes) if n >= 8]
    out["marbles_exponent_8_up"] = (
        fit_exponent([sizes[i] for i in big], [t_n[i] for i in big]) if len(big) > 1 else 1.0
    )
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
