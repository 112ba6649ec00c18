"""Issue 16: per-tick cost of every controller kind, with the paper's and the on-axis map.

One tick is ``controller.update`` (observer included) + ``amap.command`` +
``controller.saturation``, on the scenarios' own maps and trajectories, the measured position
near the reference. The figure is the median over the ticks of the per-tick wall time
(``time.perf_counter``), after a warm-up (the Kalman filter's gain has settled, MPC's plan
is warm). Targets (issue 16): MPC <= 2 ms, the others <= 100 us.
"""

from __future__ import annotations

import math
import statistics
import time
from typing import Any

import numpy as np

from sandbox.control.controller import build_controller
from sandbox.magnetics.actuation import build_actuation_map
from sandbox.params import override

KINDS = ("pi_ff", "pid", "lqi", "smc", "mpc")
MAPS = ("paper", "axis")
CASES = (("setup2", 2, 1), ("setup3", 3, 1), ("two-marbles", "two-marbles", 2))
TARGET_US = {"mpc": 2000.0}
DEFAULT_TARGET_US = 100.0


def tick_us(scenario: str, setup, n: int, kind: str, map_: str, ticks: int) -> float:
    """Median per-tick wall time in us of one controller on one scenario."""
    from sandbox.tasks import get

    mod = get(scenario)
    p = override(mod.default_params(), {"control.kind": kind, "control.map": map_})
    amap = build_actuation_map(p, setup)
    trajs = mod.build(p).trajectories
    ctl = build_controller(p, n, actuation_map=amap, trajectories=trajs)
    times = []
    warm = min(60, ticks)
    for k in range(ticks + warm):
        t = k / 30.0
        ref = np.array([tr(t) for tr in trajs])
        x = ref[:, 0] + 1e-4 * math.sin(0.7 * k)
        t0 = time.perf_counter()
        out = ctl.update(t, x, ref[:, 0], ref[:, 1], ref[:, 2])
        f = getattr(out, "force_n", out)
        res = amap.command(f, x)
        ctl.saturation(f, res.force_n, res.saturated)
        if k >= warm:
            times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e6


def run(repeats: int = 3, ticks: int = 600) -> dict[str, Any]:
    """``{"<scenario>/<kind>+<map>_us": median, ...}``: the median over repeats of medians."""
    out: dict[str, Any] = {}
    for scenario, setup, n in CASES:
        for kind in KINDS:
            for mp in MAPS:
                vals = [tick_us(scenario, setup, n, kind, mp, ticks) for _ in range(repeats)]
                out[f"{scenario}/{kind}+{mp}_us"] = statistics.median(vals)
    return out


def target_us(key: str) -> float:
    """The issue's per-tick target for a result key."""
    kind = key.split("/")[1].split("+")[0]
    return TARGET_US.get(kind, DEFAULT_TARGET_US)


if __name__ == "__main__":
    for k, v in run().items():
        t = target_us(k)
        print(f"{k:32s} {v:8.1f} us  (target <= {t:g} us: {'PASS' if v <= t else 'MISS'})")
