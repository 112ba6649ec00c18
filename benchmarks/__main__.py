"""``python -m benchmarks [--quick] [--out DIR] [--with-sweep]``: every benchmark of issue 6.

Writes ``DIR/benchmarks.json`` (all figures, the machine) and ``DIR/benchmarks.md`` (the
table with targets and PASS/MISS), default ``DIR = benchmarks/results/``, and prints the
table. Each figure is the median of ``--repeats`` runs (default 5); ``--quick`` is the tiny
case of the smoke test (a few steps, one repeat: the figures mean nothing).
"""

from __future__ import annotations

import argparse
import importlib
import json
import time
from pathlib import Path
from typing import Any

from benchmarks import machine

DEFAULT_OUT = Path(__file__).resolve().parent / "results"


def collect(quick: bool = False, repeats: int = 5, with_sweep: bool = False) -> dict[str, Any]:
    """Run every benchmark; returns ``{"machine": ..., "results": {name: dict}, ...}``."""
    from benchmarks import (
        bench_realtime,
        bench_render,
        bench_scaling,
        bench_step,
        bench_tick,
    )

    r = 1 if quick else max(5, repeats)
    res: dict[str, Any] = {}
    res["realtime"] = bench_realtime.run(r, duration_s=0.5 if quick else 50.0)
    res["step"] = bench_step.run(r, steps=20 if quick else 3000)
    if quick:
        res["scaling"] = bench_scaling.run(
            r, durations_s=(0.2, 0.4), marbles=(1, 2), sim_s=0.02, marbles_large=()
        )
    else:
        res["scaling"] = bench_scaling.run(r)
    try:
        bench_tracker = importlib.import_module("benchmarks.bench_tracker")
        res["tracker"] = (
            bench_tracker.run(r, frames_per_repeat=3, n_distinct=2) if quick
            else bench_tracker.run(r)
        )
    except ImportError as e:  # the tracker needs OpenCV and the hardware package
        res["tracker"] = {"skipped": str(e)}
    res["render"] = bench_render.run(r, frames=3 if quick else 200)
    res["tick"] = bench_tick.run(r, ticks=20 if quick else 2000)
    from benchmarks import bench_plain  # issue 15: the plain scalar script, in one run

    res["plain"] = bench_plain.run(r, duration_s=0.5 if quick else 50.0)
    from benchmarks import bench_ensemble  # issue 15: cost per member-step against N

    res["ensemble"] = bench_ensemble.run(quick=quick)
    from benchmarks import bench_controllers  # issue 16

    res["controllers"] = bench_controllers.run(1 if quick else 3, ticks=5 if quick else 600)
    if with_sweep:
        try:
            sweep = importlib.import_module("benchmarks.bench_sweep")
            res["sweep"] = sweep.run(n=2 if quick else 8)
        except (ImportError, AttributeError, TypeError) as e:
            res["sweep"] = {"skipped": str(e)}
    return {
        "machine": machine(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "quick": quick,
        "repeats": r,
        "results": res,
    }


def _row(item: str, what: str, value: float, fmt: str, target: str, ok: bool | None) -> list[str]:
    status = "-" if ok is None else ("PASS" if ok else "MISS")
    return [item, what, format(value, fmt), target, status]


def table_rows(data: dict[str, Any]) -> list[list[str]]:
    """The markdown table's rows: item, figure, value, target, PASS/MISS."""
    res = data["results"]
    rows: list[list[str]] = []
    rt = res["realtime"]
    rows.append(
        _row(
            "1",
            "trajectory check: max abs(dx), mm",
            rt["max_dx_mm"],
            ".4f",
            "< 0.05",
            rt["trajectory_ok"],
        )
    )
    rows.append(
        _row(
            "1",
            "hand-written script realtime factor",
            rt["handwritten_realtime_factor"],
            ".1f",
            "",
            None,
        )
    )
    rows.append(
        _row(
            "1",
            "sandbox realtime factor (same params)",
            rt["sandbox_realtime_factor"],
            ".1f",
            "",
            None,
        )
    )
    rows.append(
        _row(
            "1",
            "sandbox realtime factor (default setup1)",
            rt["sandbox_default_setup1_realtime_factor"],
            ".1f",
            "",
            None,
        )
    )
    rows.append(
        _row("1", "speed-up sandbox / script", rt["speedup"], ".1f", ">= 2", rt["speedup"] >= 2.0)
    )
    st = res["step"]
    kern = st.get("kernel", {}).get("kernel", "python")
    rows.append(_row("2", "bare pymunk Space.step, us", st["bare_step_us"], ".2f", "", None))
    rows.append(
        _row(
            "2", "bare step + set v, read x and v, us", st["bare_step_with_io_us"], ".2f", "", None
        )
    )
    rows.append(
        _row(
            "2",
            f"World.step, us (1 FM, field model, {kern} kernel)",
            st["world_step_us"],
            ".2f",
            "",
            None,
        )
    )
    rows.append(
        _row("2", "World.step / bare Space.step", st["ratio"], ".2f", "<= 3", st["ratio"] <= 3.0)
    )
    if "world_advance_us" in st:
        rows.append(
            _row(
                "2",
                "World.advance_to per step, us (10-step ticks)",
                st["world_advance_us"],
                ".2f",
                "",
                None,
            )
        )
        rows.append(
            _row("2", "advance_to per step / bare Space.step", st["ratio_advance"], ".2f", "", None)
        )
    rows.append(
        _row(
            "2",
            "World.step, us, Python path (no compiler)",
            st["world_step_python_us"],
            ".2f",
            "",
            None,
        )
    )
    rows.append(_row("2", "Python path / bare Space.step", st["ratio_python"], ".1f", "", None))
    sc = res["scaling"]
    for d, t in sc["duration_wall_s"].items():
        rows.append(_row("3", f"setup1 for {d} s, wall s", t, ".3f", "", None))
    rows.append(
        _row(
            "3",
            "exponent in duration",
            sc["duration_exponent"],
            ".2f",
            "~1 (0.9-1.1)",
            0.9 <= sc["duration_exponent"] <= 1.1,
        )
    )
    sim = sc.get("marbles_sim_s", 1.0)
    for n, t in sc["marbles_wall_s"].items():
        us = sc["marbles_us_per_marble_step"][n]
        rows.append(
            _row("3", f"{n} FMs, {sim:g} s, wall s ({us:.2f} us per FM-step)", t, ".3f", "", None)
        )
    rows.append(
        _row(
            "3",
            "exponent in FMs (1..32)",
            sc["marbles_exponent"],
            ".2f",
            "near 1 (<= 1.15)",
            sc["marbles_exponent"] <= 1.15,
        )
    )
    if "marbles_exponent_8_up" in sc:
        rows.append(
            _row("3", "exponent in FMs (8 and up)", sc["marbles_exponent_8_up"], ".2f", "", None)
        )
    tr = res["tracker"]
    if "skipped" in tr:
        rows.append(["4", "tracker", "skipped", tr["skipped"], "-"])
    else:
        for k, v in tr.items():
            target, ok = (
                ("<= 2 (500 frames/s)", v <= 2.0) if k == "640x480_1marble_ms" else ("", None)
            )
            rows.append(
                _row("4", f"tracker {k.replace('_ms', '')}, ms/frame", v, ".3f", target, ok)
            )
    rd = res["render"]
    for k, v in rd.items():
        target, ok = ("<= 5 (200 frames/s)", v <= 5.0) if k == "640x360_ms" else ("", None)
        rows.append(_row("5", f"render {k.replace('_ms', '')}, ms/frame", v, ".3f", target, ok))
    for k, v in res["tick"].items():
        rows.append(
            _row("6", f"control tick {k.replace('_us', '')}, us", v, ".1f", "<= 50", v <= 50.0)
        )
    if "plain" in res:
        rows += plain_rows(res["plain"])
    if "ensemble" in res:
        rows += ensemble_rows(res["ensemble"])
    if "sweep" in res:
        for k, v in res["sweep"].items():
            rows.append(["sweep", k, str(v), "", "-"])
    from benchmarks.bench_controllers import target_us  # issue 16

    for k, v in res.get("controllers", {}).items():
        t = target_us(k)
        rows.append(_row("16", f"tick {k.replace('_us', '')}, us", v, ".1f", f"<= {t:g}", v <= t))
    return rows


def plain_rows(pl: dict[str, Any]) -> list[list[str]]:
    """Issue 15's rows: the sandbox against the plain scalar script (benchmarks/plain.py)."""
    f = [
        ("plain scalar script realtime factor, in-process", pl["plain_realtime_factor"], "", None),
        ("sandbox run setup1 realtime factor, in-process", pl["run_realtime_factor"], "", None),
        ("run_loop only (no files) realtime factor", pl["loop_realtime_factor"], "", None),
        ("sandbox run setup1 with its 3 screenshots, in-process realtime factor",
         pl["run_shots_realtime_factor"], "", None),
        ("sandbox run setup1 on run_loop's path (lean=False), in-process realtime factor",
         pl["run_loop_path_realtime_factor"], "", None),
        ("with screenshots / plain, CPU", pl["run_shots_over_plain_cpu"], "", None),
        ("the lean loop alone (no files) realtime factor", pl["lean_bare_realtime_factor"], "",
         None),
        ("run_loop's path / plain, CPU", pl["run_loop_path_over_plain_cpu"], "", None),
        ("sandbox run / plain, wall", pl["run_over_plain_wall"], ">= 3", None),
        (
            "sandbox run / plain, CPU",
            pl["run_over_plain_cpu"],
            ">= 3",
            pl["run_over_plain_cpu"] >= 3.0,
        ),
        ("plain.py whole process, s", pl["process_plain_s"], "", None),
        ("sandbox run setup1 --no-plots whole process, s", pl["process_run_s"], "", None),
        ("whole process plain / sandbox", pl["process_run_over_plain"], "", None),
        ("load average (1 min) during the run", pl["load_1min"], "", None),
    ]
    return [_row("7", w, v, ".2f", t, ok) for w, v, t, ok in f]


def ensemble_rows(en: dict[str, Any]) -> list[list[str]]:
    """Issue 15's rows: us per member-step against N (both paths), the single runs, the MC."""
    rows = []
    for key, what in (("lean", "lean loop"), ("per_tick", "per-tick path")):
        for n, us in en[key]["wall_us"].items():
            cpu = en[key]["cpu_us"][n]
            rows.append(_row("8", f"ensemble N={n}, {what}: us per member-step, wall "
                                  f"(CPU {cpu:.3f})", us, ".3f", "", None))
    for key, what in (("single_run_lean", "lean loop"), ("single_run_loop", "run_loop")):
        s = en[key]
        rows.append(_row("8", f"one sandbox run setup1 ({what}): us per step, wall (CPU "
                              f"{s['cpu_us']:.3f})", s["wall_us"], ".3f", "", None))
    mc = en.get("monte_carlo")
    if mc:
        rows.append(_row("8", f"Monte Carlo {mc['runs']} runs x {mc['duration_s']:g} s, "
                              f"ensembles of {mc['ensemble']}, {mc['workers']} workers, wall s "
                              f"(load {mc['load_1min_before']:.1f})", mc["wall_s"], ".1f",
                         "", None))
    return rows


def markdown(data: dict[str, Any]) -> str:
    """The table plus the machine, as markdown."""
    m = data["machine"]
    lines = [
        f"Benchmarks of {data['date']} (median of {data['repeats']} runs"
        + (", QUICK: not meaningful" if data["quick"] else "")
        + ")",
        "",
        f"Machine: {m['nproc']} cores, {m['cpu']}, {m['platform']}; Python {m['python']}, "
        f"numpy {m['numpy']}, scipy {m['scipy']}, pymunk {m['pymunk']}.",
        "",
        "| item | figure | value | target | status |",
        "|---|---|---:|---|---|",
    ]
    lines += ["| " + " | ".join(r) + " |" for r in table_rows(data)]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny case, one repeat (smoke test)")
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="output folder (default %(default)s)")
    ap.add_argument("--repeats", type=int, default=5, help="runs per figure (>= 5 unless --quick)")
    ap.add_argument("--with-sweep", action="store_true", help="also run benchmarks/bench_sweep.py")
    args = ap.parse_args(argv)
    data = collect(args.quick, args.repeats, args.with_sweep)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "benchmarks.json").write_text(json.dumps(data, indent=2))
    md = markdown(data)
    (out / "benchmarks.md").write_text(md)
    print(md)
    print(f"wrote {out / 'benchmarks.json'} and {out / 'benchmarks.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
