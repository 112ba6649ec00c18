"""A run directory read back for the viewer: plot series, events, metrics, pool frames.

A run directory is what :func:`sandbox.tasks.runner.run_scenario` (``sandbox run``) or
``sandbox hw run`` wrote: ``params.json``, ``log.csv`` (one row per control tick) and
``metrics.json`` (missing or partial when the run was cut short); a protocol run
(``sandbox protocol``) also ``plan.json`` (:func:`read_plan`; docs/viewer.md has its schema).

Pool frames at any time are re-rendered from the log and the parameters with the same
renderer as the run's screenshots (:func:`sandbox.world.render.render`): the scenario's world
is built from ``params.json`` for its geometry, magnets and marble sizes, then each frame
draws the marbles at the logged x (true x in simulation, the tracked x on the rig) on the
channel's axis (the log has no y) and the magnets at their logged angles. A rig run that
saved camera frames (``frames/<t_s>.jpg``) is shown with those instead.
"""

from __future__ import annotations

import bisect
import csv
import json
import math
import threading
from collections.abc import Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from sandbox.control.metrics import cell_float
from sandbox.errors import ConfigError

STRING_COLUMNS = ("reason", "events")
"""Log columns that are text, not numbers."""

PLAN_FILE = "plan.json"
"""A protocol run's plan in its folder (docs/viewer.md, "A protocol run's plan")."""

STEP_EVENTS = ("step_started", "step_done", "step_failed")
"""A protocol's per-step events (in ``metrics.json`` with the step's ``index``)."""


