"""End to end: ``sandbox hw emulate`` as a subprocess, ``sandbox hw run`` against it over a
real pseudo-terminal, frames from the emulator's rendered world through the OpenCV tracker."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from emulated_rig import (  # tests/ is on sys.path
    ENV,
    Emulator,
    host_priority,
    run_host,
    run_in_process,
)


def hw_args(emu: Emulator, out: Path, name: str = "setup1", duration: float = 3.0, *extra):
    return [sys.executable, "-m", "sandbox", "hw", "run", name, "--port", emu.info["PORT"],
            "--camera", emu.info["CAMERA"], "--calib", emu.info["CALIB"],
            "--duration", str(duration), "--out", str(out), "--quiet", *extra]


def read_log(path: Path) -> list[dict[str, str]]:
    with open(path) as fh:
        return list(csv.DictReader(fh))


def never_energised(emu: Emulator) -> None:
    rows = emu.rows()
    assert rows, "the emulator wrote no log"
    assert all(float(r["current_a"]) == 0.0 for r in rows)
    assert not any(" ENABLE" in r["line"] for r in rows if r["event"] == "rx")


def last_tx(trace: Path) -> str:
    lines = [ln for ln in trace.read_text().splitlines() if " tx " in ln]
    return lines[-1].split(" tx ", 1)[1]


@pytest.mark.slow  # several seconds: handed out first (tests/conftest.py)
def test_setup1_on_the_emulator_tracks_like_the_simulation(emulators, tmp_path, capsys):
    emu = emulators(seed=3)
    out = tmp_path / "hw"
    trace = tmp_path / "trace.txt"
    r = run_host(hw_args(emu, out, "setup1", 5.0, "--seed", "3", "--trace", str(trace)))
    assert r.returncode == 0, r.stderr
    sim = run_in_process([sys.executable, "-m", "sandbox", "run", "setup1", "--duration", "5",
                          "--seed", "3", "--out", str(tmp_path / "sim"), "--quiet",
                          "--no-plots"], capsys)
    assert sim.returncode == 0, sim.stderr
    m_hw = json.loads((out / "metrics.json").read_text())
    m_sim = json.loads((tmp_path / "sim" / "metrics.json").read_text())
    print(f"MAE hardware {m_hw['mae_mm']:.3f} mm, simulation {m_sim['mae_mm']:.3f} mm")
    assert 0 < m_hw["mae_mm"] <= 2.0 * m_sim["mae_mm"]
    for f in ("log.csv", "metrics.json", "params.json", "position.png", "actuators.png",
              "camera_calibration.json"):
        assert (out / f).is_file(), f
    rows = read_log(out / "log.csv")
    hwm = m_hw["hardware"]
    # a tick skipped on a busy machine leaves out a row, never delays the ones after it;
    # a tick without a new frame is logged invalid and counted (how many of either a run
    # has is the machine's speed: benchmarks/, not here)
    assert len(rows) + hwm["skipped_ticks"] == 151
    assert sum(int(x["frame_valid"]) for x in rows) + hwm["missed_frames"] == len(rows)
    assert np.all(np.diff([float(x["t_s"]) for x in rows]) > 0)
    assert hwm["zero_sent"] and hwm["exit_reason"] == "completed"
    assert hwm["firmware"]["protocol"] == 3
    assert m_hw["status"] == "completed" and m_hw["interrupted"] is False
    assert m_hw["error"] is None
    assert "ZERO" in last_tx(trace)
    assert float(emu.wait_host_gone()[-1]["current_a"]) == 0.0


def first_look_past(rows, t_s):
    """The row logged at the emulator's first look at or after ``t_s`` (its previous look
    was before): what the firmware did at the first chance it had, however late the
    emulator's loop ran on a loaded machine."""
    return next(r for r in rows if float(r["t_s"]) >= t_s > float(r["prev_look_t_s"]) - 1e-3)


