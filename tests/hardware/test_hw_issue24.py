"""Issue 24 on the rig path, against ``sandbox hw emulate``: honest statuses (an exception is
``failed``, a run that tracks nothing is ``no_tracking``), calibrations that cannot be absurd,
a runaway guard that sees a frozen position, a log that survives ``kill -9``."""

from __future__ import annotations

import csv
import io
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from emulated_rig import (  # tests/ is on sys.path
    ENV,
    Emulator,
    host_priority,
    run_host,
    run_in_process,
)


def hw_args(emu: Emulator, out: Path, duration: float = 3.0, *extra: str) -> list[str]:
    return [sys.executable, "-m", "sandbox", "hw", "run", "setup1", "--port", emu.info["PORT"],
            "--camera", emu.info["CAMERA"], "--calib", emu.info["CALIB"],
            "--duration", str(duration), "--out", str(out), "--quiet", "--no-plots", *extra]


def settle(emu: Emulator, trace: Path) -> None:
    """After a host run in this process: once its trace shows it talked to the port, wait
    until the emulator saw it leave (all it got from it is logged then)."""
    if trace.is_file() and trace.read_text().strip():
        emu.wait_host_gone()


def never_energised(emu: Emulator) -> None:
    rows = emu.rows()
    assert all(float(r["current_a"]) == 0.0 for r in rows)
    assert not any(" ENABLE" in r["line"] for r in rows if r["event"] == "rx")


def with_calib(emu: Emulator, tmp_path: Path, name: str, **change) -> Path:
    cal = json.loads(Path(emu.info["CALIB"]).read_text())
    cal.update(change)
    p = tmp_path / f"{name}.json"
    p.write_text(json.dumps(cal))
    return p


# ------------------------------------------------------------------ item 3: statuses


def test_a_policy_that_raises_mid_run_is_a_failed_run(emulators, tmp_path, capsys):
    """It used to end with exit 1 and a traceback, and `"status": "completed", "error":
    null` in metrics.json; `sandbox run` said failed for the same fault."""
    pol = tmp_path / "boom.py"
    pol.write_text("import numpy as np\ncalls = [0]\n\n\ndef act(obs):\n    calls[0] += 1\n"
                   "    if calls[0] > 15:  # 0.5 s at 30 fps\n"
                   "        raise RuntimeError('policy bug after 0.5 s')\n"
                   "    return np.zeros(1)\n")
    emu = emulators()
    out = tmp_path / "hw"
    # 20 s: its 16th call comes long before, however many late ticks a loaded machine skips
    r = run_host(hw_args(emu, out, 20.0, "--policy", f"{pol}:act"))
    assert r.returncode == 1, r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("sandbox: error: RuntimeError: policy bug after 0.5 s (coils zeroed;")
    assert "Traceback" in r.stderr  # the policy's own stack, for its author
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "failed" and m["interrupted"] is False
    assert m["error"] == "RuntimeError: policy bug after 0.5 s"
    assert m["hardware"]["zero_sent"] and m["hardware"]["error"] == m["error"]
    # the rows logged before the fault: one per call that returned, and the ticks without
    # a frame, which hold the last command without asking the policy (a late tick a loaded
    # machine skips calls no policy)
    assert 15 <= m["ticks"] <= 15 + m["hardware"]["missed_frames"], m["hardware"]
    assert float(emu.wait_host_gone()[-1]["current_a"]) == 0.0
    # the simulation says the same for the same fault (the policy file is loaded afresh)
    sim = run_in_process([sys.executable, "-m", "sandbox", "run", "setup1", "--duration", "5",
                          "--out", str(tmp_path / "sim"), "--quiet", "--no-plots",
                          "--policy", f"{pol}:act"], capsys)
    assert sim.returncode == 1
    ms = json.loads((tmp_path / "sim" / "metrics.json").read_text())
    assert ms["status"] == "failed" and ms["error"] == m["error"]


