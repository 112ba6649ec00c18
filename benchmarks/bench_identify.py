"""``python -m benchmarks.bench_identify [--seeds 20] [--setup 1] [--plant K=V]``: fit figures.

For each seed: one 60 s ``identify`` run whose world has planted plant values (the controller
and ``params.json`` keep the nominal ones, as on a rig), then ``fit`` of
beta, chi, moment, k and latency from the nominal base. Reports per identifiable quantity the
error against the planted value and whether the 95 % interval covers it, whether the latency
came out exact, the fit's wall time, and the replay error on a held-out run (the next seed's
run) with nominal and fitted parameters. Writes ``DIR/identify.json`` and ``DIR/identify.md``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from sandbox.identify.fit import combinations, fit_runs, replay_error, resolve_fit_keys
from sandbox.identify.replay import load_run
from sandbox.params import override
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


def record(out: Path, setup: int, seed: int, duration_s: float = 60.0, planted=None) -> Path:
    """One identify run: nominal controller, planted world."""
    planted = PLANTED if planted is None else planted
    nom = override(
        identify.default_params(),
        {"task.setup": setup, "sim.seed": seed, "task.duration_s": duration_s},
    )
    run_scenario(identify, nom, out, plant=identify.make_world(override(nom, planted)), plots=False)
    return out


def one(tmp: Path, setup: int, seed: int, planted=None) -> dict:
    planted = PLANTED if planted is None else planted
    a = record(tmp / f"s{seed}", setup, seed, planted=planted)
    b = record(tmp / f"h{seed}", setup, seed + 1000, planted=planted)
    run = load_run(a)
    keys, lat = resolve_fit_keys(FIT, run.params)
    t0 = time.perf_counter()
    res = fit_runs([run], run.params, keys, lat)
    wall = time.perf_counter() - t0
    truth = combinations(override(run.params, planted))
    row = {
        "seed": seed,
        "wall_s": wall,
        "latency": res.latency_frames,
        "latency_exact": res.latency_frames == planted["camera.latency_frames"],
    }
    for name, c in res.combos.items():
        row[f"{name}_err_pct"] = (c["value"] / truth[name] - 1.0) * 100.0
        row[f"{name}_rel_se_pct"] = c["se"] / c["value"] * 100.0
        row[f"{name}_covered"] = bool(c["lo95"] <= truth[name] <= c["hi95"])
    lo, hi = res.ci95["marble.beta"]
    row["beta_err_pct"] = (res.estimate["marble.beta"] / planted["marble.beta"] - 1) * 100
    row["beta_covered"] = bool(lo <= planted["marble.beta"] <= hi)
    held = load_run(b)
    fit_p = override(held.params, {**res.estimate, "camera.latency_frames": res.latency_frames})
    held_fit = load_run(b, {**res.estimate, "camera.latency_frames": res.latency_frames})
    a, b = replay_error(held, held.params), replay_error(held_fit, fit_p)
    row.update(
        replay_nominal_mm=a["rms_m"] * 1e3,
        replay_fitted_mm=b["rms_m"] * 1e3,
        ratio=a["rms_m"] / b["rms_m"],
        replay_true_nominal_mm=a["rms_true_m"] * 1e3,
        replay_true_fitted_mm=b["rms_true_m"] * 1e3,
        ratio_true=a["rms_true_m"] / b["rms_true_m"],
    )
    return row


def summarise(rows: list[dict]) -> dict:
    n = len(rows)
    out = {"n": n, "latency_exact": sum(r["latency_exact"] for r in rows)}
    for name in ("drag_rate_1_s", "self_force", "coil_force"):
        errs = [abs(r[f"{name}_err_pct"]) for r in rows]
        out[name] = {
            "max_abs_err_pct": max(errs),
            "median_abs_err_pct": sorted(errs)[n // 2],
            "within_3pct": sum(e <= 3.0 for e in errs),
            "covered": sum(r[f"{name}_covered"] for r in rows),
        }
    out["beta_covered"] = sum(r["beta_covered"] for r in rows)
    out["wall_s_max"] = max(r["wall_s"] for r in rows)
    out["wall_s_median"] = sorted(r["wall_s"] for r in rows)[n // 2]
    for key in (
        "ratio",
        "ratio_true",
        "replay_nominal_mm",
        "replay_fitted_mm",
        "replay_true_nominal_mm",
        "replay_true_fitted_mm",
    ):
        out[f"{key}_min"] = min(r[key] for r in rows)
        out[f"{key}_median"] = sorted(r[key] for r in rows)[n // 2]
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
        f"latency exact: {s['latency_exact']}/{n}; fit wall time median {s['wall_s_median']:.1f} s,"
        f" max {s['wall_s_max']:.1f} s",
        "",
        "held-out run (seed + 1000), replay RMS error, median over seeds (ratio min):",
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
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"))
    args = ap.parse_args(argv)
    planted = dict(PLANTED)
    for kv in args.plant:
        k, _, v = kv.partition("=")
        planted[k] = int(v) if k == "camera.latency_frames" else float(v)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.seed_base, args.seed_base + args.seeds):
            rows.append(one(Path(tmp), args.setup, seed, planted))
            print(json.dumps(rows[-1]), flush=True)
    s = summarise(rows)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = f"identify_setup{args.setup}" + ("_planted" if args.plant else "")
    (out / f"{name}.json").write_text(
        json.dumps({"rows": rows, "summary": s}, indent=2)
    )
    md = markdown(s, args.setup, planted)
    (out / f"{name}.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
