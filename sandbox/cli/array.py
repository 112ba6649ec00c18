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
                       "two-marbles, three-marbles")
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

    d = asub.add_parser("design", help="move chosen magnets along x to maximise the worst-case "
                        "independent force over a scenario's trajectories (docs/arrays.md)")
    common(d)
    d.add_argument("--move", required=True, metavar="NAME[,NAME...]",
                   help="the magnets to move (names in the layout)")
    d.add_argument("--x-range-m", type=float, nargs=2, required=True, metavar=("LO", "HI"),
                   help="the range of x each moved magnet may take, m")
    g = d.add_mutually_exclusive_group(required=True)
    g.add_argument("--scenario", help="take the configurations from this scenario's "
                   "trajectories (e.g. three-marbles)")
    g.add_argument("--hold", help="one fixed configuration: x of each marble in m, comma "
                   "separated (--hold=-0.01,0.01 when it starts with a minus)")
    d.add_argument("--samples", type=whole(2, 2000), default=25,
                   help="times sampled over the scenario's duration (default 25)")
    d.add_argument("--grid", type=whole(3, 401), default=21,
                   help="grid points of the first scan per magnet (default 21)")
    d.add_argument("--refine", type=whole(0, 10), default=3,
                   help="halvings of the grid step around the best (default 3)")
    d.add_argument("--objective", choices=("allocator", "linear"), default="allocator",
                   help="the margin maximised: what the allocator reaches (default) or the "
                   "map's linearised estimate")
    d.add_argument("--probe-n", type=number(0.0, 1e-3, "N", lo_open=True), default=3e-7,
                   help="force asked of each marble alone (allocator objective; the margin "
                   "is capped there), N (default 3e-7)")
    d.add_argument("--out", required=True, help="the designed layout (.toml)")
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
    from sandbox.arrays import mapping
    from sandbox.checks import output_dir

    p = _params(args)
    lay = _layout(args, p)
    out = output_dir(Path(args.out) if args.out else Path("runs") / f"array-map-{lay.name}")
    kw = {"capture_m": args.capture_m, "need_n": args.need_n}
    if args.marbles == 2:
        pm = mapping.pair_map(lay, p, args.grid, **kw)
        with open(out / "map.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(mapping.CSV_HEADER_PAIR.split(","))
            for r in pm.rows():
                w.writerow([f"{v:.9g}" if isinstance(v, float) else v for v in r])
        mapping.plot_pair_map(pm, lay, out / "map.png")
        summ = pm.summary()
        (out / "summary.json").write_text(json.dumps(summ, indent=2) + "\n")
        print(f"layout {lay.name!r}, 2 marbles, {args.grid} x {args.grid} grid:")
        for k, v in summ.items():
            print(f"  {k:22s} {v:.4g}" if isinstance(v, float) else f"  {k:22s} {v}")
        print(f"wrote {out / 'map.csv'}, {out / 'map.png'}, {out / 'summary.json'}")
        return 0
    pts = mapping.sampled_table(lay, p, args.marbles, args.samples, args.seed, **kw)
    with open(out / "table.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        n = args.marbles
        w.writerow([f"x{i + 1}_m" for i in range(n)] + [f"fmax{i + 1}_n" for i in range(n)]
                   + ["condition", "reason"])
        for pt in pts:
            w.writerow([f"{v:.9g}" for v in pt.x_m] + [f"{v:.9g}" for v in pt.fmax_n]
                       + [f"{pt.condition:.6g}", pt.reason])
    rows = mapping.table_summary(pts)
    print(f"layout {lay.name!r}, {args.marbles} marbles, {args.samples} sampled configurations "
          f"(seed {args.seed}):")
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"  {k:{width}s}  {v}")
    (out / "summary.json").write_text(json.dumps(dict(rows), indent=2) + "\n")
    print(f"wrote {out / 'table.csv'}, {out / 'summary.json'}")
    return 0


def trajectory_configs(scenario: str, samples: int) -> list[list[float]]:
    """Marble positions of ``scenario``'s trajectories (its defaults) at ``samples`` times
    over its duration, m (here, in the CLI layer: the arrays package sits below the tasks)."""
    import numpy as np

    from sandbox.tasks import get

    mod = get(scenario)
    sc = mod.build(mod.default_params())
    ts = np.linspace(0.0, float(sc.duration_s), int(samples))
    return [[float(tr(float(t))[0]) for tr in sc.trajectories] for t in ts]


def _cmd_design(args: argparse.Namespace) -> int:
    from sandbox.arrays.design import design
    from sandbox.arrays.layout import dump_layout
    from sandbox.checks import output_file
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
    move = [s.strip() for s in args.move.split(",") if s.strip()]
    kw = {"probe_n": args.probe_n} if args.objective == "allocator" else {}
    res = design(lay, p, configs, move, tuple(args.x_range_m), args.grid, args.refine,
                 args.objective, **kw)
    out.write_text(f"# designed by sandbox array design from {lay.name!r}: worst-case margin "
                   f"{res.margin_before_n * 1e9:.2f} -> {res.margin_after_n * 1e9:.2f} nN\n"
                   + dump_layout(res.layout))
    print(f"worst-case independent force over {len(configs)} configuration(s): "
          f"{res.margin_before_n * 1e9:.2f} nN -> {res.margin_after_n * 1e9:.2f} nN "
          f"({res.evaluations} evaluations)")
    for k, v in res.positions_m.items():
        print(f"  {k}: x = {v * 100:.3f} cm")
    print(f"wrote {out}; map it with `sandbox array map {out} --marbles {args.marbles}`")
    return 0
