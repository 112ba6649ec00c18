"""Command line: bad input is one line and exit 2; outputs survive Ctrl-C; forcemap; docs."""

import csv
import json
from pathlib import Path

import pytest

from sandbox.cli import main


def one_line_error(capsys):
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Traceback" not in err
    return err


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["run", "nosuch"], "setup1, setup2"),  # lists the names
        (["run", "setup1", "--set", "marble.volum_m3=1e-8"], "marble.volume_m3"),  # near keys
        (["run", "setup1", "--set", "marble.volume_m3=-1"], "(0, 1e-06] m^3"),
        (["run", "setup1", "--set", "coil.model=magic"], "uniform, loops"),
        (["run", "setup1", "--set", "noequals"], "key=value"),
        (["run", "setup1", "--set", "sim.seed=1.5"], "int"),
        (["run", "setup1", "--set", "marble.chi=nan"], "finite"),
        (["run", "setup1", "--config", "/nonexistent/p.toml"], "cannot read"),
        (["forcemap", "--setup", "3", "--theta", "0", "--out", "x.csv"], "takes 2 angles in deg"),
        (["forcemap", "--setup", "3", "--theta", "400", "--out", "x.csv"], "takes 2 angles"),
        (["forcemap", "--setup", "3", "--theta", "400", "0", "--out", "x.csv"], "[0, 180] deg"),
        (["forcemap", "--setup", "1", "--current", "9", "--out", "x.csv"], "--current"),
        (["forcemap", "--setup", "1", "--nx", "0", "--out", "x.csv"], "--nx = 0"),
        (["forcemap", "--setup", "1", "--nx", "-5", "--out", "x.csv"], "[2, 2001]"),
        (["forcemap", "--setup", "1", "--ny", "1", "--out", "x.csv"], "--ny = 1"),
        (["forcemap", "--setup", "1", "--y-half-m", "0", "--out", "x.csv"], "--y-half-m"),
        (["forcemap", "--setup", "1", "--out", "x.csv", "--png", "m.jpgx"], "'jpgx'"),
        (["forcemap", "--setup", "1", "--out", "x.csv", "--png", "m"], "(none)"),
        (["forcemap", "--setup", "1", "--out", "."], "is a folder"),
        (["compare", "--periods", "50,-1"], "> 0 s"),
        (["compare", "--cycles", "0"], "--cycles"),
        (["compare", "--amplitude-m", "5"], "task.amplitude_m"),
        (["run", "setup1", "--screenshots", "1,,2"], "empty item"),
        (["run", "setup1", "--screenshots", "-1"], "[0, 50] s"),
        (["run", "setup1", "--duration", "2", "--screenshots", "1,3"], "--screenshots = 3.0 s"),
        (["run", "setup1", "--screenshots", "nan"], "--screenshots = nan"),
        (["run", "setup1", "--screenshots", "ten"], "'ten' is not a number"),
        # a magnet (or its housing) inside the channel
        (["run", "setup1", "--set", "magnets.distance_m=0.01"], "inside the channel"),
        (["run", "setup3", "--set", "channel.half_length_m=0.095"], "inside the channel"),
        (["forcemap", "--setup", "1", "--set", "magnets.distance_m=0.06", "--out", "x.csv"],
         "inside the channel"),
        (["sweep", "setup1", "--grid", "beta=a,b", "--out", "sw"], "marble.beta = 'a'"),
        (["sweep", "setup1", "--grid", "distance=0.05,0.1", "--out", "sw"], "inside the channel"),
        (["sweep", "setup1", "--grid", "beta=1,2", "--metric", "maee", "--duration", "0.1",
          "--out", "sw"], "did you mean mae_mm"),
        (["sweep", "setup1", "--grid", "beta=1,2", "--workers", "0", "--out", "sw"], "--workers"),
        (["tune", "setup1", "--params", "beta", "--out", "t"], "sandbox fit"),
        (["tune", "setup1", "--params", "kp,task.period_s", "--out", "t"], "control.*"),
        (["params", "--scenario", "nosuch"], "unknown scenario"),
        (["run", "setup1", "--overwrite"], "--overwrite needs --out"),
        (["robust", "setup1", "--out", "r/deeper"], "--uncertain"),
        (["robust", "setup1", "--uncertain", "beta=5%", "--runs", "0", "--out", "r"],
         "argument --runs: 0 is outside [1, 100000] runs"),
        (["tune", "setup1", "--budget", "1", "--seeds", "2", "--out", "t"], "--budget 1"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert needle in one_line_error(capsys)
    assert not Path("runs").exists() or not any(Path("runs").iterdir())
    assert not any(Path(".").iterdir())  # nothing written: every check comes before the work


def test_version(capsys):
    import sandbox

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"sandbox (fm-sandbox) {sandbox.__version__}"


def test_config_of_random_bytes_is_one_line(tmp_path, capsys):
    import numpy as np

    noise = np.random.default_rng(5).integers(0, 256, 400, dtype=np.uint8).tobytes()
    for suffix in (".toml", ".json"):
        bad = tmp_path / f"noise{suffix}"
        bad.write_bytes(b"\xff\xfe" + noise)
        assert main(["run", "setup1", "--config", str(bad), "--out", str(tmp_path / "o")]) == 2
        assert "not a text file" in one_line_error(capsys)
        assert main(["forcemap", "--setup", "1", "--config", str(bad), "--out", "x.csv"]) == 2
        assert "not a text file" in one_line_error(capsys)
    assert not (tmp_path / "o").exists()


def _unwritable(tmp_path) -> Path:
    """A folder the OS refuses to write in, also for root (/sys refuses mkdir to everyone)."""
    import os

    probe = Path("/sys/fm-sandbox-test")
    if os.geteuid() == 0:
        try:
            probe.mkdir()
        except OSError:
            return probe
        probe.rmdir()
        pytest.skip("no read-only location for root on this machine")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    return ro / "out"


def _out_cases(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    return {
        "read-only folder": (_unwritable(tmp_path), "cannot"),
        "--out is a file": (afile, "is an existing file"),
        "below a file": (afile / "sub", "Not a directory"),
    }


@pytest.mark.parametrize(
    "cmd",
    [
        ["run", "setup1", "--duration", "0.1", "--quiet"],
        ["compare", "--periods", "1", "--quiet"],
        ["sweep", "setup1", "--grid", "beta=1,2", "--duration", "0.1", "--workers", "1"],
        ["robust", "setup1", "--uncertain", "beta=10%", "--runs", "2", "--duration", "0.1",
         "--workers", "1"],
        ["tune", "setup1", "--budget", "2", "--seeds", "1", "--duration", "0.1",
         "--workers", "1"],
        ["forcemap", "--setup", "1", "--nx", "5", "--ny", "3"],
    ],
    ids=lambda c: c[0],
)
def test_unwritable_output_is_one_line_and_exit_2(cmd, tmp_path, capsys):
    for what, (out, needle) in _out_cases(tmp_path).items():
        target = out / "m.csv" if cmd[0] == "forcemap" else out
        assert main([*cmd, "--out", str(target)]) == 2, what
        err = one_line_error(capsys)
        assert "--out" in err and needle in err, (what, err)


def test_unwritable_default_runs_folder(monkeypatch, tmp_path, capsys):
    monkeypatch.chdir(_unwritable(tmp_path).parent)  # runs/ cannot be made here
    assert main(["run", "setup1", "--duration", "0.1", "--quiet"]) == 2
    assert "cannot create" in one_line_error(capsys)
    assert main(["compare", "--periods", "1", "--quiet"]) == 2
    assert "cannot create" in one_line_error(capsys)


def _fixed_clock():
    import time

    t = time.struct_time((2026, 12, 15, 6, 0, 0, 1, 349, 0))
    return lambda: t


def test_runs_started_in_the_same_second_never_share_a_folder(tmp_path, monkeypatch):
    """Issue 18: two `sandbox run setup1` in the same second shared one folder, and its
    params.json said seed 3 while its metrics.json said seed 0."""
    import sandbox.checks as checks

    monkeypatch.chdir(tmp_path)
    clock = _fixed_clock()
    real = checks.unique_run_dir
    monkeypatch.setattr(checks, "unique_run_dir", lambda name: real(name, clock=clock))
    import sandbox.tasks.runner as runner

    monkeypatch.setattr(runner, "unique_run_dir", lambda name: real(name, clock=clock))
    for seed in (3, 0):
        assert main(["run", "setup1", "--duration", "0.2", "--seed", str(seed), "--quiet",
                     "--no-plots"]) == 0
    dirs = sorted(Path("runs").iterdir())
    assert [d.name for d in dirs] == ["setup1-20261215-060000", "setup1-20261215-060000-2"]
    for d, seed in zip(dirs, (3, 0), strict=True):
        assert json.loads((d / "params.json").read_text())["seed"] == seed
        assert json.loads((d / "metrics.json").read_text())["seed"] == seed


def test_unique_run_dir_from_many_threads(tmp_path):
    """The folder is claimed by an exclusive mkdir: concurrent callers never get the same one."""
    from concurrent.futures import ThreadPoolExecutor

    from sandbox.checks import unique_run_dir

    clock = _fixed_clock()
    with ThreadPoolExecutor(8) as ex:
        got = list(ex.map(lambda _: unique_run_dir("s", tmp_path, clock), range(32)))
    assert len(set(got)) == 32 and all(p.is_dir() for p in got)


def test_one_explicit_out_from_many_threads(tmp_path):
    """Runs started at once with the same empty --out: exactly one gets the folder."""
    from concurrent.futures import ThreadPoolExecutor

    from sandbox.checks import fresh_run_dir
    from sandbox.errors import ConfigError

    out = tmp_path / "o"
    out.mkdir()

    def claim(_):
        try:
            return fresh_run_dir(out)
        except ConfigError:
            return None

    with ThreadPoolExecutor(8) as ex:
        got = list(ex.map(claim, range(16)))
    assert sum(g is not None for g in got) == 1


def test_existing_out_is_refused_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "o"
    base = ["run", "setup1", "--duration", "1", "--quiet", "--no-plots", "--out", str(out)]
    assert main([*base, "--seed", "3", "--screenshots", "0.5"]) == 0
    assert (out / "screenshot_0.5s.png").exists()
    assert main([*base, "--seed", "0"]) == 2
    assert "--overwrite" in one_line_error(capsys)
    assert json.loads((out / "params.json").read_text())["seed"] == 3  # untouched
    assert main([*base, "--seed", "0", "--screenshots", "", "--overwrite"]) == 0
    assert not list(out.glob("screenshot_*"))  # cleared: nothing stale from the first run
    assert json.loads((out / "params.json").read_text())["seed"] == 0
    assert json.loads((out / "metrics.json").read_text())["seed"] == 0


def test_overwrite_clears_only_a_run_folder(tmp_path, capsys):
    other = tmp_path / "notes"
    other.mkdir()
    (other / "thesis.tex").write_text("keep me")
    argv = ["run", "setup1", "--duration", "0.1", "--quiet", "--out", str(other)]
    assert main([*argv, "--overwrite"]) == 2
    assert "only a run folder" in one_line_error(capsys)
    assert (other / "thesis.tex").read_text() == "keep me"
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["run", "setup1", "--duration", "0.1", "--quiet", "--no-plots",
                 "--out", str(empty)]) == 0  # an empty folder is fine


def test_run_help_lists_the_task_keys(capsys):
    with pytest.raises(SystemExit):
        main(["run", "carry", "--help"])
    out = capsys.readouterr().out
    assert "task.dispense_s" in out and "task.liquid_x_m" in out
    assert "sandbox params --scenario carry" in out
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    assert "sandbox params --scenario NAME" in capsys.readouterr().out


def test_params_scenario_adds_the_task_block(capsys):
    assert main(["params", "--scenario", "extract"]) == 0
    out = capsys.readouterr().out
    assert "task.duration_s" in out and "marble.volume_m3" in out
    assert main(["params", "--scenario", "setup2", "--json"]) == 0
    tree = json.loads(capsys.readouterr().out)
    assert tree["task"]["duration_s"] == 50.0
    assert main(["params"]) == 0
    assert "task." not in capsys.readouterr().out


def test_capture_is_in_the_summary(tmp_path, capsys):
    out = tmp_path / "o"
    # magnets at 6 cm (the channel shortened so the housing stays outside it): captured
    assert main(["run", "setup1", "--set", "magnets.distance_m=0.06", "--set",
                 "channel.half_length_m=0.05", "--no-plots", "--out", str(out)]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert line.startswith("setup1: CAPTURED (marble 0 at t = "), line
    m = json.loads((out / "metrics.json").read_text())
    assert m["captured"] is True
    argv = ["run", "setup1", "--duration", "2", "--no-plots", "--out", str(tmp_path / "n")]
    assert main(argv) == 0
    assert "CAPTURED" not in capsys.readouterr().out


def test_event_ids_are_json_lists():
    from types import SimpleNamespace

    from sandbox.tasks.runner import _event_dict

    e = SimpleNamespace(t_s=1.5, kind="attach", data={"ids": (0, 1), "force_n": 1e-7})
    d = _event_dict(e)
    assert d == {"t": 1.5, "kind": "attach", "ids": [0, 1], "force_n": 1e-7}
    assert json.loads(json.dumps(d))["ids"] == [0, 1]


def test_unparsable_config(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("marble = [\n")
    assert main(["run", "setup1", "--config", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "does not parse" in one_line_error(capsys)


def test_toml_config_overrides(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[coil]\nfixed_current_a = 1.2\n[task]\nduration_s = 1.0\n")
    assert main(["run", "setup2", "--config", str(cfg), "--out", str(tmp_path / "o"),
                 "--quiet", "--no-plots"]) == 0
    p = json.loads((tmp_path / "o" / "params.json").read_text())["params"]
    assert p["coil"]["fixed_current_a"] == 1.2 and p["task"]["duration_s"] == 1.0


def test_ctrl_c_keeps_the_log_and_marks_metrics(tmp_path, monkeypatch):
    from sandbox.world import World

    real = World.advance_to

    def advance_then_interrupt(self, t_s):
        if t_s > 1.0:
            raise KeyboardInterrupt
        real(self, t_s)

    monkeypatch.setattr(World, "advance_to", advance_then_interrupt)
    # run_loop's path (the lean loop's Ctrl-C: tests/tasks/test_lean.py)
    monkeypatch.setattr("sandbox.tasks.lean.run_lean", lambda *a, **k: None)
    out = tmp_path / "o"
    assert main(["run", "setup1", "--out", str(out), "--quiet"]) == 130
    with (out / "log.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert 25 <= len(rows) <= 35 and float(rows[-1]["t_s"]) <= 1.0
    m = json.loads((out / "metrics.json").read_text())
    assert m["interrupted"] is True and m["sim_s"] == pytest.approx(float(rows[-1]["t_s"]))


def test_forcemap_setup3_has_a_stable_point(tmp_path, capsys):
    out, png = tmp_path / "m.csv", tmp_path / "m.png"
    assert main(["forcemap", "--setup", "3", "--out", str(out), "--png", str(png),
                 "--nx", "81", "--ny", "11"]) == 0
    assert out.read_text().splitlines()[0] == "x_m,y_m,fx_n,fy_n,fmag_n"
    assert png.stat().st_size > 10_000
    assert "x = 0.000 cm (stable)" in capsys.readouterr().out
    with out.open() as fh:
        rows = [r for r in csv.DictReader(fh) if float(r["y_m"]) == 0.0]
    fx = {round(float(r["x_m"]), 6): float(r["fx_n"]) for r in rows}
    left = [v for x, v in fx.items() if -0.05 < x < -0.001]
    right = [v for x, v in fx.items() if 0.001 < x < 0.05]
    assert all(v > 0 for v in left) and all(v < 0 for v in right)  # pushed back to the centre


def test_params_lists_units_and_json(capsys):
    assert main(["params"]) == 0
    out = capsys.readouterr().out
    assert "marble.volume_m3" in out and "m^3" in out and "coil.k_t_per_a" in out
    assert main(["params", "--json"]) == 0
    tree = json.loads(capsys.readouterr().out)
    assert tree["coil"]["k_t_per_a"] == pytest.approx(1.817e-3)


def test_docs_parameters_is_current():
    from sandbox.docgen import parameters_markdown

    path = Path(__file__).resolve().parents[2] / "docs" / "parameters.md"
    assert path.read_text() == parameters_markdown(), "run: python -m sandbox.docgen"


def test_video_has_one_frame_per_tick(tmp_path):
    import cv2

    out = tmp_path / "v"
    assert main(["run", "setup1", "--duration", "1", "--video", "--no-plots", "--quiet",
                 "--out", str(out)]) == 0
    cap = cv2.VideoCapture(str(out / "video.mp4"))
    try:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        ok, frame = cap.read()
    finally:
        cap.release()
    assert ok and frame.shape[2] == 3 and n == 31


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGHUP"])
def test_sigterm_and_sighup_end_a_run_like_ctrl_c(tmp_path, sig):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "o"
    # an hour simulated, slowed by a video, so the signal lands mid-run however fast the
    # machine (a 50 s run could end between the log's first flush and the signal)
    p = subprocess.Popen([sys.executable, "-m", "sandbox", "run", "setup1", "--out", str(out),
                          "--quiet", "--no-plots", "--video", "--seed", "2",
                          "--set", "task.duration_s=3600"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and p.poll() is None:
        log = out / "log.csv"  # buffered: it appears at the first flush (within a second)
        if log.exists() and log.stat().st_size > 0:
            break
        time.sleep(0.05)
    assert p.poll() is None, p.communicate()
    p.send_signal(getattr(signal, sig))
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    with (out / "log.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    m = json.loads((out / "metrics.json").read_text())
    assert m["interrupted"] is True and rows
    # every tick the loop ran is in the log: the buffer was flushed on the signal
    assert m["sim_s"] == pytest.approx(float(rows[-1]["t_s"]))
    assert float(rows[-1]["t_s"]) < 3600.0


def test_reader_closing_the_pipe_is_quiet() -> None:
    """`sandbox params | head -1`: no traceback, no error line, the SIGPIPE status 141."""
    import fcntl
    import os
    import subprocess
    import sys

    r, w = os.pipe()
    fcntl.fcntl(w, 1031, 4096)  # F_SETPIPE_SZ: smaller than the listing, so the writer blocks
    proc = subprocess.Popen([sys.executable, "-m", "sandbox", "params"], stdout=w,
                            stderr=subprocess.PIPE)
    os.close(w)
    with os.fdopen(r, "rb") as reader:
        assert reader.readline().startswith(b"marble.")
    _, err = proc.communicate(timeout=60)
    assert err == b""
    assert proc.returncode == 141
