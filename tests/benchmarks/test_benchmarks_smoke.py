"""The benchmark code runs on a tiny case (no timing assertions: benchmarks are not tests)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # benchmarks/ is not installed

from benchmarks.__main__ import main  # noqa: E402
from benchmarks.bench_scaling import fit_exponent, marble_world  # noqa: E402
from benchmarks.handwritten import run_handwritten  # noqa: E402
from sandbox.params import override  # noqa: E402
from sandbox.tasks import setup1  # noqa: E402


def test_quick_run_writes_json_and_markdown(tmp_path, capsys):
    assert main(["--quick", "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "benchmarks.json").read_text())
    assert data["machine"]["nproc"] >= 1
    for key in ("realtime", "step", "scaling", "tracker", "render", "tick"):
        assert key in data["results"]
    md = (tmp_path / "benchmarks.md").read_text()
    assert "| item | figure | value | target | status |" in md
    assert "PASS" in md or "MISS" in md
    assert "benchmarks.md" in capsys.readouterr().out


def test_handwritten_script_tracks_the_sandbox():
    from benchmarks.bench_realtime import NOISE_FREE, run_sandbox

    p = override(
        setup1.default_params(),
        {**NOISE_FREE, "task.duration_s": 1.0, "control.anti_windup": False},
    )
    t, x = run_handwritten(p)
    xs = run_sandbox(p)
    assert len(t) == len(xs) == 31
    assert np.max(np.abs(x - xs)) < 5e-5
    assert np.ptp(x) > 1e-4  # it moved


def test_fit_exponent_and_marble_world():
    assert abs(fit_exponent([1, 2, 4], [3.0, 6.0, 12.0]) - 1.0) < 1e-12
    w = marble_world(3)
    w.advance_to(0.01)
    assert len(w.marble_ids) == 3
