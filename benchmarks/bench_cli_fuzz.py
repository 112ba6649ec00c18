"""``python -m benchmarks.bench_cli_fuzz [--cases 2000] [--seed 0] [--timeout 30]``: a
hypothesis fuzz of the whole command line (issue 24).

Every subcommand of ``sandbox`` (``hw ...`` included) is found by walking the argparse
parsers, and every option of each by its actions: nothing here lists them, so a new one is
fuzzed as soon as it exists. Each example is an argument list built from the subcommand's own
options, with values from pools of adversarial tokens (negative, NaN, huge, 400-digit numbers,
malformed lists, FIFOs, ``/dev/zero``, 100,000-deep JSON/TOML, random bytes, unwritable and
300-character paths...). Options that decide how long a valid run takes draw from small
values (``--duration 0.1``), and a few pieces that serve or compute for minutes by design (the
emulator's and the viewer's servers, ``compare``'s 50 s runs, ``reproduce``'s sections,
figure drawing) are replaced by stand-ins (:func:`stubs`) that keep every check before them.

Each example runs in-process through :func:`sandbox.cli.main`, in a fresh folder, under a
SIGALRM timeout. Its outcome is one of: ``ok`` (exit 0), ``bad input`` (exit 2 with exactly
one line on stderr), or a failure: ``traceback`` (an exception escaped ``main``, or stderr
holds a traceback), ``hang`` (the timeout), ``multi-line`` (exit 2 with more than one line),
``exit N`` (any other status, e.g. 1). A ``--policy`` whose own code raises is left out: that
is a failed run by design (exit 1, the policy's stack shown for its author); the pools name
policies that cannot be loaded. The test suite runs a few hundred examples
(``tests/tasks/test_cli_fuzz.py``); this benchmark runs thousands and prints the counts.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import random
import signal
import sys
import tempfile
import time
import traceback
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# ------------------------------------------------------------------------ the value pools

HUGE_INT = "9" * 400
NUMBERS = ["0", "1", "-1", "2", "0.5", "-0.5", "3", "1e300", "-1e300", "1e308", "1e-12", "nan",
           "inf", "-inf", "abc", "", "1,2", "0x10", " 7 ", HUGE_INT, "-" + HUGE_INT,
           "99999999999", "1_000"]
LONG_NAME = "x" * 300
PATHS = ["out", "afile", "afile/sub", "noise.toml", "noise.json", "bad.toml", "ok.toml",
         "/sys/fm-sandbox-fuzz/out", "missing/dir/x", ".", "sweepdir", "empty.csv",
         "fifo.toml", "zero.toml", "zero.json", "deep.json", "deep.toml", "bigint.toml",
         "bigint.json", "cal.json", "badcal.json", "deepcal.json", LONG_NAME, "run",
         "coil.csv"]
SETS = ["marble.beta=2", "marble.beta=-1", "marble.beta=nan", "marble.beta=", "=3", "noequals",
        "marble.volum_m3=1e-8", "coil.model=loops", "coil.model=magic", "sim.seed=1.5",
        "magnets.distance_m=0.01", "channel.half_length_m=0.05", "task.duration_s=0.1",
        "task.duration_s=-1", "camera.fps=1e9", "disturbance.force_std_n=1e-7", "kp=-3",
        "control.kp_per_c=1", f"sim.seed={HUGE_INT}", "marble.beta=1e308",
        "control.kind=lqi", "control.map=vector", "observer.kind=none"]
SCENARIOS = ["setup1", "setup2", "setup3", "two-marbles", "mixing-a", "mixing-b", "carry",
             "extract", "identify", "lean", "nosuch", "", "SETUP1"]
GRIDS = ["beta=1,2", "beta=a,b", "beta=1,,2", "beta=0.5:1.5:2", "beta=1:2:0", "beta=1:2:1",
         "beta=-1:1:2", "beta=1:2:2:log", "coil.model=uniform,loops", "distance=0.05,0.1",
         "latency=0,1", "nosuch=1,2", "beta", "=1,2", "sim.seed=1,2", "kp=-1,-2",
         "control.kp_per_c=-1:-2:1e9", "beta=1:2:1e308", "kp=-1:-2:5000"]
SAMPLES = ["beta=uniform(0.5,2)", "beta=uniform(2,1)", "beta=normal(1,0.01)", "beta=gauss(1,2)",
           "beta=uniform(-1,1)", "chi=loguniform(0.5,2)", "chi=loguniform(-1,2)",
           "latency=uniform(0,2)", "beta=uniform(a,b)", "beta=", "beta=uniform(1,1e308)"]
UNCERTAIN = ["beta=20%", "chi=±10%", "beta=1.2:0.1", "k=uniform(1e-3,2e-3)", "beta=0%",
             "beta=-5%", "beta=abc", "moment=10%", "coil.model=10%", "nosuch=10%", "beta",
             "beta=1e308%"]
SCREENSHOTS = ["0", "0.1", "0,0.1", "1,,2", "-1", "5", "nan", "", ",", "a,b", "0.05,0.05"]
TIMEOUTS = ["0", "0.01", "-1", "nan", "abc", "1e308"]
COUNTS = ["1", "2", "0", "-1", "abc", HUGE_INT, "99999999999"]
PORTS = ["0", "-1", "70000", "abc", "", HUGE_INT]  # never a fixed port another run may hold

#: Pools by option flag (``(subcommand path, flag)`` first): for options whose values decide
#: how long a run takes, or that name files, ports, hosts. Others: NUMBERS for int/float
#: options, NUMBERS and PATHS for the rest.
POOLS: dict[Any, list[str]] = {
    "--duration": ["0.05", "0.1", "0.2", "0", "-1", "nan", "inf", "abc", "1e-9", "1e308"],
    "--set": SETS,
    "--config": PATHS,
    "--out": PATHS,
    "--log": PATHS,
    "--calib-out": PATHS,
    "--calib": PATHS,
    "--trace": PATHS,
    "--sample-from-fit": PATHS,
    "--from-fit": PATHS,
    "--validate": ["run", "afile", ".", "missing", "sweepdir"],
    "--png": ["m.png", "m.jpgx", "m", "afile/m.png", "/sys/fm-sandbox-fuzz/m.png", "m.svg"],
    "--screenshots": SCREENSHOTS,
    "--grid": GRIDS,
    "--sample": SAMPLES,
    "--uncertain": UNCERTAIN,
    "--samples": COUNTS,
    "--seeds": COUNTS,
    "--runs": COUNTS,
    "--budget": ["1", "2", "3", "0", "-1", "abc", HUGE_INT],
    "--max-runs": ["0", "1", "2", "-1", "abc"],
    "--workers": ["1", "0", "-2", "100000", "abc", HUGE_INT],
    "--ensemble": ["1", "2", "0", "-1", HUGE_INT],
    "--bootstrap": ["0", "1", "2", "-1", "1" + "0" * 59],
    "--segment-s": ["1", "4", "0", "-1", "nan", "1e308", "1e-300"],
    "--latency-range": ["0:2", "2:1", "0:1000", "a:b", "1", ""],
    "--fit": ["beta", "beta,k", "nosuch", "", "latency", "beta,beta"],
    "--metric": ["mae_mm", "maee", "energy_j", "", "n_captured", "actuators.coil_current_a.max"],
    "--setups": ["1", "1,2", "4", "a", "1,1", ""],
    "--scenarios": ["setup1", "setup1,setup1", "nosuch", ","],
    "--controllers": ["pi_ff", "pid,lqi", "nosuch", "", ","],
    "--maps": ["paper", "axis", "nosuch", ""],
    "--conditions": ["nominal", "nosuch", ""],
    "--params": ["kp", "kp,ki", "beta", "ki,ki", "", "task.period_s", "nosuch"],
    "--bounds": ["kp=-20:-0.1", "kp=1:2", "kp=-1:1", "kp=a:b", "kp", "beta=1:2"],
    "--objective": ["mae", "mae+energy", "energy"],
    "--energy-weight": ["0", "0.01", "-1", "nan"],
    "--periods": ["1", "0.5,1", "-1", "0", "a", "", "1,,2", "1e308"],
    "--cycles": ["0.1", "1", "0", "-1", "nan", "1e9"],
    "--amplitude-m": ["0.01", "0", "-0.01", "1", "nan"],
    "--nx": ["2", "5", "11", "0", "-5", "1", "100000", "abc", HUGE_INT],
    "--ny": ["2", "3", "0", "-1", "abc"],
    "--y-half-m": ["0.01", "0", "-1", "nan", "5"],
    "--theta": ["0", "90", "400", "-10", "nan", "abc"],
    "--current": ["0", "1", "-1", "9", "nan", "abc"],
    "--seed": ["0", "3", "-1", "1.5", "abc", "99999999999999999999", HUGE_INT],
    "--seed-base": ["0", "2", "-1", "abc", HUGE_INT],
    "--sample-seed": ["0", "1", "-1", HUGE_INT],
    "--x": ["marble.beta", "beta", "nosuch"],
    "--y": ["marble.beta", "seed", "nosuch"],
    "--only": ["scenarios", "forcemap", "nosuch", "", ","],
    # the rig: nothing here can reach a device, a server or a real camera
    ("hw", "run", "--port"): ["/nonexistent/ttyFUZZ", "socket://127.0.0.1:9", "", "COM3"],
    "--camera": ["file:/nonexistent/v.mp4", "abc", "tcp://127.0.0.1:9", ""],
    ("view", "--port"): PORTS,
    "--view-port": PORTS,
    "--tcp": PORTS,
    "--host": ["127.0.0.1", "localhost", "", "::1", "0.0.0.0"],  # no name that needs DNS
    "--live-wait": ["0", "0.05", "-1", "nan", "1e308"],
    "--record-every": ["0", "0.5", "-1", "nan", "1e308"],
    "--pace": ["1000", "1e6", "0", "-1", "nan", "1e308"],
    "--banner-timeout": TIMEOUTS,
    "--camera-timeout": TIMEOUTS,
    "--timeout": TIMEOUTS,
    "--baud": ["115200", "0", "-1", "abc", "9" * 60],
    "--spacing-m": ["0.01", "0", "-1", "nan", "2"],
    "--strip": ["0,10", "10", "a,b", ""],
    "--speed": ["1", "0", "-1", "nan", "1e308"],
    "--delay-ms": ["0", "1", "-1", "nan", "1e308"],
    "--stall-at": ["0", "1", "-1", "nan", "1e308"],
    "--disconnect-at": ["0", "1", "-1", "nan", "1e308"],
    "--light-marbles": ["0", "1", "-1", "5", HUGE_INT],
    # only policies that cannot be loaded: one whose callable raises is the user's code
    # failing, a failed run (exit 1 with that code's stack: tests/hardware/test_hw_issue24.py)
    "--policy": ["nosuch:f", "", "math:nosuch", "nosuchmodule:f", "math", "afile:f",
                 "noise.toml:f"],
}
#: Options never drawn: --scheduler would start a Dask cluster or wait for a scheduler;
#: --write-docs would write into the repository's docs/.
SKIP = {"--scheduler", "--write-docs"}
#: Options drawn most of the time, so that some examples get past the "nothing to do" checks.
LIKELY: dict[tuple[str, ...], list[str]] = {
    ("sweep",): ["--grid", "--out"],
    ("robust",): ["--uncertain", "--out"],
    ("tune",): ["--out"],
    ("sweep-plot",): ["--x"],
    ("hw", "calibrate-camera"): ["--spacing-m"],
}
#: Positionals by their dest: scenario names, folders, data files.
POSITIONALS = {"name": SCENARIOS, "scenario": SCENARIOS, "data": PATHS,
               "dir": ["sweepdir", "sweepdir", "afile", "noise.toml", "empty.csv", ".", "x/y",
                       "fifo.toml"],
               "runs": ["run", "run", "afile", ".", "missing", "sweepdir", "fifo.toml"],
               "run_dirs": ["run", "run", "afile", ".", "missing", "sweepdir"]}

#: Options appended when an example lacks them, so that its valid cases finish fast (short
#: runs, one worker, a free port for a live page, small tables). Every subcommand not named
#: here runs as drawn (a new command too: if it hangs, the fuzz says so).
SHORT = [["--duration", "0.1"]]
LIVE_PORT = [["--view-port", "0"]]  # --live on any free port, not the default 8765
SWEEPING = [*SHORT, ["--workers", "1"]]
FAST: dict[tuple[str, ...], list[list[str]]] = {
    ("forcemap",): [["--nx", "21"], ["--ny", "5"]],
    ("run",): [*SHORT, *LIVE_PORT],
    ("view",): [["--port", "0"]],
    ("sweep",): [*SWEEPING, ["--max-runs", "2"]],
    ("robust",): [*SWEEPING, ["--runs", "2"], ["--no-plot"]],
    ("tune",): [*SWEEPING, ["--budget", "2"]],
    ("bench-controllers",): [*SWEEPING, ["--runs", "1"], ["--scenarios", "setup1"],
                             ["--controllers", "pi_ff"], ["--maps", "paper"],
                             ["--conditions", "nominal"], ["--no-plot"]],
    ("reproduce",): [["--workers", "1"]],
    ("fit",): [["--no-plots"]],
    ("hw", "run"): [*SHORT, *LIVE_PORT],
}
#: Hypothesis examples per subcommand in the test suite's few hundred cases (the run-heavy
#: ones fewer), on top of :func:`each_option`'s one case per option, which already tries every
#: option of every subcommand; these vary the positionals, the option mixes and the stray
#: tokens (``--help``, ``--bogus``...). The benchmark's ``--cases 2000`` runs the rest.
TEST_EXAMPLES = {("run",): 8, ("sweep",): 6, ("robust",): 4, ("tune",): 4,
                 ("compare",): 3, ("fit",): 3, ("bench-controllers",): 3, ("reproduce",): 3}
TEST_DEFAULT = 6


def leaves(parser: argparse.ArgumentParser,
           path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    """(path, subparser) of every leaf subcommand, e.g. (("hw", "run"), parser)."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
        return
    for name, p in subs[0].choices.items():
        yield from leaves(p, (*path, name))