def watchdog_zeroed(rows, t_last_rx):
    """The watchdog's zeroing after the last command at ``t_last_rx``: the first state row
    after it at 0 A, which must be the firmware's first look 0.25 s on (never sooner, never
    a look later), its watchdog flag set. Returns its time."""
    after = [r for r in rows if float(r["t_s"]) > t_last_rx and r["event"] in
             ("state", "disconnect", "exit_after_disconnect")]
    zero = next(r for r in after if float(r["current_a"]) == 0.0)
    assert zero["wdt"] == "1", zero
    assert float(zero["t_s"]) - t_last_rx >= 0.249, zero  # never before the watchdog's time
    # at the first look past the watchdog's time: no look after it still had the coil on
    assert float(zero["prev_look_t_s"]) < t_last_rx + 0.251, zero
    return float(zero["t_s"])


def _wait_for(pred, timeout, step=0.02):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step)
    return False


def test_killed_host_leaves_the_coils_off_within_300_ms(emulators, tmp_path):
    emu = emulators()
    host = subprocess.Popen(hw_args(emu, tmp_path / "hw", "setup1", 30.0),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV,
                            preexec_fn=host_priority)
    try:
        def running():
            rows = emu.rows()
            starts = [float(r["t_s"]) for r in rows if r["event"] == "world_start"]
            return starts and float(rows[-1]["t_s"]) - starts[0] > 1.5 and any(
                float(r["current_a"]) != 0.0 for r in rows)

        assert _wait_for(running, 90)  # generous: a loaded machine
        host.send_signal(signal.SIGKILL)
        host.wait(5)
    finally:
        if host.poll() is None:
            host.kill()
            host.wait()

    def zeroed_after_the_last_command(rows):
        t_rx = max(float(r["t_s"]) for r in rows if r["event"] == "rx")
        return any(float(r["t_s"]) > t_rx and r["event"] == "state"
                   and float(r["current_a"]) == 0.0 for r in rows)

    rows = emu.wait_rows(zeroed_after_the_last_command)
    t_last_rx = max(float(r["t_s"]) for r in rows if r["event"] == "rx")
    assert any(float(r["current_a"]) != 0.0 for r in rows if float(r["t_s"]) <= t_last_rx)
    t_zero = watchdog_zeroed(rows, t_last_rx)  # the 250 ms watchdog, at its first look
    print(f"killed host: 0 A {1e3 * (t_zero - t_last_rx):.0f} ms after the last command")
    assert float(rows[-1]["current_a"]) == 0.0


