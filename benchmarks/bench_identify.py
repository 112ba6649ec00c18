"""``python -m benchmarks.bench_identify [--seeds 20] [--setup 1] [--plant K=V] [--emulator]``.

For each seed: one 60 s ``identify`` run whose world has planted plant values (the controller
and ``params.json`` keep the nominal ones, as on a rig), then ``fit`` of
beta, chi, moment, k and latency from the nominal base. Reports per identifiable quantity the
error against the planted value and whether the 95 % interval covers it, whether the latency
came out exact, the fit's wall time, and the replay error on a held-out run (the next seed's
run) with nominal and fitted parameters. Writes ``DIR/identify.json`` and ``DIR/identify.md``.

``--emulator``: the same through the rig path, in real time: ``sandbox hw emulate --scenario
identify --set <planted>`` as a subprocess, ``sandbox hw run identify`` against it (nominal
parameters on the host), the fit of that log, and a second run (seed + 1000) held out.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

from sandbox.cli.fit import validate
from sandbox.params import override
from sandbox.sysid.fit import Z95, combinations, fit_runs, resolve_fit_keys
from sandbox.sysid.replay import load_run
from sandbox.tasks import identify
from sandbox.tasks.runner import run_scenario

PLANTED = {
    "marble.beta": 1.7,
    "marble.chi": 2.1,
    "magnets.moment_a_m2": 3.0,
    "coil.k_t_per_a": 1.9e-3,
    "camera.latency_frames": 2,
}
FIT = "beta,chi,moment,k,latency"


def record(
    out: Path, setup: int, seed: int, duration_s: float = 60.0, planted=None, base=None
) -> Path:
    """One identify run: nominal controller, planted world (``base``: over both)."""
    planted = PLANTED if planted is None else planted
    nom = override(
        identify.default_params(),
        {**(base or {}), "task.setup": setup, "sim.seed": seed, "task.duration_s": duration_s},
    )
    run_scenario(identify, nom, out, plant=identify.make_world(override(nom, planted)), plots=False)
    return out


def _fit_timed(run_dir: Path, planted: dict):
    """Fit ``FIT`` to one run; its run, the fit, the fit's wall time in s and the planted
    identifiable combinations."""
    run = load_run(run_dir)
    keys, lat = resolve_fit_keys(FIT, run.params)
    t0 = time.perf_counter()
    res = fit_runs([run], run.params, keys, lat)
    wall = time.perf_counter() - t0
    return run, res, wall, combinations(override(run.params, planted))


def _combo_rows(res, truth: dict) -> dict:
    """Per identifiable combination: the error against the planted value, the reported and
    the white-noise relative se, the interval's relative half-width (the larger side) and
    whether it covers the planted value."""
    row: dict = {"interval": res.interval}
    for name, c in res.combos.items():
        v = c["value"]
        row[f"{name}_err_pct"] = (v / truth[name] - 1.0) * 100.0
        row[f"{name}_rel_se_pct"] = c["se"] / v * 100.0
        row[f"{name}_rel_se_white_pct"] = c["se_white"] / v * 100.0
        row[f"{name}_halfwidth_pct"] = max(c["hi95"] / v - 1.0, 1.0 - c["lo95"] / v) * 100.0
        row[f"{name}_covered"] = bool(c["lo95"] <= truth[name] <= c["hi95"])
        # what the white-noise interval exp(log v +- 1.96 se_white) would have said
        err_log = abs(math.log(v / truth[name]))
        row[f"{name}_covered_white"] = bool(err_log <= Z95 * c["se_white"] / v)
    return row


def one(tmp: Path, setup: int, seed: int, planted=None, base=None) -> dict:
    planted = PLANTED if planted is None else planted
    a = record(tmp / f"s{seed}", setup, seed, planted=planted, base=base)
    b = record(tmp / f"h{seed}", setup, seed + 1000, planted=planted, base=base)
    run, res, wall, truth = _fit_timed(a, planted)
    row = {
        "seed": seed,
        "wall_s": wall,
        "latency": res.latency_frames,
        "latency_exact": res.latency_frames == planted["camera.latency_frames"],
    }
    row.update(_combo_rows(res, truth))
    lo, hi = res.ci95["marble.beta"]
    row["beta_err_pct"] = (res.estimate["marble.beta"] / planted["marble.beta"] - 1) * 100
    row["beta_covered"] = bool(lo <= planted["marble.beta"] <= hi)
    held = load_run(b)
    held_fit = load_run(b, {**res.estimate, "camera.latency_frames": res.latency_frames})
    v = validate(held, held_fit, 4.0, res.latency_fraction)
    a, b = v["nominal"], v["fitted"]
    row.update(
        noise_floor_mm=a["noise_floor_m"] * 1e3,
        replay_model_nominal_mm=a["model_rms_m"] * 1e3,
        replay_model_fitted_mm=b["model_rms_m"] * 1e3,
        ratio_model=v["ratio_model"],
        replay_nominal_mm=a["rms_m"] * 1e3,
        replay_fitted_mm=b["rms_m"] * 1e3,
        ratio=v["ratio"],
        replay_true_nominal_mm=a["rms_true_m"] * 1e3,
        replay_true_fitted_mm=b["rms_true_m"] * 1e3,
        ratio_true=v["ratio_true"],
    )
    return row


def _emulated_run(
    out: Path, setup: int, seed: int, planted: dict, duration_s: float, base=None
) -> dict:
    """One ``hw run identify`` against ``hw emulate`` with ``planted`` (subprocesses, the real
    protocol, camera stream and tracker); returns the host's hardware section counters."""
    import subprocess
    import sys

    from hardware.emulator_process import EmulatorProcess

    host_sets = [f"task.setup={setup}", *(f"{k}={v}" for k, v in (base or {}).items())]
    sets = [*host_sets, *(f"{k}={v}" for k, v in planted.items())]
    emu_args = ["--scenario", "identify", "--seed", str(seed),
                "--calib-out", str(out.parent / f"calib-{seed}.json")]  # fmt: skip
    for kv in sets:
        emu_args += ["--set", kv]
    with EmulatorProcess(emu_args, timeout_s=60.0) as emu:
        host = [
            sys.executable,
            "-m",
            "sandbox",
            "hw",
            "run",
            "identify",
            *emu.host_args(),
            "--out",
            str(out),
            "--seed",
            str(seed),
            "--duration",
            str(duration_s),
            *[a for kv in host_sets for a in ("--set", kv)],
            "--quiet",
            "--no-plots",
        ]
        r = subprocess.run(host, capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"hw run identify failed ({r.returncode}): {r.stderr.strip()}")
    hw = json.loads((out / "metrics.json").read_text()).get("hardware", {})
    return {k: hw.get(k) for k in ("overruns", "missed_frames", "link_errors", "skipped_ticks")}