def all_leaves() -> dict[tuple[str, ...], argparse.ArgumentParser]:
    """Every leaf subcommand of ``sandbox``, from its parser."""
    from sandbox.cli import build_parser

    return dict(leaves(build_parser()))


def _pool(path: tuple[str, ...], action: argparse.Action) -> list[str]:
    flag = action.option_strings[-1]
    pool = POOLS.get((*path, flag)) or POOLS.get(flag)
    if pool is None:
        numeric = action.type in (int, float) or getattr(action.type, "__name__", "") in (
            "whole number", "number")
        pool = NUMBERS if numeric else NUMBERS + PATHS
    return pool


def argv_strategy(path: tuple[str, ...], parser: argparse.ArgumentParser):
    """A hypothesis strategy of argument lists for the subcommand ``path``."""
    from hypothesis import strategies as st

    mostly = st.sampled_from([True] * 7 + [False])  # a required option sometimes left out
    opts = [a for a in parser._actions
            if a.option_strings and a.dest != "help" and a.option_strings[-1] not in SKIP]
    pos = [a for a in parser._actions if not a.option_strings]

    def tokens(a: argparse.Action):
        flag = a.option_strings[-1]
        if a.nargs == 0:
            return st.just([flag])
        if a.choices is not None:
            values = st.sampled_from([*map(str, a.choices), "bogus"])
        else:
            values = st.sampled_from(_pool(path, a))
        hi = 3 if a.nargs in ("+", "*") else 1
        return st.lists(values, min_size=1, max_size=hi).map(lambda v: [flag, *v])

    @st.composite
    def build(draw) -> list[str]:
        argv = list(path)
        for a in pos:
            if draw(mostly):  # now and then a positional is missing
                n = draw(st.integers(1, 2)) if a.nargs in ("+", "*") else 1
                for _ in range(n):
                    argv.append(draw(st.sampled_from(POSITIONALS.get(a.dest, NUMBERS))))
        chosen = (draw(st.lists(st.sampled_from(opts), max_size=6, unique_by=lambda a: a.dest))
                  if opts else [])
        likely = set(LIKELY.get(path, ()))
        extra = [a for a in opts
                 if (a.required or a.option_strings[-1] in likely) and a not in chosen]
        chosen += [a for a in extra if draw(mostly)]
        for a in chosen:
            argv += draw(tokens(a))
        if not draw(mostly):
            argv.append(draw(st.sampled_from(["--help", "--bogus", "-x", "--out=", "--"])))
        given = set(argv)
        for opt in FAST.get(path, []):
            if opt[0] not in given:
                argv += opt
        return argv

    return build()


