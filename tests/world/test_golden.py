"""Golden checksums: every scenario's true positions and actual actuator values, bit for bit.

A refactor of the world, the loop or the runner must not move a trajectory. This test runs
all eight scenarios at two seeds (``sandbox run NAME --seed S --no-plots``, in process) and
compares a SHA-256 of the logged ``x*_true_m`` and ``act_*`` columns (float64 bytes, tick by
tick) with ``golden_checksums.json`` beside this file.

A change that is *meant* to move trajectories (a new default, a physics fix) regenerates the
file with one command, and says so in its commit::

    .venv/bin/python tests/world/test_golden.py --regenerate
"""

from __future__ import annotations

import hashlib
import json
import struct
import sys
import tempfile
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/ (also as a script)
from seeded_runs import ON_ONE_WORKER, seeded_run  # noqa: E402

pytestmark = ON_ONE_WORKER  # the runs other tests read too, made once
GOLDEN = Path(__file__).with_name("golden_checksums.json")
SEEDS = (0, 1)


def _scenario_names() -> list[str]:
    from sandbox.tasks import SCENARIOS

    return list(SCENARIOS)


def checksum(name: str, seed: int, config: str | None = None) -> dict[str, object]:
    """Run ``name`` at ``seed`` as ``sandbox run`` does (``--config config`` if given); hash the
    truth and actuator columns. A run with the defaults is the session's shared one
    (tests/seeded_runs.py: the same run the other tests read)."""
    from sandbox.tasks import get
    from sandbox.tasks.runner import resolve_params, run_scenario

    if config is None:
        res = seeded_run(name, seed)
    else:
        module = get(name)
        params = resolve_params(module, config=config, seed=seed)
        with tempfile.TemporaryDirectory() as d:
            res = run_scenario(module, params, d, screenshots_s=(), plots=False, quiet=True)
    rows = res.rows
    cols = sorted(k for k in rows[0] if (k.startswith("x") and k.endswith("_true_m"))
                  or k.startswith("act_"))
    h = hashlib.sha256()
    for row in rows:
        h.update(struct.pack(f"<{len(cols)}d", *(float(row[c]) for c in cols)))
    return {"ticks": len(rows), "columns": cols, "sha256": h.hexdigest()}


def _cases() -> list[tuple[str, int]]:
    return [(n, s) for n in _scenario_names() for s in SEEDS]


@pytest.mark.parametrize(("name", "seed"), _cases())
def test_golden_checksum(name: str, seed: int) -> None:
    golden = json.loads(GOLDEN.read_text())
    key = f"{name}/seed{seed}"
    assert key in golden, f"no golden entry for {key}: run this file with --regenerate"
    got = checksum(name, seed)
    want = golden[key]
    assert got["columns"] == want["columns"]
    assert got["ticks"] == want["ticks"]
    assert got["sha256"] == want["sha256"], (
        f"{key}: true positions or actuator values moved (regenerate only if meant)"
    )


def regenerate() -> None:
    """Write ``golden_checksums.json`` from the current tree."""
    out = {f"{n}/seed{s}": checksum(n, s) for n, s in _cases()}
    GOLDEN.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN} ({len(out)} runs)")


if __name__ == "__main__":
    if "--regenerate" not in sys.argv[1:]:
        sys.exit("usage: python tests/world/test_golden.py --regenerate")
    regenerate()
