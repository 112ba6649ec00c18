"""Item 1: the realtime factor of Setup 1 against the hand-written solve_ivp script.

Both run the same parameters, controller, actuation map and one-frame camera latency, without
camera noise or quantisation. The like-for-like check compares the true x at every tick:
``max |x_sandbox - x_script|`` must stay below 0.05 mm.

Both sides use the configured controller (anti-windup included: it acts only on ticks where
the actuation map reports saturation, so rounding differences between the two integrators do
not steer the integral). The timings are taken on the same noise-free parameters and on the
default Setup 1.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from benchmarks import median_time_s
from benchmarks.handwritten import run_handwritten
from sandbox.control.loop import run_loop
from sandbox.params import override
from sandbox.tasks import setup1

NOISE_FREE = {"camera.noise_std_m": 0.0, "camera.pixel_size_m": 0.0}
TOLERANCE_MM = 0.05


def run_sandbox(params) -> np.ndarray:
    """Setup 1 on the simulated world (no rendering, no files); true x at every tick, m."""
    world = setup1.make_world(params)
    sc = setup1.build(params)
    res = run_loop(
        world,
        sc.controller,
        sc.actuation_map,
        sc.trajectories,
        duration_s=sc.duration_s,
        period_s=1.0 / params.camera.fps,
        controlled=sc.controlled,
    )
    return np.array([r["x0_true_m"] for r in res.rows])


def run(repeats: int = 5, duration_s: float = 50.0) -> dict[str, Any]:
    """Median wall times (s), realtime factors and the trajectory check (mm)."""
    base = override(setup1.default_params(), {"task.duration_s": duration_s})
    free = override(base, NOISE_FREE)
    _, x_ref = run_handwritten(free)
    x_sb = run_sandbox(free)
    max_dx_mm = float(np.max(np.abs(x_sb - x_ref)) * 1e3)
    t_hand = median_time_s(lambda: run_handwritten(free), repeats, warmup=0)
    t_sb = median_time_s(lambda: run_sandbox(free), repeats)
    t_default = median_time_s(lambda: run_sandbox(base), repeats)
    return {
        "duration_s": duration_s,
        "max_dx_mm": max_dx_mm,
        "trajectory_ok": bool(max_dx_mm < TOLERANCE_MM),
        "handwritten_wall_s": t_hand,
        "sandbox_wall_s": t_sb,
        "handwritten_realtime_factor": duration_s / t_hand,
        "sandbox_realtime_factor": duration_s / t_sb,
        "sandbox_default_setup1_realtime_factor": duration_s / t_default,
        "speedup": t_hand / t_sb,
    }


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k:42s} {v}")