def each_option(path: tuple[str, ...], parser: argparse.ArgumentParser,
                seed: int = 0) -> list[list[str]]:
    """One argument list per option of ``path``: its positionals and required options
    (valid values), that option with a value from its pool (seeded ``random``), and the
    :data:`FAST` options; so every option is tried at least once, whatever hypothesis draws."""
    rng = random.Random(f"{seed}:{' '.join(path)}")
    opts = [a for a in parser._actions
            if a.option_strings and a.dest != "help" and a.option_strings[-1] not in SKIP]
    base = list(path)
    for a in parser._actions:
        if not a.option_strings:
            base.append(POSITIONALS.get(a.dest, NUMBERS)[0])
    for a in opts:
        if a.required:
            base += [a.option_strings[-1], _pool(path, a)[0]]
    cases = []
    for a in opts:
        flag = a.option_strings[-1]
        if a.nargs == 0:
            argv = [*base, flag]
        elif a.choices is not None:
            argv = [*base, flag, str(rng.choice([*a.choices, "bogus"]))]
        else:
            argv = [*base, flag, rng.choice(_pool(path, a))]
        if a.required:
            argv = [*base]  # the required option is there already: its pool's first value
            i = argv.index(flag)
            argv[i + 1] = rng.choice(_pool(path, a))
        given = set(argv)
        for opt in FAST.get(path, []):
            if opt[0] not in given:
                argv += opt
        cases.append(argv)
    return cases


