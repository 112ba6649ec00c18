"""``sandbox bench-controllers``: every controller on every scenario and condition.

Controllers (``--controllers``, comma separated; each is a set of parameter overrides):

* ``pi_ff``: the paper's PI + feed-forward (Eq 14), the defaults;
* ``pi_ff_kp6``: the same with the gains raised to ``kp = -6c`` (``ki = -c``), the stronger
  baseline of issue 16;
* ``pi_ff_kalman``: the paper's PI + FF behind the Kalman observer (``observer.kind =
  kalman``), the baseline that separates what the observer gives from what the new laws give;
* ``pid``, ``lqi``, ``smc``, ``mpc``: :mod:`sandbox.control.statefb` and
  :mod:`sandbox.control.mpc`, with their observer (``observer.kind = auto``: Kalman);

each with every actuation map of ``--maps`` (``paper``, ``axis``; ``vector`` on request), so
``lqi+axis`` is LQI on the model-aware map.

Conditions (``--conditions``): ``nominal``; ``uncertain`` (the plant drawn as ``sandbox
robust`` draws it: ``beta=20%``, ``chi=±10%``, ``moment=10%``, ``k=5%``, the same draws for
every controller and scenario, run ``i`` with seed ``seed_base + i``); ``disturbed`` (the
ripple force, ``disturbance.force_std_n = 5e-8``); ``latency3`` (three frames of camera
latency, known to the controller's observer). A run is *lost* as ``sandbox robust`` defines
it (captured, saturated more than half the time, or an error over 10 mm).

Per-tick cost: the wall time from ``controller.update`` to the end of
``controller.saturation`` (the map's command included), median over a run's ticks. This is
the benchmark harness, the one place here that reads a clock; controllers never do.

Outputs in ``DIR``: ``results.csv`` (one row per run), ``summary.csv``, ``bench.md`` (the
table: MAE p50/p95, energy, saturation, capture and loss rates, tick time), ``bench.png``.
"""

from __future__ import annotations

import csv
import math
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from sandbox.errors import ConfigError

CONTROLLER_SETS: dict[str, dict[str, Any]] = {
    "pi_ff": {"control.kind": "pi_ff"},
    "pi_ff_kp6": {"control.kind": "pi_ff", "control.kp_per_c": -6.0, "control.ki_per_c": -1.0},
    "pi_ff_kalman": {"control.kind": "pi_ff", "observer.kind": "kalman"},
    "pid": {"control.kind": "pid"},
    "lqi": {"control.kind": "lqi"},
    "smc": {"control.kind": "smc"},
    "mpc": {"control.kind": "mpc"},
}
MAPS = ("paper", "axis", "vector")
CONDITIONS = ("nominal", "uncertain", "disturbed", "latency3")
DEFAULT_SCENARIOS = ("setup1", "setup2", "setup3", "two-marbles", "mixing-a")
UNCERTAIN = ("beta=20%", "chi=±10%", "moment=10%", "k=5%")
DISTURBANCE_N = 5e-8
LATENCY_FRAMES = 3


@dataclass(frozen=True)
class BenchTask:
    """One run of the benchmark (picklable for the process pool)."""

    scenario: str
    controller: str
    map: str
    condition: str
    index: int
    seed: int
    overrides: dict[str, Any]
    plant: dict[str, Any] = field(default_factory=dict)
    duration_s: float | None = None


class TimedController:
    """Wraps a controller; records the wall time of each tick (update .. saturation)."""

    def __init__(self, inner: Any, clock=time.perf_counter):
        self.inner, self.clock = inner, clock
        self.ticks_s: list[float] = []
        self._t0 = 0.0

    def reset(self) -> None:
        self.inner.reset()

    def update(self, t_s, x_m, x_d_m, v_d_m_s, a_d_m_s2):
        self._t0 = self.clock()
        return self.inner.update(t_s, x_m, x_d_m, v_d_m_s, a_d_m_s2)

    def saturation(self, desired_n, achieved_n, saturated: bool = True) -> None:
        self.inner.saturation(desired_n, achieved_n, saturated)
        self.ticks_s.append(self.clock() - self._t0)


def label(controller: str, map_: str) -> str:
    """``lqi+axis`` (``+paper`` is left out)."""
    return controller if map_ == "paper" else f"{controller}+{map_}"


def _overrides(controller: str, map_: str, condition: str) -> dict[str, Any]:
    out = dict(CONTROLLER_SETS[controller])
    out["control.map"] = map_
    if condition == "latency3":
        out["camera.latency_frames"] = LATENCY_FRAMES
    return out


