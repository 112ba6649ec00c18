"""Run many scenario runs and collect their metrics into one table.

The unit of work is a :class:`RunTask` (scenario name, parameter overrides, seed, output
folder); :func:`execute_run` turns it into one row of the result table. It runs in the worker
(a local process or a Dask worker) and never raises: a run whose parameters are invalid (a
:class:`~sandbox.errors.ParameterError` from ``override``, e.g. a value out of range) or whose
simulation fails becomes a row with ``status = failed`` and a one-line ``error``.

:class:`ResultTable` is ``DIR/results.csv``: one row per run, appended and flushed as each
result arrives, so a sweep that is stopped or crashes keeps every finished run, and
``--resume`` skips the ``run_id`` values already there (ok or failed). Columns:

``run_id, index, scenario, <swept keys...>, seed, status, error, <metrics...>``

where the metrics are the scalars of ``metrics.json`` flattened with dots
(``actuators.coil_current_a.min``); the events list becomes ``n_events``, ``n_captured`` and
``event_kinds`` (``"attach:2 captured:1"``). ``wall_s``, ``realtime_factor`` and ``kernel``
(``c`` or ``python``, see :mod:`sandbox.world.kernel`) are the only columns that depend on
the machine. When a new metric column appears (the first
successful run after failures, or a task metric only some runs report), the file is rewritten
once with the wider header. At the end the table is also written as ``results.parquet`` when
pyarrow is installed.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sandbox.errors import ConfigError, SandboxError
from sandbox.sweep.spec import RunSpec

FIXED_COLUMNS = ("run_id", "index", "scenario")
STATUS_COLUMNS = ("seed", "status", "error")
#: Metric columns that depend on the machine, not on the run (left out of comparisons).
MACHINE_COLUMNS = ("wall_s", "realtime_factor", "kernel")
_SKIP_METRICS = ("events", "scenario", "seed", "status", "error")  # the row has its own


@dataclass(frozen=True)
class RunTask:
    """Everything a worker needs for one run (small and picklable).

    ``values`` are the swept values and ``base`` the fixed ``--set`` overrides (both dotted
    key -> value); ``plant`` (robust runs) are extra overrides applied to the plant's
    parameters only: the world is built from the perturbed tree, the controller and the
    actuation map from the nominal one. ``out_dir`` None: no per-run folder is kept.
    """

    scenario: str
    run_id: str
    index: int
    seed: int
    values: dict[str, Any] = field(default_factory=dict)
    base: dict[str, Any] = field(default_factory=dict)
    plant: dict[str, Any] = field(default_factory=dict)
    config: str | None = None
    duration_s: float | None = None
    out_dir: str | None = None


def one_line(e: BaseException, limit: int = 300) -> str:
    """The error as one line: the message of a SandboxError, else ``Type: message``."""
    msg = str(e).strip().splitlines()[0] if str(e).strip() else ""
    if not isinstance(e, SandboxError):
        msg = f"{type(e).__name__}: {msg}" if msg else type(e).__name__
    return msg if len(msg) <= limit else msg[: limit - 3] + "..."


def flatten_metrics(metrics: dict[str, Any]) -> dict[str, Any]:
    """Scalar metrics with dotted names; the events list summarised as counts.

    >>> flatten_metrics({"mae_mm": 1.0, "actuators": {"i": {"min": -1, "max": 1}},
    ...                  "events": [{"kind": "captured"}]})
    {'mae_mm': 1.0, 'actuators.i.min': -1, 'actuators.i.max': 1, 'n_events': 1, \
'n_captured': 1, 'event_kinds': 'captured:1'}
    """
    out: dict[str, Any] = {}

    def walk(prefix: str, v: Any) -> None:
        if isinstance(v, dict):
            for k, x in v.items():
                walk(f"{prefix}.{k}" if prefix else str(k), x)
        elif isinstance(v, (bool, int, float, str)) or v is None:
            out[prefix] = v
        elif hasattr(v, "item"):
            out[prefix] = v.item()

    for k, v in metrics.items():
        if k not in _SKIP_METRICS:
            walk(k, v)
    events = metrics.get("events") or []
    kinds: dict[str, int] = {}
    for e in events:
        kind = e.get("kind", "?") if isinstance(e, dict) else getattr(e, "kind", "?")
        kinds[kind] = kinds.get(kind, 0) + 1
    out["n_events"] = len(events)
    out["n_captured"] = kinds.get("captured", 0)
    out["event_kinds"] = " ".join(f"{k}:{n}" for k, n in sorted(kinds.items()))
    return out


def _params_for(module, task: RunTask, resolved: dict[Any, Any] | None = None):
    """A task's parameters and plant parameters (``resolved``: a cache of the resolved
    defaults per ``task.config``, for many tasks of one scenario)."""
    from sandbox.params import override
    from sandbox.tasks.runner import resolve_params

    if resolved is None:
        params = resolve_params(module, task.config, (), None, None)
    else:
        if task.config not in resolved:
            resolved[task.config] = resolve_params(module, task.config, (), None, None)
        params = resolved[task.config]
    if task.base:
        params = override(params, task.base)
    if task.values:
        params = override(params, task.values)
    params = override(params, {"sim.seed": task.seed})
    if task.duration_s is not None:
        params = override(params, {"task.duration_s": task.duration_s})
    if params.forces:  # a force added by the overrides: its parameters filled and checked
        from sandbox.world.forces import resolve_config

        params = resolve_config(params)
    plant_params = override(params, task.plant) if task.plant else None
    return params, plant_params


def execute_run(task: RunTask) -> dict[str, Any]:
    """Run one task and return its table row (never raises except KeyboardInterrupt)."""
    from sandbox.tasks import get
    from sandbox.tasks.runner import run_scenario

    row: dict[str, Any] = {"run_id": task.run_id, "index": task.index, "scenario": task.scenario}
    row.update(task.values)
    row.update(task.plant)
    row.update(seed=task.seed, status="ok", error="")
    tmp = None
    try:
        module = get(task.scenario)
        params, plant_params = _params_for(module, task)
        plant = module.make_world(plant_params) if plant_params is not None else None
        if task.out_dir is None:
            tmp = tempfile.mkdtemp(prefix="sweep-")
            out = tmp
        else:
            out = task.out_dir
        res = run_scenario(module, params, out, plant=plant, plots=False, screenshots_s=())
        row.update(flatten_metrics(res.metrics))
    except KeyboardInterrupt:
        raise
    except Exception as e:  # noqa: BLE001 - a failed run is a row, not a crash
        row.update(status="failed", error=one_line(e))
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return row


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else repr(v))
    return str(v)


def parse_cell(s: str) -> Any:
    """A CSV cell back to int, float, bool or str (empty -> None)."""
    if s == "":
        return None
    if s in ("True", "False"):
        return s == "True"
    try:
        return int(s)
    except ValueError:
        pass
    try:
        return float(s)
    except ValueError:
        return s


class ResultTable:
    """``results.csv``: append a row per run and flush; widen the header when needed."""

    def __init__(self, path: str | Path, leading: Sequence[str], resume: bool = False):
        self.path = Path(path)
        self.leading = list(leading)
        self.columns: list[str] = list(leading)
        self.done: set[str] = set()
        self.n_ok = self.n_failed = 0
        if self.path.exists() and self.path.stat().st_size > 0:
            if not resume:
                raise ConfigError(
                    f"{self.path} exists: use --resume to continue that sweep, or a new --out"
                )
            self._load()
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._rewrite([])

    def _load(self) -> None:
        text = self.path.read_text()
        if not text.endswith("\n"):  # a line cut by a crash: drop it
            text = text[: text.rfind("\n") + 1]
            self.path.write_text(text)
        rows = list(csv.reader(io.StringIO(text)))
        header = rows[0] if rows else []
        if header[: len(self.leading)] != self.leading:
            raise ConfigError(
                f"{self.path}: written by a different sweep (columns "
                f"{', '.join(header[: len(self.leading)])}); use a new --out"
            )
        self.columns = header
        st = header.index("status")
        for r in rows[1:]:
            if len(r) != len(header):
                continue
            self.done.add(r[0])
            if r[st] == "ok":
                self.n_ok += 1
            else:
                self.n_failed += 1

    def _rewrite(self, rows: list[list[str]]) -> None:
        tmp = self.path.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(self.columns)
            w.writerows(rows)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path)

    def append(self, row: dict[str, Any]) -> None:
        """Write one row (widening the header first if it has new columns)."""
        new = [k for k in row if k not in self.columns]
        if new:
            old = list(csv.reader(io.StringIO(self.path.read_text())))[1:]
            pad = [""] * len(new)
            self.columns += new
            self._rewrite([r + pad for r in old])
        line = io.StringIO()
        csv.writer(line, lineterminator="\n").writerow([_cell(row.get(c)) for c in self.columns])
        with self.path.open("a", newline="") as fh:
            fh.write(line.getvalue())
            fh.flush()
        self.done.add(str(row["run_id"]))
        if row.get("status") == "ok":
            self.n_ok += 1
        else:
            self.n_failed += 1


def read_results(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a ``results.csv`` (or of ``DIR/results.csv``), cells parsed."""
    p = Path(path)
    if p.is_dir():
        p = p / "results.csv"
    if not p.exists():
        raise ConfigError(f"{p}: no results table (run `sandbox sweep ... --out DIR` first)")
    from sandbox.errors import read_text_file

    # a regular file (a FIFO would block), at most 256 MiB (a million runs' rows)
    text = read_text_file(p, "results table", max_bytes=256 * 2**20)
    try:
        return [{k: parse_cell(v) for k, v in r.items()}
                for r in csv.DictReader(io.StringIO(text, newline=""))]
    except csv.Error:
        raise ConfigError(f"{p}: cannot be read (not a results table (CSV text))") from None


