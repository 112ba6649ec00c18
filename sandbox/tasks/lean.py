"""A single run on the ensemble's lean loop (issues 15, 25): ``sandbox run setup1``,
``sandbox run two-marbles``, ``sandbox run carry`` and ``sandbox run extract`` (their
supervisor, the protocol's sequencer, called in the tick as an ensemble's members' are:
:data:`sandbox.ensemble.SUPERVISED`; extract's needle steps in C, ``needle.c``).

:func:`run_lean` is :func:`sandbox.tasks.runner.run_scenario` for a run the lean loop of
:mod:`sandbox.ensemble` takes (a simulated Setup 1 closed loop, or Fig 8's two marbles: see
:func:`sandbox.ensemble.lockstep_refusal` and :func:`run_lean`), as an ensemble of one: the
plant steps in C, the tick is the same controller (PI + FF, PID, LQI, sliding mode, their
observers), map and camera objects as run_loop's (their Python kernels, N = 1), a chunk of
ticks at a time, and Python writes the chunk's rows. The outputs are those of
:func:`~sandbox.control.loop.run_loop`'s path byte for byte (``log.csv``, ``params.json``, the
screenshots, the plots; ``metrics.json`` bar ``wall_s`` and ``realtime_factor``):
``tests/tasks/test_lean.py`` compares them. The log is written as it goes: each chunk's rows
in one write call of whole lines (:func:`sandbox.control.loop.write_whole`), so a run killed
outright loses at most the chunk being computed (``CHUNK_TICKS`` ticks, about a millisecond)
and never leaves half a row; Ctrl-C (and SIGTERM, as the CLI maps it) ends the run after the
current chunk (a few ms) with the rows so far and ``"interrupted": true``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from sandbox.errors import ConfigError

CHUNK_TICKS = 256  # ticks per call into C between log writes (about a millisecond)


def write_block(fh: Any, block: Any, header: bool) -> None:
    """A chunk's rows (a :class:`sandbox.ensemble._LogColumns`) to ``log.csv`` as one write
    of whole lines."""
    import io

    from sandbox.control.loop import write_whole

    buf = io.StringIO()
    block.write(buf, header=header)
    write_whole(fh, buf.getvalue())


def run_lean(
    module: Any,
    params: Any,
    out: Path,
    plant: Any,
    scenario: Any,
    shots: tuple[float, ...],
    plots: bool,
    quiet: bool,
    clock: Any,
    live: Any = None,
) -> Any:
    """Run on the lean loop and write the outputs; None (nothing done) when it cannot.

    ``live`` (``--live`` without ``--pace``, a :class:`sandbox.view.live.LiveHook`) gets each
    chunk's rows as the columns written to ``log.csv`` and, while a page wants one, a frame
    of the chunk's last tick (the world is synced there as for a screenshot).

    A run of several marbles (:data:`sandbox.ensemble.MULTI_MARBLE`) is taken too, its bonds
    made and broken inside the lean loop as in its run alone (not with ``--live``, whose page
    this path draws for one marble's columns only)."""
    from sandbox.ensemble import MULTI_MARBLE, SUPERVISED, SUPPORTED, Ensemble
    from sandbox.world.world import World

    multi = module.NAME in MULTI_MARBLE and live is None
    supervised = module.NAME in SUPERVISED  # its supervisor inside the tick (_Lockstep)
    if (module.NAME not in SUPPORTED and not multi and not (supervised and live is None)
            or type(plant) is not World):
        return None
    if not supervised and (scenario.supervisor is not None or scenario.stop is not None
                           or scenario.metrics):
        return None
    try:
        ens = Ensemble(module, [params], logs=True, worlds=[plant], scenarios=[scenario])
    except ConfigError:
        return None
    ls = ens.lockstep()
    if ls is None:
        return None
    return _run(ens, ls, module, params, out, plant, scenario, shots, plots, quiet, clock, live)


def _run(ens, ls, module, params, out, plant, scenario, shots, plots, quiet, clock, live):
    from sandbox.control.loop import Tick, TickGuard
    from sandbox.control.plant import Measurement
    from sandbox.magnetics.plant_io import ActuationResult, ActuatorCommand
    from sandbox.tasks.progress import ProgressBar
    from sandbox.tasks.runner import (
        RunResult,
        _Imaging,
        end_loop,
        jsonable,
        live_begin,
        run_status,
        write_failed_metrics,
    )

    imaging = _Imaging(plant, scenario, out, shots, False)
    imaging.period_s = ens.period_s
    t_rel = ls.t_rel
    # the ticks a screenshot is taken on (run_loop's supervisor: t >= time - 1e-9)
    shot_ticks = sorted(
        {int(np.argmax(t_rel >= t - 1e-9)) for t in imaging.times if t_rel[-1] >= t - 1e-9}
    )
    n_ticks = ls.T - 1
    bar = ProgressBar(module.NAME, enabled=not quiet)
    interrupted = False
    written = 0

    def tick_at(k: int, ticks: int) -> Tick:
        """Tick ``k`` as run_loop's supervisor saw it, the world synced to ``ticks`` done."""
        ls.sync_clock(0, ticks)
        nm = ls.nm  # member 0's marbles: the first nm entries
        x = ls.cols.x_meas[k, :nm]
        res = ActuationResult(
            ActuatorCommand(float(ls.cols.cur[k, 0]), ()), bool(ls.cols.sat[k, 0]),
            np.full(nm, np.nan), "",
        )
        return Tick(k, float(t_rel[k]), Measurement(t_s=float(t_rel[k]), x_m=x),
                    ls.cols.xd[k, :nm], ls.fdes[k, :nm], res, [], plant)

    if live is not None:  # --live: the page's facts, frames from the plant's renderer
        live_begin(live, module, scenario, out, imaging)
    t_wall = clock()
    # each tick committed whole, and a chunk's rows written with the count of them
    guard = ls.guard = TickGuard()
    with (out / "log.csv").open("w", newline="") as fh, guard:
        try:
            while ls.done < ls.T and not ls.status[0]:
                end = min(ls.T, ls.done + CHUNK_TICKS)
                if shot_ticks and shot_ticks[0] < end:
                    end = shot_ticks[0] + 1
                ls.run(end)
                guard.hold()  # (a stop signal waits for the chunk's rows to be on disk)
                done = ls.ticks_of(0)
                start, written = written, done
                write_block(fh, ls.member_log(0, start, done), start == 0)
                guard.release()
                if live is not None and done > start:  # the page: these rows (and a frame)
                    live.on_block(done - start,
                                  lambda lists, a=start, b=done: ls.member_log(0, a, b, lists),
                                  lambda d=done: tick_at(d - 1, d))
                if shot_ticks and shot_ticks[0] == end - 1 and done == end:
                    imaging(tick_at(shot_ticks.pop(0), end))
                bar(min(ls.done, n_ticks) / max(n_ticks, 1))
        except KeyboardInterrupt:
            interrupted = True
            ls.cut_short()  # a tick the interrupt cut short is no row
            done = ls.ticks_of(0)
            if done > written:
                write_block(fh, ls.member_log(0, written, done), written == 0)
                written = done
            if live is not None and len(live.feed.rows) < written:  # the page: every row
                a = len(live.feed.rows)
                live.feed.push_block(written - a,
                                     lambda lists: ls.member_log(0, a, written, lists))
        finally:
            end_loop(live, bar, imaging)
    wall = clock() - t_wall
    events, _ = ls.finish()
    rows = ls.member_log(0, 0, written).dicts()
    err = ls.error_of(0)
    if err is not None:  # what run_scenario leaves when the loop raises
        write_failed_metrics(out, module, params, rows, scenario.controlled, err)
        raise err
    metrics = ens._result(0, ls.cols, written, events[0], wall, "", lean=True, ls=ls).metrics
    if interrupted:
        metrics.update(interrupted=True, stopped_by="interrupted", **run_status(True))
        if live is not None and live.feed.stop_reason:
            metrics["stopped_by"] = live.feed.stop_reason  # the page's Stop (a Ctrl-C)
    (out / "metrics.json").write_text(json.dumps(jsonable(metrics), indent=2))
    if plots and rows:
        from sandbox.plots import plot_run

        plot_run(rows, scenario.controlled, scenario.n_marbles, out, scenario.title, events[0])
    if interrupted:
        raise KeyboardInterrupt
    return RunResult(out, metrics, rows, events[0])