def test_a_run_whose_tracker_never_sees_the_marble_is_no_tracking(emulators, tmp_path):
    """A calibration half the true scale (113 um/px for 226: plausible for this channel and
    camera, the start point in the image) makes the tracker's area gate expect a marble a
    quarter of its true area: it finds none on any frame. It used to end exit 0,
    "completed", MAE null."""
    emu = emulators()
    cal = json.loads(Path(emu.info["CALIB"]).read_text())
    bad = with_calib(emu, tmp_path, "half", **{k: cal[k] / 2 for k in
                                               ("ax_m_per_px", "bx_m", "ay_m_per_px", "by_m")})
    args = hw_args(emu, tmp_path / "hw", 2.0)
    args[args.index("--calib") + 1] = str(bad)
    r = run_host(args)
    assert r.returncode == 1, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "never found marble 0" in r.stderr
    m = json.loads((tmp_path / "hw" / "metrics.json").read_text())
    assert m["status"] == "no_tracking" and m["mae_mm"] is None
    assert m["error"].startswith("no tracking: the tracker never found marble 0")


def test_simulated_metrics_have_a_top_level_status(tmp_path, capsys):
    r = run_in_process([sys.executable, "-m", "sandbox", "run", "setup1", "--duration", "1",
                        "--out", str(tmp_path / "a"), "--quiet", "--no-plots"], capsys)
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert m["status"] == "completed" and m["error"] is None
    r = run_in_process([sys.executable, "-m", "sandbox", "run", "extract", "--duration", "1",
                        "--out", str(tmp_path / "b"), "--quiet", "--no-plots"],
                       capsys)  # run_loop's path
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "b" / "metrics.json").read_text())["status"] == "completed"


# ------------------------------------------------------------------ item 4: calibrations


@pytest.mark.parametrize(("name", "change", "words"), [
    # used to drive 2.0 A until the firmware's THERMAL: every pixel mapped to ~0
    ("tiny-homography", {"homography": [[1e-9, 0, 0], [0, 1e-9, 0], [0, 0, 1]]},
     ["1e-09 m/px", "homography"]),
    # used to run, track nothing and end exit 0, "completed"
    ("identity-homography", {"homography": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]},
     ["1 m/px", "homography"]),
])
def test_an_absurd_homography_is_refused_before_the_coils(emulators, tmp_path, capsys, name,
                                                          change, words):
    emu = emulators()
    args = hw_args(emu, tmp_path / "o", 3.0, "--trace", str(tmp_path / "trace.txt"))
    args[args.index("--calib") + 1] = str(with_calib(emu, tmp_path, name, **change))
    r = run_in_process(args, capsys)
    assert r.returncode == 2, r.stderr
    line = r.stderr.strip()
    assert len(line.splitlines()) == 1 and name in line, line
    for w in words:
        assert w in line, line
    settle(emu, tmp_path / "trace.txt")
    never_energised(emu)


def test_a_scale_100_times_too_small_is_refused_with_the_channels_range(emulators, tmp_path,
                                                                       capsys):
    """Scale and offsets all divided by 100 (the start point still maps into the image): the
    channel's 3.6 mm width would cover 1.6 rows. Refused on the first frame, before ENABLE,
    with the range this channel and camera allow."""
    emu = emulators()
    cal = json.loads(Path(emu.info["CALIB"]).read_text())
    small = with_calib(emu, tmp_path, "small", **{k: cal[k] / 100 for k in
                                                  ("ax_m_per_px", "bx_m", "ay_m_per_px", "by_m")})
    args = hw_args(emu, tmp_path / "o", 3.0, "--trace", str(tmp_path / "trace.txt"))
    args[args.index("--calib") + 1] = str(small)
    r = run_in_process(args, capsys)
    assert r.returncode == 2, r.stderr
    line = r.stderr.strip()
    assert len(line.splitlines()) == 1, line
    assert "2.26 um wide" in line and "allowed" in line and "1024 columns" in line, line
    settle(emu, tmp_path / "trace.txt")
    never_energised(emu)


def test_a_frozen_camera_is_a_safe_stop_no_response(emulators, tmp_path):
    """The camera repeats one image from 0.5 s on: the measured position stops while the
    controller's force (winding up) would move a free marble centimetres. The guard stops the
    run (no response) long before the firmware's thermal trip."""
    emu = emulators("--freeze-at", "0.5")
    out = tmp_path / "hw"
    r = run_host(hw_args(emu, out, 20.0))
    assert r.returncode == 1, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "no response: marble 0" in r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "safe_stop" and "no response" in m["error"]
    assert not any("THERMAL" in ev for ev in m["hardware"]["firmware_events"])
    e = emu.wait_host_gone()
    t0 = float(next(x["t_s"] for x in e if x["event"] == "world_start"))
    t_end = max(float(x["t_s"]) for x in e if x["event"] == "rx")
    print(f"frozen camera: safe stop {t_end - t0:.2f} s after ENABLE")
    assert t_end - t0 < 10.0
    assert float(e[-1]["current_a"]) == 0.0