def emulator_one(
    tmp: Path,
    setup: int,
    seed: int,
    planted=None,
    duration_s: float = 60.0,
    held_out: bool = True,
    base=None,
) -> dict:
    """Fit a ``hw run identify`` log recorded against an emulator with ``planted`` values
    (and validate on a second such run when ``held_out``): the rig path's recovery figure."""
    planted = PLANTED if planted is None else planted
    a = tmp / f"emu-s{seed}"
    counters = _emulated_run(a, setup, seed, planted, duration_s, base)
    row, res = emulator_fit(a, seed, planted, counters)
    if held_out:
        b = tmp / f"emu-h{seed}"
        _emulated_run(b, setup, seed + 1000, planted, duration_s, base)
        held = load_run(b)
        held_fit = load_run(b, {**res.estimate, "camera.latency_frames": res.latency_frames})
        v = validate(held, held_fit, 4.0, res.latency_fraction)
        row.update(
            noise_floor_mm=v["nominal"]["noise_floor_m"] * 1e3,
            replay_model_nominal_mm=v["nominal"]["model_rms_m"] * 1e3,
            replay_model_fitted_mm=v["fitted"]["model_rms_m"] * 1e3,
            ratio_model=v["ratio_model"],
            replay_nominal_mm=v["nominal"]["rms_m"] * 1e3,
            replay_fitted_mm=v["fitted"]["rms_m"] * 1e3,
            ratio=v["ratio"],
        )
    return row


def emulator_fit(a: Path, seed: int, planted: dict, counters: dict | None = None):
    """The fit of one recorded ``hw run identify`` log against the planted values: its row
    and the fit."""
    run, res, wall, truth = _fit_timed(a, planted)
    if counters is None:  # a kept log: the host's counters from its metrics.json
        hw = json.loads((a / "metrics.json").read_text()).get("hardware", {})
        counters = {k: hw.get(k) for k in ("overruns", "missed_frames", "link_errors",
                                           "skipped_ticks")}  # fmt: skip
    row = {
        "seed": seed,
        "emulator": True,
        "duration_s": float(run.duration_s),
        "wall_s": wall,
        "latency": res.latency_frames,
        "latency_fraction": res.latency_fraction,
        "latency_exact": res.latency_frames == planted["camera.latency_frames"],
        "host_counters": counters,
    }
    row.update(_combo_rows(res, truth))
    return row, res


