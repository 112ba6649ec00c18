"""The plain scalar reference script (issue 15) runs the same case as the sandbox."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # benchmarks/ is not installed

from benchmarks.plain import SETUP1, _constants, run_constants, run_plain  # noqa: E402
from sandbox.params import override  # noqa: E402
from sandbox.physics import MU0  # noqa: E402
from sandbox.tasks import setup1  # noqa: E402


def test_written_out_constants_are_setup1s_defaults():
    assert _constants(setup1.default_params()) == SETUP1
    from benchmarks import plain

    assert plain.MU0 == MU0


def test_plain_script_tracks_the_sandbox():
    # no coil lag and the on-axis force vs the full model with lag: close, not equal
    from benchmarks.bench_realtime import NOISE_FREE, run_sandbox

    p = override(setup1.default_params(), {**NOISE_FREE, "task.duration_s": 3.0})
    t, x = run_plain(p)
    xs = run_sandbox(p)
    assert len(t) == len(xs) == 91
    assert np.max(np.abs(np.array(x) - xs)) < 1e-4
    assert np.ptp(x) > 1e-3  # it moved
    t2, x2 = run_constants({**SETUP1, "duration_s": 3.0})
    assert x2 == x