# ------------------------------------------------------------------------ the files

def make_files(root: Path) -> None:
    """The files the PATHS tokens name, fresh in each example's folder."""
    rng = random.Random(7)
    noise = bytes(rng.randrange(256) for _ in range(300))
    (root / "afile").write_text("not a folder\n")
    (root / "noise.toml").write_bytes(b"\xff" + noise)
    (root / "noise.json").write_bytes(b"\xfe" + noise)
    (root / "bad.toml").write_text("marble = [\n")
    (root / "ok.toml").write_text("[task]\nduration_s = 0.1\n")
    (root / "empty.csv").write_text("")
    (root / "coil.csv").write_text("current_a,field_mt\n0,0\n1,5\n2,10.1\n")
    (root / "deep.json").write_text('{"a": ' + "[" * 100_000 + "]" * 100_000 + "}")
    (root / "deep.toml").write_text("a = " + "[" * 100_000 + "]" * 100_000 + "\n")
    (root / "bigint.toml").write_text("[sim]\nseed = " + "9" * 5000 + "\n")
    (root / "bigint.json").write_text('{"sim": {"seed": ' + "9" * 5000 + "}}")
    cal = {"kind": "fm-camera-calibration", "version": 1, "ax_m_per_px": 1e-4, "bx_m": -0.032,
           "ay_m_per_px": 1e-4, "by_m": -0.012}
    (root / "cal.json").write_text(json.dumps(cal))
    (root / "badcal.json").write_text(json.dumps({**cal, "ax_m_per_px": "x" * 140_000}))
    (root / "deepcal.json").write_text(json.dumps({**cal, "homography": 0})[:-1]
                                       + ', "h": ' + "[" * 50_000 + "]" * 50_000 + "}")
    for name in ("zero.toml", "zero.json"):
        os.symlink("/dev/zero", root / name)
    if hasattr(os, "mkfifo"):
        os.mkfifo(root / "fifo.toml")
    sweep = root / "sweepdir"
    sweep.mkdir()
    (sweep / "results.csv").write_text(
        "run_id,index,scenario,marble.beta,seed,status,error,mae_mm\n"
        "00000-aaaaaaaa,0,setup1,1.0,0,ok,,0.2\n00001-bbbbbbbb,1,setup1,2.0,0,ok,,0.3\n"
        "00002-cccccccc,2,setup1,3.0,0,failed,boom,\n"
    )
    run = _template_run()
    if run is not None:
        import shutil

        shutil.copytree(run, root / "run")


