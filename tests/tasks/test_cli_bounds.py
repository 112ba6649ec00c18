"""Bounded inputs (issue 24): every input that hung, exhausted memory, raised a traceback or
exited 1 is one line and exit 2, quickly.

The files are read in a subprocess with a timeout, as a user would meet them (a FIFO blocks
the process, a MemoryError may kill it): ``python -m sandbox`` for a FIFO (the one end-to-end
case of each entry point), the others in one subprocess that runs each case through
:func:`sandbox.cli.main` under its own alarm (:data:`BATCH`); the options, once parsed,
in-process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

BIG = "9" * 5000  # more digits than Python's int() accepts (4300)


def _sandbox(argv: list[str], cwd: Path, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sandbox", *argv], cwd=cwd, timeout=timeout,
                          capture_output=True, text=True, stdin=subprocess.DEVNULL)


BATCH = r"""
import contextlib, io, json, signal, sys, traceback
from sandbox.cli import main

class Hang(BaseException):
    pass

def alarm(signum, frame):
    raise Hang()

signal.signal(signal.SIGALRM, alarm)
out = []
for argv in json.load(sys.stdin):
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            signal.setitimer(signal.ITIMER_REAL, 30.0)
            try:
                status = main(argv)
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
    except Hang:
        status = "hang"
    except BaseException:
        status = "traceback"
        err.write(traceback.format_exc())
    out.append([status, err.getvalue()])
print(json.dumps(out))
"""
"""Runs ``sandbox ARGV`` for each ARGV (JSON on stdin) in one interpreter; prints
[status, stderr] for each (an exception: "traceback", a case still running after 30 s: "hang")."""


def _batch(cases: list[list[str]], cwd: Path) -> dict[tuple[str, ...], subprocess.CompletedProcess]:
    """``sandbox ARGV`` for each of ``cases``, in one subprocess (:data:`BATCH`), by argv."""
    r = subprocess.run([sys.executable, "-c", BATCH], cwd=cwd, timeout=60 + 30 * len(cases),
                       input=json.dumps(cases), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    return {tuple(argv): subprocess.CompletedProcess(argv, status, "", err)
            for argv, (status, err) in zip(cases, got, strict=True)}


def _one_line(r: subprocess.CompletedProcess, *needles: str) -> str:
    err = r.stderr.strip()
    assert r.returncode == 2, (r.returncode, err[-2000:])
    assert "Traceback" not in err and err.count("\n") == 0, err[-2000:]
    for n in needles:
        assert n in err, err
    return err


def _calibration(path: Path, **extra) -> Path:
    import json

    d = {"kind": "fm-camera-calibration", "version": 1, "ax_m_per_px": 1e-4,
         "bx_m": -0.032, "ay_m_per_px": 1e-4, "by_m": -0.012, **extra}
    path.write_text(json.dumps(d))
    return path


FILES = {
    "big-int.toml": f"[sim]\nseed = {BIG}\n",
    "big-int.json": '{"params": {"sim": {"seed": ' + BIG + '}}}',
    "long-int.toml": "[sim]\nseed = 1" + "0" * 40 + "\n",  # Python reads it, the bound does not
    "deep.json": '{"a": ' + "[" * 100_000 + "]" * 100_000 + "}",
    "deep.toml": "a = " + "[" * 100_000 + "]" * 100_000 + "\n",
    "deep-table.toml": "[" + ".".join(["k"] * 200) + "]\nx = 1\n",
    "huge.json": '{"x": "' + "a" * (9 * 2**20) + '"}',
}


def _make_files(d: Path) -> Path:
    for name, text in FILES.items():
        (d / name).write_text(text)
    if hasattr(os, "mkfifo"):
        os.mkfifo(d / "fifo.toml")
    (d / "afile").write_text("x")
    os.symlink("/dev/zero", d / "zero.toml")  # endless: a MemoryError once
    os.symlink("/dev/zero", d / "zero.json")
    return d


@pytest.fixture
def files(tmp_path):
    return _make_files(tmp_path)


CONFIG_CASES = [
    ("fifo.toml", "not a regular file"),
    ("zero.toml", "not a regular file"),
    ("zero.json", "not a regular file"),
    ("big-int.toml", "digits"),
    ("big-int.json", "digits"),
    ("long-int.toml", "sim.seed has more than 30 digits"),
    ("deep.json", "nested deeper than 32 levels"),
    ("deep.toml", "nested deeper than 32 levels"),
    ("deep-table.toml", "nested deeper than 32 levels"),
    ("huge.json", "allowed at most 8388608 bytes"),
]


def _config_argvs(name: str) -> list[list[str]]:
    return [["run", "setup1", "--duration", "0.1", "--config", name],
            ["hw", "emulate", "--config", name]]


@pytest.fixture(scope="module")
def config_outcomes(tmp_path_factory):
    """Every config case but the FIFO's (``python -m sandbox`` below), in one subprocess."""
    d = _make_files(tmp_path_factory.mktemp("bounds"))
    cases = [argv for name, _ in CONFIG_CASES if name != "fifo.toml"
             for argv in _config_argvs(name)]
    return _batch(cases, d)


@pytest.mark.parametrize("name, needle", CONFIG_CASES)
def test_a_config_that_hung_or_crashed_is_one_line(files, config_outcomes, name, needle):
    if name.startswith("fifo") and not (files / name).exists():
        pytest.skip("no FIFOs here")
    for argv in _config_argvs(name):
        r = _sandbox(argv, files) if name == "fifo.toml" else config_outcomes[tuple(argv)]
        _one_line(r, "config", needle)