def _finite(v: Any, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ValueError(f"{what}: expected a finite number in s or m, got {v!r}")
    return float(v)


def read_plan(folder: str | Path) -> tuple[dict[str, Any] | None, str]:
    """A protocol run's ``plan.json``, checked against the schema of docs/viewer.md.

    Returns ``(plan, "")``; ``(None, "")`` when the folder has no plan (an ordinary run);
    ``(None, why)`` when the file is there but unreadable or not the schema (the page says
    why and shows the rest of the run). The plan returned has its steps in time order and
    every number as a float::

        {"steps": [{"index": int, "kind": str, "marbles": [str], "start_s": s, "end_s": s}],
         "marbles": {"<id>": {"t_s": [s...], "x_m": [m...]}}}
    """
    from sandbox.errors import parse_tree, read_text_file

    path = Path(folder) / PLAN_FILE
    if not path.exists():
        return None, ""
    try:
        raw = parse_tree(read_text_file(path, PLAN_FILE), "json", PLAN_FILE)
        if not isinstance(raw, dict) or not isinstance(raw.get("steps"), list):
            raise ValueError("expected an object with a list 'steps'")
        steps = []
        for j, st in enumerate(raw["steps"]):
            if not isinstance(st, dict):
                raise ValueError(f"steps[{j}]: expected an object")
            idx = st.get("index", j)
            if isinstance(idx, bool) or not isinstance(idx, int):
                raise ValueError(f"steps[{j}].index: expected an integer, got {idx!r}")
            marbles = st.get("marbles", [])
            if not isinstance(marbles, list):
                raise ValueError(f"steps[{j}].marbles: expected a list of marble ids")
            a = _finite(st.get("start_s"), f"steps[{j}].start_s")
            b = _finite(st.get("end_s"), f"steps[{j}].end_s")
            if b < a:
                raise ValueError(f"steps[{j}]: end_s {b} s is before start_s {a} s")
            steps.append({"index": idx, "kind": str(st.get("kind", "")),
                          "marbles": [str(m) for m in marbles], "start_s": a, "end_s": b})
        steps.sort(key=lambda st: (st["start_s"], st["index"]))
        marbles_out: dict[str, dict[str, list[float]]] = {}
        for mid, tr in (raw.get("marbles") or {}).items():
            if not isinstance(tr, dict):
                raise ValueError(f"marbles.{mid}: expected an object with t_s and x_m")
            ts, xs = tr.get("t_s", []), tr.get("x_m", [])
            if not isinstance(ts, list) or not isinstance(xs, list) or len(ts) != len(xs):
                raise ValueError(f"marbles.{mid}: t_s and x_m must be lists of one length")
            marbles_out[str(mid)] = {"t_s": [_finite(v, f"marbles.{mid}.t_s") for v in ts],
                                     "x_m": [_finite(v, f"marbles.{mid}.x_m") for v in xs]}
    except ConfigError as exc:
        return None, str(exc)
    except (ValueError, AttributeError, TypeError) as exc:
        return None, f"{PLAN_FILE}: {exc}"
    return {"steps": steps, "marbles": marbles_out}, ""


def _json_num(v: float) -> float | None:
    return v if math.isfinite(v) else None


class _LoggedPool:
    """What :func:`render` reads of a world, from one log row over the template world.

    Delegates the static parts (``geometry()``, ``params``, ``magnet_positions_m``,
    ``half_width_m``) to the template; the moving parts come from the row.
    """

    def __init__(self, world: Any, template_state: dict[str, Any], row: dict[str, float],
                 x_m: np.ndarray, angles_deg: list[float]):
        self._world = world
        self._row = row
        keep = np.isfinite(x_m)
        st = dict(template_state)
        st["id"] = np.asarray(template_state["id"])[keep]
        st["kind"] = [k for k, ok in zip(template_state["kind"], keep, strict=True) if ok]
        st["radius_m"] = np.asarray(template_state["radius_m"])[keep]
        st["x_m"] = x_m[keep]
        st["y_m"] = np.zeros(int(keep.sum()))
        st["t_s"] = row["t_s"]
        self._state = st
        self.actuators = SimpleNamespace(angles_deg=list(angles_deg))
        self.t_s = row["t_s"]

    def __getattr__(self, name: str) -> Any:
        return getattr(self._world, name)

    def state(self) -> dict[str, Any]:
        return self._state

    def actuator_state(self) -> dict[str, float]:
        out = {"coil_current_a": self._row.get("act_coil_current_a", 0.0)}
        for k, a in enumerate(self.actuators.angles_deg):
            out[f"magnet{k + 1}_angle_deg"] = a
        return out

    def forces(self) -> dict[str, np.ndarray]:
        return {}


class RunDir:
    """One run directory, loaded.

    Parameters
    ----------
    path : str or Path
        The folder. :class:`ConfigError` (one line) when it is not a run directory.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        where = f"{path}"
        if not self.path.is_dir():
            raise ConfigError(f"run directory {where}: not a folder")
        missing = [f for f in ("params.json", "log.csv") if not (self.path / f).is_file()]
        if missing:
            raise ConfigError(
                f"run directory {where}: not a run directory (no {' or '.join(missing)})"
            )
        from sandbox.errors import parse_tree, read_text_file

        try:  # regular files of bounded size, depth and digits (a FIFO would block)
            pj = parse_tree(read_text_file(self.path / "params.json", "params.json"), "json",
                            "params.json")
            self.scenario = str(pj["scenario"])
        except (ConfigError, KeyError, TypeError):
            raise ConfigError(f"run directory {where}: params.json is not a run's") from None
        try:
            self.metrics: dict[str, Any] = parse_tree(
                read_text_file(self.path / "metrics.json", "metrics.json"), "json", "metrics.json")
        except ConfigError:
            self.metrics = {}
        if not isinstance(self.metrics, dict):
            self.metrics = {}
        self.columns, self.data, self.text = self._read_log()
        self.t_s = self.data.get("t_s", np.zeros(0))
        self.name = self.path.name
        self._module: Any = None
        self._params: Any = None
        self._world: Any = None
        self._template: dict[str, Any] | None = None
        self._frames = self._recorded_frames()
        self.plan, self.plan_problem = read_plan(self.path)

    # ------------------------------------------------------------ log
    def _read_log(self) -> tuple[list[str], dict[str, np.ndarray], dict[str, list[str]]]:
        try:
            with (self.path / "log.csv").open(newline="") as fh:
                reader = csv.reader(fh)
                header = next(reader, None)
                rows = [r for r in reader if header is not None and len(r) == len(header)]
        except OSError as exc:
            raise ConfigError(f"run directory {self.path}: log.csv: {exc.strerror}") from None
        if not header or "t_s" not in header:
            raise ConfigError(f"run directory {self.path}: log.csv has no t_s column")
        data: dict[str, np.ndarray] = {}
        text: dict[str, list[str]] = {}
        cols = list(zip(*rows, strict=True)) if rows else [() for _ in header]
        for name, col in zip(header, cols, strict=True):
            if name in STRING_COLUMNS:
                text[name] = list(col)
            else:
                data[name] = np.array([cell_float(v) for v in col], float)
        return header, data, text

    @property
    def n_marbles(self) -> int:
        """Marbles in the log (``x<i>_meas_m`` columns)."""
        return sum(1 for c in self.columns if c.endswith("_meas_m"))

    @property
    def controlled(self) -> list[int]:
        """Controlled marbles (those with a desired position)."""
        return [int(c[2:-2]) for c in self.columns if c.startswith("xd") and c.endswith("_m")]

    @property
    def is_rig(self) -> bool:
        """True for a run of ``sandbox hw run`` (its metrics have a hardware section)."""
        return "hardware" in self.metrics or (self.path / "camera_calibration.json").is_file()

    # ------------------------------------------------------------ for the page
    def series(self) -> dict[str, list[float | None]]:
        """Every numeric log column as a list (NaN as null), SI units as in the names."""
        return {k: [_json_num(float(v)) for v in a] for k, a in self.data.items()}

    def events(self) -> list[dict[str, Any]]:
        """What happened, in time order: ``{"t": s, "kind": ..., "detail": ...}``.

        World events (attach, detach, penetrate, captured...) from ``metrics.json`` or, for
        a cut-short run, the log's ``events`` column; a ``safe stop`` where the loop sent the
        safe command for missing frames, and at the end of a stopped run.
        """
        out: list[dict[str, Any]] = []
        mev = self.metrics.get("events")
        if isinstance(mev, list):
            for e in mev:
                detail = ", ".join(f"{k}={v}" for k, v in e.items() if k not in ("t", "kind"))
                ev = {"t": float(e["t"]), "kind": str(e["kind"]), "detail": detail}
                step = e.get("index", e.get("step"))
                if ev["kind"] in STEP_EVENTS and isinstance(step, int):
                    ev["step"] = step  # the plan's step index (the page's current step)
                out.append(ev)
        else:
            for t, cell in zip(self.t_s.tolist(), self.text.get("events", []), strict=False):
                for kind in filter(None, cell.split(";")):
                    out.append({"t": t, "kind": kind, "detail": ""})
        prev = ""
        for t, reason in zip(self.t_s.tolist(), self.text.get("reason", []), strict=False):
            if reason == "no_frames" and prev != "no_frames":
                out.append({"t": t, "kind": "safe stop", "detail": "no frames: safe command"})
            prev = reason
        stopped = self.metrics.get("stopped_by") or ""
        hw = self.metrics.get("hardware") or {}
        if self.t_s.size and (stopped or hw or self.metrics.get("interrupted")):
            t_end = float(self.t_s[-1])
            if hw:
                why = hw.get("exit_reason") or stopped
                zero = "coils zeroed" if hw.get("zero_sent") else "zeroing not confirmed"
                out.append({"t": t_end, "kind": "safe stop", "detail": f"{why}; {zero}"})
            elif stopped:
                out.append({"t": t_end, "kind": "stop", "detail": stopped})
        out.sort(key=lambda e: e["t"])
        return out

    def summary(self) -> dict[str, Any]:
        """Name, scenario, columns, marbles and the metrics (JSON-safe)."""
        from sandbox.tasks.runner import jsonable

        return {
            "name": self.name,
            "path": str(self.path),
            "scenario": self.scenario,
            "rig": self.is_rig,
            "n_marbles": self.n_marbles,
            "controlled": self.controlled,
            "t_end_s": float(self.t_s[-1]) if self.t_s.size else 0.0,
            "n_ticks": int(self.t_s.size),
            "metrics": jsonable(self.metrics),
            "recorded_frames": bool(self._frames),
        }

    # ------------------------------------------------------------ frames
    def _recorded_frames(self) -> list[tuple[float, Path]]:
        d = self.path / "frames"
        if not d.is_dir():
            return []
        out = []
        for p in d.glob("*.jpg"):
            try:
                out.append((float(p.stem), p))
            except ValueError:
                continue
        return sorted(out)

    def _template_world(self) -> tuple[Any, dict[str, Any]]:
        if self._world is None:
            from sandbox.tasks import get
            from sandbox.tasks.runner import resolve_params

            if self.scenario == "protocol":  # a protocol's run: its world from protocol.toml
                from sandbox.protocol.runtime import run_dir_module

                self._module, self._params = run_dir_module(self.path)
            else:
                self._module = get(self.scenario)
                self._params = resolve_params(self._module, str(self.path / "params.json"))
            self._world = self._module.make_world(self._params)
            self._template = self._world.state()
        assert self._template is not None
        return self._world, self._template

    def index_at(self, t_s: float) -> int:
        """The last tick at or before ``t_s`` (the first tick before the run's start)."""
        if not self.t_s.size:
            raise ConfigError(f"run directory {self.path}: the log has no rows")
        k = bisect.bisect_right(self.t_s.tolist(), float(t_s) + 1e-9) - 1
        return min(max(k, 0), self.t_s.size - 1)

    def frame(self, t_s: float, width_px: int = 1280, height_px: int = 360) -> np.ndarray:
        """The pool at the last tick at or before ``t_s``: a BGR uint8 ``(H, W, 3)`` image.

        A recorded camera frame when the run saved them, else re-rendered from the log.
        """
        import cv2

        if self._frames:
            ts = [t for t, _ in self._frames]
            j = max(0, bisect.bisect_right(ts, float(t_s) + 1e-9) - 1)
            img = cv2.imread(str(self._frames[j][1]))
            if img is not None:
                return img
        k = self.index_at(t_s)
        return self._render_row({c: float(a[k]) for c, a in self.data.items()}, width_px,
                                height_px)

    def _render_row(self, row: dict[str, float], width_px: int = 1280,
                    height_px: int = 360) -> np.ndarray:
        """The pool drawn from one log row (numeric columns, SI units)."""
        from sandbox.world.render import render

        world, tmpl = self._template_world()
        n = len(tmpl["id"])
        x = np.full(n, np.nan)
        for i in range(n):
            xt = row.get(f"x{i}_true_m", math.nan)
            x[i] = xt if math.isfinite(xt) else row.get(f"x{i}_meas_m", math.nan)
        held = list(world.actuators.angles_deg)  # magnets the log does not move
        angles = []
        for j in range(len(world.magnet_positions_m)):
            a = row.get(f"act_magnet{j + 1}_angle_deg", math.nan)
            angles.append(a if math.isfinite(a) else (held[j] if j < len(held) else 90.0))
        pool = _LoggedPool(world, tmpl, row, x, angles)
        xd = {i: row[f"xd{i}_m"] for i in self.controlled if f"xd{i}_m" in row}
        return render(pool, width_px, height_px, overlays={"x_d_m": xd, "text": True})

    def frame_png(self, t_s: float) -> bytes:
        """:meth:`frame` as PNG bytes."""
        import cv2

        ok, buf = cv2.imencode(".png", self.frame(t_s))
        if not ok:  # pragma: no cover - OpenCV always encodes a uint8 image
            raise RuntimeError("PNG encoding failed")
        return buf.tobytes()


class LiveRun(RunDir):
    """A run that is still going, for scrubbing back in the live page: ``params.json`` from its
    folder, the rows from the live feed's list (appended by the loop thread, read here).

    :meth:`frame_png_at` draws the pool at a time from the row logged then, as
    :meth:`RunDir.frame` does from ``log.csv`` (the same drawing, tested for parity).

    Parameters
    ----------
    path : Path
        The run's folder (``params.json`` is written before the first tick).
    rows : list of dict
        The feed's rows (``t_s``, SI columns as in ``log.csv``); only read, never copied whole.
    """

    def __init__(self, path: str | Path, rows: Sequence[dict[str, Any]]):
        self.path = Path(path)
        try:
            pj = json.loads((self.path / "params.json").read_text())
            self.scenario = str(pj["scenario"])
        except (OSError, ValueError, KeyError, TypeError):
            raise ConfigError(f"run directory {path}: params.json is not a run's") from None
        self.metrics = {}
        self._rows = rows
        self._t: list[float] = []
        self.columns = [c for c in rows[0]] if rows else []
        self.data, self.text = {}, {}
        self.t_s = np.zeros(0)
        self.name = self.path.name
        self._module = self._params = self._world = None
        self._template = None
        self._frames = []
        self._lock = threading.Lock()  # the server's worker threads may ask at once

    def _index(self, t_s: float) -> int:
        rows, ts = self._rows, self._t
        for r in rows[len(ts):len(rows)]:  # the rows logged since the last call
            ts.append(float(r["t_s"]))
        if not ts:
            raise ConfigError(f"run directory {self.path}: no rows yet")
        return min(max(bisect.bisect_right(ts, float(t_s) + 1e-9) - 1, 0), len(ts) - 1)

    def row_at(self, t_s: float) -> dict[str, float]:
        """The numeric columns of the last row at or before ``t_s``."""
        r = self._rows[self._index(t_s)]
        out = {}
        for c, v in r.items():
            if c in STRING_COLUMNS:
                continue
            try:
                out[c] = float(v)
            except (TypeError, ValueError):
                out[c] = math.nan
        return out

    def frame_png_at(self, t_s: float) -> tuple[bytes, float]:
        """The pool at the last row at or before ``t_s``: PNG bytes and that row's time, s."""
        import cv2

        with self._lock:
            row = self.row_at(t_s)
            img = self._render_row(row)
        ok, buf = cv2.imencode(".png", img)
        if not ok:  # pragma: no cover - OpenCV always encodes a uint8 image
            raise RuntimeError("PNG encoding failed")
        return buf.tobytes(), row["t_s"]