def build_tasks(
    scenarios: Sequence[str],
    controllers: Sequence[str],
    maps: Sequence[str],
    conditions: Sequence[str],
    runs: int,
    seed_base: int = 0,
    duration_s: float | None = None,
    sample_seed: int = 0,
) -> list[BenchTask]:
    """Every (scenario, controller, map, condition, run), the same draws for all."""
    from sandbox.sweep.robust import draw_perturbations, parse_uncertain
    from sandbox.tasks import get

    for s in scenarios:
        get(s)  # unknown names: one line
    for c in controllers:
        if c not in CONTROLLER_SETS:
            raise ConfigError(
                f"--controllers: unknown {c!r}; choose from {', '.join(CONTROLLER_SETS)}"
            )
    for m in maps:
        if m not in MAPS:
            raise ConfigError(f"--maps: unknown {m!r}; choose from {', '.join(MAPS)}")
    for c in conditions:
        if c not in CONDITIONS:
            raise ConfigError(f"--conditions: unknown {c!r}; choose from {', '.join(CONDITIONS)}")
    if runs < 1:
        raise ConfigError(f"--runs {runs}: need at least 1")
    draws: list[dict[str, Any]] = [{} for _ in range(runs)]
    if "uncertain" in conditions:
        nominal = get(scenarios[0]).default_params()
        draws = draw_perturbations(
            nominal, [parse_uncertain(u) for u in UNCERTAIN], runs, sample_seed
        )
    tasks = []
    for sc in scenarios:
        for cond in conditions:
            for ctl in controllers:
                for mp in maps:
                    for i in range(runs):
                        plant: dict[str, Any] = {}
                        if cond == "uncertain":
                            plant = dict(draws[i])
                        elif cond == "disturbed":
                            plant = {"disturbance.force_std_n": DISTURBANCE_N}
                        tasks.append(
                            BenchTask(
                                sc,
                                ctl,
                                mp,
                                cond,
                                i,
                                seed_base + i,
                                _overrides(ctl, mp, cond),
                                plant,
                                duration_s,
                            )
                        )
    return tasks


def run_task(task: BenchTask) -> dict[str, Any]:
    """Run one benchmark task; its table row (a failure is a row, not a crash)."""
    from sandbox.params import override
    from sandbox.sweep.robust import is_lost
    from sandbox.sweep.sweep import flatten_metrics, one_line
    from sandbox.tasks import get
    from sandbox.tasks.runner import run_scenario

    row: dict[str, Any] = dict(
        scenario=task.scenario,
        controller=label(task.controller, task.map),
        condition=task.condition,
        index=task.index,
        seed=task.seed,
        status="ok",
        error="",
    )
    tmp = tempfile.mkdtemp(prefix="bench-ctl-")
    try:
        module = get(task.scenario)
        params = override(module.default_params(), {**task.overrides, "sim.seed": task.seed})
        if task.duration_s is not None:
            params = override(params, {"task.duration_s": task.duration_s})
        plant_params = override(params, task.plant) if task.plant else params
        plant = module.make_world(plant_params)
        timed: list[TimedController] = []

        def build(p):
            sc = module.build(p)
            t = TimedController(sc.controller)
            timed.append(t)
            sc.controller = t
            return sc

        shim = SimpleNamespace(NAME=module.NAME, build=build, make_world=module.make_world)
        res = run_scenario(shim, params, tmp, plant=plant, plots=False, screenshots_s=())
        flat = flatten_metrics(res.metrics)
        ticks = timed[0].ticks_s if timed else []
        reasons = [r.get("reason", "") for r in res.rows]
        row.update(
            mae_mm=flat.get("mae_mm"),
            max_error_mm=flat.get("max_error_mm"),
            energy_j=flat.get("energy_j"),
            saturated_fraction=flat.get("saturated_fraction"),
            n_captured=flat.get("n_captured", 0),
            tick_us=statistics.median(ticks) * 1e6 if ticks else float("nan"),
            fallbacks=sum("mpc_fallback" in r for r in reasons),
        )
        row["lost"] = is_lost(row)
    except KeyboardInterrupt:
        raise
    except Exception as e:  # noqa: BLE001
        row.update(status="failed", error=one_line(e))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return row


def _pct(vals: Sequence[float], q: float) -> float:
    a = [v for v in vals if isinstance(v, (int, float)) and math.isfinite(v)]
    return float(np.percentile(a, q)) if a else float("nan")


