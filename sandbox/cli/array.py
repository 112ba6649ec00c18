"""``sandbox array ...``: check a layout, map where it can steer N marbles (docs/arrays.md)."""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path
from typing import Any

from sandbox.argtypes import SEED_MAX, number, whole


def add_array_parser(sub: Any) -> None:
    """Add ``array check`` and ``array map`` to the CLI's subcommands."""
    s = sub.add_parser("array", help="actuator arrays: check a layout, map where it can steer "
                       "N marbles (docs/arrays.md)")
    asub = s.add_subparsers(dest="array_command", required=True, metavar="ARRAY_COMMAND")

    def common(a: argparse.ArgumentParser) -> None:
        a.add_argument("layout", metavar="LAYOUT",
                       help="a layout file (.toml) or a built-in one: setup1, setup2, setup3, "
                       "two-marbles, three-marbles, three-marbles-designed, three-marbles-coil")
        a.add_argument("--marbles", type=whole(1, 16), required=True, help="number of marbles")
        a.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="parameter override (the marble, the channel)")

    c = asub.add_parser("check", help="validate a layout for N marbles (exit 2 with one line "
                        "naming the actuator and key if it is bad)")
    common(c)
    c.set_defaults(func=_cmd_check)

    m = asub.add_parser("map", help="where the layout can steer N marbles independently: a "
                        "heat map over (x1, x2) for N = 2, a table of sampled configurations "
                        "for N >= 3")
    common(m)
    m.add_argument("--grid", type=whole(2, 1000), default=100,
                   help="grid points per axis for N = 2 (default 100)")
    m.add_argument("--samples", type=whole(1, 100000), default=500,
                   help="configurations for N >= 3 (default 500)")
    m.add_argument("--seed", type=whole(0, SEED_MAX), default=0,
                   help="seed of the sampled configurations")
    m.add_argument("--capture-m", type=number(0.0, 1.0, "m"), default=0.005,
                   help="a marble this close to a housing counts as captured (default 5 mm)")
    m.add_argument("--need-n", type=number(0.0, 1.0, "N"), default=1e-8,
                   help="an independent force below this is 'weak' (default 10 nN)")
    m.add_argument("--out", default=None, help="output folder (default runs/array-map-LAYOUT)")
    m.set_defaults(func=_cmd_map)

    d = asub.add_parser("design", help="optimise a layout's magnets (x, lateral offset, "
                        "moments, and the count of one kind within a budget) for the worst-case "
                        "controllable margin over a scenario's trajectories; writes the layout, "
                        "its map and the closed-loop tracking (docs/arrays.md)")
    common(d)
    d.add_argument("--move", default="", metavar="NAME[,NAME...]",
                   help="the magnets to move (names in the layout)")
    d.add_argument("--x-range-m", type=float, nargs=2, required=True, metavar=("LO", "HI"),
                   help="the range of x each moved magnet may take, m")
    d.add_argument("--y-range-m", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="also optimise the lateral offset y of each moved magnet within this "
                   "signed range, m (default: y kept)")
    d.add_argument("--moments-a-m2", default=None, metavar="M[,M...]",
                   help="also choose each moved magnet's moment among these, A m^2")
    d.add_argument("--kind", default=None, metavar="NAME",
                   help="with --budget: choose how many copies of this magnet of the layout "
                   "(its moment, size, limits) to use, and place them")
    d.add_argument("--budget", type=whole(1, 16), default=None,
                   help="with --kind: the most actuators the layout may have (magnets, small "
                   "coils, a controlled coil pair)")
    d.add_argument("--count-tol", type=number(0.0, 0.99), default=0.01,
                   help="the fewest copies whose margin is within this fraction of the best "
                   "count's are chosen (default 0.01)")
    g = d.add_mutually_exclusive_group(required=True)
    g.add_argument("--scenario", help="take the configurations from this scenario's "
                   "trajectories (e.g. three-marbles); the closed loop is run on them when "
                   "the scenario takes a layout (task.layout)")
    g.add_argument("--hold", help="one fixed configuration: x of each marble in m, comma "
                   "separated (--hold=-0.01,0.01 when it starts with a minus)")
    d.add_argument("--samples", type=whole(2, 2000), default=25,
                   help="times sampled over the scenario's duration (default 25)")
    d.add_argument("--grid", type=whole(3, 401), default=21,
                   help="grid points of the first scan per variable (default 21)")
    d.add_argument("--refine", type=whole(0, 10), default=3,
                   help="halvings of the grid step around the best (default 3)")
    d.add_argument("--objective", choices=("allocator", "linear"), default="allocator",
                   help="the margin maximised: what the allocator reaches (default) or the "
                   "map's linearised estimate")
    d.add_argument("--probe-n", type=number(0.0, 1e-3, "N", lo_open=True), default=3e-7,
                   help="force asked of the marbles (allocator objective; the margin is "
                   "capped there), N (default 3e-7)")
    d.add_argument("--probes", choices=("all", "single"), default="all",
                   help="each marble alone and every sign combination at once (default), or "
                   "each marble alone")
    d.add_argument("--seeds", type=whole(0, 100), default=1,
                   help="closed-loop runs of the designed layout on the scenario, seeds 0 .. "
                   "N-1 (default 1; 0: none)")
    d.add_argument("--map-samples", type=whole(0, 100000), default=200,
                   help="sampled configurations of the designed layout's map for N >= 3 "
                   "(default 200; N = 2: a 50 x 50 grid; 0: no map)")
    d.add_argument("--out", required=True, help="the designed layout (.toml); its map and the "
                   "tracking go to the folder beside it named FILE-design")
    d.set_defaults(func=_cmd_design)


