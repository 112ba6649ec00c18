"""Item 6: one control tick, ``controller.update`` + ``amap.command`` + ``controller.saturation``.

For Setups 1, 2, 3 and the two-marble map, with the scenarios' own controllers and maps, on a
sweep of measured positions and references (the marbles near their set-points).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from benchmarks import median_time_s
from sandbox.control.controller import gains_from_params
from sandbox.magnetics.actuation import build_actuation_map
from sandbox.params import default_params

CASES = ((1, 1), (2, 1), (3, 1), ("two-marbles", 2))
PERIOD_S = 1.0 / 30.0


def _time_ticks(ctl, amap, inputs, repeats: int) -> float:
    """Median wall time (s) of one pass over the ticks of ``inputs`` = (x, x_d, v_d, a_d)."""
    xs, xd, vd, ad = inputs
    state = {"t": 0.0}

    def go() -> None:
        t = state["t"]
        for k in range(len(xs)):
            f = ctl.update(t + k * PERIOD_S, xs[k], xd[k], vd[k], ad[k])
            res = amap.command(f, xs[k])
            ctl.saturation(f, res.force_n, res.saturated)
        state["t"] = t + len(xs) * PERIOD_S

    return median_time_s(go, repeats)


def run(repeats: int = 5, ticks: int = 2000) -> dict[str, Any]:
    """Median us per tick for each map."""
    p = default_params()
    out: dict[str, Any] = {}
    for setup, n in CASES:
        ctl = gains_from_params(p, n)
        amap = build_actuation_map(p, setup)
        ks = range(ticks)
        xs = [
            np.array([0.01 * math.sin(0.01 * k) + 0.004 * j - 0.002 for j in range(n)]) for k in ks
        ]
        xd = [x + 1e-4 for x in xs]
        vd = [np.full(n, 1e-3)] * ticks
        ad = [np.zeros(n)] * ticks
        key = f"setup{setup}_us" if setup != "two-marbles" else "two_marbles_us"
        out[key] = _time_ticks(ctl, amap, (xs, xd, vd, ad), repeats) / ticks * 1e6
    return out


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k:16s} {v:.2f} us")
