"""Monte Carlo robustness: the plant's parameters perturbed, the controller kept nominal.

In this codebase a scenario's controller and actuation map are built from the same parameter
tree as the simulated world (``build_actuation_map(params)``, ``gains_from_params(params)``).
A robustness run therefore builds two trees: the nominal one (defaults + ``--set`` + seed),
from which ``module.build`` makes the controller and the map, and a perturbed copy, from which
``module.make_world`` makes the plant; ``run_scenario(module, nominal, out,
plant=module.make_world(perturbed))`` runs them together. The controller believes in the
nominal marble, coil and magnets; the water does not.

Uncertainty specifications (``--uncertain KEY=SPEC``, repeatable; short names as in
:data:`sandbox.sweep.spec.ALIASES`: ``beta``, ``chi``, ``volume``, ``moment``, ``k``...):

* ``20%``: normal, mean the nominal value, standard deviation 20 % of it;
* ``±20%`` (or ``+-20%``): uniform within nominal * (1 -+ 0.2);
* ``1.2:0.1``: normal with absolute mean 1.2 and standard deviation 0.1;
* ``uniform(a,b)``, ``normal(mu,sigma)``, ``loguniform(a,b)``: absolute distributions.

The distribution must fit the parameter's allowed range, checked before any run (one line,
exit 2, naming the parameter, its unit, its range and the distribution's support,
:func:`check_support`): a bounded one (``±20%``, ``uniform``, ``loguniform``) must lie
wholly inside it (a support partly outside is refused too: drawing again only there would
silently be another distribution, clipping would pile runs on the bound); a normal one
(unbounded support) must have at least half its mass inside, and its draws outside are drawn
again (a normal truncated to the range: never clipped), their count reported
(``redrawn`` in :func:`robust`'s result, a line in ``robust.md`` and on stderr).

All draws come from one generator seeded by
``--sample-seed``; run ``i`` also gets the seed ``seed_base + i`` (noise, disturbances), and
with several scenarios every scenario sees the same perturbations and seeds.

A run is **lost** when the controller lost the marble, i.e. any of

* a ``captured`` event: the marble was pulled onto a magnet housing (not when the task sends
  it there: ``capture_expected``, carry's dispense pulling the FM off its cargo);
* ``saturated_fraction > 0.5``: the actuator sat at its limit more than half the time;
* ``max_error_mm > 10``: the marble was more than 1 cm from x_d at some tick (this also
  covers a marble stuck against an end wall of the channel, which it cannot leave);
* a non-finite MAE.

Failed runs (an exception, e.g. an invalid perturbed parameter) are counted apart.

Outputs in ``DIR``: ``results.csv`` (one row per run, the perturbed values as columns),
``robust_summary.csv`` and ``robust.md`` (per scenario: runs, failed, lost fraction, MAE and
energy mean, std, p5, p50, p95) and ``robust.png`` (box plots).
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from sandbox.errors import ConfigError, ParameterError
from sandbox.params import value_of
from sandbox.sweep.spec import make_run_id, parse_distribution, resolve_key
from sandbox.sweep.sweep import RunTask, leading_columns, run_tasks

LOST_MAX_ERROR_MM = 10.0
LOST_SATURATED_FRACTION = 0.5
STATS = ("mean", "std", "p5", "p50", "p95")


@dataclass(frozen=True)
class Uncertainty:
    """One uncertain plant parameter.

    ``kind`` is ``rel_normal`` (a = relative std), ``rel_uniform`` (a = relative half width),
    ``abs_normal`` (a = mean, b = std) or one of ``uniform``/``normal``/``loguniform`` (a, b).
    """

    key: str
    kind: str
    a: float
    b: float = 0.0

    def _one(self, rng: np.random.Generator, nominal: float) -> float:
        if self.kind == "rel_normal":
            return float(rng.normal(nominal, abs(nominal) * self.a))
        if self.kind == "rel_uniform":
            w = abs(nominal) * self.a
            return float(rng.uniform(nominal - w, nominal + w))
        if self.kind in ("abs_normal", "normal"):
            return float(rng.normal(self.a, self.b))
        if self.kind == "uniform":
            return float(rng.uniform(self.a, self.b))
        return float(math.exp(rng.uniform(math.log(self.a), math.log(self.b))))

    def draw(self, rng: np.random.Generator, nominal: float, bounds) -> tuple[float, int]:
        """One value inside ``bounds = (lo, hi, lo_open, hi_open)`` and how many draws
        outside were drawn again (:func:`check_support` passed: at least half the mass is
        inside, so 1000 misses in a row, 2**-1000, mean a broken generator)."""
        lo, hi, lo_open, hi_open = bounds
        for again in range(1000):
            v = self._one(rng, nominal)
            if _inside(v, lo, hi, lo_open, hi_open):
                return v, again
        raise ConfigError(f"--uncertain {self.key} {_describe(self)}: 1000 draws in a row "
                          "outside the allowed range")  # pragma: no cover - see above

    def support(self, nominal: float) -> tuple[float, float]:
        """The distribution's support ``(lo, hi)`` (a normal's: all reals)."""
        if self.kind == "rel_uniform":
            w = abs(nominal) * self.a
            return nominal - w, nominal + w
        if self.kind in ("uniform", "loguniform"):
            return self.a, self.b
        if self.kind == "rel_normal" and nominal == 0.0:  # std 0: the nominal value only
            return 0.0, 0.0
        return -math.inf, math.inf

    def normal_mass_inside(self, nominal: float, lo: float | None, hi: float | None) -> float:
        """A normal kind's probability of a draw inside ``[lo, hi]`` (None: unbounded)."""
        mu, sd = (nominal, abs(nominal) * self.a) if self.kind == "rel_normal" else (self.a, self.b)
        a = -math.inf if lo is None else float(lo)
        b = math.inf if hi is None else float(hi)

        def cdf(x: float) -> float:
            return 0.5 * (1.0 + math.erf((x - mu) / (sd * math.sqrt(2.0))))

        return cdf(b) - cdf(a)


