"""``sandbox run NAME ...`` and the one run-folder session every run command shares.

:func:`run_in_folder` is the single definition of what a command does around a run that
writes a folder: SIGTERM/SIGHUP end it as Ctrl-C does (the loop's interruption path flushes
the buffered log and writes the metrics; the default action would lose up to a second of
log), Ctrl-C or a Stop from the viewer leaves the partial log and metrics and exits 130, the
live session is closed with the run's state, and the folder's lock is released. Wall clock
and printing live here, on the command-line side.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

from sandbox.checks import check_layout, fresh_run_dir, release_run_dir
from sandbox.errors import ConfigError, RunError, SandboxError

R = TypeVar("R")


def _raise_interrupt(signum: int, frame: Any) -> None:  # noqa: ARG001 - handler signature
    raise KeyboardInterrupt(signal.Signals(signum).name)


@contextlib.contextmanager
def stop_signals_as_interrupt() -> Iterator[None]:
    """SIGTERM and SIGHUP (a scheduler's time limit, a closed terminal) raise
    ``KeyboardInterrupt`` inside the block, as Ctrl-C does, so that what a run or a sweep has
    recorded is written as on Ctrl-C; the handlers before are restored after. Off the main
    thread (where handlers cannot be set) nothing changes."""
    stop = [getattr(signal, n) for n in ("SIGTERM", "SIGHUP") if hasattr(signal, n)]
    main = threading.current_thread() is threading.main_thread()
    old = {sig: signal.signal(sig, _raise_interrupt) for sig in stop if main}
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def runs_status(command: str, failed: list[str], n_runs: int, where: str) -> int:
    """The exit status of a command of many runs (README, "Exit status"): 0 when every run
    ran to its end, whatever it found (a lost marble, a failed protocol step: the
    experiment's result, in its summary); 1 when some raised (an error, not a result: its
    row says so, its folder keeps its partial log and failed metrics), after one line on
    stderr saying how many of ``n_runs``, the first of ``failed`` (each ``"run ID: error
    line"``) and ``where`` their rows are."""
    if not failed:
        return 0
    print(f"sandbox {command}: {len(failed)} of {n_runs} runs failed (the first: {failed[0]}); "
          f"{where}", file=sys.stderr)
    return 1


def out_folder(args: argparse.Namespace, default: Callable[[], Path]) -> Path:
    """The run folder of ``--out``/``--overwrite`` (checked, locked), else ``default()``."""
    if args.out:
        return fresh_run_dir(args.out, args.overwrite)
    if args.overwrite:
        raise ConfigError("--overwrite needs --out DIR (a default run folder is always new)")
    return default()


def run_in_folder(out: Path, session: Any, run: Callable[[], R]) -> R | None:
    """``run()`` with the stop signals handled; None when it was stopped (after saying so).

    Parameters
    ----------
    out : Path
        The run folder (its lock is released at the end, whatever happens).
    session : LiveSession or None
        The ``--live`` session (:func:`sandbox.cli.view.start_live`), closed with the state.
    run : callable
        The run itself; a ``KeyboardInterrupt`` from it means stopped.
    """
    state = "failed"
    try:
        with stop_signals_as_interrupt():
            r = run()
        state = "finished"
        return r
    except SandboxError:
        raise  # bad input met on the way (a NaN policy action): its own line, exit 2
    except Exception as e:  # noqa: BLE001 - a run that failed part way: one line, exit 1
        raise RunError(failed_run_line(e, out)) from None
    except KeyboardInterrupt:
        state = "stopped"
        viewer = session is not None and session.stopped_from_viewer
        who = "stopped from the viewer" if viewer else "interrupted"
        if (out / "log.csv").exists() and (out / "metrics.json").exists():
            print(f"{who}: partial log and metrics in {out}", file=sys.stderr)
        else:  # stopped while the run was being set up: say what the folder really holds
            held = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
            print(f"{who} before the run's first tick: no log or metrics in {out} (it holds "
                  f"{', '.join(held) or 'nothing'})", file=sys.stderr)
        return None
    finally:
        if session is not None:
            session.close(state, {"out": str(out)})
        release_run_dir(out)  # the folder's lock (the OS drops it too if this process dies)


def failed_run_line(err: BaseException, out: Path) -> str:
    """The one line a run that raised part way ends with: the error's line
    (:func:`sandbox.tasks.runner.error_line`, as ``metrics.json`` keeps it) and what its
    folder holds (the log up to the failure and the failed run's metrics, or nothing yet)."""
    import json

    from sandbox.tasks.runner import error_line

    where = f"no log or metrics in {out}"
    try:
        m = json.loads((out / "metrics.json").read_text())
        if m.get("status") == "failed":
            where = (f"partial log ({int(m.get('ticks', 0))} ticks, to t = "
                     f"{float(m.get('sim_s', 0.0)):.3f} s) and metrics in {out}")
        else:  # the loop ended; what came after it failed (a plot, a file)
            where = f"the run's log and metrics ({m.get('status')}) are in {out}"
    except (OSError, ValueError, TypeError, AttributeError):
        pass  # (no metrics.json: the run failed before its first tick)
    return f"{error_line(err)} ({where})"


def run_from_args(args: argparse.Namespace) -> int:
    """``sandbox run NAME ...``: resolve, run, print a summary."""
    from sandbox.cli.view import start_live  # --live/--pace (argparse only until used)
    from sandbox.control.policy import with_policy
    from sandbox.tasks import get
    from sandbox.tasks.runner import default_out_dir, parse_times, resolve_params, run_scenario

    module = with_policy(get(args.name), args.policy, args.policy_action, args.policy_obs,
                         args.policy_pixels)
    params = resolve_params(
        module, args.config, args.set, args.seed, args.duration, preset=args.preset,
        forces=args.force,
    )
    fps = params.camera.fps
    shots = parse_times(args.screenshots, round(params.task.duration_s * fps) / fps)  # last tick
    layout = check_layout(params)  # placement errors that move the channel's ends: one line
    if layout and not args.quiet:
        print(layout)
    session = start_live(args, name=module.NAME)  # port in use etc.: before the folder is made
    # every input is checked before the folder is made; a run folder never mixes two runs
    out = out_folder(args, lambda: default_out_dir(module.NAME))
    r = run_in_folder(out, session, lambda: run_scenario(
        module,
        params,
        out,
        screenshots_s=shots,
        video=args.video,
        plots=not args.no_plots,
        quiet=args.quiet,
        live=session.hook if session is not None else None,
    ))
    if r is None:
        return 130
    if not args.quiet:
        m = r.metrics
        acts = ", ".join(f"{k} {v['min']:.3g}..{v['max']:.3g}" for k, v in m["actuators"].items())
        cap = [e for e in m["events"] if e["kind"] == "captured"]
        # a capture first: the MAE of a run that lost its marble is not a tracking figure
        who = f"marble {cap[0]['id']} " if cap and "id" in cap[0] else ""
        lost = f"CAPTURED ({who}at t = {cap[0]['t']:.2f} s), " if cap else ""
        if cap and m.get("capture_expected"):  # a task that sends the marble to a magnet
            done = m.get("outcome_text") or str(m.get("outcome", "done")).upper()
            lost = f"{done} ({who}at the magnet from t = {cap[0]['t']:.2f} s, by design), "
        print(
            f"{module.NAME}: {lost}MAE {m['mae_mm']:.3f} mm, RMSE {m['rmse_mm']:.3f} mm, "
            f"max {m['max_error_mm']:.3f} mm, energy {m['energy_j']:.3g} J, {acts}, "
            f"saturated {m['saturated_fraction'] * 100:.1f} %, "
            f"{m['realtime_factor']:.1f}x real time (kernel: {m['kernel']})"
        )
        print(f"wrote {out}/ (log.csv, metrics.json, params.json, plots)")
    return 0