def write_parquet(path: str | Path, rows: list[dict[str, Any]]) -> Path | None:
    """``results.parquet`` from the rows if pyarrow is installed (else None)."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return None
    cols: dict[str, list[Any]] = {}
    for r in rows:
        for k in r:
            cols.setdefault(k, [])
    data = {}
    for k in cols:
        vals = [r.get(k) for r in rows]
        present = [v for v in vals if v is not None]
        if present and all(isinstance(v, bool) for v in present):
            data[k] = pa.array(vals, pa.bool_())
        elif present and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in present
        ):
            data[k] = pa.array([None if v is None else float(v) for v in vals], pa.float64())
        else:
            data[k] = pa.array([None if v is None else str(v) for v in vals], pa.string())
    out = Path(path)
    pq.write_table(pa.table(data), out)
    return out


@dataclass
class SweepResult:
    """Counts and paths of a finished (or stopped) sweep."""

    out_dir: Path
    table: Path
    n_runs: int
    n_ok: int
    n_failed: int
    n_skipped: int
    n_new: int
    parquet: Path | None = None
    rows: list[dict[str, Any]] = field(default_factory=list)


def make_tasks(
    scenario: str,
    runs: Iterable[RunSpec],
    out_dir: Path,
    base: dict[str, Any] | None = None,
    duration_s: float | None = None,
    config: str | None = None,
    run_dirs: bool = True,
    plant: Callable[[RunSpec], dict[str, Any]] | None = None,
) -> list[RunTask]:
    """One :class:`RunTask` per run spec (``DIR/runs/<run_id>/`` when ``run_dirs``)."""
    return [
        RunTask(
            scenario=scenario,
            run_id=r.run_id,
            index=r.index,
            seed=r.seed,
            values=dict(r.values),
            base=dict(base or {}),
            plant=plant(r) if plant is not None else {},
            config=config,
            duration_s=duration_s,
            out_dir=str(out_dir / "runs" / r.run_id) if run_dirs else None,
        )
        for r in runs
    ]


def run_tasks(
    tasks: Sequence[RunTask],
    out_dir: str | Path,
    executor,
    leading: Sequence[str],
    resume: bool = False,
    max_runs: int | None = None,
    progress: Callable[[int, int, int, int], None] | None = None,
) -> SweepResult:
    """Run ``tasks`` on ``executor``, appending each row to ``out_dir/results.csv``.

    ``leading`` are the columns before the metrics (run_id, index, swept keys, seed, status,
    error). ``max_runs`` stops after that many new runs (the rest is left for ``--resume``).
    ``progress(done, failed, total, skipped)`` is called after each row.
    """
    out = Path(out_dir)
    table = ResultTable(out / "results.csv", leading, resume=resume)
    todo = [t for t in tasks if t.run_id not in table.done]
    skipped = len(tasks) - len(todo)
    if max_runs is not None:
        todo = todo[: max(0, max_runs)]
    total = len(tasks)
    n_new = 0
    if progress is not None:
        progress(table.n_ok + table.n_failed, table.n_failed, total, skipped)
    for row in executor.map_unordered(execute_run, todo):
        table.append(row)
        n_new += 1
        if progress is not None:
            progress(table.n_ok + table.n_failed, table.n_failed, total, skipped)
    rows = read_results(table.path)
    ids = {t.run_id for t in tasks}
    rows = sorted((r for r in rows if str(r["run_id"]) in ids), key=lambda r: r["index"])
    pq = write_parquet(out / "results.parquet", rows)
    return SweepResult(out, table.path, total, table.n_ok, table.n_failed, skipped, n_new, pq, rows)


def leading_columns(keys: Sequence[str]) -> list[str]:
    """``run_id, index, scenario, <keys>, seed, status, error``."""
    return [*FIXED_COLUMNS, *keys, *STATUS_COLUMNS]


def run_sweep(
    scenario: str,
    runs: Sequence[RunSpec],
    out_dir: str | Path,
    executor,
    *,
    base: dict[str, Any] | None = None,
    duration_s: float | None = None,
    config: str | None = None,
    run_dirs: bool = True,
    resume: bool = False,
    max_runs: int | None = None,
    progress: Callable[[int, int, int, int], None] | None = None,
    spec: dict[str, Any] | None = None,
) -> SweepResult:
    """A sweep of ``scenario`` over ``runs`` (see :func:`sandbox.sweep.spec.build_runs`).

    Writes ``sweep.json`` (the specification, for the record), ``results.csv`` (+ parquet)
    and, with ``run_dirs``, each run's folder ``runs/<run_id>/`` (log, metrics, params).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    keys: list[str] = []
    for r in runs:
        for k in r.values:
            if k not in keys:
                keys.append(k)
    if spec is not None:
        (out / "sweep.json").write_text(json.dumps(spec, indent=2, default=str) + "\n")
    tasks = make_tasks(scenario, runs, out, base, duration_s, config, run_dirs)
    return run_tasks(tasks, out, executor, leading_columns(keys), resume, max_runs, progress)


