"""``sandbox.run(...)``: a scenario or a protocol run from Python, its result in memory::

    r = sandbox.run("setup1", seed=0, set={"task.duration_s": 2.0})
    r.log["t_s"], r.log["x0_true_m"]          # numpy arrays, one per log column
    r.metrics["mae_mm"], r.events, r.params.marble.beta
    r.plot()                                  # position and set-point against time
    r.to_pandas()                             # when pandas is installed
    sandbox.run("carry", out="runs/c").render(18.0)   # the pool at 18 s (a kept folder)

The run goes through the same runner as ``sandbox run`` / ``sandbox protocol run`` (the same
bits). With ``out=None`` the runner's files go to a temporary folder that is removed when the
run ends (nothing is left on disk); with ``out`` they stay there.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


@dataclass
class Result:
    """A run's outcome in memory.

    Attributes
    ----------
    log : dict of str to numpy.ndarray
        The log's columns (``t_s``, ``x0_true_m``, ...), one value per tick; text columns
        (``reason``, ``events``) as object arrays.
    metrics : dict
        What ``metrics.json`` holds (for a protocol with ``protocol``: every step).
    params : Params
        Every resolved parameter.
    events : list of dict
        The plant's events (and a protocol's step events), ``t`` in s.
    out : pathlib.Path or None
        The run folder when ``out`` was given.
    """

    log: dict[str, np.ndarray]
    metrics: dict[str, Any]
    params: Any
    events: list[dict[str, Any]]
    out: Path | None = None
    title: str = ""
    steps: list[dict[str, Any]] = field(default_factory=list)

    def to_pandas(self) -> Any:
        """The log as a pandas DataFrame (needs pandas)."""
        try:
            import pandas as pd  # type: ignore[import-untyped]
        except ImportError:
            from sandbox.errors import ConfigError

            raise ConfigError("Result.to_pandas needs pandas: pip install pandas") from None
        return pd.DataFrame(self.log)

    def render(self, t_s: float, width_px: int = 1280, height_px: int = 360) -> np.ndarray:
        """The pool at the last tick at or before ``t_s`` (s), a BGR uint8 image, re-rendered
        from the run folder as ``sandbox view`` does; needs ``out`` (the folder kept)."""
        if self.out is None:
            from sandbox.errors import ConfigError

            raise ConfigError("Result.render needs the run folder: sandbox.run(..., out=DIR)")
        from sandbox.view.rundir import RunDir

        return RunDir(self.out).frame(t_s, width_px, height_px)

    def plot(self, ax: Any = None) -> Any:
        """Every marble's position and each set-point against time (cm); returns the axes."""
        from sandbox.plots import _plt

        if ax is None:
            _, ax = _plt().subplots(figsize=(9, 3.5))
        t = self.log["t_s"]
        i = 0
        while f"x{i}_true_m" in self.log:
            x = self.log[f"x{i}_true_m"]
            if not np.isfinite(x).any():
                x = self.log[f"x{i}_meas_m"]
            ax.plot(t, x * 100, label=f"marble {i}")
            if f"xd{i}_m" in self.log:
                ax.plot(t, self.log[f"xd{i}_m"] * 100, "--", lw=1, label=f"set-point {i}")
            i += 1
        for s in self.steps:
            if s.get("t_start_s") is not None:
                ax.axvline(s["t_start_s"], color="0.8", lw=0.8)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("x (cm)")
        ax.set_title(self.title)
        ax.legend(fontsize=7)
        return ax


def _columns(rows: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    if not rows:
        return {}
    out: dict[str, np.ndarray] = {}
    for k in rows[0]:
        vals = [r.get(k, math.nan) for r in rows]
        if all(isinstance(v, (int, float, bool, np.bool_)) for v in vals):
            out[k] = np.array(vals, dtype=float)
        else:
            out[k] = np.array(vals, dtype=object)
    return out


def run(what: Any, *, seed: int | None = None, set: dict[str, Any] | None = None,  # noqa: A002
        out: str | Path | None = None, preset: str | None = None) -> Result:
    """Run a scenario (its name or module) or a protocol (a ``.toml`` path or a
    :class:`~sandbox.protocol.Protocol`) and return its :class:`Result`.

    Parameters
    ----------
    what : str, module, Path or Protocol
        ``"setup1"``, ``"examples/protocols/carry_fig10.toml"``, ``Protocol(...)``.
    seed : int, optional
        The run's seed.
    set : dict, optional
        Parameter overrides (dotted keys, SI), as ``--set``.
    out : path, optional
        Keep the run folder there (a new or empty folder); None: nothing stays on disk.
    preset : str, optional
        A parameter preset (``"rig"``).
    """
    from sandbox.checks import fresh_run_dir, release_run_dir
    from sandbox.protocol import Protocol
    from sandbox.tasks.runner import _event_dict

    sets = dict(set or {})
    proto = None
    if isinstance(what, Protocol):
        proto = what
    elif isinstance(what, (str, Path)) and str(what).endswith(".toml"):
        proto = Protocol.load(what)
    tmp = None
    if out is None:
        tmp = Path(tempfile.mkdtemp(prefix="fm-sandbox-"))
        folder = tmp
    else:
        folder = fresh_run_dir(out, False)
    try:
        if proto is not None:
            from sandbox.protocol.runtime import protocol_params, run_protocol

            if preset is not None:
                proto.doc["preset"] = preset
            parsed = proto.check(sets)
            params = protocol_params(parsed, sets, seed)
            res = run_protocol(parsed, params, folder, plots=out is not None,
                               source=proto.source, document=proto.to_toml())
            title = f"Protocol {parsed.name}"
        else:
            from sandbox.checks import check_layout
            from sandbox.params import override
            from sandbox.tasks import get
            from sandbox.tasks.runner import resolve_params, run_scenario

            module = get(what) if isinstance(what, str) else what
            params = resolve_params(module, seed=seed, preset=preset)
            if sets:
                params = override(params, sets)
                check_layout(params)
            res = run_scenario(module, params, folder, plots=out is not None)
            title = module.NAME
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            release_run_dir(folder)
    m = res.metrics
    return Result(
        log=_columns(res.rows), metrics=m, params=params,
        events=[_event_dict(e) for e in res.events], out=None if tmp is not None else folder,
        title=title, steps=list((m.get("protocol") or {}).get("steps", [])),
    )
