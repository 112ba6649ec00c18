"""Command line of sweeps: ``sandbox sweep``, ``sweep-plot``, ``robust`` and ``tune``.

:func:`add_sweep_parsers` adds the four commands to the ``sandbox`` parser. This module is the
command-line side: it reads the wall clock for the progress bar (on stderr, only on a
terminal) and prints summaries; the work is in :mod:`sandbox.sweep.sweep`,
:mod:`~sandbox.sweep.robust` and :mod:`~sandbox.sweep.tune`. Every input error is a
:class:`~sandbox.errors.SandboxError` raised before any run starts (exit status 2).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from sandbox.cli.run import runs_status, stop_signals_as_interrupt
from sandbox.errors import ConfigError
from sandbox.tasks.progress import SweepProgress


def _sets(args) -> dict[str, Any]:
    """The fixed overrides of every run: ``--force`` (as ``forces.NAME.impl``), then ``--set``."""
    from sandbox.params import parse_set
    from sandbox.sweep.spec import resolve_key
    from sandbox.world.forces import with_cli_forces

    base: dict[str, Any] = {}
    if getattr(args, "force", None):
        from sandbox.params import default_params

        added = with_cli_forces(default_params(), args.force).forces
        for name, entry in added.items():
            impl = entry.get("impl") or _installed_force(name)
            base[f"forces.{name}.impl"] = impl
    base.update({resolve_key(k): v for k, v in (parse_set(s) for s in args.set)})
    return base


def _installed_force(name: str) -> str:
    """``--force NAME``: the installed force of that name (entry points ``fm_sandbox.forces``)."""
    from sandbox.world.forces.registry import ENTRY_POINT_GROUP, installed

    have = installed()
    if name not in have:
        known = ", ".join(sorted(have)) or "none installed"
        raise ConfigError(f"--force {name}: no installed force of that name (entry points "
                          f"{ENTRY_POINT_GROUP}: {known}); give NAME=package.module:Class")
    return have[name]


def _check_base(module, base: dict[str, Any], config: str | None, duration: float | None,
                keys=(), what: str = "sweep"):
    """Validate the fixed overrides now (one line, exit 2) rather than in every run, and
    ``keys`` (the swept or drawn ones) against the parameters, the added forces' too
    (:func:`sandbox.sweep.spec.with_base`)."""
    from sandbox.sweep.spec import with_base
    from sandbox.tasks.runner import resolve_params

    return with_base(resolve_params(module, config, (), None, duration), base, keys, what)


#: The parameter blocks ``sandbox tune`` may tune: the controller's (fitting the plant's
#: parameters to data is ``sandbox fit``).
TUNABLE_BLOCKS = ("control",)


def _check_grid_values(params, grids, samples=()) -> None:
    """Every grid value, and the ends of each sampled range, must be a valid value of its key
    (type, range, layout): checked up front, not found out by every run failing."""
    import math

    from sandbox.checks import check_layout
    from sandbox.errors import ParameterError
    from sandbox.params import override

    for key, values in grids:
        for v in values:
            try:
                check_layout(override(params, {key: v}))
            except ParameterError as e:
                raise ConfigError(f"--grid {key}: {e}") from None
    for smp in samples:
        block, _, name = smp.key.partition(".")
        current = getattr(getattr(params, block), name)
        if isinstance(current, int) and not isinstance(current, bool):
            raise ConfigError(
                f"--sample {smp.key}: a whole number (default {current}) cannot be drawn from "
                f"{smp.dist}(); sweep it with --grid {smp.key}=V1,V2,..."
            )
        a, b = smp.args
        # a normal draw can land anywhere: only its mean is checked
        ends = ((a, a),) if smp.dist == "normal" else ((a, b), (b, a))
        for end, towards in ends:
            try:
                check_layout(override(params, {smp.key: end}))
            except ParameterError:
                # an open end of the allowed range is never drawn: a value just inside it is
                # fine, else the message names the end itself
                try:
                    check_layout(override(params, {smp.key: math.nextafter(end, towards)}))
                except ParameterError:
                    pass
                else:
                    continue
                raise


def _metric_names(module, params) -> list[str] | None:
    """The columns a run of ``module`` adds to results.csv (from a one-tick run), or None.

    None when the probe itself fails: the sweep then runs and reports its failures per run.
    """
    import tempfile

    from sandbox.params import override
    from sandbox.sweep.sweep import flatten_metrics
    from sandbox.tasks.runner import run_scenario

    one_tick = override(params, {"task.duration_s": 1.0 / params.camera.fps})
    try:
        with tempfile.TemporaryDirectory(prefix="sweep-probe-") as tmp:
            res = run_scenario(module, one_tick, tmp, plots=False, screenshots_s=())
    except Exception:  # noqa: BLE001 - the probe only serves a better message
        return None
    return sorted(flatten_metrics(res.metrics))


def _check_metric(module, params, metric: str) -> None:
    import difflib

    names = _metric_names(module, params)
    if names is not None and metric not in names:
        near = difflib.get_close_matches(metric, names, n=3, cutoff=0.5)
        hint = f"did you mean {', '.join(near)}?" if near else f"e.g. {', '.join(names[:6])}"
        raise ConfigError(f"--metric {metric!r}: {module.NAME} runs report no such metric ({hint})")


def _check_workers(args) -> None:
    """``--workers`` within [1, max(64, 8 x CPUs)] (the executor itself starts later)."""
    import os

    hi = max(64, 8 * (os.cpu_count() or 1))
    if args.workers is not None and not 1 <= args.workers <= hi:
        raise ConfigError(f"--workers {args.workers}: allowed 1 .. {hi} worker processes")


def _out_dir(args) -> Path:
    """``--out`` writable or creatable (one line, exit 2, if not); nothing is created here."""
    from sandbox.checks import writable_dir

    _check_workers(args)
    return writable_dir(args.out, "--out")


def _executor(args):
    from sandbox.sweep.batched_executor import wrap
    from sandbox.sweep.executors import make_executor

    return wrap(make_executor(args.workers, args.scheduler), getattr(args, "ensemble", None))


def _run_with_executor(args, label: str, fn):
    bar = SweepProgress(label, enabled=not args.quiet)
    ex = _executor(args)
    try:  # SIGTERM/SIGHUP as Ctrl-C: the members running write their partial logs
        with stop_signals_as_interrupt(), ex:
            return fn(ex, bar)
    except KeyboardInterrupt:
        bar.close()
        print(f"interrupted: finished runs are in {args.out}/results.csv "
              "(continue with --resume)", file=sys.stderr)
        raise
    finally:
        bar.close()


def cmd_sweep(args: argparse.Namespace) -> int:
    """``sandbox sweep``."""
    from sandbox.sweep.spec import (
        build_runs,
        check_run_count,
        parse_grid,
        parse_sample,
    )
    from sandbox.sweep.sweep import run_sweep
    from sandbox.tasks import get

    module = get(args.scenario)
    grids = [parse_grid(g) for g in args.grid]
    samples = [parse_sample(s) for s in args.sample]
    # the run count first: each value is checked below, which takes time for a big grid
    check_run_count(grids, (10 if args.samples is None else args.samples)
                    if samples or args.sample_from_fit else 1, args.seeds)
    post = None
    if args.sample_from_fit:  # plant values drawn from a fit's estimate and covariance
        from sandbox.sysid.posterior import load_fit

        if samples:
            raise ConfigError("sweep: give --sample-from-fit or --sample, not both")
        post = load_fit(args.sample_from_fit)
    if not grids and not samples and post is None and args.seeds == 1:
        raise ConfigError("sweep: nothing to sweep; give --grid, --sample or --seeds N")
    base = _sets(args)
    keys = [k for k, _ in grids] + [s.key for s in samples] + list(post.keys if post else [])
    params = _check_base(module, base, args.config, args.duration, keys, "sweep")
    _check_grid_values(params, grids, samples)
    if post is not None:
        from sandbox.sysid.posterior import sweep_runs

        n = 10 if args.samples is None else args.samples
        fixed = {k: v for k, v in post.fixed.items() if k not in post.keys}
        base = {**fixed, **base}
        draws = post.draw(n, args.sample_seed, _check_base(module, base, args.config, None))
        runs = sweep_runs(grids, draws, args.seeds, args.seed_base)
    else:
        runs = build_runs(
            grids, samples, args.samples, args.seeds, args.seed_base, args.sample_seed
        )
    _check_workers(args)
    _check_metric(module, params, args.metric)
    spec = dict(scenario=module.NAME, grid=args.grid, sample=args.sample, samples=args.samples,
                sample_seed=args.sample_seed, seeds=args.seeds, seed_base=args.seed_base,
                set=args.set, config=args.config, duration_s=args.duration, n_runs=len(runs))
    out = _out_dir(args)

    def go(ex, bar):
        return run_sweep(module.NAME, runs, out, ex, base=base, duration_s=args.duration,
                         config=args.config, run_dirs=not args.no_run_dirs,
                         resume=args.resume, max_runs=args.max_runs, progress=bar, spec=spec)

    res = _run_with_executor(args, f"sweep {module.NAME}", go)
    if not args.quiet:
        print(f"sweep {module.NAME}: {res.n_runs} runs ({res.n_new} new, {res.n_skipped} "
              f"skipped as done), {res.n_ok} ok, {res.n_failed} failed")
        ok = [r for r in res.rows if r.get("status") == "ok"
              and isinstance(r.get(args.metric), (int, float))]
        if ok:
            best = min(ok, key=lambda r: r[args.metric])
            vals = ", ".join(f"{k}={best[k]!r}" for k in keys)
            print(f"best {args.metric} {best[args.metric]:.4g} at {vals or 'defaults'}, "
                  f"seed {best['seed']} (run {best['run_id']})")
        failed = [r for r in res.rows if r.get("status") != "ok"]
        for r in failed[:3]:
            print(f"failed {r['run_id']}: {r.get('error')}")
        print(f"wrote {res.table}" + (f" and {res.parquet.name}" if res.parquet else ""))
    if args.plot and keys and res.rows:
        from sandbox.sweep.sweep import plot_sweep

        y = keys[1] if len(keys) >= 2 and not samples else None
        p = plot_sweep(res.rows, keys[0], args.metric, out / f"sweep_{args.metric}.png", y)
        if not args.quiet:
            print(f"wrote {p}")
    failed = [f"run {r['run_id']}: {r.get('error')}" for r in res.rows
              if r.get("status") != "ok"]
    return runs_status(f"sweep {module.NAME}", failed, res.n_runs,
                       f"their rows are in {res.table}")


def cmd_sweep_plot(args: argparse.Namespace) -> int:
    """``sandbox sweep-plot DIR --x KEY [--y KEY] --metric M``."""
    from sandbox.checks import image_file
    from sandbox.sweep.spec import resolve_key
    from sandbox.sweep.sweep import plot_sweep, read_results

    rows = read_results(args.dir)
    name = f"sweep_{args.metric}_{resolve_key(args.x)}" + (
        f"_{resolve_key(args.y)}" if args.y else "")
    path = Path(args.png) if args.png else Path(args.dir) / f"{name}.png"
    image_file(path, "--png")
    plot_sweep(rows, args.x, args.metric, path, args.y)
    print(f"wrote {path}")
    return 0


def _scenarios(args) -> list[str]:
    names: list[str] = []
    if args.setups:
        try:
            nums = [int(s) for s in args.setups.split(",") if s.strip()]
        except ValueError:
            raise ConfigError(f"--setups {args.setups!r}: expected numbers like 1,2,3") from None
        if not nums or any(n not in (1, 2, 3) for n in nums):
            raise ConfigError(f"--setups {args.setups!r}: setups are 1, 2 and 3")
        names += [f"setup{n}" for n in nums]
    if args.scenarios:
        names += [s.strip() for s in args.scenarios.split(",") if s.strip()]
    if args.scenario:
        names.insert(0, args.scenario)
    if not names:
        raise ConfigError("robust: give a SCENARIO, --setups 1,2,3 or --scenarios a,b")
    if len(set(names)) != len(names):
        raise ConfigError(f"robust: scenario listed twice in {', '.join(names)}")
    return names


def cmd_robust(args: argparse.Namespace) -> int:
    """``sandbox robust``."""
    from sandbox.sweep.robust import parse_uncertain, robust
    from sandbox.tasks import get

    names = _scenarios(args)
    specs = [parse_uncertain(u) for u in args.uncertain]
    base = _sets(args)
    draws, title = None, None
    if args.from_fit:  # plant drawn from a fit's estimate and covariance (issue 12)
        from sandbox.sysid.posterior import load_fit

        if specs:
            raise ConfigError("robust: give --from-fit or --uncertain, not both")
        post = load_fit(args.from_fit)
        base = {**post.fixed, **base}  # the controller believes the fitted twin
        nominal = get(names[0]).default_params()
        draws = post.draw(args.runs, args.sample_seed, nominal)
        title = f"plant drawn from the fit {args.from_fit} ({', '.join(post.keys)})"
    for n in names:
        module = get(n)
        _check_base(module, base, None, args.duration, [s.key for s in specs], "robust")
    out = _out_dir(args)

    def go(ex, bar):
        return robust(names, specs, args.runs, out, ex, base=base,
                      duration_s=args.duration, seed_base=args.seed_base,
                      sample_seed=args.sample_seed, run_dirs=args.run_dirs,
                      resume=args.resume, plot=not args.no_plot, progress=bar,
                      draws=draws, title=title)

    res = _run_with_executor(args, "robust", go)
    from sandbox.sweep.robust import redrawn_notes

    for note in redrawn_notes(res.get("redrawn", {}), args.runs):
        print(f"robust: {note}", file=sys.stderr)
    if not args.quiet:
        for s in res["summary"]:
            lf = s["lost_fraction"]
            print(f"{s['scenario']}: {s['runs']} runs, {s['failed']} failed, lost "
                  f"{lf * 100:.0f} %, MAE p50 {s['mae_mm_p50']:.3g} mm "
                  f"(p5 {s['mae_mm_p5']:.3g}, p95 {s['mae_mm_p95']:.3g}), "
                  f"energy p50 {s['energy_j_p50']:.3g} J")
        print("wrote " + ", ".join(str(p) for p in res["files"]))
    # (a lost marble is the Monte Carlo's statistic; a run that raised is not: counted apart)
    failed = [f"run {r['run_id']}: {r.get('error')}" for r in res["rows"]
              if r.get("status") != "ok"]
    return runs_status("robust", failed, len(res["rows"]),
                       f"their rows are in {Path(args.out) / 'results.csv'}")


def cmd_tune(args: argparse.Namespace) -> int:
    """``sandbox tune``."""
    from sandbox.sweep.spec import resolve_key
    from sandbox.sweep.tune import parse_bounds, tune
    from sandbox.tasks import get

    module = get(args.scenario)
    base = _sets(args)
    if args.config:  # e.g. a fit's fitted.toml: tune in the calibrated twin (issue 12)
        from sandbox.params import load_file

        base = {**{k: v for k, v in load_file(args.config).items() if not k.startswith("__")},
                **base}
    keys = [resolve_key(k) for k in args.params.split(",") if k.strip()]
    bounds = parse_bounds(args.bounds)
    _check_base(module, base, None, args.duration, keys + list(bounds), "tune")
    for k in keys + list(bounds):
        if k.partition(".")[0] not in TUNABLE_BLOCKS:
            raise ConfigError(
                f"tune --params {k}: tune adjusts controller parameters "
                f"({', '.join(b + '.*' for b in TUNABLE_BLOCKS)}); {k} belongs to the plant or "
                "the task (fit the plant to measured data with `sandbox fit`)"
            )
    out = _out_dir(args)

    def go(ex, bar):
        return tune(module.NAME, keys, out, ex, objective=args.objective,
                    energy_weight=args.energy_weight, budget=args.budget, n_seeds=args.seeds,
                    seed_base=args.seed_base, base=base, duration_s=args.duration,
                    bounds=bounds, resume=args.resume, progress=bar)

    r = _run_with_executor(args, f"tune {module.NAME}", go)
    if not args.quiet:
        b, a = r["before"], r["after"]
        gains = ", ".join(f"{k} {b['values'][k]:.4g} -> {a['values'][k]:.4g}" for k in r["keys"])
        print(f"tune {module.NAME} ({r['objective']}, {r['runs_used']} runs, "
              f"{r['evaluations_used']} evaluations of {len(r['seeds'])} seeds): {gains}")
        for label, e in (("before", b), ("after", a)):
            mae = f"{e['mae_mm']:.4g} mm" if e["mae_mm"] is not None else "-"
            en = f"{e['energy_j']:.4g} J" if e["energy_j"] is not None else "-"
            print(f"  {label:<6} objective {e['objective']:.4g}, MAE {mae}, energy {en}")
        print(f"wrote {Path(args.out) / 'tune.json'}")
    # a failed trial is the search's (it scores PENALTY); the defaults' or the answer's is not
    bad = [(label, e) for label, e in (("before", r["before"]), ("after", r["after"]))
           if e["failed"]]
    if not bad:
        return 0
    print(f"sandbox tune {module.NAME}: the {' and the '.join(lb for lb, _ in bad)} "
          f"evaluation had {' and '.join(str(e['failed']) for _, e in bad)} failed run(s) of "
          f"{len(r['seeds'])}; their rows are in {Path(args.out) / 'results.csv'}",
          file=sys.stderr)
    return 1


def _add_exec(s: argparse.ArgumentParser) -> None:
    from sandbox.argtypes import SEED_MAX, whole
    s.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: all CPUs; 1 = in this process); "
                   "with --scheduler local, the cluster's workers")
    s.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on Dask: tcp://host:8786 (existing scheduler) or 'local' "
                   "(a LocalCluster); needs pip install 'fm-sandbox[cluster]'")
    s.add_argument("--ensemble", type=whole(1, 4096, "runs"), default=None, metavar="N",
                   help="run N runs at a time in lockstep in one process (every built-in "
                   "scenario: carry's and extract's sequencers run member by member inside the "
                   "batched tick, and it says so; what cannot batch, such as a force that is not "
                   "vectorised, runs member by member and says so); one ensemble is one task of "
                   "the pool or Dask")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--resume", action="store_true",
                   help="continue: skip the runs already in DIR/results.csv")
    s.add_argument("--force", action="append", default=[], metavar="NAME[=MODULE:CLASS]",
                   help="add a force to every run (repeatable), as `sandbox run --force`; its "
                   "parameters by --set forces.NAME.KEY=VALUE")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="fixed override for every run (repeatable)")
    s.add_argument("--duration", type=float, help="run length in s (default: the scenario's)")
    s.add_argument("--seed-base", type=whole(0, SEED_MAX), default=0,
                   help="first seed (default 0)")
    s.add_argument("--quiet", action="store_true", help="no progress bar, no summary")


def add_sweep_parsers(sub) -> None:
    """Add ``sweep``, ``sweep-plot``, ``robust`` and ``tune`` to the ``sandbox`` subparsers."""
    from sandbox.argtypes import SEED_MAX, whole
    from sandbox.sweep.spec import MAX_RUNS
    s = sub.add_parser("sweep", help="grid / random sweep of parameters x seeds -> results.csv")
    s.add_argument("scenario", help="scenario name (see `sandbox list`)")
    s.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2|START:STOP:N",
                   help="grid axis (repeatable; axes are crossed)")
    s.add_argument("--sample", action="append", default=[], metavar="KEY=DIST(A,B)",
                   help="sampled key: uniform(a,b), normal(mu,sigma), loguniform(a,b)")
    s.add_argument("--samples", type=whole(1, MAX_RUNS, "draws"), default=None,
                   help="number of draws (default 10)")
    s.add_argument("--sample-seed", type=whole(0, SEED_MAX), default=0,
                   help="seed of the draws (default 0)")
    s.add_argument("--seeds", type=whole(1, MAX_RUNS, "seeds"), default=1,
                   help="seeds per point: seed-base .. +N-1")
    s.add_argument("--config", help="TOML or JSON parameters applied before --set")
    s.add_argument("--metric", default="mae_mm", help="metric for the summary and --plot")
    s.add_argument("--plot", action="store_true", help="plot the metric over the swept keys")
    s.add_argument("--no-run-dirs", action="store_true",
                   help="keep no per-run folder (only results.csv)")
    s.add_argument("--max-runs", type=whole(0, MAX_RUNS, "runs"), default=None,
                   help="stop after this many new runs (finish later with --resume)")
    s.add_argument("--sample-from-fit", default=None, metavar="FITTED.toml",
                   help="draw the fitted keys from a `sandbox fit` estimate and covariance "
                   "(--samples draws)")
    _add_exec(s)
    s.set_defaults(func=cmd_sweep)

    s = sub.add_parser("sweep-plot", help="plot a sweep's metric over one or two swept keys")
    s.add_argument("dir", help="a sweep's output folder (with results.csv)")
    s.add_argument("--x", required=True, help="swept key on the x axis")
    s.add_argument("--y", default=None, help="second key: a heat map")
    s.add_argument("--metric", default="mae_mm")
    s.add_argument("--png", default=None, help="output file (default DIR/sweep_<...>.png)")
    s.set_defaults(func=cmd_sweep_plot)

    s = sub.add_parser("robust", help="Monte Carlo over plant uncertainty, nominal controller")
    s.add_argument("scenario", nargs="?", default=None, help="scenario name")
    s.add_argument("--setups", default=None, help="setups side by side, e.g. 1,2,3")
    s.add_argument("--scenarios", default=None, help="scenarios side by side, comma separated")
    s.add_argument("--uncertain", action="append", default=[], metavar="KEY=SPEC",
                   help="20%% (normal), ±20%% (uniform), mean:std or dist(a,b); repeatable. "
                   "A uniform support must lie within the parameter's allowed range and a "
                   "normal have at least half its mass in it (else exit 2, before any run); "
                   "a normal's draws outside are drawn again, and counted")
    s.add_argument("--runs", type=whole(1, MAX_RUNS, "runs"), default=50,
                   help="Monte Carlo runs per scenario")
    s.add_argument("--sample-seed", type=whole(0, SEED_MAX), default=0,
                   help="seed of the perturbations")
    s.add_argument("--run-dirs", action="store_true", help="keep each run's folder")
    s.add_argument("--no-plot", action="store_true", help="skip robust.png")
    s.add_argument("--from-fit", default=None, metavar="FITTED.toml",
                   help="plant drawn from a `sandbox fit` estimate and covariance; the "
                   "controller uses the estimate")
    _add_exec(s)
    s.set_defaults(func=cmd_robust)

    s = sub.add_parser("tune", help="controller gains by optimisation over sweep runs")
    s.add_argument("scenario", help="scenario name")
    s.add_argument("--params", default="kp,ki", help="keys to tune (default kp,ki)")
    s.add_argument("--objective", default="mae", choices=("mae", "mae+energy"))
    s.add_argument("--energy-weight", type=float, default=0.01,
                   help="w in mae_mm + w * energy_j, mm per J (default 0.01)")
    s.add_argument("--budget", type=whole(1, MAX_RUNS, "runs"), default=60,
                   help="total runs (default 60)")
    s.add_argument("--seeds", type=whole(1, 1000, "seeds"), default=2,
                   help="seeds per evaluation (default 2)")
    s.add_argument("--bounds", action="append", default=[], metavar="KEY=LO:HI",
                   help="search range (default 1.5 decades around the default)")
    s.add_argument("--config", help="TOML or JSON parameters applied before --set "
                   "(e.g. a fit's fitted.toml)")
    _add_exec(s)
    s.set_defaults(func=cmd_tune)
