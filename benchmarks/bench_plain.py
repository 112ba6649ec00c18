"""Issue 15: the sandbox against the *plain* scalar script (:mod:`benchmarks.plain`).

The honest baseline: Setup 1 closed loop with the on-axis force in closed form, no coil lag,
plain floats, ``solve_ivp`` between ticks. Measured in one run, side by side:

* in-process: the plain script (``run_plain``), ``sandbox run setup1``'s work
  (:func:`sandbox.tasks.runner.run_scenario` with the default setup1: ``params.json``,
  ``log.csv`` and ``metrics.json`` written to a temporary folder and the rows returned, no
  plots, no screenshots; it takes the lean loop, issue 15), the same with its three default
  screenshots (OpenCV drawing), the same on ``run_loop``'s path (``lean=False``), the lean
  loop alone (an ensemble of one: world, loop and metrics, no file), and the bare loop
  (``run_loop``, no files); each as wall time and as this process's CPU time (the CPU
  figure is the fairer one on a loaded machine);
* whole-process: ``python benchmarks/plain.py`` and ``python -m sandbox run setup1
  --no-plots --quiet`` from process start (imports included).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.plain import SETUP1, run_constants
from sandbox.params import override

ROOT = Path(__file__).resolve().parent.parent


def _timed(fn, repeats: int) -> tuple[float, float]:
    """Median wall and CPU seconds of ``fn()`` over ``repeats`` calls (after one warm-up)."""
    fn()
    walls, cpus = [], []
    for _ in range(max(1, repeats)):
        w, c = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return float(np.median(walls)), float(np.median(cpus))


def _process_s(cmd, repeats: int) -> float:
    """Median wall time of a whole process (start to exit), s; ``cmd(k)`` is the k-th argv.

    As a user's second run sees it: bytecode written and read (``PYTHONDONTWRITEBYTECODE``
    dropped from the environment; an untimed first run writes it). With it set and no
    ``__pycache__`` every run compiles the sandbox's 40,000 lines again (0.1-0.2 s), which
    the plain script's single file hardly pays: the ratio then says more about the
    environment than about the code."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    subprocess.run(cmd(-1), cwd=ROOT, check=True, stdout=subprocess.DEVNULL, env=env)
    times = []
    for k in range(max(1, repeats)):
        argv = cmd(k)
        t0 = time.perf_counter()
        subprocess.run(argv, cwd=ROOT, check=True, stdout=subprocess.DEVNULL, env=env)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def run(repeats: int = 5, duration_s: float = 50.0) -> dict[str, Any]:
    """Realtime factors (in-process wall and CPU, whole-process wall) of both sides."""
    from benchmarks.bench_realtime import run_sandbox
    from sandbox.tasks import get, setup1
    from sandbox.tasks.runner import run_scenario

    consts = {**SETUP1, "duration_s": duration_s}
    base = override(setup1.default_params(), {"task.duration_s": duration_s})
    module = get("setup1")
    tmp = tempfile.mkdtemp(prefix="bench-plain-")

    def sandbox_run() -> None:
        run_scenario(module, base, tmp, plots=False, screenshots_s=())

    plain_w, plain_c = _timed(lambda: run_constants(consts), repeats)
    run_w, run_c = _timed(sandbox_run, repeats)
    shots_w, shots_c = _timed(lambda: run_scenario(module, base, tmp, plots=False), repeats)
    ref_w, ref_c = _timed(
        lambda: run_scenario(module, base, tmp, plots=False, screenshots_s=(), lean=False), repeats
    )
    from sandbox.ensemble import Ensemble  # the lean loop alone: world, loop, metrics; no file

    bare_w, bare_c = _timed(lambda: Ensemble(module, [base]).run(), repeats)
    loop_w, loop_c = _timed(lambda: run_sandbox(base), repeats)
    py = sys.executable
    out_dir = os.path.join(tmp, "proc")
    proc_plain = _process_s(
        lambda k: [py, "benchmarks/plain.py", str(duration_s)], max(1, repeats // 2)
    )
    proc_run = _process_s(
        lambda k: [
            py,
            "-m",
            "sandbox",
            "run",
            "setup1",
            "--no-plots",
            "--quiet",
            "--out",
            f"{out_dir}{k}",
            "--duration",
            str(duration_s),
        ],
        max(1, repeats // 2),
    )
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return {
        "duration_s": duration_s,
        "load_1min": load,
        "plain_wall_s": plain_w,
        "plain_cpu_s": plain_c,
        "run_wall_s": run_w,
        "run_cpu_s": run_c,
        "loop_wall_s": loop_w,
        "loop_cpu_s": loop_c,
        "lean_bare_wall_s": bare_w,
        "lean_bare_cpu_s": bare_c,
        "lean_bare_realtime_factor": duration_s / bare_w,
        "lean_bare_over_plain_cpu": plain_c / bare_c,
        "run_shots_wall_s": shots_w,
        "run_shots_cpu_s": shots_c,
        "run_loop_path_wall_s": ref_w,
        "run_loop_path_cpu_s": ref_c,
        "run_shots_realtime_factor": duration_s / shots_w,
        "run_loop_path_realtime_factor": duration_s / ref_w,
        "run_shots_over_plain_cpu": plain_c / shots_c,
        "run_loop_path_over_plain_cpu": plain_c / ref_c,
        "plain_realtime_factor": duration_s / plain_w,
        "run_realtime_factor": duration_s / run_w,
        "loop_realtime_factor": duration_s / loop_w,
        "run_over_plain_wall": plain_w / run_w,
        "run_over_plain_cpu": plain_c / run_c,
        "loop_over_plain_cpu": plain_c / loop_c,
        "process_plain_s": proc_plain,
        "process_run_s": proc_run,
        "process_run_over_plain": proc_plain / proc_run,
    }


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k:32s} {v}")