def _num(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if math.isfinite(v) else None


def plot_sweep(
    rows: Sequence[dict[str, Any]],
    x: str,
    metric: str = "mae_mm",
    path: str | Path = "sweep.png",
    y: str | None = None,
) -> Path:
    """A metric against one swept key, or a heat map over two (matplotlib Agg, lazily).

    One key: the mean over everything else (seeds, other keys) as a line, the min..max range
    as a band and +-1 std as error bars; with more than 20 distinct x values (sampled keys) a
    scatter plot instead. Two keys: a heat map of the mean, cells annotated. Failed runs are
    left out (their count is in the title).
    """
    from sandbox.sweep.spec import resolve_key

    x = resolve_key(x)
    y = resolve_key(y) if y else None
    if not rows:
        raise ConfigError("sweep-plot: the results table is empty")
    for k in (x, y, metric):
        if k is not None and k not in rows[0]:
            cols = [c for c in rows[0] if c not in ("run_id", "index", "status", "error")]
            raise ConfigError(f"sweep-plot: no column {k!r} (columns: {', '.join(cols[:12])}...)")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    ok = [r for r in rows if r.get("status") == "ok" and _num(r.get(metric)) is not None]
    n_bad = len(rows) - len(ok)
    note = f" ({n_bad} failed or missing left out)" if n_bad else ""
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    if y is None:
        xs = sorted({r[x] for r in ok if _num(r.get(x)) is not None})
        if len(xs) > 20:
            ax.scatter([r[x] for r in ok], [r[metric] for r in ok], s=12, alpha=0.7)
        elif xs:
            groups = [np.array([r[metric] for r in ok if r[x] == v], float) for v in xs]
            mean = np.array([g.mean() for g in groups])
            std = np.array([g.std() for g in groups])
            ax.fill_between(
                xs,
                [g.min() for g in groups],
                [g.max() for g in groups],
                alpha=0.25,
                label="min..max",
            )
            ax.errorbar(xs, mean, yerr=std, marker="o", capsize=3, label="mean +- std")
            ax.legend()
        ax.set_xlabel(x)
        ax.set_ylabel(metric)
        ax.grid(alpha=0.3)
        ax.set_title(f"{metric} vs {x}{note}", fontsize=10)
    else:
        xs = sorted({r[x] for r in ok}, key=str)
        ys = sorted({r[y] for r in ok}, key=str)
        if all(_num(v) is not None for v in xs):
            xs = sorted(xs)
        if all(_num(v) is not None for v in ys):
            ys = sorted(ys)
        grid = np.full((len(ys), len(xs)), np.nan)
        for i, vy in enumerate(ys):
            for j, vx in enumerate(xs):
                vals = [r[metric] for r in ok if r[x] == vx and r[y] == vy]
                if vals:
                    grid[i, j] = float(np.mean(vals))
        im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
        for i in range(len(ys)):
            for j in range(len(xs)):
                if np.isfinite(grid[i, j]):
                    ax.text(
                        j, i, f"{grid[i, j]:.3g}", ha="center", va="center", fontsize=7, color="w"
                    )
        ax.set_xticks(
            range(len(xs)), [f"{v:.3g}" if _num(v) is not None else str(v) for v in xs], rotation=45
        )
        ax.set_yticks(range(len(ys)), [f"{v:.3g}" if _num(v) is not None else str(v) for v in ys])
        ax.set_xlabel(x)
        ax.set_ylabel(y)
        fig.colorbar(im, ax=ax, label=f"mean {metric}")
        ax.set_title(f"mean {metric} over {x} and {y}{note}", fontsize=10)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