_TEMPLATE: list[Path | None] = []


def _template_run() -> Path | None:
    """A real run folder (a 12 s Setup 1 run, made once per process) for ``fit`` and ``view``."""
    if not _TEMPLATE:
        from sandbox.cli import main

        d = Path(tempfile.mkdtemp(prefix="cli-fuzz-run-")) / "run"
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            rc = main(["run", "setup1", "--duration", "12", "--quiet", "--no-plots",
                       "--out", str(d)])
        _TEMPLATE.append(d if rc == 0 else None)
    return _TEMPLATE[0]


# ------------------------------------------------------------------------ the stand-ins

class _NoWait:
    """``threading.Event`` for ``sandbox view``: its wait (serve until Ctrl-C) returns."""

    def wait(self, timeout: float | None = None) -> bool:
        return True


@contextlib.contextmanager
def stubs() -> Iterator[None]:
    """Stand-ins for the pieces that compute or serve for minutes by design; every check
    before them runs as it is."""
    import types
    from unittest import mock

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    import hardware.emulator
    import sandbox.cli.reproduce
    import sandbox.cli.view as view_cli
    import sandbox.tasks.compare as compare_mod

    real_compare = compare_mod.compare
    table: list[dict] = []

    def short_compare(periods, out_dir, *args, **kw):
        # a real table, of one short period, made on first use
        if not table:
            table.extend(real_compare([0.2], Path(tempfile.mkdtemp(prefix="cmp-")),
                                      min_duration_s=0.1))
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        return [dict(r) for r in table]

    def savefig(self, fname, *args, **kw):
        # drawing costs about a second under load; the format check and the write stay
        suffix = Path(str(fname)).suffix.lower().lstrip(".")
        if suffix not in FigureCanvasAgg.get_supported_filetypes():
            raise ValueError(f"Format {suffix!r} is not supported")
        Path(fname).write_bytes(b"")

    threading_ns = types.SimpleNamespace(Event=_NoWait)
    with contextlib.ExitStack() as stack:
        stack.enter_context(mock.patch.object(compare_mod, "compare", short_compare))
        stack.enter_context(mock.patch.object(Figure, "savefig", savefig))
        # the emulator serves its port until killed: its options are checked, not the server
        stack.enter_context(mock.patch.object(hardware.emulator, "run_emulator",
                                              lambda module, params, opt: 0))
        # the viewer serves until Ctrl-C: it binds its port, then returns
        stack.enter_context(mock.patch.object(view_cli, "threading", threading_ns))
        # reproduce's sections run for minutes: none is computed (its checks all run)
        stack.enter_context(mock.patch.object(sandbox.cli.reproduce, "collect",
                                              lambda *a, **k: {}))
        yield