def _inside(v: float, lo, hi, lo_open: bool, hi_open: bool) -> bool:
    if not math.isfinite(v):
        return False
    if lo is not None and (v < lo or (lo_open and v == lo)):
        return False
    return not (hi is not None and (v > hi or (hi_open and v == hi)))


_PCT = re.compile(r"^(±|\+-|\+/-)?\s*([0-9.eE+-]+)\s*%$")


def parse_uncertain(expr: str) -> Uncertainty:
    """``beta=20%``, ``chi=±10%``, ``beta=1.2:0.1`` or ``k=uniform(1e-3,2e-3)``."""
    key, sep, rhs = expr.partition("=")
    rhs = rhs.strip()
    if not sep or not key.strip() or not rhs:
        raise ConfigError(f"--uncertain {expr!r}: expected key=spec, e.g. beta=20% or chi=±10%")
    key = resolve_key(key)
    m = _PCT.match(rhs)
    if m:
        try:
            rel = float(m.group(2)) / 100.0
        except ValueError:
            raise ConfigError(f"--uncertain {expr!r}: {m.group(2)!r} is not a number") from None
        if not (math.isfinite(rel) and rel > 0):
            raise ConfigError(f"--uncertain {expr!r}: the percentage must be > 0")
        return Uncertainty(key, "rel_uniform" if m.group(1) else "rel_normal", rel)
    if "(" in rhs:
        name, (a, b) = parse_distribution(rhs, "--uncertain", expr)
        return Uncertainty(key, name, a, b)
    parts = rhs.split(":")
    if len(parts) == 2:
        try:
            mu, sd = float(parts[0]), float(parts[1])
        except ValueError:
            raise ConfigError(f"--uncertain {expr!r}: mean:std must be numbers") from None
        if not (math.isfinite(mu) and math.isfinite(sd) and sd > 0):
            raise ConfigError(f"--uncertain {expr!r}: mean:std needs a finite mean and std > 0")
        return Uncertainty(key, "abs_normal", mu, sd)
    raise ConfigError(
        f"--uncertain {expr!r}: expected 20% (normal), ±20% (uniform), mean:std or dist(a,b)"
    )