def _params(args: argparse.Namespace):
    from sandbox.params import default_params, override, parse_set

    p = default_params()
    if args.set:
        p = override(p, dict(parse_set(s) for s in args.set))
    return p


def _layout(args: argparse.Namespace, p):
    from sandbox.arrays.layout import check_layout, load_layout

    return check_layout(load_layout(args.layout), p, args.marbles)


def _cmd_check(args: argparse.Namespace) -> int:
    p = _params(args)
    lay = _layout(args, p)
    print(f"layout {lay.name!r}: {len(lay.magnets)} magnet(s), {len(lay.coils)} small coil(s), "
          f"{lay.n_states} independent actuator states ({', '.join(lay.state_names())}); "
          f"ok for {args.marbles} marble(s)")
    return 0


def _cmd_map(args: argparse.Namespace) -> int:
    from sandbox.checks import output_dir

    p = _params(args)
    lay = _layout(args, p)
    out = output_dir(Path(args.out) if args.out else Path("runs") / f"array-map-{lay.name}")
    _write_map(lay, p, args.marbles, out, args.grid, args.samples, args.seed,
               {"capture_m": args.capture_m, "need_n": args.need_n})
    return 0


def _write_map(lay, p, marbles: int, out: Path, grid: int, samples: int, seed: int,
               kw: dict[str, Any]) -> None:
    """The map of ``lay`` for ``marbles`` marbles into folder ``out`` (``array map``)."""
    from sandbox.arrays import mapping

    if marbles == 2:
        pm = mapping.pair_map(lay, p, grid, **kw)
        with open(out / "map.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(mapping.CSV_HEADER_PAIR.split(","))
            for r in pm.rows():
                w.writerow([f"{v:.9g}" if isinstance(v, float) else v for v in r])
        mapping.plot_pair_map(pm, lay, out / "map.png")
        summ = pm.summary()
        (out / "summary.json").write_text(json.dumps(summ, indent=2) + "\n")
        print(f"layout {lay.name!r}, 2 marbles, {grid} x {grid} grid:")
        for k, v in summ.items():
            print(f"  {k:22s} {v:.4g}" if isinstance(v, float) else f"  {k:22s} {v}")
        print(f"wrote {out / 'map.csv'}, {out / 'map.png'}, {out / 'summary.json'}")
        return
    pts = mapping.sampled_table(lay, p, marbles, samples, seed, **kw)
    with open(out / "table.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        n = marbles
        w.writerow([f"x{i + 1}_m" for i in range(n)] + [f"fmax{i + 1}_n" for i in range(n)]
                   + ["condition", "reason"])
        for pt in pts:
            w.writerow([f"{v:.9g}" for v in pt.x_m] + [f"{v:.9g}" for v in pt.fmax_n]
                       + [f"{pt.condition:.6g}", pt.reason])
    rows = mapping.table_summary(pts)
    print(f"layout {lay.name!r}, {marbles} marbles, {samples} sampled configurations "
          f"(seed {seed}):")
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"  {k:{width}s}  {v}")
    (out / "summary.json").write_text(json.dumps(dict(rows), indent=2) + "\n")
    print(f"wrote {out / 'table.csv'}, {out / 'summary.json'}")


def trajectory_configs(scenario: str, samples: int) -> list[list[float]]:
    """Marble positions of ``scenario``'s trajectories (its defaults) at ``samples`` times
    over its duration, m (here, in the CLI layer: the arrays package sits below the tasks)."""
    import numpy as np

    from sandbox.tasks import get

    mod = get(scenario)
    sc = mod.build(mod.default_params())
    ts = np.linspace(0.0, float(sc.duration_s), int(samples))
    return [[float(tr(float(t))[0]) for tr in sc.trajectories] for t in ts]


def track(scenario: str, layout_file: Path, seeds: int, out: Path,
          sets: list[str] | None = None) -> list[dict[str, Any]]:
    """The closed loop of ``scenario`` with ``task.layout = layout_file`` for seeds 0 ..
    ``seeds - 1`` (each run's folder under ``out``): per seed its MAE per marble (mm),
    capture and status. The scenario must take a layout (``task.layout``)."""
    from sandbox.errors import ParameterError
    from sandbox.tasks import get
    from sandbox.tasks.runner import resolve_params, run_scenario

    mod = get(scenario)
    if not hasattr(mod.default_params().task, "layout"):
        raise ParameterError("--scenario", scenario, "", "a scenario that takes a layout "
                             "(task.layout: three-marbles) for the closed loop, or --seeds 0")
    rows = []
    for s in range(seeds):
        prm = resolve_params(mod, sets=[*(sets or []), f"task.layout={layout_file}"], seed=s)
        res = run_scenario(mod, prm, out / f"seed{s}", plots=False, screenshots_s=())
        m = res.metrics
        per = m.get("marbles", {})
        rows.append({"seed": s, "status": m.get("status"), "captured": bool(m.get("captured")),
                     "mae_mm": [float(per[k]["mae_mm"]) for k in sorted(per, key=int)]})
    return rows


def _cmd_design(args: argparse.Namespace) -> int:
    from sandbox.arrays.design import design
    from sandbox.arrays.layout import dump_layout
    from sandbox.checks import output_dir, output_file
    from sandbox.errors import ParameterError

    p = _params(args)
    lay = _layout(args, p)
    out = output_file(args.out, "--out")
    if args.scenario:
        configs = trajectory_configs(args.scenario, args.samples)
    else:
        try:
            configs = [[float(v) for v in args.hold.split(",")]]
        except ValueError:
            raise ParameterError("--hold", args.hold, "m", "comma-separated numbers") from None
    if len(configs[0]) != args.marbles:
        raise ParameterError("--marbles", args.marbles, "",
                             f"{len(configs[0])} (the configurations' marbles)")
    moments = None
    if args.moments_a_m2 is not None:
        try:
            moments = [float(v) for v in args.moments_a_m2.split(",")]
        except ValueError:
            raise ParameterError("--moments-a-m2", args.moments_a_m2, "A m^2",
                                 "comma-separated numbers in (0, 100]") from None
    if args.scenario and args.seeds:  # refused before the search, not after it
        from sandbox.tasks import get

        if not hasattr(get(args.scenario).default_params().task, "layout"):
            raise ParameterError("--scenario", args.scenario, "", "a scenario that takes a "
                                 "layout (task.layout: three-marbles) for the closed loop, or "
                                 "--seeds 0")
    move = [s.strip() for s in args.move.split(",") if s.strip()]
    kw: dict[str, Any] = ({"probe_n": args.probe_n, "probes": args.probes}
                          if args.objective == "allocator" else {})
    res = design(lay, p, configs, move, tuple(args.x_range_m), args.grid, args.refine,
                 args.objective, y_range_m=tuple(args.y_range_m) if args.y_range_m else None,
                 moments_a_m2=moments, kind=args.kind, budget=args.budget,
                 count_tol=args.count_tol, **kw)
    head = (f"# designed by sandbox array design from {lay.name!r}: worst-case margin "
            f"{res.margin_before_n * 1e9:.2f} -> {res.margin_after_n * 1e9:.2f} nN")
    if res.count is not None:
        head += f"; {res.count} x {args.kind!r} of a budget of {args.budget}"
    out.write_text(head + "\n" + dump_layout(res.layout))
    print(f"worst-case margin over {len(configs)} configuration(s): "
          f"{res.margin_before_n * 1e9:.2f} nN -> {res.margin_after_n * 1e9:.2f} nN "
          f"({res.evaluations} evaluations)")
    if res.count is not None:
        print(f"  count of {args.kind!r}: " + ", ".join(
            f"{c}: " + (f"{v * 1e9:.2f} nN" if v != -1.0 else "cannot address the marbles")
            for c, v in res.counts.items())
              + f" -> {res.count} (the fewest within {args.count_tol:g} of the best)")
    for k, v in res.values.items():
        print(f"  {k} = {v:.6g}")
    print(f"wrote {out}")
    folder = output_dir(out.with_name(out.stem + "-design"))
    if args.map_samples:
        _write_map(res.layout, p, args.marbles, folder, 50, args.map_samples, 0,
                   {"capture_m": 0.005, "need_n": 1e-8})
    if args.scenario and args.seeds:
        rows = track(args.scenario, out, args.seeds, folder, args.set)
        with open(folder / "tracking.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["seed", "status", "captured"]
                       + [f"mae{i}_mm" for i in range(args.marbles)])
            for r in rows:
                w.writerow([r["seed"], r["status"], r["captured"]]
                           + [f"{v:.6g}" for v in r["mae_mm"]])
        print(f"closed loop of {args.scenario} with this layout:")
        for r in rows:
            print(f"  seed {r['seed']}: MAE per marble "
                  + ", ".join(f"{v:.3f}" for v in r["mae_mm"])
                  + f" mm, {'captured' if r['captured'] else 'no capture'}, {r['status']}")
        worst = max(max(r["mae_mm"]) for r in rows)
        print(f"  worst marble MAE {worst:.3f} mm over {len(rows)} seed(s); "
              f"{sum(r['captured'] for r in rows)} captured; wrote {folder / 'tracking.csv'}")
    return 0
