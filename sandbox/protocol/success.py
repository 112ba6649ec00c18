"""Success under uncertainty: a protocol run many times on perturbed plants.

``sandbox protocol run FILE --runs N --uncertain beta=20% ...`` draws N perturbed plants as
``sandbox robust`` does (:func:`sandbox.sweep.robust.draw_perturbations`, called by the CLI:
one generator seeded by ``--sample-seed``, the controller kept nominal: the plant is made from
the perturbed tree, the controller and map from the nominal one) and runs the protocol on
each, member by member (one run after the other, in this process, or spread over
``--workers`` processes), run ``i`` with seed ``seed + i``. It writes
``success.json`` and ``success.md`` (the success rate of every step and of the whole
protocol, and the failures' reasons counted) and ``runs.csv`` (one row per run); each run's
own folder ``run-NNNN/`` holds the files of its run alone with ``--no-plots``
(``protocol.toml``, ``params.json``, ``plan.json``, ``log.csv``, ``metrics.json``), whichever
way it ran. A run that raises (a drawn plant whose world cannot be built or stepped) is no
result: the others go on, ``success.json``'s ``raised`` has its line, its row in ``runs.csv``
``status`` ``error`` and the line, and the rates are those of the runs that ran to their end
(the command then exits 1: README, "Exit status").

``--ensemble K`` (:func:`ensemble_refusal`): a protocol whose members the ensemble takes runs
with each member's own sequencer called in the tick (:func:`sandbox.ensemble.sequenced`): on
the lean loop where its world, map and controller stack (one FM, an FM with liquid marbles as
``carry``, one FM with a needle whose uptake runs in C as ``extract``), else on the per-tick
path (a needle mode that steps in Python); the rest go member by member and say why in one
line.
"""

from __future__ import annotations

import csv
import json
import re
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from sandbox.params import Params, override
from sandbox.protocol.schema import Parsed


def _reason_key(reason: str) -> str:
    """A failure's reason with its figures blanked, so alike failures count together."""
    return re.sub(r"[-+]?\d+(\.\d+)?(e[-+]?\d+)?", "#", reason)


#: The key of a member's result that raised (:func:`_failed`): its one line, in place of its
#: metrics (its folder keeps what the runner wrote: the partial log, the failed metrics).
RAISED = "raised"


def _failed(i: int, seed: int, d: dict[str, Any], error: str) -> dict[str, str]:
    """Run ``i``'s result when it raised (a drawn plant whose world cannot be built or run):
    one line naming the run, its seed and drawn values, and the error's line."""
    drawn = "".join(f", {k}={v!r}" for k, v in d.items())
    return {RAISED: f"run {i} (seed {seed}{drawn}) failed: {error}"}


def _member(parsed: Parsed, params: Params, folder: Path, i: int,
            d: dict[str, Any], document: str | None = None) -> dict[str, Any]:
    """Run ``i``: the nominal controller (seed ``sim.seed + i``), the plant perturbed by ``d``;
    its ``metrics.json`` (what the summary needs). ``document``: the protocol's TOML, the
    folder's ``protocol.toml`` (``sandbox view`` rebuilds the run's world from it). A run that
    raises gives :func:`_failed`'s line (its folder keeps what the runner wrote)."""
    from sandbox.protocol.runtime import make_world, run_protocol
    from sandbox.tasks.runner import error_line

    nominal = override(params, {"sim.seed": params.sim.seed + i})
    try:
        plant = make_world(parsed, override(nominal, d))
        return run_protocol(parsed, nominal, folder, plots=False, plant=plant,
                            document=document).metrics
    except Exception as e:  # noqa: BLE001 - the summary says which run and why, in one line
        return _failed(i, nominal.sim.seed, d, error_line(e))