def check_support(s: Uncertainty, nominal: float, bounds, unit: str) -> None:
    """Refuse (ConfigError, one line) a distribution that does not fit the parameter's
    allowed range ``bounds``: a bounded support reaching outside it (an end on an open bound
    is accepted: that one value is drawn again), a normal with less than half its mass
    inside (see the module docstring)."""
    from sandbox.errors import describe_range

    lo, hi, lo_open, hi_open = bounds
    s_lo, s_hi = s.support(nominal)
    rng = describe_range(lo, hi, lo_open, hi_open)
    what = f"the allowed range {rng} of {s.key} ({'dimensionless' if unit in ('', '1') else unit})"
    head = f"--uncertain {s.key} {_describe(s)}"
    if math.isfinite(s_lo) or math.isfinite(s_hi):  # a bounded support
        out_lo = lo is not None and s_lo < lo
        out_hi = hi is not None and s_hi > hi
        if not (out_lo or out_hi):
            return
        # (touching the range at one end only is wholly outside: that value is never drawn)
        wholly = (lo is not None and s_hi <= lo) or (hi is not None and s_lo >= hi)
        where = "wholly" if wholly else "partly"
        raise ConfigError(f"{head}: its support [{s_lo:g}, {s_hi:g}] lies {where} outside "
                          f"{what}; give a distribution within the range (values outside "
                          "are neither clipped nor drawn again)")
    p = s.normal_mass_inside(nominal, lo, hi)
    if p < 0.5:
        raise ConfigError(f"{head}: support all reals, {p * 100:.3g} % of it inside {what}; "
                          "a normal needs at least half its mass inside (its draws outside "
                          "are drawn again)")


def _bounds_and_unit(params, key: str) -> tuple[tuple[Any, Any, bool, bool], str]:
    bname, _, fname = key.partition(".")
    if bname == "forces":  # an added force's own parameter (its class declares the range)
        from sandbox.world.forces.registry import parameter

        value, m = parameter(params, key)
    else:
        blk = getattr(params, bname, None)
        fdefs = {f.name: f for f in fields(blk)} if blk is not None else {}
        if fname not in fdefs:
            from sandbox.params import valid_keys
            from sandbox.sweep.spec import check_keys

            check_keys([key], valid_keys(params), "--uncertain")
        m = fdefs[fname].metadata or {}
        value = getattr(blk, fname)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(key, value, m.get("unit", ""), "a number to perturb")
    bounds = (m.get("lo"), m.get("hi"), m.get("lo_open", False), m.get("hi_open", False))
    return bounds, str(m.get("unit", ""))


def draw_perturbations(
    params, specs: Sequence[Uncertainty], n_runs: int, sample_seed: int = 0,
    redrawn: dict[str, int] | None = None,
) -> list[dict[str, Any]]:
    """``n_runs`` dicts of perturbed plant values (one generator, run by run, key by key).

    Each distribution is checked against its parameter's range first (:func:`check_support`,
    before any run). ``redrawn`` (optional) gets, per key, the draws that fell outside the
    range and were drawn again (a normal's tails)."""
    if n_runs < 1:
        raise ConfigError(f"--runs {n_runs}: need at least 1")
    keys = [s.key for s in specs]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise ConfigError(f"--uncertain: key {dup[0]!r} is given more than once")
    info = []
    for s in specs:
        bounds, unit = _bounds_and_unit(params, s.key)
        nominal = value_of(params, s.key)
        check_support(s, float(nominal), bounds, unit)
        info.append((s, bounds, nominal))
    rng = np.random.default_rng(sample_seed)
    out = []
    again = dict.fromkeys(keys, 0)
    for _ in range(n_runs):
        d: dict[str, Any] = {}
        for s, bounds, nominal in info:
            v, n_again = s.draw(rng, float(nominal), bounds)
            again[s.key] += n_again
            d[s.key] = int(round(v)) if isinstance(nominal, int) else v
        out.append(d)
    if redrawn is not None:
        redrawn.update(again)
    return out