COMBOS = ("drag_rate_1_s", "self_force", "coil_force")


def coverage(rows: list[dict]) -> dict:
    """Per combination over the rows: the error's size, how many intervals cover the planted
    value (the fit's and the white-noise ones), the median relative se of each and the median
    relative half-width of the fit's 95 % interval."""
    n = len(rows)
    out = {}
    for name in COMBOS:
        errs = [abs(r[f"{name}_err_pct"]) for r in rows]
        out[name] = {
            "max_abs_err_pct": max(errs),
            "median_abs_err_pct": sorted(errs)[n // 2],
            "rms_err_pct": math.sqrt(sum(e * e for e in errs) / n),
            "within_3pct": sum(e <= 3.0 for e in errs),
            "covered": sum(r[f"{name}_covered"] for r in rows),
            "covered_white": sum(r[f"{name}_covered_white"] for r in rows),
            "rel_se_median_pct": sorted(r[f"{name}_rel_se_pct"] for r in rows)[n // 2],
            "rel_se_white_median_pct": sorted(r[f"{name}_rel_se_white_pct"] for r in rows)[n // 2],
            "halfwidth_median_pct": sorted(r[f"{name}_halfwidth_pct"] for r in rows)[n // 2],
        }
    return out


def coverage_text(c: dict, n: int) -> str:
    return "\n".join(
        f"{name}: rms error {q['rms_err_pct']:.3f} %, 95 % intervals cover {q['covered']}/{n} "
        f"(rel se median {q['rel_se_median_pct']:.3f} %, half-width {q['halfwidth_median_pct']:.3f}"
        f" %); white-noise intervals {q['covered_white']}/{n} (rel se median "
        f"{q['rel_se_white_median_pct']:.3f} %)"
        for name, q in c.items()
    )


def summarise(rows: list[dict]) -> dict:
    n = len(rows)
    out = {"n": n, "latency_exact": sum(r["latency_exact"] for r in rows)}
    out.update(coverage(rows))
    out["beta_covered"] = sum(r["beta_covered"] for r in rows)
    out["wall_s_max"] = max(r["wall_s"] for r in rows)
    out["wall_s_median"] = sorted(r["wall_s"] for r in rows)[n // 2]
    for key in (
        "noise_floor_mm",
        "replay_model_nominal_mm",
        "replay_model_fitted_mm",
        "ratio_model",
        "ratio",
        "ratio_true",
        "replay_nominal_mm",
        "replay_fitted_mm",
        "replay_true_nominal_mm",
        "replay_true_fitted_mm",
    ):
        out[f"{key}_min"] = min(r[key] for r in rows)
        out[f"{key}_median"] = sorted(r[key] for r in rows)[n // 2]
    out["ratio_model_ge5"] = sum(r["ratio_model"] >= 5.0 for r in rows)
    out["ratio_ge5"] = sum(r["ratio"] >= 5.0 for r in rows)
    return out


def markdown(s: dict, setup: int, planted=None) -> str:
    n = s["n"]
    lines = [
        f"Setup {setup}, {n} seeds, planted {planted or PLANTED}, fit `{FIT}` from the nominal "
        "base.",
        "",
        "| quantity | max abs error | median | within 3 % | 95 % interval covers |",
        "|---|---|---|---|---|",
    ]
    for name in ("drag_rate_1_s", "self_force", "coil_force"):
        q = s[name]
        lines.append(
            f"| {name} | {q['max_abs_err_pct']:.2f} % | {q['median_abs_err_pct']:.2f} % | "
            f"{q['within_3pct']}/{n} | {q['covered']}/{n} |"
        )
    lines += [
        "",
        coverage_text({name: s[name] for name in COMBOS}, n),
        "",
        f"latency exact: {s['latency_exact']}/{n}; fit wall time median {s['wall_s_median']:.1f} s,"
        f" max {s['wall_s_max']:.1f} s",
        "",
        "held-out run (seed + 1000), 4 s segments anchored on 0.5 s, replay RMS error over "
        "the predicted 3.5 s, median over seeds (ratio min):",
        f"model part (noise floor {s['noise_floor_mm_median']:.3f} mm removed): nominal "
        f"{s['replay_model_nominal_mm_median']:.3f} mm, fitted "
        f"{s['replay_model_fitted_mm_median']:.3f} mm, ratio {s['ratio_model_median']:.1f}x "
        f"(min {s['ratio_model_min']:.1f}x, {s['ratio_model_ge5']}/{n} at >= 5x);",
        f"against the measurements: nominal {s['replay_nominal_mm_median']:.3f} mm, fitted "
        f"{s['replay_fitted_mm_median']:.3f} mm, ratio {s['ratio_median']:.1f}x "
        f"(min {s['ratio_min']:.1f}x);",
        f"against the true positions: nominal {s['replay_true_nominal_mm_median']:.3f} mm, "
        f"fitted {s['replay_true_fitted_mm_median']:.3f} mm, ratio "
        f"{s['ratio_true_median']:.1f}x (min {s['ratio_true_min']:.1f}x)",
    ]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_identify")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--setup", type=int, default=1, choices=(1, 2, 3))
    ap.add_argument("--seed-base", type=int, default=0)
    ap.add_argument(
        "--plant",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="planted values (default: the issue's set); all five keys",
    )
    ap.add_argument(
        "--base",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a parameter of the nominal and the planted plant alike, e.g. "
        "marble.magnetisation=langevin",
    )
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"))
    ap.add_argument(
        "--emulator",
        action="store_true",
        help="record through the rig path instead: `hw emulate --set <planted>` + `hw run "
        "identify` (real time: 2 x 60 s per seed, the second run held out)",
    )
    ap.add_argument("--duration", type=float, default=60.0, help="run length, s (--emulator)")
    ap.add_argument("--keep", default=None, help="keep the runs in this folder (--emulator)")
    ap.add_argument(
        "--no-held-out",
        action="store_true",
        help="--emulator: record and fit one run per seed, no held-out run (half the time)",
    )
    ap.add_argument(
        "--refit",
        action="append",
        default=[],
        metavar="DIR",
        help="--emulator: fit the emu-s<seed> logs a --keep folder holds instead of recording "
        "(no held-out run; the planted values must be the recording's)",
    )
    args = ap.parse_args(argv)
    planted = dict(PLANTED)
    for kv in args.plant:
        k, _, v = kv.partition("=")
        planted[k] = int(v) if k == "camera.latency_frames" else float(v)
    from sandbox.params import parse_set

    base = dict(parse_set(kv) for kv in args.base)
    if args.emulator:
        return _main_emulator(args, planted, base)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.seed_base, args.seed_base + args.seeds):
            rows.append(one(Path(tmp), args.setup, seed, planted, base))
            print(json.dumps(rows[-1]), flush=True)
    s = summarise(rows)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = f"identify_setup{args.setup}" + ("_planted" if args.plant else "")
    name += "".join(f"_{v}" for v in base.values())
    (out / f"{name}.json").write_text(json.dumps({"rows": rows, "summary": s}, indent=2))
    md = markdown(s, args.setup, planted)
    if base:
        md = f"Base (nominal and world): {base}\n\n" + md
    (out / f"{name}.md").write_text(md)
    print(md)
    return 0


def _main_emulator(args, planted: dict, base: dict) -> int:
    rows = []
    if args.refit:
        logs = sorted(
            (d for f in args.refit for d in Path(f).glob("emu-s*") if (d / "log.csv").is_file()),
            key=lambda d: int(d.name[len("emu-s"):]),
        )
        for d in logs:
            rows.append(emulator_fit(d, int(d.name[len("emu-s"):]), planted)[0])
            print(json.dumps(rows[-1]), flush=True)
    else:
        with tempfile.TemporaryDirectory() as tmpd:
            tmp = Path(args.keep) if args.keep else Path(tmpd)
            tmp.mkdir(parents=True, exist_ok=True)
            for seed in range(args.seed_base, args.seed_base + args.seeds):
                rows.append(
                    emulator_one(
                        tmp, args.setup, seed, planted, args.duration, not args.no_held_out, base
                    )
                )
                print(json.dumps(rows[-1]), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = f"identify_emulator_setup{args.setup}" + "".join(f"_{v}" for v in base.values())
    cov = coverage(rows) if rows else {}
    (out / f"{name}.json").write_text(
        json.dumps({"rows": rows, "planted": planted, "coverage": cov}, indent=2)
    )
    for r in rows:
        print(
            f"seed {r['seed']}: c/m {r['drag_rate_1_s_err_pct']:+.2f} %, chi_eff M^2 "
            f"{r['self_force_err_pct']:+.2f} %, chi_eff M k {r['coil_force_err_pct']:+.2f} %, "
            f"latency {r['latency']} (+{r['latency_fraction']:.2f}), fit {r['wall_s']:.1f} s"
            + (
                f", held-out cut {r['ratio_model']:.1f}x (raw {r['ratio']:.1f}x)"
                if "ratio" in r
                else ""
            )
        )
    if rows:
        n = len(rows)
        print(f"{n} runs; latency exact {sum(r['latency_exact'] for r in rows)}/{n}")
        print(coverage_text(cov, n))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