# ------------------------------------------------------------------ item 5: kill -9


@pytest.mark.slow  # several seconds: handed out first (tests/conftest.py)
def test_kill_9_mid_run_leaves_whole_rows_and_loses_at_most_the_row_in_flight(emulators,
                                                                              tmp_path):
    """The rig's log is written a whole row per write: after SIGKILL it ends in a whole row
    and holds every tick whose SET the firmware acknowledged, but the one in flight (it used
    to lose the last second). The ticks are counted from the host's trace (written and
    flushed per line): a SET resent after a late reply is one tick."""
    for k in range(2):
        emu = emulators(seed=7 + k)
        out = tmp_path / f"hw{k}"
        trace = tmp_path / f"trace{k}.txt"
        host = subprocess.Popen(hw_args(emu, out, 30.0, "--trace", str(trace)),
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV,
                                preexec_fn=host_priority)
        try:
            deadline = time.monotonic() + 90  # generous: a loaded machine
            while time.monotonic() < deadline:
                sets = [r for r in emu.rows() if r["event"] == "rx" and " SET " in r["line"]]
                if len(sets) > 45 + 17 * k:  # 1.5 s, 2.1 s into the run
                    break
                time.sleep(0.01)
            host.send_signal(signal.SIGKILL)
            host.wait(5)
        finally:
            if host.poll() is None:
                host.kill()
                host.wait()
        emu.wait_host_gone()  # the emulator logged what it got
        text = (out / "log.csv").read_text()
        assert text.endswith("\n"), text[-200:]
        with (out / "log.csv").open() as fh:
            rows = list(csv.DictReader(fh))
        n_cols = len(text.splitlines()[0].split(","))
        assert all(len(r) == n_cols and None not in r for r in rows)
        sent: set[str] = set()
        acked, pending = 0, False  # ticks whose SET was acknowledged: each logs its row next
        for line in trace.read_text().splitlines(keepends=True):
            if not line.endswith("\n"):
                continue
            _, way, text = line.rstrip("\n").split(" ", 2)
            seq, _, rest = text.partition(" ")
            if way == "tx" and rest.startswith("SET "):
                sent.add(seq)
                pending = True
            elif way == "rx" and seq in sent and rest.startswith("OK ") and pending:
                acked, pending = acked + 1, False  # one per tick, a resent SET's too
        ticks = len(sent)  # at most one tick per SET sent
        print(f"kill -9: {len(rows)} rows logged, {acked} SETs acknowledged, {ticks} sent")
        assert acked - 1 <= len(rows) <= ticks
        assert not (out / "metrics.json").exists()  # killed: nothing else was written


# ------------------------------------------------------------------ item 9: emulator reopen


def test_the_emulator_sees_a_close_and_reopen_with_no_gap(tmp_path):
    """A host closes the port and opens it again while the emulator is not looking (a loaded
    machine: it missed 1 in 6 such reopens, and the second host waited for a banner that
    never came). The emulator is stepped by hand here, so the reopen has no gap for it."""
    import serial

    from hardware.emulator import Emulator as Emu
    from hardware.emulator import EmulatorOptions
    from sandbox.tasks import get
    from sandbox.tasks.runner import resolve_params

    module = get("setup1")
    emu = Emu(module, resolve_params(module), EmulatorOptions(), out=io.StringIO())
    try:
        def banner_within(port, timeout_s):
            got = b""
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline and b"READY" not in got:
                emu.step()
                got += port.read(256)
            return b"READY" in got

        a = serial.serial_for_url(emu.serial.path, exclusive=True, timeout=0.001)
        assert banner_within(a, 2.0)
        a.close()  # ... and at once, without a step of the emulator in between:
        b = serial.serial_for_url(emu.serial.path, exclusive=True, timeout=0.001)
        assert banner_within(b, 2.0), "the reopen was missed: no banner for the new host"
        b.close()
    finally:
        emu.close()
