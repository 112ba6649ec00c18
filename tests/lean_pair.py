"""One scenario run twice, on the lean loop and on run_loop's path, each into its own folder,
and the two folders compared (the lean loop's byte-for-byte tests). tests/ is on sys.path
(tests/conftest.py)."""

from __future__ import annotations

import json

from sandbox.tasks.runner import run_scenario

#: metrics.json's keys of the machine (``wall_s``, ``realtime_factor``) and of the path taken
MACHINE = ("wall_s", "realtime_factor", "kernel")


def lean_and_loop(tmp_path, module, params, shots=(), plots=False):
    """``{True: (metrics, folder) on the lean loop, False: the same on run_loop's path}``."""
    out = {}
    for lean in (True, False):
        d = tmp_path / ("lean" if lean else "loop")
        out[lean] = (run_scenario(module, params, d, plots=plots, screenshots_s=shots,
                                  lean=lean), d)
    return out


def same_metrics(dl, dr) -> dict:
    """Assert that the folders' ``metrics.json`` are equal, keys in the same order at every
    level, but for :data:`MACHINE`; returns the lean folder's (without those keys)."""
    ml, mr = (json.loads((d / "metrics.json").read_text()) for d in (dl, dr))
    for k in MACHINE:
        ml.pop(k), mr.pop(k)
    assert ml == mr and json.dumps(ml) == json.dumps(mr)
    return ml


def same_folders(dl, dr) -> dict:
    """Assert that the folders hold the same files, each with the same bytes but
    ``metrics.json`` (:func:`same_metrics`); returns the lean folder's metrics."""
    names = sorted(f.name for f in dr.iterdir())
    assert sorted(f.name for f in dl.iterdir()) == names
    for name in names:
        if name != "metrics.json":
            assert (dl / name).read_bytes() == (dr / name).read_bytes(), name
    return same_metrics(dl, dr)