# ------------------------------------------------------------------------ one example

class _Hang(BaseException):
    """Raised by the SIGALRM of :func:`run_case` (a BaseException: no ``except Exception``
    in the code under test swallows it)."""


@dataclass
class Outcome:
    """What one example did."""

    argv: list[str]
    status: int | None
    kind: str  # "ok", "bad input", "traceback", "hang", "multi-line", "exit N"
    stderr: str = ""
    seconds: float = 0.0

    @property
    def failed(self) -> bool:
        return self.kind not in ("ok", "bad input")


FAILURE_KINDS = ("traceback", "hang", "multi-line")


def run_case(argv: list[str], base: Path, timeout_s: float = 30.0) -> Outcome:
    """Run ``sandbox argv`` in-process in a fresh folder under ``base`` (its files from
    :func:`make_files`), at most ``timeout_s`` s; classify its outcome."""
    from sandbox.cli import main

    old_cwd = os.getcwd()
    err, out = io.StringIO(), io.StringIO()
    status: int | None = None
    kind = ""
    t0 = time.perf_counter()

    def on_alarm(signum, frame):
        raise _Hang()

    old_handler = signal.signal(signal.SIGALRM, on_alarm)
    with tempfile.TemporaryDirectory(dir=base) as d:
        os.chdir(d)
        try:
            make_files(Path(d))
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
                signal.setitimer(signal.ITIMER_REAL, timeout_s)
                try:
                    status = main(argv)
                except SystemExit as e:  # --help, --version (0)
                    status = e.code if isinstance(e.code, int) else 2
                finally:
                    signal.setitimer(signal.ITIMER_REAL, 0)
        except _Hang:
            kind = "hang"
        except BaseException as e:  # noqa: BLE001 - escaped main: a traceback for a user
            kind = "traceback"
            err.write("".join(traceback.format_exception(e)))
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old_handler)
            os.chdir(old_cwd)
    text = err.getvalue()
    if not kind:
        lines = [ln for ln in text.splitlines() if ln.strip()]
        if "Traceback (most recent call last)" in text:
            kind = "traceback"
        elif status == 0:
            kind = "ok"
        elif status == 2:
            kind = "bad input" if len(lines) == 1 and ": error: " in lines[0] else "multi-line"
        else:
            kind = f"exit {status}"
    return Outcome(argv, status, kind, text[-3000:], time.perf_counter() - t0)