def test_a_calibration_that_crashed_is_one_line(files):
    cal = {
        "fifo": files / "fifo.toml",
        "/dev/zero": files / "zero.json",
        "long number": files / "long.json",
        "deep": files / "deep.json",
        "big field": _calibration(files / "bigfield.json", homography="x" * 200_000),
    }
    (files / "long.json").write_text('{"kind": "fm-camera-calibration", "version": 1, '
                                     '"ax_m_per_px": 1' + "0" * 131_072 + "}")
    argvs = {what: ["hw", "run", "setup1", "--port", "/nonexistent/tty", "--camera", "x",
                    "--calib", str(path), "--duration", "0.1"] for what, path in cal.items()}
    # the FIFO through `python -m sandbox`, the others in one subprocess
    batch = _batch([a for what, a in argvs.items() if what != "fifo"], files)
    for what, argv in argvs.items():
        r = _sandbox(argv, files) if what == "fifo" else batch[tuple(argv)]
        _one_line(r, "calibration file")
        assert what  # the case's name, for the report of a failure


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["sweep", "setup1", "--grid", "control.kp_per_c=-1:-2:1e9", "--out", "sw"],
         "allowed 1 .. 10000 points per axis"),
        (["sweep", "setup1", "--grid", "kp=-1:-2:1000", "--grid", "ki=-1:0:1000",
          "--out", "sw"], "allowed at most 100000 runs"),
        (["sweep", "setup1", "--grid", "beta=1,2", "--seeds", "100001", "--out", "sw"],
         "argument --seeds"),
        (["robust", "setup1", "--uncertain", "beta=5%", "--runs", "1" + "0" * 59, "--out", "r"],
         "argument --runs"),
        (["fit", "RUN", "--fit", "beta", "--bootstrap", "1" + "0" * 59],
         "argument --bootstrap"),
        (["fit", "RUN", "--fit", "beta", "--segment-s", "1e308"], "(0, 3600] s"),
        (["hw", "run", "setup1", "--port", "x", "--camera", "y", "--baud", "9" * 80],
         "argument --baud"),
        (["hw", "emulate", "--seed", "9" * 400], "argument --seed"),
        (["run", "setup1", "--seed", "9" * 400], "argument --seed"),
        (["run", "setup1", "--out", "x" * 300, "--duration", "0.1"], "File name too long"),
        (["hw", "emulate", "--log", "."], "--log"),
        (["hw", "emulate", "--calib-out", "afile/cal.json"], "--calib-out"),
        (["hw", "emulate", "--log", "afile/log.csv"], "--log"),
        # argparse's own errors: one line naming the command, no usage block
        (["run"], "sandbox run: error: the following arguments are required: name"),
        (["hw", "run", "setup1"], "sandbox hw run: error: the following arguments are "
         "required: --port, --camera (see --help)"),
        (["sweep", "setup1", "--workers", "abc", "--out", "x"], "sandbox sweep: error:"),
        (["nosuch"], "sandbox: error: argument COMMAND: invalid choice"),
        (["run", "setup1", "--bogus"], "unrecognized arguments: --bogus"),
    ],
)
def test_bad_inputs_are_one_line_exit_2(files, argv, needle, monkeypatch, capsys):
    # in-process (none of these can block or exhaust the test's process once parsed)
    from sandbox.cli import main

    monkeypatch.chdir(files)
    if argv[:2] == ["fit", "RUN"]:
        (files / "RUN").mkdir()
    status = main(argv)
    err = capsys.readouterr().err
    _one_line(subprocess.CompletedProcess(argv, status, "", err), needle)
    assert not (files / "sw").exists() and not (files / "r").exists()


def test_fit_out_unwritable_is_exit_2_before_the_fit(files, monkeypatch, capsys):
    from sandbox.cli import main  # in-process: neither can block once parsed

    monkeypatch.chdir(files)
    assert main(["run", "setup1", "--duration", "2", "--quiet", "--no-plots",
                 "--out", "run"]) == 0
    capsys.readouterr()
    status = main(["fit", "run", "--fit", "beta", "--out", "afile/fitted.toml"])
    _one_line(subprocess.CompletedProcess([], status, "", capsys.readouterr().err),
              "--out", "afile/fitted.toml")


def test_help_still_prints_the_usage(files):
    r = _sandbox(["hw", "run", "--help"], files)
    assert r.returncode == 0 and r.stdout.startswith("usage: sandbox hw run")
    assert "--baud" in r.stdout


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_a_run_folder_with_a_fifo_for_metrics_loads_in_the_viewer(files, monkeypatch):
    """`sandbox view` reads a run folder's metrics.json: a FIFO there used to block it."""
    pytest.importorskip("aiohttp")
    from sandbox.cli import main

    monkeypatch.chdir(files)
    assert main(["run", "setup1", "--duration", "0.2", "--quiet", "--no-plots",
                 "--out", "run"]) == 0
    (files / "run" / "metrics.json").unlink()
    os.mkfifo(files / "run" / "metrics.json")
    code = "import sys; from sandbox.view.rundir import RunDir; print(RunDir(sys.argv[1]).metrics)"
    r = subprocess.run([sys.executable, "-c", code, str(files / "run")], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "{}", r.stderr[-2000:]


def test_a_file_name_too_long_for_the_file_system_is_bad_input(tmp_path, capsys):
    """Found by the 2,000-case fuzz: `array map` with a 400-character layout name was an
    OSError (ENAMETOOLONG) through the generic file-failure path, exit 1."""
    from sandbox.cli import main

    assert main(["array", "map", str(tmp_path / ("9" * 400)), "--marbles", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "File name too long" in err[0] and len(err[0]) < 200
