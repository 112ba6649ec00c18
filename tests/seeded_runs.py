"""Seeded runs with the default parameters, made once per test session and shared.

The golden checksums (tests/world/test_golden.py), the paper's claims
(tests/tasks/test_reproduction.py) and the needle's default extract
(tests/world/test_world_needle.py) check the same seeded runs: each is run once here (as
``sandbox run NAME --seed S --no-plots``, in process) and read by all of them. Callers only
read the result (rows, metrics). The tests that read them are marked :data:`ON_ONE_WORKER`:
with pytest-xdist each worker has its own session, and a run read on both was made twice.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import pytest

_RUNS: dict[tuple[str, int, tuple[str, ...]], Any] = {}
#: the mark of a test (or module) that reads the seeded runs: all such tests on one xdist worker
ON_ONE_WORKER = pytest.mark.xdist_group("seeded_runs")
_FOLDER = tempfile.TemporaryDirectory(prefix="seeded-runs-")  # removed when the session ends


def seeded_run(name: str, seed: int = 0, sets: tuple[str, ...] = ()) -> Any:
    """The :class:`~sandbox.tasks.runner.RunResult` of scenario ``name`` at ``seed`` with
    the defaults and ``sets`` (``key=value``), made on the first call."""
    key = (name, int(seed), tuple(sets))
    if key not in _RUNS:
        from sandbox.tasks import get
        from sandbox.tasks.runner import resolve_params, run_scenario

        module = get(name)
        params = resolve_params(module, sets=list(sets), seed=seed)
        out = Path(_FOLDER.name) / f"{name}-{seed}-{len(_RUNS)}"
        _RUNS[key] = run_scenario(module, params, out, screenshots_s=(), plots=False,
                                  quiet=True)
    return _RUNS[key]
