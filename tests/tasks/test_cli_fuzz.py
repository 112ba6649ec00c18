"""CLI fuzz: generated argument lists for every subcommand and option end in exit 0 or 2 with
one line on stderr, never a traceback, a hang or another status (issue 24).

The subcommands and their options are found by walking the argparse parsers
(:mod:`benchmarks.bench_cli_fuzz`, which also holds the value pools, the stand-ins for the
pieces that serve or compute for minutes, and the in-process runner with its timeout). Here:
a few hundred examples (one per option of each subcommand, then a few hypothesis examples
each), derandomized (the same ones in every run), each at most 20 s;
``python -m benchmarks.bench_cli_fuzz --cases 2000`` runs the larger fuzz.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

pytest.importorskip("hypothesis")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # benchmarks/ is not installed

from benchmarks import bench_cli_fuzz as fz  # noqa: E402

LEAVES = fz.all_leaves()

# one worker runs the module: its fuzz (the module fixture, about 40 s) once, not on both
pytestmark = pytest.mark.xdist_group("cli_fuzz")


def test_every_subcommand_is_found():
    # the walk reaches the nested ones and the ones added by other modules' parsers
    for path in [("run",), ("hw", "run"), ("hw", "emulate"), ("hw", "calibrate-coil"),
                 ("sweep",), ("fit",), ("view",), ("reproduce",), ("bench-controllers",)]:
        assert path in LEAVES, sorted(LEAVES)


@pytest.fixture(scope="module")
def outcomes():
    return fz.fuzz(lambda path: fz.TEST_EXAMPLES.get(path, fz.TEST_DEFAULT), seed=None,
                   timeout_s=20.0)


@pytest.mark.parametrize("path", sorted(LEAVES), ids=" ".join)
def test_fuzzed_arguments_end_in_0_or_2(path, outcomes):
    mine = [o for o in outcomes if tuple(o.argv[: len(path)]) == path]
    assert mine, f"no example of {' '.join(path)}"
    bad = [(o.kind, o.argv, o.stderr[-800:]) for o in mine if o.failed]
    assert not bad, bad


def test_the_fuzz_draws_every_option(outcomes):
    """Each option of each subcommand is drawn at least once (a fuzz that never tries an
    option tests nothing of it)."""
    missing = []
    for path, parser in LEAVES.items():
        flags = {a.option_strings[-1] for a in parser._actions
                 if a.option_strings and a.dest != "help"} - fz.SKIP
        seen = {t for o in outcomes if tuple(o.argv[: len(path)]) == path for t in o.argv}
        missing += [f"{' '.join(path)} {f}" for f in sorted(flags - seen)]
    assert not missing, missing


def test_a_bad_outcome_is_caught(tmp_path):
    """The runner itself: a traceback, a hang and a multi-line error are told apart."""
    import time
    from unittest import mock

    import sandbox.cli

    def boom(argv):
        raise RuntimeError("boom")

    def sleepy(argv):
        time.sleep(5)
        return 0

    def chatty(argv):
        print("line 1\nline 2", file=sys.stderr)
        return 2

    for fn, kind in ((boom, "traceback"), (sleepy, "hang"), (chatty, "multi-line")):
        with mock.patch.object(sandbox.cli, "main", fn):
            assert fz.run_case(["list"], tmp_path, timeout_s=0.5).kind == kind