def success_runs(parsed: Parsed, params: Params, out: Path, specs: list[Any], n_runs: int,
                 sample_seed: int = 0, progress: Any = None,
                 workers: int = 1, *, draws: list[dict[str, Any]],
                 note: str = "", ensemble: int = 0,
                 document: str | None = None) -> dict[str, Any]:
    """Run ``parsed`` ``n_runs`` times on perturbed plants; the summary (also written).

    ``draws``: run ``i``'s perturbed parameters (``sandbox.sweep.robust.draw_perturbations``
    of ``specs`` with ``sample_seed``, drawn by the caller: the sweeps are a layer above).
    ``workers`` > 1: the members in that many processes (``spawn``); each member's bits do
    not depend on where it ran, so the summary is the same. ``ensemble`` > 0: ``ensemble``
    members at a time on the ensemble where :func:`ensemble_refusal` allows it (the
    same summary, the same ``run-NNNN/`` files). ``note``: added to ``executed``
    (``--ensemble`` not batched: :func:`ensemble_refusal`). ``document``: the protocol's
    TOML, written to every ``run-NNNN/protocol.toml`` as a run alone writes it.
    """
    draws = list(draws)[:n_runs]
    base = params.sim.seed
    rows = []
    per_step: dict[str, Counter] = {s.label: Counter() for s in parsed.steps}
    reasons: dict[str, Counter] = {s.label: Counter() for s in parsed.steps}
    batched = ensemble > 0 and not ensemble_refusal(parsed, params)
    paths: Counter = Counter()  # members by the path they took (success.json's executed)
    if batched:
        pool = None
        results: Any = _ensemble_members(parsed, params, out, draws, ensemble, paths,
                                         document)
    elif workers > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
        futures = [pool.submit(_member, parsed, params, out / f"run-{i:04d}", i, d, document)
                   for i, d in enumerate(draws)]
        results = (f.result() for f in futures)
    else:
        pool = None
        results = (_member(parsed, params, out / f"run-{i:04d}", i, d, document)
                   for i, d in enumerate(draws))
    metrics = []
    try:
        for m in results:
            metrics.append(m)
            if progress is not None:
                progress(len(metrics) / n_runs)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    raised: list[dict[str, Any]] = []  # the runs that raised: rows of their own, apart
    for i, (d, m) in enumerate(zip(draws, metrics, strict=True)):
        if RAISED in m:
            raised.append({"run": i, "seed": base + i, **d, "status": "error",
                           "error": m[RAISED]})
            continue
        pr = m["protocol"]
        row: dict[str, Any] = {"run": i, "seed": base + i, **d, "status": pr["status"],
                               "mae_mm": m.get("mae_mm")}
        for st in pr["steps"]:
            per_step[st["step"]][st["status"]] += 1
            if st["status"] in ("failed", "skipped", "interrupted", "unfinished"):
                reasons[st["step"]][_reason_key(st["reason"])] += 1
            row[f"step{st['step']}"] = st["status"]
        rows.append(row)
    n = len(rows)  # the rates are of the runs that ran to their end (a raised run is no result)

    def rate(k: int) -> float | None:
        return k / n if n else None

    summary = {
        "protocol": parsed.name,
        "runs": len(metrics),
        "raised": [r["error"] for r in raised],  # (the rates are of the others)
        "uncertain": [f"{s.key}={s.kind}:{s.a:g}" + (f",{s.b:g}" if s.b else "") for s in specs],
        "sample_seed": sample_seed,
        "seed_base": base,
        "executed": (_executed(ensemble, paths) if batched else
                     "member by member (one run after the other)" if workers <= 1 else
                     f"member by member in {workers} worker processes")
        + (f"; {note}" if note else ""),
        "success_rate": rate(sum(r["status"] == "completed" for r in rows)),
        "steps": [
            {"step": s.label, "do": s.kind,
             "success_rate": rate(per_step[s.label]["done"]),
             "statuses": dict(per_step[s.label]),
             "failure_reasons": dict(reasons[s.label].most_common())}
            for s in parsed.steps
        ],
    }
    (out / "success.json").write_text(json.dumps(summary, indent=2))
    (out / "success.md").write_text(markdown(summary))
    table = sorted(rows + raised, key=lambda r: r["run"])
    cols = list(dict.fromkeys(k for r in rows + raised for k in r))  # (error: last, if any)
    with (out / "runs.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, restval="")
        w.writeheader()
        w.writerows(table)
    return summary


#: Controller kinds that take the set-point of the tick only (no preview of the path ahead).
NO_PREVIEW = ("pi_ff", "pid", "lqi", "smc")


_PLANNED: list[Any] = []  # the last (parsed, params without the seed, duration in s)


def _planned_s(parsed: Parsed, params: Params) -> float:
    """:func:`~sandbox.protocol.runtime.planned_duration_s` (s), computed once for the runs of
    one protocol: the physical check's plan it sums (seconds of field evaluations a build) does
    not read ``sim.seed``, the one key the runs' nominal parameters differ in."""
    from sandbox.protocol.runtime import planned_duration_s

    key = override(params, {"sim.seed": 0})
    if not (_PLANNED and _PLANNED[0] is parsed and _PLANNED[1] == key):
        _PLANNED[:] = [parsed, key, planned_duration_s(parsed, params)]
    return float(_PLANNED[2])


def _sequenced_module(parsed: Parsed, params: Params) -> Any:
    """The protocol's scenario module (:class:`~sandbox.protocol.runtime.ProtocolModule`,
    NAME ``protocol``, each member's own sequencer), its planned duration computed once
    (:func:`_planned_s`: the value each run alone computes)."""
    from sandbox.protocol.runtime import ProtocolModule, build_scenario

    class _Module(ProtocolModule):
        def build(self, p: Params) -> Any:
            sc = build_scenario(self.parsed, p, duration_s=_planned_s(self.parsed, p))
            self.sequencer = sc.supervisor
            return sc

    return _Module(parsed, params)


def sequenced_refusal(parsed: Parsed, params: Params) -> str:
    """Why the ensemble cannot run this protocol's members with each member's own sequencer in
    the tick (:func:`sandbox.ensemble.sequenced`), or ``""``: the ensemble's own predicates
    on one member (:class:`~sandbox.ensemble.Ensemble`: several marbles need the lean loop,
    :func:`~sandbox.ensemble.lockstep_refusal`), and neither a step's own controller (a
    switching controller does not stack) nor a controller that previews the set-points
    (:data:`NO_PREVIEW`: the path is the sequencer's, made tick by tick)."""
    from sandbox.ensemble import Ensemble
    from sandbox.errors import ConfigError
    from sandbox.protocol.runtime import _flat

    if params.control.kind not in NO_PREVIEW:
        return f"control.kind {params.control.kind!r} previews the set-point path"
    own = next((s for s in _flat(parsed.steps) if s.controller), None)
    if own is not None:
        return f"step {own.label} ({own.kind}) runs its own controller"
    try:
        Ensemble(_sequenced_module(parsed, params), [params])
    except ConfigError as e:
        return str(e).removeprefix("ensemble: ").removeprefix("protocol: ")
    return ""


def ensemble_refusal(parsed: Parsed, params: Params) -> str:
    """Why the ensemble (:mod:`sandbox.ensemble`) cannot run this protocol's members, or
    ``""`` (each member's sequencer in the tick: :func:`sequenced_refusal` allows it)."""
    why = sequenced_refusal(parsed, params)
    return f"the ensemble cannot batch this protocol: {why}" if why else ""


def _executed(k: int, paths: Counter) -> str:
    """``success.json``'s ``executed`` for a batched run: what ran how."""
    said = {"lean": "on the lean loop", "per_tick": "on the per-tick path",
            "one_by_one": "member by member (the ensemble refused their group)"}
    how = ", ".join(f"{n} {said[p]}" for p, n in sorted(paths.items()))
    return (f"on the ensemble, {k} members at a time, each member's sequencer called in the "
            f"tick: {how}")


def _ensemble_members(parsed: Parsed, params: Params, out: Path, draws: list[dict[str, Any]],
                      k: int, paths: Counter, document: str | None) -> Iterator[dict[str, Any]]:
    """The members on the ensemble, ``k`` at a time, each member's own sequencer in the tick;
    each ``run-NNNN/`` gets the files of its run alone (:func:`_member`): ``protocol.toml``,
    ``plan.json`` and ``params.json`` before the run, then the ensemble's ``log.csv`` and
    ``metrics.json``; their metrics, in order. Counts in ``paths`` the path each member took
    (``lean``, ``per_tick``, ``one_by_one``: a group the ensemble refused, or with a world
    that cannot be built, run as without ``--ensemble``). A member that failed: its folder as
    its run alone's, :func:`_failed`'s line in place of its metrics.
    Ctrl-C: the group's folders as the runs alone leave them, then KeyboardInterrupt."""
    from sandbox.ensemble import Ensemble, EnsembleInterrupted
    from sandbox.params import params_document
    from sandbox.protocol import runtime
    from sandbox.tasks.runner import error_line

    module = _sequenced_module(parsed, params)
    plan: list[bytes | None] = []  # plan.json's bytes, built once: the plan reads no sim.seed
    for lo in range(0, len(draws), k):
        idx = range(lo, min(lo + k, len(draws)))
        nominal = [override(params, {"sim.seed": params.sim.seed + i}) for i in idx]
        plants = [override(q, draws[i]) for q, i in zip(nominal, idx, strict=True)]
        try:
            ens = Ensemble(module, nominal, plants)
        except Exception:  # noqa: BLE001 - members the one-member probe did not foresee, or
            # a member's world that cannot be built: one by one, as without --ensemble
            for i in idx:
                yield _member(parsed, params, out / f"run-{i:04d}", i, draws[i], document)
                paths["one_by_one"] += 1
            continue
        folders = [out / f"run-{i:04d}" for i in idx]
        for f, q in zip(folders, nominal, strict=True):  # what run_protocol writes first
            f.mkdir(parents=True, exist_ok=True)
            if document is not None:
                (f / "protocol.toml").write_text(document)
            if not plan:
                runtime.write_run_plan(parsed, q, f)  # none when the plan cannot be built
                plan.append((f / "plan.json").read_bytes() if (f / "plan.json").is_file()
                            else None)
            elif plan[0] is not None:
                (f / "plan.json").write_bytes(plan[0])
            (f / "params.json").write_text(json.dumps(params_document(q, module.NAME),
                                                      indent=2))
        path = "lean" if ens.lockstep() is not None else "per_tick"  # (Ensemble.run takes it)
        # each member's log.csv, the bytes of its run alone (its sequencer's rows)
        try:
            res = ens.run(log_paths=[f / "log.csv" for f in folders])
        except EnsembleInterrupted as e:  # Ctrl-C: each member's folder as its run alone's
            _member_metrics(ens, folders, e.results)
            raise KeyboardInterrupt from None
        _member_metrics(ens, folders, res)
        for i, q, r in zip(idx, nominal, res, strict=True):
            paths[path] += 1
            if r.error:  # (_member's line of the run alone's exception)
                yield _failed(i, q.sim.seed, draws[i],
                              error_line(r.exc) if r.exc is not None else r.error)
            else:
                yield dict(r.metrics)


def _member_metrics(ens: Any, folders: list[Path], res: list[Any]) -> None:
    """Each member's ``metrics.json`` as its run alone (:func:`run_protocol`) leaves it: its
    metrics (Ctrl-C: ``status: interrupted``); a failed member's, the failed run's with the
    steps record of its own sequencer (:func:`~sandbox.protocol.runtime.add_steps_record`)."""
    from types import SimpleNamespace

    from sandbox.protocol.runtime import add_steps_record
    from sandbox.tasks.runner import jsonable

    for f, r, sc in zip(folders, res, ens.scenarios, strict=True):
        if not r.metrics:
            continue
        (f / "metrics.json").write_text(json.dumps(jsonable(r.metrics), indent=2))
        if r.error:
            add_steps_record(SimpleNamespace(sequencer=sc.supervisor), f / "metrics.json")


def markdown(s: dict[str, Any]) -> str:
    """The summary as a Markdown table."""
    lines = [f"# {s['protocol']}: {s['runs']} runs, {', '.join(s['uncertain'])}", "",
             f"Whole protocol: **{_pct(s['success_rate'])}** completed "
             f"({s['executed']}).", "", "| step | do | success | failures (reason: count) |",
             "|---|---|---|---|"]
    for st in s["steps"]:
        why = "; ".join(f"{k}: {v}" for k, v in st["failure_reasons"].items()) or "-"
        lines.append(f"| {st['step']} | {st['do']} | {_pct(st['success_rate'])} | {why} |")
    if s["raised"]:  # the runs that raised: no result, counted apart
        lines += ["", f"{len(s['raised'])} of the {s['runs']} runs raised (an error, not a "
                  "result: not in the rates above):", ""]
        lines += [f"* {line}" for line in s["raised"]]
    return "\n".join(lines) + "\n"


def _pct(rate: float | None) -> str:
    return "-" if rate is None else f"{rate * 100:.1f} %"
