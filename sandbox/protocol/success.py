"""Success under uncertainty: a protocol run many times on perturbed plants.

``sandbox protocol run FILE --runs N --uncertain beta=20% ...`` draws N perturbed plants as
``sandbox robust`` does (:func:`sandbox.sweep.robust.draw_perturbations`, called by the CLI:
one generator seeded by ``--sample-seed``, the controller kept nominal: the plant is made from
the perturbed tree, the controller and map from the nominal one) and runs the protocol on
each, member by member (one run after the other, in this process, or spread over
``--workers`` processes), run ``i`` with seed ``seed + i``. It writes
``success.json`` and ``success.md`` (the success rate of every step and of the whole
protocol, and the failures' reasons counted) and ``runs.csv`` (one row per run); each run's
own folder ``run-NNNN/`` holds its ``metrics.json`` and ``log.csv``.
"""

from __future__ import annotations

import csv
import json
import re
from collections import Counter
from pathlib import Path
from typing import Any

from sandbox.params import Params, override
from sandbox.protocol.schema import Parsed


def _reason_key(reason: str) -> str:
    """A failure's reason with its figures blanked, so alike failures count together."""
    return re.sub(r"[-+]?\d+(\.\d+)?(e[-+]?\d+)?", "#", reason)


def _member(parsed: Parsed, params: Params, folder: Path, i: int,
            d: dict[str, Any]) -> dict[str, Any]:
    """Run ``i``: the nominal controller (seed ``sim.seed + i``), the plant perturbed by ``d``;
    its ``metrics.json`` (what the summary needs)."""
    from sandbox.protocol.runtime import make_world, run_protocol

    nominal = override(params, {"sim.seed": params.sim.seed + i})
    plant = make_world(parsed, override(nominal, d))
    return run_protocol(parsed, nominal, folder, plots=False, plant=plant).metrics


def success_runs(parsed: Parsed, params: Params, out: Path, specs: list[Any], n_runs: int,
                 sample_seed: int = 0, progress: Any = None,
                 workers: int = 1, *, draws: list[dict[str, Any]],
                 note: str = "") -> dict[str, Any]:
    """Run ``parsed`` ``n_runs`` times on perturbed plants; the summary (also written).

    ``draws``: run ``i``'s perturbed parameters (``sandbox.sweep.robust.draw_perturbations``
    of ``specs`` with ``sample_seed``, drawn by the caller: the sweeps are a layer above).
    ``workers`` > 1: the members in that many processes (``spawn``); each member's bits do
    not depend on where it ran, so the summary is the same. ``note``: added to ``executed``
    (``--ensemble`` not batched: :func:`ensemble_refusal`).
    """
    draws = list(draws)[:n_runs]
    base = params.sim.seed
    rows = []
    per_step: dict[str, Counter] = {s.label: Counter() for s in parsed.steps}
    reasons: dict[str, Counter] = {s.label: Counter() for s in parsed.steps}
    if workers > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
        futures = [pool.submit(_member, parsed, params, out / f"run-{i:04d}", i, d)
                   for i, d in enumerate(draws)]
        results = (f.result() for f in futures)
    else:
        pool = None
        results = (_member(parsed, params, out / f"run-{i:04d}", i, d)
                   for i, d in enumerate(draws))
    try:
        metrics = []
        for m in results:
            metrics.append(m)
            if progress is not None:
                progress(len(metrics) / n_runs)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    for i, (d, m) in enumerate(zip(draws, metrics, strict=True)):
        pr = m["protocol"]
        row: dict[str, Any] = {"run": i, "seed": base + i, **d, "status": pr["status"],
                               "mae_mm": m.get("mae_mm")}
        for st in pr["steps"]:
            per_step[st["step"]][st["status"]] += 1
            if st["status"] in ("failed", "skipped", "interrupted", "unfinished"):
                reasons[st["step"]][_reason_key(st["reason"])] += 1
            row[f"step{st['step']}"] = st["status"]
        rows.append(row)
    n = len(rows)
    summary = {
        "protocol": parsed.name,
        "runs": n,
        "uncertain": [f"{s.key}={s.kind}:{s.a:g}" + (f",{s.b:g}" if s.b else "") for s in specs],
        "sample_seed": sample_seed,
        "seed_base": base,
        "executed": ("member by member (one run after the other)" if workers <= 1 else
                     f"member by member in {workers} worker processes")
        + (f"; {note}" if note else ""),
        "success_rate": sum(r["status"] == "completed" for r in rows) / n,
        "steps": [
            {"step": s.label, "do": s.kind,
             "success_rate": per_step[s.label]["done"] / n,
             "statuses": dict(per_step[s.label]),
             "failure_reasons": dict(reasons[s.label].most_common())}
            for s in parsed.steps
        ],
    }
    (out / "success.json").write_text(json.dumps(summary, indent=2))
    (out / "success.md").write_text(markdown(summary))
    with (out / "runs.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return summary


def ensemble_refusal(parsed: Parsed, params: Params) -> str:
    """Why the ensemble's batched loop (:mod:`sandbox.ensemble`) cannot run this protocol's
    members, in the ensemble's own words, or ``""``.

    The ensemble batches scenarios without task logic; a protocol's scenario has the steps'
    sequencer as its supervisor, stop and metrics on every tick
    (:class:`~sandbox.protocol.runtime.Sequencer`), so today it refuses every protocol: the
    ``protocol`` entry of :data:`sandbox.ensemble.REFUSED`.
    """
    from sandbox.ensemble import check_supported
    from sandbox.errors import ConfigError
    from sandbox.protocol.runtime import ProtocolModule

    module = ProtocolModule(parsed, params)
    try:
        check_supported(module.NAME)
    except ConfigError as e:
        why = str(e).split(";")[0].split(": ", 2)[-1]  # its reason, without the prefixes
        return f"the ensemble refuses a protocol's scenario: {why}"
    sc = module.build(params)  # a scenario the ensemble takes: no task logic (none today)
    if sc.supervisor is not None or sc.stop is not None or sc.metrics is not None:
        return "its steps are task logic on every tick"
    return ""  # pragma: no cover - no protocol reaches here today


def markdown(s: dict[str, Any]) -> str:
    """The summary as a Markdown table."""
    lines = [f"# {s['protocol']}: {s['runs']} runs, {', '.join(s['uncertain'])}", "",
             f"Whole protocol: **{s['success_rate'] * 100:.1f} %** completed "
             f"({s['executed']}).", "", "| step | do | success | failures (reason: count) |",
             "|---|---|---|---|"]
    for st in s["steps"]:
        why = "; ".join(f"{k}: {v}" for k, v in st["failure_reasons"].items()) or "-"
        lines.append(f"| {st['step']} | {st['do']} | {st['success_rate'] * 100:.1f} % | {why} |")
    return "\n".join(lines) + "\n"
