"""Command line: ``sandbox <command> ...`` (also ``python -m sandbox``).

Argument parsing and output files only: the work is done by the library. Every error the user
can cause is a :class:`sandbox.errors.SandboxError`; it is printed as one line and the exit
status is 2 (never a traceback).
"""

from __future__ import annotations

import argparse
import errno
import json
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from sandbox.errors import ConfigError, ParameterError, SandboxError

if TYPE_CHECKING:
    from sandbox.magnetics.forcemap import ForceMap
    from sandbox.magnetics.model import FieldModel
    from sandbox.params import Params


# the argument types and the parser live below every layer (sandbox.argtypes); re-exported
from sandbox.argtypes import MAX_INT_DIGITS, SEED_MAX, OneLineParser, number, whole  # noqa: E402,F401


def _cmd_params(args: argparse.Namespace) -> int:
    from sandbox.params import default_params, describe, to_dict

    if args.scenario:
        from sandbox.tasks import get

        p = get(args.scenario).default_params()  # the scenario's defaults and its task.* keys
    else:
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


def forcemap_actuators(
    p: Params, setup: int, current_a: float | None, theta_deg: Sequence[float] | None = None
) -> tuple[FieldModel, float, list[float]]:
    """The field model of ``setup`` with its actuators set, checked.

    Returns ``(model, current in A, magnet angles in deg)``. Defaults: 1 A in Setup 1, the
    fixed current otherwise; every magnet at 0 deg. One-line errors for a wrong angle count,
    a current or angle out of range, or a magnet inside the channel.
    """
    from sandbox.checks import check_layout
    from sandbox.errors import check_range
    from sandbox.magnetics.model import build_field_model

    check_layout(p)
    model = build_field_model(p, setup)
    n_mag = model.n_magnets
    theta = list(theta_deg) if theta_deg else [0.0] * n_mag
    if len(theta) != n_mag:
        given = ", ".join(f"{t:g}" for t in theta)
        raise ConfigError(
            f"--theta {given}: Setup {setup} takes {n_mag} angle{'s' if n_mag > 1 else ''} "
            f"in deg, one per magnet, got {len(theta)}"
        )
    current = current_a if current_a is not None else (
        1.0 if setup == 1 else p.coil.fixed_current_a
    )
    check_range("--current", current, "A", -p.coil.max_current_a, p.coil.max_current_a)
    for t in theta:
        check_range("--theta", t, "deg", 0.0, 180.0)
    model.set_actuators(current, theta)
    return model, current, theta


def setup_force_map(
    p: Params, setup: int, current_a: float | None = None,
    theta_deg: Sequence[float] | None = None,
    nx: int = 241, ny: int = 41, y_half_m: float = 0.01,
) -> tuple[FieldModel, ForceMap]:
    """``(model, map)`` of ``sandbox forcemap``: ``nx`` x ``ny`` points, x between the magnet
    housings (Setup 3) or from the magnet's housing to the far channel end (Setups 1, 2),
    ``|y| <= y_half_m`` (m)."""
    from sandbox.magnetics.forcemap import force_map

    model, _, _ = forcemap_actuators(p, setup, current_a, theta_deg)
    lim = p.magnets.distance_m - p.magnets.housing_half_m - p.marble.radius_m
    x1 = lim if setup == 3 else min(lim, p.channel.half_length_m - p.marble.radius_m)
    fmap = force_map(model, p.marble.volume_m3, (-lim, x1), (-y_half_m, y_half_m), nx=nx, ny=ny)
    return model, fmap


def _cmd_forcemap(args: argparse.Namespace) -> int:
    from sandbox.checks import image_file, output_file
    from sandbox.errors import check_range
    from sandbox.params import default_params, load_file, override

    p = default_params()
    if args.config:
        p = override(p, {k: v for k, v in load_file(args.config).items() if not k.startswith("__")})
    if args.set:
        from sandbox.params import parse_set

        p = override(p, dict(parse_set(s) for s in args.set))
    for opt, n in (("--nx", args.nx), ("--ny", args.ny)):
        if not 2 <= n <= 2001:
            raise ParameterError(opt, n, "", "[2, 2001] grid points")
    check_range("--y-half-m", args.y_half_m, "m", 0.0, 1.0, lo_open=True)
    _, current, theta = forcemap_actuators(p, args.setup, args.current, args.theta)
    output_file(args.out, "--out")
    if args.png:
        image_file(args.png, "--png")
    model, fmap = setup_force_map(p, args.setup, current, theta, args.nx, args.ny, args.y_half_m)
    out = Path(args.out)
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
    from sandbox.cli.run import run_from_args

    return run_from_args(args)