def summarise(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One dict per (scenario, condition, controller), in the order they first appear."""
    keys: list[tuple[str, str, str]] = []
    for r in rows:
        k = (r["scenario"], r["condition"], r["controller"])
        if k not in keys:
            keys.append(k)
    out = []
    for sc, cond, ctl in keys:
        rs = [
            r for r in rows if (r["scenario"], r["condition"], r["controller"]) == (sc, cond, ctl)
        ]
        ok = [r for r in rs if r["status"] == "ok"]
        out.append(
            dict(
                scenario=sc,
                condition=cond,
                controller=ctl,
                runs=len(rs),
                failed=len(rs) - len(ok),
                mae_p50_mm=_pct([r["mae_mm"] for r in ok], 50),
                mae_p95_mm=_pct([r["mae_mm"] for r in ok], 95),
                energy_j=_pct([r["energy_j"] for r in ok], 50),
                saturated=_pct([r["saturated_fraction"] for r in ok], 50),
                captured=sum(1 for r in ok if (r.get("n_captured") or 0) > 0) / max(len(ok), 1),
                lost=sum(1 for r in ok if r.get("lost")) / max(len(ok), 1),
                tick_us=_pct([r["tick_us"] for r in ok], 50),
                fallbacks=sum(int(r.get("fallbacks") or 0) for r in ok),
            )
        )
    return out


def markdown(summary: Sequence[dict[str, Any]], title: str) -> str:
    """The summary as a markdown table, one row per (scenario, condition, controller)."""
    head = [
        "scenario",
        "condition",
        "controller",
        "MAE p50 (mm)",
        "MAE p95 (mm)",
        "energy (J)",
        "saturated",
        "captured",
        "lost",
        "tick (us)",
    ]
    lines = [
        f"## {title}",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "|".join("---" for _ in head) + "|",
    ]
    best: dict[tuple[str, str], float] = {}
    for s in summary:
        k = (s["scenario"], s["condition"])
        if math.isfinite(s["mae_p50_mm"]) and s["lost"] == 0:
            best[k] = min(best.get(k, math.inf), s["mae_p50_mm"])
    for s in summary:
        mae = f"{s['mae_p50_mm']:.3f}"
        if best.get((s["scenario"], s["condition"])) == s["mae_p50_mm"]:
            mae = f"**{mae}**"
        cells = [
            s["scenario"],
            s["condition"],
            s["controller"],
            mae,
            f"{s['mae_p95_mm']:.3f}",
            f"{s['energy_j']:.3g}",
            f"{s['saturated'] * 100:.1f} %",
            f"{s['captured'] * 100:.0f} %",
            f"{s['lost'] * 100:.0f} %",
            f"{s['tick_us']:.0f}",
        ]
        if s["failed"]:
            cells[2] += f" ({s['failed']} failed)"
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(summary: Sequence[dict[str, Any]], path: Path) -> Path:
    """MAE p50 (whisker to p95) per controller, one panel per condition, scenarios grouped."""
    return _plot(summary, path)


def _plot(summary: Sequence[dict[str, Any]], path: Path) -> Path:
    from sandbox.plots import _plt

    plt = _plt()
    conds = list(dict.fromkeys(s["condition"] for s in summary))
    scen = list(dict.fromkeys(s["scenario"] for s in summary))
    ctls = list(dict.fromkeys(s["controller"] for s in summary))
    fig, axes = plt.subplots(
        len(conds), 1, figsize=(max(8, 1.6 * len(scen) + 4), 2.8 * len(conds) + 0.6), squeeze=False
    )
    w = 0.8 / max(len(ctls), 1)
    for ax, cond in zip(axes[:, 0], conds, strict=True):
        for j, ctl in enumerate(ctls):
            ys, lo, hi = [], [], []
            for sc in scen:
                s = next(
                    (
                        s
                        for s in summary
                        if (s["scenario"], s["condition"], s["controller"]) == (sc, cond, ctl)
                    ),
                    None,
                )
                y = s["mae_p50_mm"] if s else float("nan")
                ys.append(y)
                lo.append(0.0)
                hi.append(max(s["mae_p95_mm"] - y, 0.0) if s else 0.0)
            xs = np.arange(len(scen)) + (j - (len(ctls) - 1) / 2) * w
            color = plt.cm.tab20(j % 20)
            ax.bar(xs, ys, w, yerr=[lo, hi], label=ctl, capsize=2, color=color)
        ax.set_yscale("log")
        ax.set_xticks(np.arange(len(scen)), scen)
        ax.set_ylabel("MAE (mm)")
        ax.set_title(cond)
        ax.grid(True, axis="y", alpha=0.3)
    handles, names = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, names, loc="upper center", ncol=min(len(ctls), 6), fontsize=7)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.55 / fig.get_size_inches()[1]))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def bench_controllers(
    scenarios: Sequence[str],
    controllers: Sequence[str],
    maps: Sequence[str],
    conditions: Sequence[str],
    runs: int,
    out_dir: str | Path,
    executor,
    *,
    seed_base: int = 0,
    duration_s: float | None = None,
    make_plot: bool = True,
    progress=None,
) -> dict[str, Any]:
    """Run the benchmark and write ``results.csv``, ``summary.csv``, ``bench.md``, ``bench.png``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tasks = build_tasks(scenarios, controllers, maps, conditions, runs, seed_base, duration_s)
    order = {
        t: i
        for i, t in enumerate(
            (t.scenario, t.condition, label(t.controller, t.map), t.index) for t in tasks
        )
    }
    rows = []
    for k, row in enumerate(executor.map_unordered(run_task, tasks)):
        rows.append(row)
        if progress is not None:
            progress(k + 1, len(tasks))
    rows.sort(key=lambda r: order[(r["scenario"], r["condition"], r["controller"], r["index"])])
    cols = list(dict.fromkeys(k for r in rows for k in r))
    with (out / "results.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    summary = summarise(rows)
    with (out / "summary.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(summary[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(summary)
    title = f"Controllers: {runs} run(s) per cell, conditions {', '.join(conditions)}" + (
        f", {duration_s:g} s" if duration_s else ""
    )
    (out / "bench.md").write_text(markdown(summary, title))
    files = [out / "results.csv", out / "summary.csv", out / "bench.md"]
    if make_plot:
        files.append(plot(summary, out / "bench.png"))
    return {"rows": rows, "summary": summary, "files": files}


def _csv(s: str | None, default: Sequence[str], option: str = "") -> list[str]:
    if s is None:
        return list(default)
    items = [x.strip() for x in s.split(",") if x.strip()]
    if not items:  # "" or ",": nothing to run (an empty table), refused in one line
        raise ConfigError(f"{option} {s!r}: empty list; give one or more of {', '.join(default)}")
    return items


def cmd_bench_controllers(args) -> int:
    """``sandbox bench-controllers``."""
    from sandbox.sweep.executors import make_executor

    scen = _csv(args.scenarios, DEFAULT_SCENARIOS, "--scenarios")
    ctls = _csv(args.controllers, list(CONTROLLER_SETS), "--controllers")
    maps = _csv(args.maps, ("paper", "axis"), "--maps")
    conds = _csv(args.conditions, CONDITIONS, "--conditions")
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise ConfigError(f"--duration {args.duration}: need a time > 0 in s")
    build_tasks(scen, ctls, maps, conds, args.runs)  # check everything before starting
    from sandbox.checks import writable_dir

    writable_dir(args.out, "--out")  # a file, or under one: one line, exit 2, before the runs

    def bar(done: int, total: int) -> None:
        if not args.quiet and sys.stderr.isatty():
            sys.stderr.write(f"\rbench-controllers {done}/{total}")
            sys.stderr.flush()

    with make_executor(args.workers) as ex:
        res = bench_controllers(
            scen,
            ctls,
            maps,
            conds,
            args.runs,
            args.out,
            ex,
            seed_base=args.seed_base,
            duration_s=args.duration,
            make_plot=not args.no_plot,
            progress=bar,
        )
    if not args.quiet:
        if sys.stderr.isatty():
            sys.stderr.write("\n")
        print(markdown(res["summary"], "bench-controllers"))
        print(f"wrote {', '.join(str(f) for f in res['files'])}")
    from sandbox.cli.run import runs_status

    failed = [f"run {r['scenario']} {r['controller']} {r['condition']} {r['index']}: "
              f"{r.get('error')}" for r in res["rows"] if r["status"] != "ok"]
    return runs_status("bench-controllers", failed, len(res["rows"]),
                       f"their rows are in {Path(args.out) / 'results.csv'}")


def add_bench_parser(sub) -> None:
    """Register ``sandbox bench-controllers``."""
    s = sub.add_parser(
        "bench-controllers", help="every controller on every scenario and condition: table and plot"
    )
    s.add_argument(
        "--scenarios", default=None, help=f"comma separated (default {','.join(DEFAULT_SCENARIOS)})"
    )
    s.add_argument(
        "--controllers",
        default=None,
        help=f"comma separated from {','.join(CONTROLLER_SETS)} (default all)",
    )
    s.add_argument(
        "--maps", default=None, help="actuation maps: paper,axis,vector (default paper,axis)"
    )
    s.add_argument(
        "--conditions",
        default=None,
        help=f"comma separated from {','.join(CONDITIONS)} (default all)",
    )
    from sandbox.argtypes import whole
    from sandbox.sweep.spec import MAX_RUNS

    s.add_argument("--runs", type=whole(1, MAX_RUNS, "runs"), default=3,
                   help="runs (seeds, draws) per cell")
    s.add_argument("--duration", type=float, default=None, help="run length in s")
    s.add_argument("--seed-base", type=whole(0, 2**63 - 1), default=0)
    s.add_argument("--workers", type=whole(1, 4096, "processes"), default=None,
                   help="processes (default all CPUs)")
    s.add_argument("--no-plot", action="store_true")
    s.add_argument("--quiet", action="store_true")
    s.add_argument("--out", required=True, help="output folder")
    s.set_defaults(func=cmd_bench_controllers)
