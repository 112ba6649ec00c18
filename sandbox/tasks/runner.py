"""Run a scenario on a plant and write its outputs (log, metrics, params, plots, images).

Outputs in the run folder:

* ``params.json`` first (every resolved parameter: ``sandbox run NAME --config
  DIR/params.json`` reproduces the run bit for bit);
* ``log.csv``, one row per control tick, each a whole line in one write; Ctrl-C, SIGTERM,
  SIGHUP or an exception lose nothing (the buffer is written out on the way out); a run
  killed outright (SIGKILL, power) loses what was buffered: a simulated run flushes at least
  once a second of wall time (speed), the rig every row (:class:`~sandbox.control.loop.CsvLog`);
* ``metrics.json`` at the end, its top-level ``status`` saying how the run ended
  (``completed``; ``interrupted`` after Ctrl-C, with ``"interrupted": true``; ``failed`` with
  the exception's line in ``error`` when an exception ended it);
* ``position.png`` and ``actuators.png`` (the paper's panels b and c), screenshots
  ``screenshot_<t>s.png`` and, with ``--video``, ``video.mp4``.

This module is the command-line side of a run: it is the one place that reads the wall
clock (for ``wall_s`` and the progress bar).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sandbox.checks import (
    check_layout,
    screenshot_times,
    unique_run_dir,
)
from sandbox.control.loop import CsvLog, Tick, run_loop
from sandbox.control.metrics import (
    actuator_ranges,
    energy_from_rows,
    saturated_fraction,
    tracking,
)
from sandbox.control.plant import Plant, PlantEvent
from sandbox.errors import ConfigError
from sandbox.params import Params, load_file, override, params_document, parse_set
from sandbox.tasks.progress import ProgressBar
from sandbox.tasks.registry import ScenarioModule


def resolve_params(
    module: ScenarioModule,
    config: str | None = None,
    sets=(),
    seed: int | None = None,
    duration_s: float | None = None,
    preset: str | None = None,
    forces=(),
) -> Params:
    """The scenario's defaults, then the preset (:mod:`sandbox.presets`), the config file,
    ``--force``, ``--set``, ``--seed``, ``--duration``; the forces' own parameters checked and
    filled (:func:`sandbox.world.forces.resolve_config`, what ``params.json`` records)."""
    from sandbox.world.forces import resolve_config, with_cli_forces

    params = module.default_params()
    if preset:
        from sandbox.presets import load as load_preset

        params = override(params, load_preset(preset))
    if config:
        flat = load_file(config)
        scen = flat.pop("__scenario", None)
        if scen is not None and scen != module.NAME:
            raise ConfigError(f"config {config}: written by scenario {scen!r}, not {module.NAME!r}")
        params = override(params, {k: v for k, v in flat.items() if not k.startswith("__")})
    params = with_cli_forces(params, forces)
    if sets:
        params = override(params, dict(parse_set(s) for s in sets))
    if seed is not None:
        params = override(params, {"sim.seed": seed})
    if duration_s is not None:
        params = override(params, {"task.duration_s": duration_s})
    params = resolve_config(params)
    check_layout(params)  # no magnet or housing inside the channel
    check_camera_keys(params, [parse_set(s)[0] for s in sets], "--set")
    return params


#: The camera keys only the rendered camera reads (``camera.model = rendered``: the world
#: renders each frame and the rig's tracker measures it); the ideal camera ignores them.
RENDERED_ONLY = ("image_width_px", "image_height_px", "image_noise_std", "optics_blur_px",
                 "exposure_s", "jitter_std_s", "drop_prob")


def check_camera_keys(params: Params, keys: Sequence[str], option: str) -> None:
    """Refuse a key the user gave (``keys``: ``--set`` and the like, not a config file, which
    may be an old run's ``params.json`` holding every key) that the run's camera would ignore:
    one line, exit 2, instead of a run that silently lacks the effect asked for.

    Raises
    ------
    ConfigError
        For ``camera.drop_prob``, ``exposure_s``, ``jitter_std_s`` or an ``image_*`` key
        given while ``camera.model`` is ``ideal``.
    """
    if params.camera.model != "ideal":
        return
    bad = [k for k in keys if k.startswith("camera.") and k[7:] in RENDERED_ONLY]
    if bad:
        raise ConfigError(f"{option} {bad[0]}: only the rendered camera uses it "
                          "(camera.model = ideal ignores it); add --set camera.model=rendered "
                          "or the rig preset (--preset rig)")


@dataclass
class RunResult:
    """What :func:`run_scenario` returns."""

    out_dir: Path
    metrics: dict[str, Any]
    rows: list[dict[str, Any]]
    events: list[PlantEvent]


def _event_dict(e: PlantEvent) -> dict[str, Any]:
    d: dict[str, Any] = {"t": float(e.t_s), "kind": e.kind}
    for k, v in (e.data or {}).items():
        # marble ids (a tuple) become a JSON list; other non-scalars their text
        d[k] = (jsonable(list(v)) if isinstance(v, (tuple, list))
                else v if isinstance(v, (int, float, str, bool)) or v is None else str(v))
    return d


def jsonable(x: Any) -> Any:
    """JSON-safe copy: numpy scalars to Python, non-finite floats to None."""
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if hasattr(x, "item"):
        return jsonable(x.item())
    return x


def error_line(err: BaseException) -> str:
    """The one line ``metrics.json`` keeps of the exception that ended a run: a
    :class:`~sandbox.errors.SandboxError`'s own message, any other exception's type and the
    first line of its message (``ValueError: policy output is NaN``)."""
    from sandbox.errors import SandboxError

    text = str(err).strip()
    first = " ".join(text.splitlines()[0].split()) if text else ""
    if isinstance(err, SandboxError):
        return first or type(err).__name__
    return f"{type(err).__name__}: {first}" if first else type(err).__name__


def run_status(interrupted: bool) -> dict[str, Any]:
    """The top-level ``status`` and ``error`` of a run whose loop returned (not raised)."""
    return {"status": "interrupted" if interrupted else "completed", "error": None}


def failed_metrics(name: str, seed: int, rows: Any, controlled: Any,
                   err: BaseException) -> dict[str, Any]:
    """The metrics of a run whose loop raised: status, the error's line (:func:`error_line`)
    and the tracking figures of the rows logged so far (``rows``: run_loop's dicts, or the
    log's columns, as :mod:`sandbox.control.metrics` takes them). One definition for a run
    alone and a failed ensemble member (:meth:`sandbox.ensemble.Ensemble.run`)."""
    from sandbox.control.metrics import column

    t = column(rows, "t_s")
    return {
        "scenario": name,
        "seed": seed,
        "status": "failed",
        "error": error_line(err),
        "interrupted": False,
        "ticks": int(t.size),
        "sim_s": float(t[-1]) if t.size else 0.0,
        **tracking(rows, controlled)[0],
    }


def write_failed_metrics(out: Path, module: ScenarioModule, params: Params,
                         rows: list[dict[str, Any]], controlled: Any, err: BaseException) -> None:
    """The ``metrics.json`` a run leaves when its loop raised (:func:`failed_metrics`; the
    log is already on disk)."""
    partial = failed_metrics(module.NAME, params.sim.seed, rows, controlled, err)
    (out / "metrics.json").write_text(json.dumps(jsonable(partial), indent=2))


def live_begin(live: Any, module: ScenarioModule, scenario: Any, out: Path,
               imaging: _Imaging) -> None:
    """``--live``: the run's facts for the page, its frames from the plant's renderer unless
    the hook has a framer (the rig's camera), and the feed's start (Stop accepted from now)."""
    live.feed.scenario, live.feed.n_marbles = module.NAME, scenario.n_marbles
    live.feed.controlled = list(scenario.controlled)
    live.feed.run_dir = out  # params.json is there: the page re-renders past frames
    live.feed.unpaced = not live.realtime  # its page gets fewer rows messages
    if live.framer is None and imaging.render is not None:
        live.framer = imaging._frame
        # OpenCV's first draws (arrows, text) and the cached background now, not mid-run
        imaging.render({"x_d_m": {}, "forces": True, "text": True})
    live.begin()
    live.feed.start()


def end_loop(live: Any, bar: Any, imaging: _Imaging) -> None:
    """Either loop's end (its ``finally``): with ``--live``, a Stop from the page is refused
    from now and a run without ``--pace`` shows the page its last tick; then the progress bar
    and the screenshots/video are closed."""
    if live is not None:
        live.feed.state = "stopping" if live.feed.stop_reason else "writing"
        live.end_frame()
    bar.close()
    imaging.close()


def _renderer(plant: Plant) -> Callable[[dict[str, Any]], np.ndarray] | None:
    """A function ``overlays -> BGR image`` for the plant, or None if it cannot draw itself."""
    sim = plant.simulated
    if sim is None:
        return None
    return lambda ov: sim.render(overlays=ov)


class _Imaging:
    """Screenshots at given times and video frames, rendered from the plant if it can."""

    def __init__(self, plant, scenario, out_dir: Path, times_s, video: bool):
        self.plant, self.scenario, self.out_dir = plant, scenario, out_dir
        self.times = sorted(float(t) for t in times_s)
        self.render = _renderer(plant)
        self.video = video and self.render is not None
        self.writer: Any = None  # cv2.VideoWriter once the first frame is drawn
        self.written: list[Path] = []

    def _frame(self, tick: Tick) -> np.ndarray:
        x_d = {int(i): float(x) for i, x in zip(self.scenario.controlled, tick.x_d_m, strict=False)}
        draw = _renderer(tick.plant)  # the tick's plant: what the supervisor saw
        assert draw is not None  # only called when the plant can draw itself
        return draw({"x_d_m": x_d, "forces": True, "text": True})

    def __call__(self, tick: Tick) -> None:
        if self.render is None:
            return
        img = None
        while self.times and tick.t_s >= self.times[0] - 1e-9:
            t = self.times.pop(0)
            img = self._frame(tick) if img is None else img
            import cv2

            p = self.out_dir / f"screenshot_{t:g}s.png"
            cv2.imwrite(str(p), img)
            self.written.append(p)
        if self.video:
            img = self._frame(tick) if img is None else img
            if self.writer is None:
                import cv2

                h, w = img.shape[:2]
                fps = 1.0 / max(self.period_s, 1e-6)
                fourcc = cv2.VideoWriter_fourcc(*"mp4v")  # type: ignore[attr-defined]
                self.writer = cv2.VideoWriter(str(self.out_dir / "video.mp4"), fourcc, fps, (w, h))
            self.writer.write(img)

    period_s = 1 / 30

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()
            self.written.append(self.out_dir / "video.mp4")


def run_scenario(
    module: ScenarioModule,
    params: Params,
    out_dir: str | Path,
    *,
    plant: Plant | None = None,
    screenshots_s=None,
    video: bool = False,
    plots: bool = True,
    quiet: bool = True,
    clock=time.perf_counter,
    live: Any = None,
    lean: bool = True,
) -> RunResult:
    """Run ``module``'s scenario with ``params`` on ``plant`` (default: its simulated world).

    Returns the metrics (also written to ``metrics.json``) and the log rows. ``live`` (a
    :class:`sandbox.view.live.LiveHook`, ``--live``) gets every row and, while a page
    watches, frames; None changes nothing. ``lean`` (issue 15): a simulated Setup 1 closed
    loop without ``live`` or ``video`` runs on the ensemble's lean loop in C
    (:mod:`sandbox.tasks.lean`, the same bytes in every output); False: always
    :func:`~sandbox.control.loop.run_loop`.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "params.json").write_text(json.dumps(params_document(params, module.NAME), indent=2))
    if plant is None:
        plant = module.make_world(params)
    scenario = module.build(params)
    period = 1.0 / params.camera.fps
    shots = scenario.screenshots_s if screenshots_s is None else tuple(screenshots_s)
    # --live without --pace takes the lean loop too: the page gets its rows a chunk at a time
    lean_live = live is None or (live.pace is None and live.recorder is None)
    if lean and lean_live and not video:  # issue 15: the whole loop in C when it can
        from sandbox.tasks.lean import run_lean

        r = run_lean(module, params, out, plant, scenario, shots, plots, quiet, clock, live)
        if r is not None:
            return r
    imaging = _Imaging(plant, scenario, out, shots, video)
    imaging.period_s = period
    task_sup = scenario.supervisor
    if live is not None:
        live_begin(live, module, scenario, out, imaging)

    def supervisor(tick: Tick):
        res = task_sup(tick) if task_sup is not None else None
        if res is not None:
            tick.result = res
        imaging(tick)
        if live is not None:
            live.on_tick(tick)
        return res

    bar = ProgressBar(module.NAME, enabled=not quiet)
    t_wall = clock()
    sink_rows: list[dict[str, Any]] = []
    with (out / "log.csv").open("w", newline="") as fh:
        # a plant on a wall clock (the rig, 30 rows a second) writes every row; a simulated
        # one, many times faster than real time, a write of whole rows once a second
        log = CsvLog(fh, flush_s=0.0 if plant.simulated is None else 1.0)

        def sink(row: dict[str, Any]) -> None:
            sink_rows.append(row)
            log(row)
            if live is not None:
                live.on_row(row)

        try:
            res = run_loop(
                plant,
                scenario.controller,
                scenario.actuation_map,
                scenario.trajectories,
                duration_s=scenario.duration_s,
                period_s=period,
                controlled=scenario.controlled,
                sink=sink,
                supervisor=supervisor,
                progress=bar,
                stop=scenario.stop,
            )
        except Exception as e:
            log.flush()
            if live is not None:
                live.feed.state = "writing"
            write_failed_metrics(out, module, params, sink_rows, scenario.controlled, e)
            raise
        finally:
            try:
                log.flush()  # every row formatted so far, before the file is closed
            finally:
                end_loop(live, bar, imaging)
    wall = clock() - t_wall
    rows = res.rows
    summary, per = tracking(rows, scenario.controlled)
    sim = plant.simulated
    if sim is not None:
        energy = dict(sim.energy_j())
    else:
        energy = energy_from_rows(
            rows,
            params.coil.resistance_ohm,
            params.magnets.servo_hold_w,
            params.magnets.servo_move_j_per_deg,
        )
    sim_s = float(rows[-1]["t_s"]) if rows else 0.0
    metrics: dict[str, Any] = {
        "scenario": module.NAME,
        "seed": params.sim.seed,
        **summary,
        "marbles": per,
        "energy_j": energy.get("total", float("nan")),
        "energy_by_actuator_j": {k: v for k, v in energy.items() if k != "total"},
        "actuators": actuator_ranges(rows),
        "saturated_fraction": saturated_fraction(rows),
        "events": [_event_dict(e) for e in res.events],
        "sim_s": sim_s,
        "wall_s": wall,
        "realtime_factor": sim_s / wall if wall > 0 else float("inf"),
        # who did the per-step arithmetic ("c" or "python", same bits): wall_s depends on it
        "kernel": sim.kernel if sim is not None else "rig",
        "captured": any(e.kind == "captured" for e in res.events),
        "interrupted": res.interrupted,
        "stopped_by": res.stopped_by,
        **run_status(res.interrupted),
    }
    if live is not None and res.interrupted and live.feed.stop_reason:
        metrics["stopped_by"] = live.feed.stop_reason  # the page's Stop (a Ctrl-C)
    if res.skipped_ticks:  # a plant on a wall clock (the rig) fell a period behind
        metrics["skipped_ticks"] = res.skipped_ticks
    if scenario.metrics is not None:
        metrics.update(scenario.metrics(rows, res.events, plant))
    (out / "metrics.json").write_text(json.dumps(jsonable(metrics), indent=2))
    if plots and rows:
        from sandbox.plots import plot_run

        plot_run(rows, scenario.controlled, scenario.n_marbles, out, scenario.title, res.events)
    if res.interrupted:
        raise KeyboardInterrupt
    return RunResult(out, metrics, rows, res.events)


def default_out_dir(name: str) -> Path:
    """A new folder ``runs/NAME-<timestamp>[-k]/``, created here so no other run can take it
    (its lock held by this process: :func:`sandbox.checks.lock_run_dir`).

    Two runs started in the same second get different folders (see
    :func:`sandbox.checks.unique_run_dir`); wall clock: this is the command-line side.
    """
    return unique_run_dir(name)


def parse_times(spec: str | None, duration_s: float = math.inf) -> tuple[float, ...] | None:
    """``"10,18,35"`` -> (10.0, 18.0, 35.0); ConfigError on junk, negative or late times."""
    return screenshot_times(spec, duration_s)
