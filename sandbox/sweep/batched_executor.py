"""Sweeps, robustness and tuning on ensembles (issue 15): ``--ensemble N``.

:class:`EnsembleExecutor` wraps any executor (in-process, local pool, Dask): asked to map
:func:`sandbox.sweep.sweep.execute_run` over run tasks, it groups them by N into ensembles
(:mod:`sandbox.ensemble`) and maps :func:`execute_ensemble` over the groups instead, so an
ensemble is one task of the pool or of Dask. Each run's row is the one ``execute_run`` would
give (the same ``results.csv``; ``wall_s`` is the ensemble's wall time per member). A scenario
the ensemble cannot run (task logic: :data:`sandbox.ensemble.REFUSED`; two or three marbles
off the lean loop) runs member by member, and what is not batched is said in one line on stderr
(:func:`sandbox.ensemble.batching_note`); a group whose members cannot share an ensemble
(different ``camera.fps`` or duration, controller kinds that do not stack) falls back to
single runs, and says so in one line.

With per-run folders, each member's folder gets ``params.json``, ``log.csv`` and
``metrics.json``, the bytes its run alone writes (but for ``wall_s`` and
``realtime_factor``), a failed member's too (the rows logged up to its failure, the failed
run's metrics: :func:`sandbox.tasks.runner.failed_metrics`). On Ctrl-C
(``KeyboardInterrupt``) each member of the group being run gets what its run alone leaves:
the rows of the ticks it completed and its metrics, ``status: interrupted`` (a member already
stopped or failed: its own); the group's rows are not in ``results.csv`` (``--resume`` runs it
again), the folders of the groups done before are not touched. A member whose world
cannot be built (a drawn plant) sends its group member by member, as its run alone fails.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

from sandbox.errors import ConfigError


def execute_ensemble(tasks: Sequence[Any]) -> list[dict[str, Any]]:
    """Run ``tasks`` (RunTasks of one scenario) as one ensemble; their table rows, in order."""
    from sandbox.ensemble import Ensemble
    from sandbox.params import params_document
    from sandbox.sweep.sweep import _params_for, execute_run, flatten_metrics, one_line
    from sandbox.tasks import get

    rows: list[dict[str, Any]] = []
    members: list[int] = []
    params, plants = [], []
    modules: dict[str, Any] = {}
    resolved: dict[str, dict[Any, Any]] = {}  # the resolved defaults, per scenario and config
    for j, task in enumerate(tasks):
        row: dict[str, Any] = {
            "run_id": task.run_id,
            "index": task.index,
            "scenario": task.scenario,
        }
        row.update(task.values)
        row.update(task.plant)
        row.update(seed=task.seed, status="ok", error="")
        rows.append(row)
        try:
            if task.scenario not in modules:
                modules[task.scenario] = get(task.scenario)
            module = modules[task.scenario]
            p, q = _params_for(module, task, resolved.setdefault(task.scenario, {}))
        except Exception as e:  # noqa: BLE001 - a failed run is a row, not a crash
            row.update(status="failed", error=one_line(e))
            continue
        members.append(j)
        params.append(p)
        plants.append(q)
    if not members:
        return rows
    module = modules[tasks[members[0]].scenario]
    try:
        ens = Ensemble(module, params, plants)
    except ConfigError as e:  # members that cannot share one ensemble: never silently slower
        print(f"--ensemble: {module.NAME}: {len(members)} members run one by one "
              f"({one_line(e)})", file=sys.stderr)
        return [execute_run(t) for t in tasks]
    except Exception as e:  # noqa: BLE001 - a member's world that cannot be built (a drawn
        # plant): run alone it is that run's failed row, so each member runs alone
        print(f"--ensemble: {module.NAME}: {len(members)} members run one by one (a member's "
              f"world: {one_line(e)})", file=sys.stderr)
        return [execute_run(t) for t in tasks]
    # per-run folders, as run_scenario writes them: params.json before the run, log.csv by
    # the ensemble (the bytes of the run alone), metrics.json after it
    for j, p in zip(members, params, strict=True):
        if tasks[j].out_dir is not None:
            out = Path(tasks[j].out_dir)
            out.mkdir(parents=True, exist_ok=True)
            (out / "params.json").write_text(json.dumps(params_document(p, module.NAME),
                                                        indent=2))
    paths = [
        None if tasks[j].out_dir is None else Path(tasks[j].out_dir) / "log.csv" for j in members
    ]
    from sandbox.ensemble import EnsembleInterrupted

    try:
        results = ens.run(log_paths=paths if any(p is not None for p in paths) else None)
    except EnsembleInterrupted as e:  # Ctrl-C: each member's folder as its run alone leaves it
        for j, p, res in zip(members, params, e.results, strict=True):
            if tasks[j].out_dir is not None:
                write_metrics(Path(tasks[j].out_dir), _metrics(res, module.NAME, p))
        raise KeyboardInterrupt from None  # (no row: as execute_run, the group is to resume)
    for j, p, res in zip(members, params, results, strict=True):
        row, task = rows[j], tasks[j]
        if res.error:  # execute_run's row of the run alone's exception
            row.update(status="failed",
                       error=one_line(res.exc) if res.exc is not None else res.error)
        else:
            row.update(flatten_metrics(res.metrics))
        if task.out_dir is not None:
            # a failed member: its run alone's (the status, the error's line, the tracking
            # of the rows logged up to the failure, which its log.csv holds)
            write_metrics(Path(task.out_dir), _metrics(res, module.NAME, p))
    return rows


def _metrics(res: Any, name: str, p: Any) -> dict[str, Any]:
    """A member's metrics.json: its result's (a failed member's too, when the ensemble made
    them), else the failure's status and line."""
    return res.metrics or {"scenario": name, "seed": p.sim.seed, "status": "failed",
                           "error": res.error, "interrupted": False}


