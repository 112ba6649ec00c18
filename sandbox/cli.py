"""Command line: ``sandbox <command> ...`` (also ``python -m sandbox``).

Argument parsing and output files only: the work is done by the library. Every error the user
can cause is a :class:`sandbox.errors.SandboxError`; it is printed as one line and the exit
status is 2 (never a traceback).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from sandbox.errors import ParameterError, SandboxError


def _cmd_params(args: argparse.Namespace) -> int:
    from sandbox.params import default_params, describe, to_dict

    p = default_params()
    if args.json:
        print(json.dumps(to_dict(p), indent=2))
        return 0
    rows = describe(p)
    w = max(len(r["key"]) for r in rows)
    for r in rows:
        unit = r["unit"] if r["unit"] not in ("", "1") else ""
        print(f"{r['key']:<{w}}  {r['value']!r:<24} {unit:<8} {r['allowed']:<22} {r['doc']}")
    return 0


def _cmd_forcemap(args: argparse.Namespace) -> int:
    import numpy as np

    from sandbox.magnetics.forcemap import force_map
    from sandbox.magnetics.model import build_field_model
    from sandbox.params import default_params, load_file, override

    p = default_params()
    if args.config:
        p = override(p, {k: v for k, v in load_file(args.config).items() if not k.startswith("__")})
    if args.set:
        from sandbox.params import parse_set

        p = override(p, dict(parse_set(s) for s in args.set))
    model = build_field_model(p, args.setup)
    n_mag = model.n_magnets
    theta = list(args.theta) if args.theta else [0.0] * n_mag
    if len(theta) != n_mag:
        raise ParameterError("--theta", theta, "deg", f"{n_mag} angle(s) for Setup {args.setup}")
    current = (
        args.current
        if args.current is not None
        else (1.0 if args.setup == 1 else p.coil.fixed_current_a)
    )
    from sandbox.errors import check_range

    check_range("--current", current, "A", -p.coil.max_current_a, p.coil.max_current_a)
    for t in theta:
        check_range("--theta", t, "deg", 0.0, 180.0)
    model.set_actuators(current, theta)
    lim = p.magnets.distance_m - p.magnets.housing_half_m - p.marble.radius_m
    x0 = -lim
    x1 = lim if args.setup == 3 else min(lim, p.channel.half_length_m - p.marble.radius_m)
    fmap = force_map(
        model, p.marble.volume_m3, (x0, x1), (-args.y_half_m, args.y_half_m), nx=args.nx, ny=args.ny
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fmap.write_csv(out)
    print(f"wrote {out} ({len(fmap.x_m) * len(fmap.y_m)} points)")
    for x, stable in fmap.zeros:
        print(
            f"zero force on the axis at x = {x * 100:.3f} cm ({'stable' if stable else 'unstable'})"
        )
    if args.png:
        from sandbox.plots import plot_forcemap

        title = (
            f"Setup {args.setup}: |F| on a {p.marble.volume_m3 * 1e9:.1f} uL marble, "
            f"I = {current:g} A, theta = {', '.join(f'{t:g}' for t in theta)} deg"
        )
        plot_forcemap(
            fmap, model.magnet_positions_m[:, 0], p.magnets.housing_half_m, Path(args.png), title
        )
        print(f"wrote {args.png}")
    _ = np
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    from sandbox.tasks import SCENARIOS

    w = max(len(n) for n in SCENARIOS)
    for name, mod in SCENARIOS.items():
        print(f"{name:<{w}}  {mod.DESCRIPTION}")
    return 0


def _cmd_kernel(args: argparse.Namespace) -> int:
    from sandbox.world import kernel

    return kernel.main()


def _cmd_run(args: argparse.Namespace) -> int:
    from sandbox.tasks.runner import run_from_args

    return run_from_args(args)


def _cmd_compare(args: argparse.Namespace) -> int:
    from sandbox.tasks.compare import run_compare

    return run_compare(args)


def add_run_arguments(ap: argparse.ArgumentParser) -> None:
    """The options shared by ``sandbox run`` and ``python -m sandbox.tasks.NAME``."""
    ap.add_argument("--out", help="output folder (default runs/NAME-<timestamp>/)")
    ap.add_argument("--duration", type=float, help="run length in s (default: the scenario's)")
    ap.add_argument("--seed", type=int, help="seed of the run's random generator")
    ap.add_argument("--config", help="TOML or JSON file of parameters (e.g. a run's params.json)")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one parameter (repeatable); see `sandbox params`",
    )
    ap.add_argument(
        "--screenshots",
        default=None,
        metavar="T1,T2,...",
        help="times in s for screenshots (default: the scenario's)",
    )
    ap.add_argument("--video", action="store_true", help="also write video.mp4")
    ap.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    ap.add_argument("--quiet", action="store_true", help="no progress bar, no summary")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``sandbox`` command."""
    ap = argparse.ArgumentParser(
        prog="sandbox",
        description="Closed-loop control of ferrofluid marbles: the paper's setups and "
        "experiments in a physics sandbox, and the same controllers on the rig.",
        epilog="Start with `sandbox list` and `sandbox run setup1`; "
        "`sandbox COMMAND --help` for more.",
    )
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("params", help="print every default parameter with its unit and range")
    s.add_argument("--json", action="store_true", help="as JSON")
    s.set_defaults(func=_cmd_params)

    s = sub.add_parser("forcemap", help="force on the marble over the workspace (Fig 7d)")
    s.add_argument("--setup", type=int, choices=(1, 2, 3), required=True)
    s.add_argument(
        "--current",
        type=float,
        help="coil current in A (default 1 A in Setup 1, the fixed current otherwise)",
    )
    s.add_argument(
        "--theta",
        type=float,
        nargs="+",
        metavar="DEG",
        help="magnet angle(s) in deg about x (default 0)",
    )
    s.add_argument("--out", required=True, help="CSV file: x_m,y_m,fx_n,fy_n,fmag_n")
    s.add_argument("--png", help="also draw the contour plot")
    s.add_argument("--nx", type=int, default=241)
    s.add_argument("--ny", type=int, default=41)
    s.add_argument("--y-half-m", type=float, default=0.01, help="half width of the map in m")
    s.add_argument("--config")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    s.set_defaults(func=_cmd_forcemap)

    s = sub.add_parser("list", help="list the scenarios")
    s.set_defaults(func=_cmd_list)

    s = sub.add_parser("kernel", help="build the compiled step kernel and say which is in use")
    s.set_defaults(func=_cmd_kernel)

    s = sub.add_parser("run", help="run a scenario and write its log, metrics, plots")
    s.add_argument("name", help="scenario name (see `sandbox list`)")
    add_run_arguments(s)
    s.set_defaults(func=_cmd_run)
    # the browser viewer: `sandbox view` and `run --live/--pace` (argparse only at import)
    from sandbox.view.cli import add_live_arguments, add_view_parser

    add_live_arguments(s, pace=True)
    add_view_parser(sub)

    s = sub.add_parser("compare", help="Setups 1-3 on the same sine at several periods")
    s.add_argument("--periods", default="50,25,12.5,6", help="periods in s, comma separated")
    s.add_argument("--out", default=None, help="output folder (default runs/compare-<time>/)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--cycles", type=float, default=1.0, help="periods simulated per run")
    s.add_argument(
        "--amplitude-m",
        type=float,
        default=0.01,
        help="amplitude of the sine in m (default 1 cm; Eq 15's 3 cm saturates "
        "every setup below a 25 s period)",
    )
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_compare)

    try:
        from hardware.cli import add_hw_parser
    except ImportError:  # pragma: no cover - hardware is part of the same distribution
        add_hw_parser = None
    if add_hw_parser is not None:
        add_hw_parser(sub)
    try:
        from sandbox.sweep.cli import add_sweep_parsers
    except ImportError:
        add_sweep_parsers = None
    if add_sweep_parsers is not None:
        add_sweep_parsers(sub)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 1 run failed, 2 bad input)."""
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except SandboxError as e:
        print(f"sandbox: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sandbox: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
