"""Issue 17 item 4: the fast exact-field path (tabulated cylinder magnets and loop pair).

``python -m benchmarks.bench_fieldtable [--duration S] [--setups 1,2,3] [--models A,B]
[--json PATH]``;
``python -m benchmarks.bench_fieldtable --steps``: the cost of a physics step per model.

For each setup and field model, the realtime factor of ``sandbox run setupN --set ...`` (in
process, as the CLI runs it; set-up excluded, as in the CLI's figure) on the tabulated path
(the C kernel) and on the direct path (``field_table.mode=direct``: the numpy field model
every step), the table set-up time (built; from the disk cache; again in the process; the tables
are made when the world is, before the run's clock starts), and the accuracy of the
tables: the largest relative force error against the direct field model over a sample of
points and actuator states, for -5 cm <= x <= 5 cm and up to the housings.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from typing import Any

import numpy as np

MODELS: dict[str, dict[str, Any]] = {
    "dipole + uniform coil (default)": {},
    "cylinder": {"magnets.model": "cylinder"},
    "loops": {"coil.model": "loops"},
    "cylinder + loops": {"magnets.model": "cylinder", "coil.model": "loops"},
    # the rig preset's magnet tilt: the table read in the frame R_x(theta) R_y(tau)
    "cylinder tilted 2 deg": {"magnets.model": "cylinder", "placement.magnet_tilt_deg": 2.0},
}


def realtime(setup: int, over: dict[str, Any], duration_s: float | None) -> tuple[float, float]:
    """Realtime factor and MAE (mm) of one seeded run of ``setupN`` with the overrides.

    The factor is the CLI's (simulated over wall seconds of the loop); :data:`CPU` collects
    simulated over CPU seconds of the whole call (world and tables included), which a loaded
    machine inflates less."""
    from sandbox.tasks import get
    from sandbox.tasks.runner import resolve_params, run_scenario

    mod = get(f"setup{setup}")
    sets = [f"{k}={v}" for k, v in over.items()]
    p = resolve_params(mod, sets=sets, seed=0, duration_s=duration_s)
    with tempfile.TemporaryDirectory() as d:
        c0 = time.process_time()
        r = run_scenario(mod, p, d, screenshots_s=(), plots=False, quiet=True)
        CPU.append(float(r.metrics["sim_s"]) / (time.process_time() - c0))
    return float(r.metrics["realtime_factor"]), float(r.metrics["mae_mm"])


CPU: list[float] = []


def setup_times(over: dict[str, Any], setup: int) -> tuple[float, float, float]:
    """Seconds to make the fast path's tables: cold (built), from the disk cache (a new
    process), and again in the same process."""
    import os

    from sandbox.magnetics import fieldtable
    from sandbox.magnetics.fastfield import fast_kernel_for
    from sandbox.magnetics.model import build_field_model
    from sandbox.params import default_params, override

    p = override(default_params(), over)
    out = []
    old = os.environ.get("FM_SANDBOX_CACHE")
    with tempfile.TemporaryDirectory() as d:
        os.environ["FM_SANDBOX_CACHE"] = d
        try:
            for clear in (True, True, False):
                if clear:
                    fieldtable._MEMO.clear()
                t = time.perf_counter()
                fast_kernel_for(build_field_model(p, setup))
                out.append(time.perf_counter() - t)
        finally:
            fieldtable._MEMO.clear()
            if old is None:
                os.environ.pop("FM_SANDBOX_CACHE", None)
            else:
                os.environ["FM_SANDBOX_CACHE"] = old
    return out[0], out[1], out[2]


def accuracy(over: dict[str, Any], setup: int, states: int = 40, n: int = 50) -> dict[str, float]:
    """Largest relative force error, tabulated against direct, inside 5 cm and beyond."""
    from sandbox.magnetics.fastfield import fast_kernel_for
    from sandbox.magnetics.model import build_field_model
    from sandbox.params import default_params, override

    p = override(default_params(), over)
    fm = build_field_model(p, setup)
    fast = fast_kernel_for(fm)
    assert fast is not None
    rng = np.random.default_rng(17)
    reach = p.channel.half_length_m - p.marble.radius_m
    side = p.channel.width_m / 2 - p.marble.radius_m
    inner = outer = 0.0
    vol = p.marble.volume_m3
    for _ in range(states):
        i = rng.uniform(-2.0, 2.0)
        ang = rng.uniform(0.0, 360.0, fm.n_magnets)
        fm.set_actuators(i, ang.tolist())
        fast.set_actuators(i, ang.tolist())
        xs = rng.uniform(-reach, reach, n)
        pts = np.c_[xs, rng.uniform(-side, side, n), np.zeros(n)]
        ref = fm.marble_forces(pts, np.full(n, vol))
        got = np.array([fast.force(q[0], q[1], q[2], vol) for q in pts])
        err = np.linalg.norm(got - ref, axis=1) / np.linalg.norm(ref, axis=1)
        inner = max(inner, float(err[np.abs(xs) <= 0.05].max()))
        outer = max(outer, float(err.max()))
    return {"within_5cm": inner, "to_housings": outer, "points": states * n}


STEP_MODELS = {
    "dipole, linear law": {"marble.magnetisation": "linear"},
    "dipole, Langevin (default)": {},
    "cylinder table": {"magnets.model": "cylinder"},
    "loop series": {"coil.model": "loops"},
    "cylinder table + loop series": {"magnets.model": "cylinder", "coil.model": "loops"},
    "cylinder direct": {"magnets.model": "cylinder", "field_table.mode": "direct"},
}


def step_costs(repeats: int = 3) -> dict[str, float]:
    """CPU microseconds per physics step of a one-marble Setup 2 world on the kernel (best of
    ``repeats``; 20 s simulated, 1 s for the direct model)."""
    from sandbox.magnetics.model import build_field_model
    from sandbox.magnetics.plant_io import ActuatorCommand
    from sandbox.params import default_params, override
    from sandbox.world import World

    out = {}
    for name, over in STEP_MODELS.items():
        p = override(default_params(), {**over, "capillary.enabled": False})
        best = math.inf
        for _ in range(repeats):
            w = World(p, build_field_model(p, 2), initial_command=ActuatorCommand(1.5, (60.0,)))
            w.add_ferrofluid_marble(0.0)
            c0 = time.process_time()
            w.advance_to(1.0 if "field_table.mode" in over else 20.0)
            best = min(best, (time.process_time() - c0) / w.n_steps * 1e6)
        out[name] = best
    return out


def main(argv: list[str] | None = None) -> int:
    """Print the table (and write the figures as JSON with ``--json``)."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_fieldtable")
    ap.add_argument("--setups", default="1,2,3")
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated seconds of the tabulated runs (default: the scenario's)")
    ap.add_argument("--direct-duration", type=float, default=10.0,
                    help="simulated seconds of the direct runs (slow), default 10")
    ap.add_argument("--models", default=None,
                    help="comma-separated field model names of the table (default: all)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--steps", action="store_true",
                    help="only the cost of a physics step per field model (CPU us)")
    args = ap.parse_args(argv)
    if args.steps:
        for name, us in step_costs().items():
            print(f"{name}: {us:.2f} us a step (CPU, best of 3)")
        return 0
    out: dict[str, Any] = {}
    print("| setup | field model | MAE (mm) | tabulated (C kernel): wall (CPU) | "
          "direct (numpy): wall (CPU) | "
          "set-up: built / from disk / in process | max rel. force error, -5..5 cm / to the "
          "housings |")
    print("|---|---|---|---|---|---|---|")
    for s in (int(v) for v in args.setups.split(",")):
        for name, over in MODELS.items():
            if args.models is not None and name not in args.models.split(","):
                continue
            fast, mae = realtime(s, over, args.duration)
            row: dict[str, Any] = {"tabulated_x": fast, "tabulated_cpu_x": CPU[-1], "mae_mm": mae}
            if over:
                row["direct_x"] = realtime(s, {**over, "field_table.mode": "direct"},
                                           args.direct_duration)[0]
                row["direct_cpu_x"] = CPU[-1]
                row["setup_cold_s"], row["setup_disk_s"], row["setup_memo_s"] = setup_times(
                    over, s)
                row["accuracy"] = accuracy(over, s)
                a = row["accuracy"]
                print(f"| {s} | {name} | {mae:.3f} | {fast:.0f}x ({CPU[-2]:.0f}x) | "
                      f"{row['direct_x']:.1f}x ({CPU[-1]:.1f}x) | "
                      f"{row['setup_cold_s'] * 1e3:.0f} / {row['setup_disk_s'] * 1e3:.0f} / "
                      f"{row['setup_memo_s'] * 1e3:.0f} ms | "
                      f"{a['within_5cm']:.1e} / {a['to_housings']:.1e} |")
            else:
                print(f"| {s} | {name} | {mae:.3f} | {fast:.0f}x ({CPU[-1]:.0f}x) | "
                      "(same path) | | |")
            out[f"setup{s}.{name}"] = row
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