def is_lost(row: dict[str, Any]) -> bool:
    """The definition of a lost marble (see the module docstring) for one ok row."""
    mae = row.get("mae_mm")
    if not isinstance(mae, (int, float)) or not math.isfinite(mae):
        return True
    expected = row.get("capture_expected") in (True, "True")  # (in memory, or from results.csv)
    if (row.get("n_captured") or 0) > 0 and not expected:
        return True
    if (row.get("saturated_fraction") or 0.0) > LOST_SATURATED_FRACTION:
        return True
    err = row.get("max_error_mm")
    return isinstance(err, (int, float)) and err > LOST_MAX_ERROR_MM


def _stats(values: Sequence[float | None]) -> dict[str, float]:
    a = np.asarray([v for v in values if isinstance(v, (int, float)) and math.isfinite(v)], float)
    if a.size == 0:
        return {k: float("nan") for k in STATS}
    p5, p50, p95 = np.percentile(a, [5, 50, 95])
    return dict(
        mean=float(a.mean()),
        std=float(a.std(ddof=1)) if a.size > 1 else 0.0,
        p5=float(p5),
        p50=float(p50),
        p95=float(p95),
    )


def summarise(rows: Sequence[dict[str, Any]], scenarios: Sequence[str]) -> list[dict[str, Any]]:
    """One summary dict per scenario: runs, failed, lost fraction, MAE and energy stats."""
    out = []
    for name in scenarios:
        rs = [r for r in rows if r.get("scenario") == name]
        ok = [r for r in rs if r.get("status") == "ok"]
        lost = [r for r in ok if is_lost(r)]
        s: dict[str, Any] = dict(
            scenario=name,
            runs=len(rs),
            failed=len(rs) - len(ok),
            lost=len(lost),
            lost_fraction=len(lost) / len(ok) if ok else float("nan"),
        )
        for metric in ("mae_mm", "energy_j"):
            for k, v in _stats([r.get(metric) for r in ok]).items():
                s[f"{metric}_{k}"] = v
        out.append(s)
    return out


def markdown(summary: Sequence[dict[str, Any]], title: str) -> str:
    """The summary as a markdown table."""
    head = (
        ["scenario", "runs", "failed", "lost"]
        + [f"MAE {k} (mm)" for k in STATS]
        + [f"energy {k} (J)" for k in STATS]
    )
    lines = [
        f"# {title}",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "|".join("---" for _ in head) + "|",
    ]
    for s in summary:
        cells = [
            s["scenario"],
            str(s["runs"]),
            str(s["failed"]),
            f"{s['lost']} ({s['lost_fraction'] * 100:.0f} %)"
            if math.isfinite(s["lost_fraction"])
            else "-",
        ]
        cells += [f"{s[f'mae_mm_{k}']:.3g}" for k in STATS]
        cells += [f"{s[f'energy_j_{k}']:.3g}" for k in STATS]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "Lost: a `captured` event (unless the task aims at it: `capture_expected`), "
        f"saturated_fraction > {LOST_SATURATED_FRACTION}, "
        f"max_error_mm > {LOST_MAX_ERROR_MM:g} or a non-finite MAE. "
        "Statistics over the runs that did not fail.",
    ]
    return "\n".join(lines) + "\n"