def fuzz(examples: Callable[[tuple[str, ...]], int], seed: int | None = None,
         timeout_s: float = 30.0, paths: list[tuple[str, ...]] | None = None,
         on_case: Callable[[Outcome], None] | None = None,
         options_once: bool = True) -> list[Outcome]:
    """Run ``examples(path)`` hypothesis examples of every leaf subcommand (or of ``paths``),
    after one example per option (:func:`each_option`) with ``options_once``.

    ``seed`` None: derandomized (the same examples every time); else hypothesis's seed.
    No shrinking: each example runs once and its outcome is recorded.
    """
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import seed as hseed

    table = all_leaves()
    outcomes: list[Outcome] = []
    base = Path(tempfile.mkdtemp(prefix="cli-fuzz-"))
    with stubs():
        for path in paths or sorted(table):
            if options_once:
                for argv in each_option(path, table[path], seed or 0):
                    o = run_case(argv, base, timeout_s)
                    outcomes.append(o)
                    if on_case is not None:
                        on_case(o)
            n = examples(path)

            @settings(max_examples=n, deadline=None, derandomize=seed is None, database=None,
                      phases=[Phase.generate], suppress_health_check=list(HealthCheck))
            @given(argv=argv_strategy(path, table[path]))
            def check(argv):
                o = run_case(argv, base, timeout_s)
                outcomes.append(o)
                if on_case is not None:
                    on_case(o)

            if seed is not None:
                check = hseed(seed)(check)
            check()
    return outcomes


