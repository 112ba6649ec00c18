"""``sandbox protocol check FILE`` and ``sandbox protocol run FILE`` (argument parsing, files)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


def add_protocol_parser(sub: Any) -> None:
    """The ``protocol`` command and its ``check`` and ``run`` subcommands."""
    from sandbox.argtypes import SEED_MAX, whole

    s = sub.add_parser("protocol", help="multi-marble experiments written as data: check, run "
                       "(docs/protocols.md)")
    ps = s.add_subparsers(dest="protocol_command", required=True, metavar="SUBCOMMAND")
    c = ps.add_parser("check", help="schema and physical check: table, plan.json, timeline.png")
    c.add_argument("file", help="protocol TOML file")
    c.add_argument("--out", help="folder for plan.json and timeline.png (default: a new "
                   "runs/check-NAME-<timestamp>/)")
    c.add_argument("--preset", help="parameter preset (e.g. rig) before the protocol's [params]")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    c.add_argument("--no-plots", action="store_true")
    c.set_defaults(func=_cmd_check)
    r = ps.add_parser("run", help="run it in simulation; writes the run folder as sandbox run")
    r.add_argument("file", help="protocol TOML file")
    r.add_argument("--out", help="output folder, new or empty (default: runs/protocol-<time>/)")
    r.add_argument("--overwrite", action="store_true", help="clear an existing --out first")
    r.add_argument("--seed", type=whole(0, SEED_MAX), help="seed of the run's random generator")
    r.add_argument("--preset", help="parameter preset (e.g. rig)")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    r.add_argument("--no-plots", action="store_true")
    r.add_argument("--quiet", action="store_true")
    r.add_argument("--runs", type=whole(1, 100000), help="success under uncertainty: this many "
                   "runs on perturbed plants (with --uncertain), one after the other")
    r.add_argument("--uncertain", action="append", default=[], metavar="KEY=SPEC",
                   help="as sandbox robust: 20%% (normal), ±20%% (uniform), mean:std, "
                   "dist(a,b); repeatable")
    r.add_argument("--sample-seed", type=whole(0, SEED_MAX), default=0,
                   help="seed of the perturbations' generator")
    r.add_argument("--workers", type=whole(1, 256), default=1,
                   help="with --runs: run the members in this many processes")
    r.add_argument("--ensemble", type=whole(1, 100000), metavar="K",
                   help="with --runs: K members at a time on the ensemble's batched loop where "
                   "it can batch the protocol's scenario; else the runs go member by member "
                   "and a line says so")
    from sandbox.cli.view import add_live_arguments  # --live/--pace: the browser viewer

    add_live_arguments(r, pace=True)
    r.set_defaults(func=_cmd_run)


def _load(args: argparse.Namespace) -> tuple[Any, Any, dict[str, Any]]:
    from sandbox.params import parse_set
    from sandbox.protocol import Protocol

    sets = dict(parse_set(x) for x in args.set)
    proto = Protocol.load(args.file)
    if args.preset:
        proto.doc["preset"] = args.preset
    parsed = proto.check(sets)
    return proto, parsed, sets


def _cmd_check(args: argparse.Namespace) -> int:
    from sandbox.checks import output_dir, release_run_dir, unique_run_dir
    from sandbox.protocol.physcheck import build_plan, plot_timeline, table, write_plan
    from sandbox.protocol.runtime import protocol_params

    _, parsed, sets = _load(args)
    params = protocol_params(parsed, sets)
    if args.out:
        out = Path(args.out)
        output_dir(out, "--out")
    else:  # generated output goes under runs/, never beside the protocol file
        out = unique_run_dir(f"check-{parsed.name}")
        release_run_dir(out)
    pl = build_plan(parsed, params)
    print(table(pl))
    write_plan(pl, out / "plan.json")
    wrote = "plan.json"
    if not args.no_plots:
        plot_timeline(pl, out / "timeline.png")
        wrote += ", timeline.png"
    print(f"wrote {out}/ ({wrote})")
    return 1 if pl["verdict"] == "fail" else 0


def _cmd_run(args: argparse.Namespace) -> int:
    from sandbox.checks import unique_run_dir
    from sandbox.errors import ConfigError
    from sandbox.protocol.runtime import protocol_params, run_protocol

    proto, parsed, sets = _load(args)
    params = protocol_params(parsed, sets, args.seed)
    if args.ensemble and args.live:
        raise ConfigError("--ensemble: many runs at once, --live shows one: not together")
    if (args.uncertain or args.workers > 1 or args.ensemble) and not args.runs:
        raise ConfigError("--uncertain, --workers and --ensemble need --runs N (the number of "
                          "perturbed runs)")
    specs = []
    if args.runs:
        from sandbox.sweep.robust import draw_perturbations, parse_uncertain

        specs = [parse_uncertain(u) for u in args.uncertain]
        draw_perturbations(params, specs, 1)  # unknown keys, bad specs: before the folder
    if args.runs and args.live:
        raise ConfigError("--live: one run at a time (not with --runs)")
    why = ""
    if args.runs and args.ensemble:
        from sandbox.protocol.success import ensemble_refusal

        why = ensemble_refusal(parsed, params)
        if not why and args.workers > 1:  # batched members run in this process
            raise ConfigError(f"--workers {args.workers} with --ensemble {args.ensemble}: the "
                              "ensemble runs its members in this one process: give one of them")
    from sandbox.cli.run import out_folder, run_in_folder
    from sandbox.cli.view import start_live  # --live (None without): before the folder

    session = start_live(args, name=f"protocol-{parsed.name}")
    out = out_folder(args, lambda: unique_run_dir(f"protocol-{parsed.name}"))
    if args.runs:
        return _success(args, parsed, params, out, specs, proto.to_toml(), why)
    r = run_in_folder(out, session, lambda: run_protocol(
        parsed, params, out, plots=not args.no_plots, quiet=args.quiet, source=args.file,
        live=session.hook if session is not None else None, document=proto.to_toml()))
    if r is None:
        return 130
    m = r.metrics
    pr = m["protocol"]
    if not args.quiet:
        for st in pr["steps"]:
            t0 = "-" if st["t_start_s"] is None else f"{st['t_start_s']:.2f}"
            t1 = "-" if st["t_end_s"] is None else f"{st['t_end_s']:.2f}"
            err = f" MAE {st['mae_mm']:.3f} mm" if "mae_mm" in st else ""
            why = f": {st['reason']}" if st["reason"] else ""
            print(f"step {st['step']:<5} {st['kind']:<9} {st['status']:<8} {t0:>8} .. {t1:>8} s"
                  f"{err}{why}")
        print(f"protocol {pr['name']}: {pr['status'].upper()} ({pr['n_done']}/{pr['n_steps']} "
              f"steps), MAE {m['mae_mm']:.3f} mm, {m['sim_s']:.1f} s simulated")
        print(f"wrote {out}/ (log.csv, metrics.json, params.json, protocol.toml, plots)")
    return 0 if m.get("status") == "completed" else 1


def _success(args: argparse.Namespace, parsed: Any, params: Any, out: Path, specs: list,
             document: str, why: str) -> int:
    """``--runs N``: the success rates (sandbox.protocol.success); wall clock: the CLI side.

    ``out`` holds the protocol (``protocol.toml``) and the runs' nominal parameters
    (``params.json``: run ``i`` has ``sim.seed + i``, its plant the draw in ``runs.csv``);
    each ``run-NNNN/`` the files of its run alone. ``why``: why ``--ensemble`` cannot batch
    the protocol (:func:`sandbox.protocol.success.ensemble_refusal`), or ``""``."""
    import json
    import time

    from sandbox.checks import release_run_dir
    from sandbox.params import params_document
    from sandbox.protocol.success import markdown, success_runs
    from sandbox.sweep.robust import draw_perturbations
    from sandbox.tasks.progress import ProgressBar

    batched = ""
    if why:  # the honest status, before the runs: one line
        print(f"--ensemble {args.ensemble}: not batched: {why}; the {args.runs} runs go "
              "member by member, as without --ensemble", file=sys.stderr)
        batched = f"--ensemble {args.ensemble} not batched: {why}"
    (out / "protocol.toml").write_text(document)
    # the folder was claimed by an empty params.json (fresh_run_dir): the nominal tree
    (out / "params.json").write_text(json.dumps(params_document(params, "protocol"), indent=2))
    bar = ProgressBar(f"protocol {parsed.name}", enabled=not args.quiet)
    t0 = time.perf_counter()
    from sandbox.cli.run import stop_signals_as_interrupt

    try:  # (SIGTERM/SIGHUP as Ctrl-C: the members running write their partial logs)
        with stop_signals_as_interrupt():
            draws = draw_perturbations(params, specs, args.runs, args.sample_seed)
            s = success_runs(parsed, params, out, specs, args.runs, args.sample_seed, bar,
                             args.workers, draws=draws, note=batched,
                             ensemble=args.ensemble or 0, document=document)
    except KeyboardInterrupt:
        print(f"interrupted: the finished runs are in {out}", file=sys.stderr)
        return 130
    finally:
        bar.close()
        release_run_dir(out)
    wall = time.perf_counter() - t0
    if not args.quiet:
        print(markdown(s), end="")
        print(f"{args.runs} runs in {wall:.1f} s wall; wrote {out}/ (success.json, success.md, "
              "runs.csv, run-NNNN/)")
    # a failed step is the experiment's result (the success rates); a run that raised is not
    from sandbox.cli.run import runs_status

    return runs_status(f"protocol run {parsed.name}", s["raised"], args.runs,
                       f"their rows are in {out}/runs.csv, their folders in {out}/")