def plot_robust(rows: Sequence[dict[str, Any]], scenarios: Sequence[str], path: Path) -> Path:
    """Box plots of MAE and energy per scenario (matplotlib Agg, imported here)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(4 + 1.5 * len(scenarios), 4))
    for ax, metric, label in ((axes[0], "mae_mm", "MAE (mm)"), (axes[1], "energy_j", "energy (J)")):
        data = []
        for name in scenarios:
            vals = [
                r.get(metric) for r in rows if r.get("scenario") == name and r.get("status") == "ok"
            ]
            data.append(
                [v for v in vals if isinstance(v, (int, float)) and math.isfinite(v)]
                or [float("nan")]
            )
        ax.boxplot(data, whis=(5, 95))
        ax.set_xticks(range(1, len(scenarios) + 1), list(scenarios))
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    fig.suptitle("Monte Carlo over plant uncertainty (whiskers p5-p95)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def robust(
    scenarios: Sequence[str],
    specs: Sequence[Uncertainty],
    n_runs: int,
    out_dir: str | Path,
    executor,
    *,
    base: dict[str, Any] | None = None,
    duration_s: float | None = None,
    seed_base: int = 0,
    sample_seed: int = 0,
    run_dirs: bool = False,
    resume: bool = False,
    plot: bool = True,
    progress: Callable[[int, int, int, int], None] | None = None,
    draws: Sequence[dict[str, Any]] | None = None,
    title: str | None = None,
) -> dict[str, Any]:
    """Run the Monte Carlo on every scenario with the same perturbations; write the reports.

    ``draws`` (e.g. from a fit's estimate and covariance, ``--from-fit``) are used as the
    perturbations instead of drawing from ``specs``.

    Returns ``{"summary": [...], "rows": [...], "files": [...]}``.
    """
    from sandbox.sweep.spec import with_base
    from sandbox.tasks import get

    if not specs and draws is None:
        raise ConfigError("robust: give at least one --uncertain KEY=SPEC (e.g. beta=20%)")
    out = Path(out_dir)
    keys = [s.key for s in specs] if draws is None else list(draws[0]) if draws else []
    given = draws
    draws = None
    redrawn: dict[str, int] = {}
    for name in scenarios:
        module = get(name)
        nominal = with_base(module.default_params(), base, keys, "robust")
        if given is not None:
            draws = list(given)
            continue
        again: dict[str, int] = {}
        d = draw_perturbations(nominal, specs, n_runs, sample_seed, again)
        if draws is None:  # the first scenario's nominal sets the draws
            draws, redrawn = d, again
    draws = draws or []
    tasks = []
    for name in scenarios:
        for i, pert in enumerate(draws):
            seed = seed_base + i
            rid = make_run_id(i, pert, seed, prefix=name)
            tasks.append(
                RunTask(
                    scenario=name,
                    run_id=rid,
                    index=i,
                    seed=seed,
                    base=dict(base or {}),
                    plant=dict(pert),
                    duration_s=duration_s,
                    out_dir=str(out / "runs" / rid) if run_dirs else None,
                )
            )
    res = run_tasks(tasks, out, executor, leading_columns(keys), resume=resume, progress=progress)
    summary = summarise(res.rows, scenarios)
    files = [res.table]
    p = out / "robust_summary.csv"
    with p.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(summary[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(summary)
    files.append(p)
    unc = title or ", ".join(f"{s.key} {_describe(s)}" for s in specs)
    p = out / "robust.md"
    notes = redrawn_notes(redrawn, len(draws))
    p.write_text(markdown(summary, f"Robustness: {len(draws)} runs, {unc}")
                 + "".join(f"\n{n}\n" for n in notes))
    files.append(p)
    if plot:
        files.append(plot_robust(res.rows, scenarios, out / "robust.png"))
    return {"summary": summary, "rows": res.rows, "files": files, "result": res,
            "redrawn": redrawn}


def redrawn_notes(redrawn: dict[str, int], n_runs: int) -> list[str]:
    """One line per key whose draws fell outside its range (and were drawn again)."""
    return [f"{k}: {n} draws outside the allowed range were drawn again for {n_runs} runs "
            "(a normal truncated to the range; none clipped)"
            for k, n in redrawn.items() if n]


def _describe(s: Uncertainty) -> str:
    if s.kind == "rel_normal":
        return f"N(nominal, {s.a * 100:g} %)"
    if s.kind == "rel_uniform":
        return f"U(nominal ± {s.a * 100:g} %)"
    if s.kind == "abs_normal":
        return f"N({s.a:g}, {s.b:g})"
    return f"{s.kind}({s.a:g}, {s.b:g})"
