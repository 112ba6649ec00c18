"""A run folder is owned: a live run holds its lock; ``--overwrite`` of it is refused in one
line naming the holder's pid, exit 2, and the folder is left as it is (issue 24)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sandbox.cli import main

pytest.importorskip("fcntl")

#: A second process that takes a run folder the way `sandbox run` does, then waits.
HOLDER = """
import sys, time
from sandbox.checks import fresh_run_dir
fresh_run_dir(sys.argv[1], overwrite=True)
(__import__("pathlib").Path(sys.argv[1]) / "log.csv").write_text("t_s\\n0.0\\n")
print("held", flush=True)
time.sleep(120)
"""


def _hold(folder: Path) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", HOLDER, str(folder)], stdout=subprocess.PIPE,
                         text=True)
    assert p.stdout is not None and p.stdout.readline().strip() == "held"
    return p


def test_overwrite_of_a_live_run_is_refused_with_its_pid(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["run", "setup1", "--duration", "0.1", "--quiet", "--no-plots", "--out", str(out)]
    assert main(argv) == 0  # a finished run: --overwrite may clear it
    capsys.readouterr()
    holder = _hold(out)  # now a live run writes there
    try:
        before = {p.name: p.read_bytes() for p in out.iterdir()}
        assert main([*argv, "--overwrite"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and f"pid {holder.pid}" in err and "--out" in err, err
        assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # untouched
        # hw run refuses it before it opens the port (no rig needed for that)
        assert main(["hw", "run", "setup1", "--port", "/nonexistent/tty", "--camera", "x",
                     "--calib", str(_calibration(tmp_path)), "--out", str(out),
                     "--overwrite"]) == 2
        assert f"pid {holder.pid}" in capsys.readouterr().err
    finally:
        holder.kill()
        holder.wait(10)
        assert holder.stdout is not None
        holder.stdout.close()
    # its holder gone (killed: the OS dropped the lock), the folder can be overwritten
    assert main([*argv, "--overwrite"]) == 0
    assert json.loads((out / "metrics.json").read_text())["scenario"] == "setup1"


@pytest.mark.slow  # several seconds: handed out first (tests/conftest.py)
def test_two_runs_with_overwrite_at_once_never_mix(tmp_path):
    """`sandbox run --overwrite` on the folder of a `sandbox run` that is still going: refused
    (exit 2, its pid); the folder ends with the first run's params and metrics, not a mix."""
    import signal

    out = tmp_path / "run"
    base = [sys.executable, "-m", "sandbox", "run", "two-marbles", "--quiet", "--no-plots",
            "--overwrite", "--out", str(out)]
    assert subprocess.run([*base, "--duration", "0.1"], cwd=tmp_path).returncode == 0
    # an hour simulated: still going when the second run starts (seconds on the lean loop)
    a = subprocess.Popen([*base, "--duration", "3600", "--seed", "1"], cwd=tmp_path,
                         stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # until a has cleared the old run, started its own
            try:
                if '"seed": 1' in (out / "params.json").read_text():
                    break
            except OSError:
                pass
            time.sleep(0.05)
        b = subprocess.run([*base, "--duration", "0.1", "--seed", "2"], cwd=tmp_path,
                           capture_output=True, text=True)
        assert a.poll() is None, "the first run ended before the second started"
        assert b.returncode == 2, b.stderr
        assert f"pid {a.pid}" in b.stderr and b.stderr.strip().count("\n") == 0, b.stderr
        # the first run's loop under way (its t = 0 screenshot), not still being set up
        while not (out / "screenshot_0s.png").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        a.send_signal(signal.SIGTERM)  # ends as Ctrl-C: partial log, metrics written
        a.communicate(timeout=60)
    metrics = json.loads((out / "metrics.json").read_text())
    params = json.loads((out / "params.json").read_text())
    assert metrics["seed"] == params["seed"] == 1 and metrics["interrupted"]


def _calibration(tmp_path: Path) -> Path:
    from hardware.tracker import CameraCalibration

    p = tmp_path / "cal.json"
    CameraCalibration(ax_m_per_px=1e-4, bx_m=-0.032, ay_m_per_px=1e-4, by_m=-0.012).save(p)
    return p


def test_a_stop_before_the_first_tick_says_nothing_was_recorded(tmp_path, capsys):
    """Ctrl-C while a run is still being set up: the status says the folder holds no log or
    metrics (and what it does hold), not "partial log and metrics"."""
    from sandbox.cli.run import run_in_folder

    out = tmp_path / "run"
    out.mkdir()
    (out / "params.json").write_text("{}")

    def stopped_in_setup():
        raise KeyboardInterrupt

    assert run_in_folder(out, None, stopped_in_setup) is None
    err = capsys.readouterr().err
    assert "before the run's first tick: no log or metrics" in err and "params.json" in err
    (out / "log.csv").write_text("t_s\n")
    (out / "metrics.json").write_text("{}")
    assert run_in_folder(out, None, stopped_in_setup) is None
    assert "interrupted: partial log and metrics in" in capsys.readouterr().err