def write_metrics(out: Path, metrics: dict[str, Any]) -> None:
    """A member's ``metrics.json``, as :func:`sandbox.tasks.runner.run_scenario` writes it."""
    from sandbox.tasks.runner import jsonable

    (out / "metrics.json").write_text(json.dumps(jsonable(metrics), indent=2))


class EnsembleExecutor:
    """An executor that runs :func:`execute_run` tasks ``size`` at a time as ensembles.

    Parameters
    ----------
    inner : executor
        Where the ensembles run (``map_unordered``); one ensemble is one of its items.
    size : int
        Members per ensemble (>= 1).
    """

    def __init__(self, inner: Any, size: int):
        if size < 1:
            raise ConfigError(f"--ensemble {size}: need at least 1 member")
        self.inner = inner
        self.size = int(size)
        self.workers = getattr(inner, "workers", 1)
        self.name = f"{inner.name}, ensembles of {size}"

    def map_unordered(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[Any]:
        from sandbox.sweep.sweep import execute_run

        if fn is not execute_run:
            yield from self.inner.map_unordered(fn, items)
            return
        tasks = list(items)
        from sandbox.ensemble import MULTI_MARBLE, PER_TICK_SUPERVISED, SUPPORTED

        # one group per scenario (robust runs several side by side), N members each; a
        # scenario the ensemble cannot run goes member by member, and says so (one line)
        groups: list[list[Any]] = []
        by: dict[str, list[Any]] = {}
        single: list[Any] = []
        batched = SUPPORTED + MULTI_MARBLE + PER_TICK_SUPERVISED
        for t in tasks:
            (by.setdefault(t.scenario, []) if t.scenario in batched else single).append(t)
        for name in sorted({t.scenario for t in tasks}):
            note = _note(next(t for t in tasks if t.scenario == name))
            if note:
                print(f"--ensemble: {note}", file=sys.stderr)
        for ts in by.values():
            groups += [ts[i : i + self.size] for i in range(0, len(ts), self.size)]
        from sandbox import jit

        if groups and self.size >= jit.THRESHOLD and jit.path(self.size) == "python":
            print(f"--ensemble: the ticks run as Python, not compiled ({jit.status()})",
                  file=sys.stderr)
        if single:
            yield from self.inner.map_unordered(execute_run, single)
        if not groups:
            return
        from sandbox.sweep.executors import DaskExecutor

        if isinstance(self.inner, DaskExecutor):  # one ensemble, one Dask task
            results = self.inner.map_unordered(execute_ensemble, groups, chunksize=1)
        else:
            results = self.inner.map_unordered(execute_ensemble, groups)
        for rows in results:
            yield from rows

    def close(self) -> None:
        self.inner.close()

    def __enter__(self):
        self.inner.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.inner.__exit__(*exc)


def _note(task: Any) -> str:
    """:func:`sandbox.ensemble.batching_note` for a task's scenario and parameters."""
    from sandbox.ensemble import batching_note
    from sandbox.sweep.sweep import _params_for, one_line
    from sandbox.tasks import get

    try:
        module = get(task.scenario)
        return batching_note(module, _params_for(module, task)[0])
    except Exception as e:  # noqa: BLE001 - the runs themselves report a bad task
        return f"{task.scenario}: cannot tell what is batched ({one_line(e)})"


def wrap(executor: Any, size: int | None) -> Any:
    """``executor`` itself (``size`` None or 1), or wrapped in ensembles of ``size``."""
    if size is None or size == 1:
        return executor
    return EnsembleExecutor(executor, size)
