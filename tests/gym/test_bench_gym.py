"""benchmarks/bench_gym.py runs on a tiny case (no timing assertions)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

pytest.importorskip("gymnasium")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # benchmarks/ is not installed

from benchmarks import bench_gym  # noqa: E402


def test_bench_gym_runs_on_a_tiny_case():
    out = bench_gym.run(repeats=1, steps=8, n_vec=2, with_async=False)
    for key in ("env_step_us", "plant_step_us", "overhead_us", "overhead_p10_us", "overhead_p90_us",
                "actuation_map_us", "separate_overhead_us", "steps_per_s_1env",
                "steps_per_s_sync2", "steps_per_s_batched2"):
        assert key in out
    assert out["env_step_us"] > out["plant_step_us"] > 0 and out["actuation_map_us"] > 0


def test_the_vector_floor_splits_the_kernel_call_from_the_rest():
    out = bench_gym.vector_floor(repeats=1, steps=8, n_vec=2)
    assert 0 < out["kernel_us"] < out["step_us"]  # the kernel call was timed, inside the steps
    assert out["kernel_floor_steps_per_s"] > out["cpu_steps_per_s_steps"] > out["cpu_steps_per_s"]


def test_the_autoreset_figures_count_every_step_and_the_autoreset_one():
    out = bench_gym.vector_autoreset(repeats=1, steps=8, n_vec=2)
    for name in ("sync2", "batched2"):
        assert out[f"cpu_steps_per_s_{name}"] > 0 and out[f"autoreset_us_{name}"] > 0