def test_disconnect_stops_the_host_with_a_one_line_error(emulators, tmp_path):
    emu = emulators("--disconnect-at", "2")  # s after the first ENABLE: the coil is on
    out = tmp_path / "hw"
    trace = tmp_path / "trace.txt"
    host = subprocess.Popen(hw_args(emu, out, "setup1", 20.0, "--trace", str(trace),
                                    "--no-plots"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
                            preexec_fn=host_priority)
    try:
        host.wait(90)  # generous: a loaded machine
        err = host.stderr.read()
        emu.proc.wait(30)  # the firmware side runs on until its watchdog zeroed the coil
    finally:
        if host.poll() is None:
            host.kill()
            host.wait()
        host.stdout.close()
        host.stderr.close()
    assert host.returncode not in (0, None)
    e = emu.rows()
    t_unplug = float(next(r["t_s"] for r in e if r["event"] == "disconnect"))
    assert any(float(r["current_a"]) != 0.0 for r in e if r["event"] == "disconnect")
    zeroed = [r for r in e if float(r["t_s"]) > t_unplug and r["wdt"] == "1"]
    assert zeroed and float(zeroed[0]["current_a"]) == 0.0
    t_last_rx = max(float(r["t_s"]) for r in e if r["event"] == "rx")
    assert t_last_rx <= t_unplug
    # the watchdog, logged at the emulator loop's first look past its 250 ms
    t_zero = watchdog_zeroed(e, t_last_rx)
    assert t_zero == float(zeroed[0]["t_s"])
    print(f"unplugged: watchdog zeroed {1e3 * (t_zero - t_last_rx):.0f} ms "
          "after the last command")
    assert e[-1]["event"] == "exit" and float(e[-1]["current_a"]) == 0.0, e[-3:]
    assert len(err.strip().splitlines()) == 1, err
    assert "lost port" in err or "camera" in err, err
    rows = read_log(out / "log.csv")
    t = np.array([float(r["t_s"]) for r in rows])
    m = json.loads((out / "metrics.json").read_text())
    hw = m["hardware"]
    # the host's last tick is the one before the unplug (2 s after ENABLE, which came at
    # most a reply's wait after the host's time zero), however many it skipped before
    t_enable = float(next(r["t_s"] for r in e if r["event"] == "world_start"))
    t_host_unplug = t_unplug - t_enable + 1.5  # 3 x PREFLIGHT_REPLY_TIMEOUT_S at most
    assert t[-1] < t_host_unplug + 1.0 / 30 and np.all(np.diff(t) > 0)
    assert "ZERO" in last_tx(trace)
    assert hw["zero_attempted"] and hw["exit_reason"].startswith("error")
    assert "ZERO" in hw["safe_stop"]["last_command"]


def _signal_mid_run(emulators, tmp_path, sig, *extra):
    """A 30 s setup1 run on an emulator (``hw run``, a child), sent ``sig`` once its log has
    30 rows: ``(its exit status, its stderr, its run folder, the emulator)``."""
    emu = emulators()
    out = tmp_path / "hw"
    host = subprocess.Popen(hw_args(emu, out, "setup1", 30.0, "--no-plots", *extra),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
                            preexec_fn=host_priority)
    try:
        assert _wait_for(lambda: (out / "log.csv").is_file()
                         and len(read_log(out / "log.csv")) > 30, 90)  # generous: a hang
        host.send_signal(sig)
        host.wait(60)  # generous: a loaded machine
        err = host.stderr.read()
    finally:
        if host.poll() is None:
            host.kill()
            host.wait()
        host.stdout.close()
        host.stderr.close()
    return host.returncode, err, out, emu


def test_ctrl_c_marks_the_run_interrupted_and_zeroes(emulators, tmp_path):
    rc, err, out, emu = _signal_mid_run(emulators, tmp_path, signal.SIGINT)
    assert rc == 130, err
    m = json.loads((out / "metrics.json").read_text())
    assert m["interrupted"] is True and m["status"] == "interrupted"
    assert m["hardware"]["signal"] == "SIGINT"
    assert m["hardware"]["zero_sent"] and m["hardware"]["exit_reason"] == "interrupted"
    assert float(emu.wait_host_gone()[-1]["current_a"]) == 0.0


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_end_the_run_like_ctrl_c(emulators, tmp_path, sig):
    """SIGHUP (a closed terminal) used to kill the host without zeroing; both now end the run
    as SIGINT does: ZERO on the wire, metrics written, exit 130."""
    trace = tmp_path / "trace.txt"
    rc, err, out, emu = _signal_mid_run(emulators, tmp_path, sig, "--trace", str(trace))
    assert rc == 130, err
    assert f"interrupted by {sig.name}" in err and len(err.strip().splitlines()) == 1
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "interrupted" and m["interrupted"] is True and m["error"] is None
    assert m["hardware"]["signal"] == sig.name and m["hardware"]["zero_sent"]
    assert "ZERO" in last_tx(trace)
    assert float(emu.wait_host_gone()[-1]["current_a"]) == 0.0


def test_sign_flipped_calibration_is_a_safe_stop_not_a_thermal_trip(emulators, tmp_path,
                                                                    capsys):
    """A calibration whose x scale has the wrong sign makes the feedback positive. The host
    sees the marble run away while pushed back and stops safely, well before the firmware's
    thermal trip (which used to be the only thing that ended such a run)."""
    emu = emulators()
    cal = json.loads(Path(emu.info["CALIB"]).read_text())
    cal["ax_m_per_px"], cal["bx_m"] = -cal["ax_m_per_px"], -cal["bx_m"]
    flipped = tmp_path / "flipped.json"
    flipped.write_text(json.dumps(cal))
    args = hw_args(emu, tmp_path / "hw", "setup1", 20.0, "--no-plots")
    args[args.index("--calib") + 1] = str(flipped)
    r = run_in_process(args, capsys)  # (a safe stop's exit 1 end to end: camera_stops below)
    assert r.returncode == 1, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "runaway: marble 0" in r.stderr
    m = json.loads((tmp_path / "hw" / "metrics.json").read_text())
    assert m["status"] == "safe_stop" and m["error"].startswith("safe stop: runaway")
    assert m["interrupted"] is False and m["hardware"]["zero_sent"]
    assert not any("THERMAL" in ev for ev in m["hardware"]["firmware_events"])
    e = emu.wait_host_gone()
    t0 = float(next(x["t_s"] for x in e if x["event"] == "world_start"))
    t_end = max(float(x["t_s"]) for x in e if x["event"] == "rx")
    rows = read_log(tmp_path / "hw" / "log.csv")
    print(f"sign-flipped calibration: safe stop {t_end - t0:.2f} s after ENABLE, "
          f"{len(rows)} ticks, {m['hardware']['skipped_ticks']} skipped")
    # within 45 ticks, 1.5 s at 30 fps (about 30 on an idle machine), well before the 2.78 s
    # at 2 A that the I^2 t budget allows: counted in the ticks the host ran (a loaded
    # machine runs fewer a second, and its guard needs as many)
    assert len(rows) <= 45
    assert float(e[-1]["current_a"]) == 0.0


def test_a_second_run_on_the_same_emulator_finds_a_fresh_rig(emulators, tmp_path, capsys):
    emu = emulators()
    for k in range(2):
        out = tmp_path / f"hw{k}"
        r = run_in_process(hw_args(emu, out, "setup1", 1.0, "--no-plots"), capsys)
        assert r.returncode == 0, (k, r.stderr)
        rows = read_log(out / "log.csv")
        assert abs(float(rows[0]["x0_meas_m"])) < 1e-3  # the marble back at its start
        assert json.loads((out / "metrics.json").read_text())["status"] == "completed"
    e = emu.wait_host_gone()
    assert sum(x["event"] == "world_start" for x in e) == 2
    assert sum(x["event"] == "host_connect" for x in e) == 2


def test_garbage_and_delays_on_the_link_the_run_completes(emulators, tmp_path, capsys):
    emu = emulators("--corrupt-bytes", "0.01", "--delay-ms", "5")
    out = tmp_path / "hw"
    r = run_in_process(hw_args(emu, out, "setup1", 2.0, "--no-plots"), capsys)
    assert r.returncode == 0, r.stderr
    hw = json.loads((out / "metrics.json").read_text())["hardware"]
    assert hw["bad_lines_received"] + hw["stale_replies"] + hw["link_errors"] > 0  # it hit
    # zeroed at the end: the ZERO was the last command tried and the coil is at 0 A (on this
    # link, slowed further by a loaded machine, its acknowledgement itself may be lost now
    # and then: zero_sent, "confirmed", is the driver's tests' matter)
    assert hw["zero_attempted"] and "ZERO" in hw["safe_stop"]["last_command"]
    assert float(emu.wait_host_gone()[-1]["current_a"]) == 0.0
    assert len(read_log(out / "log.csv")) + hw["skipped_ticks"] == 61


@pytest.mark.parametrize("fault", [("--drop-frames", "1.0"), ("--stall-at", "1.0")])
def test_camera_stops_safe_stop(emulators, tmp_path, fault):
    emu = emulators(*fault)
    out = tmp_path / "hw"
    r = run_host(hw_args(emu, out, "setup1", 10.0, "--no-plots"))
    assert r.returncode == 1 and "camera lost" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    rows = read_log(out / "log.csv")
    valid = np.array([int(x["frame_valid"]) for x in rows])
    cmd = np.array([float(x["cmd_coil_current_a"]) for x in rows])
    # the first tick of the last run without frames: the camera stopped there. (A loaded
    # machine's host may miss a frame or two while it starts, which it holds and goes on
    # from: not the stop.)
    assert len(valid) > 1 and valid[-1] == 0
    k = int(len(valid) - np.argmax(valid[::-1] == 1)) if valid.any() else 0
    assert np.all(cmd[k + 1:] == 0.0)  # hold one tick, then the safe command
    e = emu.wait_host_gone()  # all the host sent is logged
    t0 = float(next(x["t_s"] for x in e if x["event"] == "world_start"))
    t_stop = t0 + (0.0 if fault[0] == "--drop-frames" else 1.0)
    # what reached the firmware after the camera stopped: the safe command (0 A; the host's
    # log above: one tick after its last frame) and from the first one on only 0 A, the
    # coil falling to 0 A and staying there (in commands, not in seconds: a loaded
    # machine's host runs the frames it had late, and fewer ticks a second, never others)
    sets = [i for i, x in enumerate(e) if x["event"] == "rx" and " SET " in x["line"]]
    after = [i for i in sets if float(e[i]["t_s"]) > t_stop]
    cur = [float(e[i]["line"].split()[2]) for i in after]
    k0 = next(j for j, c in enumerate(cur) if c == 0.0)
    assert all(c == 0.0 for c in cur[k0:]), cur
    tail = [float(x["current_a"]) for x in e[after[k0]:]]
    assert tail[-1] == 0.0 and all(b <= a for a, b in zip(tail, tail[1:], strict=False)), tail
    assert any(float(x["current_a"]) != 0.0 for x in e) or fault[0] == "--drop-frames"


# ------------------------------------------------------------------ bad input


@pytest.fixture
def good_calib(tmp_path):
    from hardware.tracker import CameraCalibration

    p = tmp_path / "cal.json"
    CameraCalibration(2e-4, -0.1).save(p)
    return p


def _one_line_exit_2(r, *words):
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    for w in words:
        assert w in lines[0], lines[0]


def test_port_that_does_not_exist(good_calib, tmp_path):
    r = run_host([sys.executable, "-m", "sandbox", "hw", "run", "setup1", "--port",
                  "/dev/ttyNOPE9", "--camera", "tcp://127.0.0.1:9", "--calib", str(good_calib),
                  "--out", str(tmp_path / "o")])
    _one_line_exit_2(r, "/dev/ttyNOPE9", "no such device")


def test_used_out_folder_is_refused_before_the_port_is_opened(good_calib, tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "log.csv").write_text("t_s\n0.0\n")  # an earlier run's log
    # the port does not exist: the folder check must come first, so this says "--out"
    r = run_in_process([sys.executable, "-m", "sandbox", "hw", "run", "setup1", "--port",
                        "/dev/ttyNOPE9", "--camera", "tcp://127.0.0.1:9", "--calib",
                        str(good_calib), "--out", str(out)], capsys)
    _one_line_exit_2(r, "--out", "not empty", "--overwrite")
    assert (out / "log.csv").read_text() == "t_s\n0.0\n"  # nothing lost
    r = run_in_process([sys.executable, "-m", "sandbox", "hw", "run", "setup1", "--port",
                        "/dev/ttyNOPE9", "--camera", "tcp://127.0.0.1:9", "--calib",
                        str(good_calib), "--out", str(out), "--overwrite"], capsys)
    _one_line_exit_2(r, "/dev/ttyNOPE9")  # past the folder check: the port fails first


def test_device_that_never_sends_the_banner(good_calib, tmp_path, capsys):
    import tty

    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    os.close(slave)
    try:
        r = run_in_process([sys.executable, "-m", "sandbox", "hw", "run", "setup1", "--port",
                            path, "--camera", "tcp://127.0.0.1:9", "--calib", str(good_calib),
                            "--banner-timeout", "0.5", "--out", str(tmp_path / "o")], capsys)
    finally:
        os.close(master)
    _one_line_exit_2(r, path, "READY")


def test_wrong_firmware_protocol(emulators, tmp_path, capsys):
    emu = emulators("--protocol", "2")
    r = run_in_process(hw_args(emu, tmp_path / "o"), capsys)
    _one_line_exit_2(r, "protocol 2", emu.info["PORT"])
    emu.wait_host_gone()
    never_energised(emu)  # (an unreadable proto=x: test_hw_driver.py)


def test_camera_that_cannot_be_opened_and_bad_calibration(emulators, tmp_path, capsys):
    emu = emulators()
    args = hw_args(emu, tmp_path / "o")
    bad_cam = list(args)
    bad_cam[bad_cam.index("--camera") + 1] = "tcp://127.0.0.1:9"
    _one_line_exit_2(run_in_process(bad_cam, capsys), "tcp://127.0.0.1:9")
    bad = tmp_path / "broken.json"
    bad.write_text('{"ax_m_per_px": 1e-4,')
    bad_cal = list(args)
    bad_cal[bad_cal.index("--calib") + 1] = str(bad)
    _one_line_exit_2(run_in_process(bad_cal, capsys), "broken.json", "not valid JSON")
    emu.wait_host_gone()  # the camera's refusal came after the port (the calibration's before)
    never_energised(emu)
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------ calibration commands


def test_calibrate_camera_from_marks(tmp_path, capsys):
    from hardware.camera import Frame, TcpFrameServer
    from hardware.tracker import CameraCalibration
    from sandbox.cli import main

    img = np.full((80, 400), 220, np.uint8)
    us = [50.0, 150.0, 250.0, 350.0]  # 100 px per 5 mm
    import cv2

    for u in us:
        cv2.circle(img, (int(u * 16), 40 * 16), 5 * 16, 20, -1, cv2.LINE_AA, 4)
    srv = TcpFrameServer()
    stop = threading.Event()

    def serve():
        k = 0
        while not stop.is_set():
            srv.send(Frame(time.monotonic(), img, k))
            k += 1
            time.sleep(0.02)

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    try:
        out = tmp_path / "cal.json"
        rc = main(["hw", "calibrate-camera", "--camera", f"tcp://127.0.0.1:{srv.port}",
                   "--spacing-m", "0.005", "--out", str(out)])
    finally:
        stop.set()
        th.join()
        srv.close()
    assert rc == 0
    text = capsys.readouterr().out
    assert "4 marks" in text and "residual" in text
    cal = CameraCalibration.load(out)
    assert cal.ax_m_per_px == pytest.approx(5e-5, rel=1e-3)
    assert float(cal.to_m(np.array([200.0]))[0]) == pytest.approx(0.0, abs=2e-6)


def test_calibrate_coil_prints_k_and_r2(tmp_path, capsys):
    from sandbox.cli import main

    p = tmp_path / "coil.csv"
    p.write_text("current_a,field_mt\n-1,-1.80\n0,0.02\n0.5,0.92\n1,1.83\n1.2,2.17\n")
    assert main(["hw", "calibrate-coil", str(p)]) == 0
    out = capsys.readouterr().out
    assert "mT/A" in out and "R^2 = 0.99" in out
    k = float(out.split("B = ")[1].split()[0])
    assert k == pytest.approx(1.817, abs=0.01)
    p.write_text("current,field\n1,2\n")
    assert main(["hw", "calibrate-coil", str(p)]) == 2


@pytest.mark.parametrize(("rows", "why"), [
    ("1,1e308\n2,1e308\n", "overflows"),        # used to print "B = inf mT/A"
    ("1,1e300\n", "coil.k_t_per_a"),            # finite, but 1e300 T/A is no coil
    ("-1,1.8\n1,-1.8\n", "the other way round"),  # a negative slope
])
def test_calibrate_coil_refuses_an_absurd_constant(tmp_path, capsys, rows, why):
    from sandbox.cli import main

    p = tmp_path / "coil.csv"
    p.write_text("current_a,field_t\n" + rows)
    assert main(["hw", "calibrate-coil", str(p)]) == 2
    cap = capsys.readouterr()
    err = cap.err.strip()
    assert len(err.splitlines()) == 1 and why in err, err
    assert "inf" not in cap.out and "--set" not in cap.out  # no k suggested