def _cmd_compare(args: argparse.Namespace) -> int:
    from sandbox.tasks.compare import run_compare

    return run_compare(args)


def add_run_arguments(ap: argparse.ArgumentParser) -> None:
    """The options shared by ``sandbox run`` and ``python -m sandbox.tasks.NAME``."""
    ap.add_argument(
        "--out", help="output folder, new or empty (default: a new runs/NAME-<timestamp>/)"
    )
    ap.add_argument(
        "--overwrite",
        action="store_true",
        help="clear an existing run folder given as --out first (else it is refused)",
    )
    ap.add_argument("--duration", type=float, help="run length in s (default: the scenario's)")
    ap.add_argument("--seed", type=whole(0, SEED_MAX), help="seed of the run's random generator")
    ap.add_argument("--config", help="TOML or JSON file of parameters (e.g. a run's params.json)")
    ap.add_argument(
        "--preset",
        help="shipped parameter preset, applied before --config and --set (e.g. rig: "
        "every rig-like effect on; docs/fidelity.md)",
    )
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one parameter (repeatable); see `sandbox params`",
    )
    ap.add_argument(
        "--force",
        action="append",
        default=[],
        metavar="NAME[=MODULE:CLASS]",
        help="add a force (repeatable): NAME=package.module:Class, or NAME of an installed one "
        "(entry points fm_sandbox.forces); its parameters by --set forces.NAME.KEY=VALUE",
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
    from sandbox.control.policy_args import add_policy_arguments

    add_policy_arguments(ap)  # --policy module:attr, --policy-action


def _task_keys_help(name: str | None) -> str:
    """The epilog of ``sandbox run NAME --help``: the scenario's ``task.*`` keys, or a pointer."""
    from sandbox.tasks import SCENARIOS

    if name is None or name not in SCENARIOS:
        return (
            "Each scenario has its own task.* parameters: `sandbox run NAME --help` or "
            "`sandbox params --scenario NAME` lists them."
        )
    from sandbox.params import describe

    rows = [r for r in describe(SCENARIOS[name].default_params()) if r["key"].startswith("task.")]
    w = max((len(r["key"]) for r in rows), default=0)
    lines = [f"parameters of {name} (set with --set task.KEY=VALUE):"]
    for r in rows:
        unit = r["unit"] if r["unit"] not in ("", "1") else ""
        lines.append(f"  {r['key']:<{w}}  {r['value']!r} {unit}  {r['allowed']}  {r['doc']}")
    lines.append(f"every parameter: `sandbox params --scenario {name}`")
    return "\n".join(lines)


def _version() -> str:
    from sandbox._version import __version__

    return f"sandbox (fm-sandbox) {__version__}"


def _add_hw(sub: argparse._SubParsersAction) -> None:
    try:
        from hardware.cli import add_hw_parser
    except ImportError:  # pragma: no cover - hardware is part of the same distribution
        return
    add_hw_parser(sub)


def _add_sweep(sub: argparse._SubParsersAction) -> None:
    try:
        from sandbox.cli.sweep import add_sweep_parsers
    except ImportError:
        return
    add_sweep_parsers(sub)


def _add_bench(sub: argparse._SubParsersAction) -> None:
    from sandbox.cli.bench import add_bench_parser  # issue 16: bench-controllers

    add_bench_parser(sub)


def _add_reproduce(sub: argparse._SubParsersAction) -> None:
    from sandbox.cli.reproduce import add_reproduce_parser

    add_reproduce_parser(sub)


def _add_fit(sub: argparse._SubParsersAction) -> None:
    from sandbox.cli.fit import add_fit_parser  # system identification (issue 12)

    add_fit_parser(sub)


def _add_protocol(sub: argparse._SubParsersAction) -> None:
    from sandbox.cli.protocol import add_protocol_parser  # issue 28: protocols

    add_protocol_parser(sub)


def _add_array(sub: argparse._SubParsersAction) -> None:
    from sandbox.cli.array import add_array_parser  # actuator arrays (issue 29)

    add_array_parser(sub)


# The commands defined in this module, and those of the other modules by the function that
# adds them (in ``sandbox --help`` order; tests/tasks/test_cli_groups.py checks the names
# against what each function adds). ``sandbox NAME ...`` builds only NAME's, so a run does not
# import the other commands' modules (about 40 ms of a whole process); any other first word
# (none, ``--help``, a typo) builds them all.
_CORE = ("params", "forcemap", "list", "kernel", "run", "view", "compare")
_GROUPS: tuple[tuple[tuple[str, ...], Callable[[argparse._SubParsersAction], None]], ...] = (
    (("hw",), _add_hw),
    (("sweep", "sweep-plot", "robust", "tune"), _add_sweep),
    (("bench-controllers",), _add_bench),
    (("reproduce",), _add_reproduce),
    (("fit",), _add_fit),
    (("protocol",), _add_protocol),
    (("array",), _add_array),
)
_ALL = frozenset(_CORE).union(*(names for names, _ in _GROUPS))


def build_parser(scenario: str | None = None, command: str | None = None
                 ) -> argparse.ArgumentParser:
    """The argument parser of the ``sandbox`` command.

    ``scenario``: the name given to ``sandbox run``, whose ``task.*`` keys ``--help`` lists.
    ``command``: the command about to be parsed (``argv[0]``); when it is a known one, the
    other modules' commands are left out (the same parse of that command, a faster start).
    """
    ap = OneLineParser(
        prog="sandbox",
        description="Closed-loop control of ferrofluid marbles: the paper's setups and "
        "experiments in a physics sandbox, and the same controllers on the rig.",
        epilog="Start with `sandbox list` and `sandbox run setup1`; "
        "`sandbox COMMAND --help` for more.",
    )
    ap.add_argument("--version", action="version", version=_version())
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("params", help="print every default parameter with its unit and range")
    s.add_argument("--json", action="store_true", help="as JSON")
    s.add_argument(
        "--scenario", metavar="NAME", help="that scenario's defaults, with its task.* keys"
    )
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

    s = sub.add_parser(
        "run",
        help="run a scenario and write its log, metrics, plots",
        epilog=_task_keys_help(scenario),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    s.add_argument("name", help="scenario name (see `sandbox list`)")
    add_run_arguments(s)
    s.set_defaults(func=_cmd_run)
    # the browser viewer: `sandbox view` and `run --live/--pace` (argparse only at import)
    from sandbox.cli.view import add_live_arguments, add_view_parser

    add_live_arguments(s, pace=True)
    add_view_parser(sub)

    s = sub.add_parser("compare", help="Setups 1-3 on the same sine at several periods")
    s.add_argument("--periods", default="50,25,12.5,6", help="periods in s, comma separated")
    s.add_argument("--out", default=None, help="output folder (default runs/compare-<time>/)")
    s.add_argument("--seed", type=whole(0, SEED_MAX), default=0)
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

    only = command if command in _ALL else None  # a known command: its own group alone
    for names, add in _GROUPS:
        if only is None or only in names:
            add(sub)
    return ap


def _short(e: OSError) -> str:
    """The error's line with an over-long file name cut to 80 characters."""
    if e.filename is not None and len(str(e.filename)) > 80:
        name = str(e.filename)
        return f"{e.strerror}: {name[:40]}...{name[-37:]!s} ({len(name)} characters)"
    return str(e)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 1 run failed, 2 bad input)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    # `sandbox run NAME --help` lists NAME's task.* keys
    name = argv[1] if len(argv) > 1 and argv[0] == "run" else None
    ap = build_parser(name, argv[0] if argv else None)
    try:
        args = ap.parse_args(argv)
    except SystemExit as e:  # a usage error (one line, OneLineParser.error): status 2
        if e.code == 2:
            return 2
        raise  # --help, --version: 0, as argparse does
    try:
        return int(args.func(args) or 0)
    except SandboxError as e:
        print(f"sandbox: error: {e}", file=sys.stderr)
        return getattr(e, "exit_code", 2)  # 2: bad input; a failed run's RunError: 1
    except BrokenPipeError:
        # the reader went away (`sandbox params | head`): quiet, as a tool killed by SIGPIPE
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    except OSError as e:
        # a file that failed after the up-front checks (disk full, folder removed): one line;
        # a name too long for the file system is bad input wherever it is met (status 2)
        print(f"sandbox: error: {_short(e)}", file=sys.stderr)
        return 2 if e.errno == errno.ENAMETOOLONG else 1
    except KeyboardInterrupt:
        print("sandbox: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