def summary(outcomes: list[Outcome], wall_s: float) -> dict[str, Any]:
    """Counts of the outcomes by kind and by exit status, the slowest, and the wall time."""
    kinds = Counter(o.kind for o in outcomes)
    return {
        "cases": len(outcomes),
        "subcommands": len({tuple(o.argv[:2]) if o.argv[:1] == ["hw"] else tuple(o.argv[:1])
                            for o in outcomes}),
        "exits": dict(sorted(Counter(str(o.status) for o in outcomes).items())),
        "kinds": dict(kinds),
        "tracebacks": kinds.get("traceback", 0),
        "hangs": kinds.get("hang", 0),
        "multi_line": kinds.get("multi-line", 0),
        "other_exits": sum(v for k, v in kinds.items() if k.startswith("exit")),
        "wall_s": wall_s,
        "slowest_s": max((o.seconds for o in outcomes), default=0.0),
        "failures": [{"argv": o.argv, "kind": o.kind, "stderr": o.stderr[-600:]}
                     for o in outcomes if o.failed],
    }


def main(argv: list[str] | None = None) -> int:
    from sandbox.cli import OneLineParser, whole

    ap = OneLineParser(prog="python -m benchmarks.bench_cli_fuzz",
                       description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--cases", type=whole(1, 10**6, "examples"), default=2000,
                    help="examples in all, spread evenly over the subcommands (default 2000)")
    ap.add_argument("--seed", type=whole(0, 2**63 - 1), default=None,
                    help="hypothesis seed (default: derandomized, the same every time)")
    ap.add_argument("--timeout", type=float, default=30.0,
                    help="an example still running after this many s is a hang (default 30)")
    ap.add_argument("--out", default=None, help="also write the summary JSON here")
    args = ap.parse_args(argv)
    table = all_leaves()
    # examples per subcommand in proportion to its options (a few for `list`, whose examples
    # run out); rounds of other seeds until --cases are done
    weight = {p: 1 + len(parser._actions) for p, parser in table.items()}
    t0 = time.perf_counter()
    done = [0]

    def progress(o: Outcome) -> None:
        done[0] += 1
        if o.failed:
            print(f"{o.kind}: sandbox {' '.join(o.argv)[:300]}\n  {o.stderr.strip()[-400:]}",
                  file=sys.stderr, flush=True)
        if done[0] % 100 == 0:
            print(f"{done[0]} cases, {time.perf_counter() - t0:.0f} s", file=sys.stderr,
                  flush=True)

    outcomes: list[Outcome] = []
    for r in range(6):
        left = args.cases - len(outcomes)
        if left <= 0:
            break
        total_w = sum(weight.values())
        seed = args.seed if r == 0 else (args.seed or 0) + r
        def share(path: tuple[str, ...], left: int = left, w: int = total_w) -> int:
            return max(1, -(-left * weight[path] // w))

        outcomes += fuzz(share, seed, args.timeout, on_case=progress, options_once=r == 0)
    s = summary(outcomes, time.perf_counter() - t0)
    if args.out:
        Path(args.out).write_text(json.dumps(s, indent=2))
    print(f"cli fuzz: {s['cases']} cases over {len(table)} subcommands in {s['wall_s']:.0f} s "
          f"(slowest {s['slowest_s']:.1f} s); exits {s['exits']}; tracebacks {s['tracebacks']}, "
          f"hangs {s['hangs']}, multi-line errors {s['multi_line']}, other exits "
          f"{s['other_exits']}")
    return 0 if not s["failures"] else 1


if __name__ == "__main__":
    sys.exit(main())
