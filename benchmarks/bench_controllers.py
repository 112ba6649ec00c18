"""Issue 16: per-tick cost of every controller kind on every map (paper, on-axis, vector).

``python -m benchmarks.bench_controllers``: in process. One tick is ``controller.update``
(observer included) + ``amap.command`` + ``controller.saturation``, on the scenarios' own maps
and trajectories, the measured position near the reference. The figure is the median over the
ticks of the per-tick wall time (``time.perf_counter``), after a warm-up (the Kalman filter's
gain has settled, MPC's plan is warm), ticks back to back (hot caches). Targets (issue 16):
MPC <= 2 ms, the others <= 100 us.

``python -m benchmarks.bench_controllers --rig [--duration S] [--scenarios ...]``: the rig
path. For each scenario one ``sandbox hw emulate`` process; for each kind one ``sandbox hw
run NAME --set control.kind=KIND`` against it (30 fps, the real tick deadline). The figures
are the run's own: ``hardware.host_tick_us`` of its metrics.json (the host's compute from
the frame's measurement to the command: controller, observer, map and task logic; the
process sleeps between ticks, so caches are cold), its overruns and ticks.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from hardware.emulator_process import EmulatorProcess
from sandbox.control.controller import ForceRequest, build_controller
from sandbox.magnetics.actuation import build_actuation_map
from sandbox.magnetics.plant_io import ActuationResult
from sandbox.params import override

KINDS = ("pi_ff", "pid", "lqi", "smc", "mpc")
MAPS = ("paper", "axis", "vector")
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
        # the kinds benchmarked here return forces or a ForceRequest, never actuator values
        assert not isinstance(out, ActuationResult)
        f = out.force_n if isinstance(out, ForceRequest) else out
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


RIG_SCENARIOS = ("setup1", "setup2", "setup3", "two-marbles")
ROOT = Path(__file__).resolve().parents[1]


def _emulator(tmp: Path, scenario: str) -> EmulatorProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    calib = str(tmp / f"calib-{scenario}.json")
    return EmulatorProcess(["--scenario", scenario, "--seed", "7", "--calib-out", calib],
                           env=env, cwd=tmp)


def _num(v: Any) -> float:
    """A metrics value as a float (nan when absent or null)."""
    return math.nan if v is None else float(v)


def run_rig(
    scenarios=RIG_SCENARIOS, kinds=KINDS, duration_s: float = 10.0
) -> dict[str, dict[str, Any]]:
    """``{"<scenario>/<kind>": {median_us, p95_us, max_us, ticks, overruns, skipped, status}}``
    from each ``sandbox hw run``'s metrics.json."""
    out: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        for sc in scenarios:
            with _emulator(tmp, sc) as e:
                for kind in kinds:
                    run_dir = tmp / f"{sc}-{kind}"
                    r = subprocess.run(
                        [sys.executable, "-m", "sandbox", "hw", "run", sc, *e.host_args(),
                         "--duration", str(duration_s), "--out", str(run_dir), "--quiet",
                         "--no-plots", "--set", f"control.kind={kind}"],
                        capture_output=True, text=True, cwd=ROOT, timeout=60 + 3 * duration_s,
                    )  # fmt: skip
                    key = f"{sc}/{kind}"
                    try:
                        m = json.loads((run_dir / "metrics.json").read_text())
                    except OSError:
                        out[key] = {"status": f"no metrics (exit {r.returncode}): "
                                    f"{r.stderr.strip()[-200:]}"}  # fmt: skip
                        continue
                    hw = m.get("hardware", {})
                    cost = hw.get("host_tick_us", {})
                    out[key] = {
                        "median_us": _num(cost.get("median")),
                        "p95_us": _num(cost.get("p95")),
                        "max_us": _num(cost.get("max")),
                        "ticks": int(hw.get("ticks") or 0),
                        "overruns": int(hw.get("overruns") or 0),
                        "skipped": int(hw.get("skipped_ticks") or 0),
                        "mae_mm": _num(m.get("mae_mm")),
                        "status": str(m.get("status", "?")),
                        "error": str(m.get("error") or "")[:80],
                    }
    return out


def markdown(res: dict[str, float]) -> str:
    """The in-process figures as a table: a row per controller+map, a column per scenario."""
    scen = [c[0] for c in CASES]
    lines = ["| controller+map | " + " | ".join(scen) + " | target |",
             "|---|" + "---:|" * len(scen) + "---|"]  # fmt: skip
    for kind in KINDS:
        for mp in MAPS:
            vals = [res.get(f"{sc}/{kind}+{mp}_us", math.nan) for sc in scen]
            t = TARGET_US.get(kind, DEFAULT_TARGET_US)
            lines.append(f"| {kind}+{mp} | " + " | ".join(f"{v:.1f}" for v in vals)
                         + f" | <= {t:g} |")  # fmt: skip
    return "\n".join(lines)


def markdown_rig(res: dict[str, dict[str, Any]]) -> str:
    """The rig-path figures: a row per kind, a column per scenario, ``median / p95 us
    (overruns of ticks)``."""
    scen = list(dict.fromkeys(k.split("/")[0] for k in res))
    kinds = list(dict.fromkeys(k.split("/")[1] for k in res))
    lines = ["| controller | " + " | ".join(scen) + " |", "|---|" + "---|" * len(scen)]
    for kind in kinds:
        cells = []
        for sc in scen:
            v = res.get(f"{sc}/{kind}", {})
            if "median_us" in v:
                cells.append(f"{v['median_us']:.0f} / {v['p95_us']:.0f} ({v['overruns']} of "
                             f"{v['ticks']})")  # fmt: skip
            else:
                cells.append(str(v.get("status", "-")))
        lines.append(f"| {kind} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_controllers")
    ap.add_argument("--rig", action="store_true", help="through sandbox hw run on the emulator")
    ap.add_argument("--duration", type=float, default=10.0, help="each rig run, s")
    ap.add_argument("--scenarios", default=",".join(RIG_SCENARIOS), help="rig scenarios")
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--repeats", type=int, default=3, help="in-process repeats")
    ap.add_argument("--markdown", action="store_true", help="also print the markdown table")
    args = ap.parse_args(argv)
    if args.rig:
        res = run_rig(args.scenarios.split(","), args.kinds.split(","), args.duration)
        print(f"{'scenario/kind':24s} {'median us':>10s} {'p95 us':>9s} {'max us':>9s} "
              f"{'ticks':>6s} {'overruns':>8s} {'skipped':>7s} {'MAE mm':>7s}  status")  # fmt: skip
        for k, v in res.items():
            if "median_us" not in v:
                print(f"{k:24s} {v['status']}")
                continue
            print(f"{k:24s} {v['median_us']:10.0f} {v['p95_us']:9.0f} {v['max_us']:9.0f} "
                  f"{v['ticks']:6d} {v['overruns']:8d} {v['skipped']:7d} {v['mae_mm']:7.3f}  "
                  f"{v['status']} {v['error']}")  # fmt: skip
        if args.markdown:
            print(markdown_rig(res))
        return 0
    inproc = run(args.repeats)
    for k, v in inproc.items():
        t = target_us(k)
        print(f"{k:32s} {v:8.1f} us  (target <= {t:g} us: {'PASS' if v <= t else 'MISS'})")
    if args.markdown:
        print(markdown(inproc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
