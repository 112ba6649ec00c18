"""``sandbox compare``: Setups 1, 2 and 3 on the same sine at several periods.

The paper's Supplementary Note 3: tracking error and energy of the three setups as the
reciprocating motion gets faster. Writes ``compare.md`` (a markdown table), ``compare.csv`` and
``compare.png``, and each run's own folder.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

from sandbox.errors import ConfigError
from sandbox.params import parse_set


def parse_periods(spec: str) -> list[float]:
    """``"50,25,12.5"`` -> [50.0, 25.0, 12.5]; ConfigError on junk or non-positive values."""
    try:
        out = [float(s) for s in spec.split(",") if s.strip()]
    except ValueError:
        raise ConfigError(f"--periods {spec!r}: expected periods in s like 50,25,12.5") from None
    if not out or any(p <= 0 for p in out):
        raise ConfigError(f"--periods {spec!r}: periods must be > 0 s")
    return out


def run_params(setup: int, period_s: float, seed: int, cycles: float, sets=(),
               min_duration_s: float = 50.0, amplitude_m: float = 0.01):
    """The resolved parameters of one compare run (Setup ``setup`` at ``period_s``)."""
    from sandbox.tasks import get
    from sandbox.tasks.runner import resolve_params

    duration = max(cycles * period_s, min_duration_s)
    sets_run = [*sets, f"task.period_s={period_s}", f"task.amplitude_m={amplitude_m}"]
    return resolve_params(get(f"setup{setup}"), None, sets_run, seed, duration)


def compare(
    periods,
    out_dir: Path,
    seed: int = 0,
    cycles: float = 1.0,
    sets=(),
    min_duration_s: float = 50.0,
    quiet: bool = True,
    amplitude_m: float = 0.01,
) -> list[dict]:
    """Run every setup at every period; return one row per run.

    The amplitude defaults to 1 cm: with Eq 15's 3 cm every setup saturates below a 25 s
    period (the drag at the peak speed exceeds what the actuators can give).
    """
    from sandbox.tasks import get
    from sandbox.tasks.runner import run_scenario

    table = []
    for period in periods:
        for setup in (1, 2, 3):
            mod = get(f"setup{setup}")
            params = run_params(setup, period, seed, cycles, sets, min_duration_s, amplitude_m)
            r = run_scenario(mod, params, out_dir / f"setup{setup}-T{period:g}s", plots=False)
            m = r.metrics
            table.append(
                {
                    "setup": setup,
                    "period_s": period,
                    "amplitude_m": amplitude_m,
                    "mae_mm": m["mae_mm"],
                    "rmse_mm": m["rmse_mm"],
                    "max_error_mm": m["max_error_mm"],
                    "energy_j": m["energy_j"],
                    "saturated_fraction": m["saturated_fraction"],
                }
            )
            if not quiet:
                print(
                    f"setup {setup}  period {period:g} s  MAE {m['mae_mm']:.3f} mm  "
                    f"energy {m['energy_j']:.3g} J",
                    file=sys.stderr,
                )
    return table


def markdown(table: list[dict]) -> str:
    """The comparison as a markdown table (MAE in mm and energy in J per setup and period)."""
    periods = sorted({r["period_s"] for r in table}, reverse=True)
    lines = [
        "| period (s) | "
        + " | ".join(f"Setup {s} MAE (mm)" for s in (1, 2, 3))
        + " | "
        + " | ".join(f"Setup {s} energy (J)" for s in (1, 2, 3))
        + " |",
        "|---" * 7 + "|",
    ]
    for per in periods:
        rs = {r["setup"]: r for r in table if r["period_s"] == per}
        lines.append(
            f"| {per:g} | "
            + " | ".join(f"{rs[s]['mae_mm']:.3f}" for s in (1, 2, 3))
            + " | "
            + " | ".join(f"{rs[s]['energy_j']:.1f}" for s in (1, 2, 3))
            + " |"
        )
    return "\n".join(lines) + "\n"


def run_compare(args) -> int:
    """The ``sandbox compare`` command."""
    from sandbox.checks import output_dir
    from sandbox.errors import check_range
    from sandbox.plots import plot_compare
    from sandbox.tasks.runner import default_out_dir

    for s in args.set:
        parse_set(s)
    periods = parse_periods(args.periods)
    check_range("--cycles", args.cycles, "", 0.0, 1e3, lo_open=True)
    for setup in (1, 2, 3):  # every input checked before the first run and the folder
        for period in periods:
            run_params(setup, period, args.seed, args.cycles, args.set,
                       amplitude_m=args.amplitude_m)
    out = output_dir(args.out) if args.out else default_out_dir("compare")
    table = compare(
        periods,
        out,
        args.seed,
        args.cycles,
        args.set,
        quiet=args.quiet,
        amplitude_m=args.amplitude_m,
    )
    with (out / "compare.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(table[0]))
        w.writeheader()
        w.writerows(table)
    md = markdown(table)
    (out / "compare.md").write_text(md)
    plot_compare(table, out / "compare.png")
    print(md, end="")
    print(f"wrote {out}/ (compare.md, compare.csv, compare.png)")
    return 0
