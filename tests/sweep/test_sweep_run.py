"""Sweeps end to end: executors agree, resume, failed runs, bad specs, the progress bar."""

from __future__ import annotations

import io
import sys

import pytest
from _sweep_helpers import SHORT, read_table

from sandbox.cli import main
from sandbox.errors import ConfigError
from sandbox.sweep.executors import DASK_MISSING, InProcessExecutor, make_executor
from sandbox.sweep.spec import build_runs, parse_grid
from sandbox.sweep.sweep import MACHINE_COLUMNS, flatten_metrics, run_sweep

GRID = ["--grid", "marble.beta=0.8,1.6", "--grid", "coil.k_t_per_a=1.5e-3,2e-3", "--seeds", "2"]


def _metrics_by_run(path):
    rows = read_table(path)
    return {r["run_id"]: {k: v for k, v in r.items() if k not in MACHINE_COLUMNS} for r in rows}


@pytest.mark.slow  # several seconds: handed out first (tests/conftest.py)
def test_local_pool_and_dask_give_identical_tables(tmp_path):
    a, b = tmp_path / "pool", tmp_path / "dask"
    assert main(["sweep", "setup1", *GRID, *SHORT, "--workers", "2", "--no-run-dirs",
                 "--quiet", "--out", str(a)]) == 0
    ta = _metrics_by_run(a / "results.csv")
    assert len(ta) == 8 and all(r["status"] == "ok" for r in ta.values())
    assert len({r["mae_mm"] for r in ta.values()}) == 8  # the runs do differ
    pytest.importorskip("dask.distributed", reason="dask is not installed (extra 'cluster')")
    assert main(["sweep", "setup1", *GRID, *SHORT, "--scheduler", "local", "--workers", "2",
                 "--no-run-dirs", "--quiet", "--out", str(b)]) == 0
    tb = _metrics_by_run(b / "results.csv")
    assert ta == tb


def test_in_process_matches_pool(tmp_path):
    a, b = tmp_path / "one", tmp_path / "two"
    args = ["sweep", "setup1", "--grid", "beta=0.8,1.6", *SHORT, "--no-run-dirs", "--quiet"]
    assert main([*args, "--workers", "1", "--out", str(a)]) == 0
    assert main([*args, "--workers", "2", "--out", str(b)]) == 0
    assert _metrics_by_run(a / "results.csv") == _metrics_by_run(b / "results.csv")


def test_resume_finishes_only_the_missing_runs(tmp_path):
    runs = build_runs([parse_grid("beta=0.8,1.2,1.6,2")], n_seeds=2)
    out = tmp_path / "s"
    first = run_sweep("setup1", runs, out, InProcessExecutor(), duration_s=2.0, max_runs=3,
                      run_dirs=False)
    assert (first.n_new, first.n_ok) == (3, 3)
    lines_before = (out / "results.csv").read_text().splitlines()
    assert len(lines_before) == 1 + 3
    with pytest.raises(ConfigError, match="--resume"):
        run_sweep("setup1", runs, out, InProcessExecutor(), duration_s=2.0, run_dirs=False)
    second = run_sweep("setup1", runs, out, InProcessExecutor(), duration_s=2.0, resume=True,
                       run_dirs=False)
    assert (second.n_new, second.n_skipped, second.n_ok) == (5, 3, 8)
    lines_after = (out / "results.csv").read_text().splitlines()
    assert lines_after[: len(lines_before)] == lines_before  # done rows byte-identical
    ids = [r["run_id"] for r in read_table(out / "results.csv")]
    assert sorted(ids) == sorted(r.run_id for r in runs)  # every run exactly once
    # a third resume has nothing left to do
    third = run_sweep("setup1", runs, out, InProcessExecutor(), duration_s=2.0, resume=True,
                      run_dirs=False)
    assert third.n_new == 0 and third.n_skipped == 8


def test_resume_drops_a_line_cut_by_a_crash(tmp_path):
    runs = build_runs([parse_grid("beta=0.8,1.6")])
    out = tmp_path / "s"
    run_sweep("setup1", runs, out, InProcessExecutor(), duration_s=2.0, max_runs=2,
              run_dirs=False)
    text = (out / "results.csv").read_text()
    (out / "results.csv").write_text(text[: len(text) - 20])  # the last row half written
    res = run_sweep("setup1", runs, out, InProcessExecutor(), duration_s=2.0, resume=True,
                    run_dirs=False)
    assert res.n_new == 1
    assert sorted(r["run_id"] for r in read_table(out / "results.csv")) == sorted(
        r.run_id for r in runs)


def test_value_out_of_range_is_refused_before_any_run(tmp_path, capsys):
    """The CLI checks every grid value up front (issue 18): one line, exit 2, nothing run."""
    out = tmp_path / "s"
    for grid, needle in (("marble.chi=1,1000,1.5", "marble.chi = 1000.0 is invalid: allowed "
                          "[0, 100]"), ("beta=a,b", "marble.beta = 'a' is invalid")):
        rc = main(["sweep", "setup1", "--grid", grid, *SHORT, "--workers", "1",
                   "--out", str(out)])
        assert rc == 2
        assert needle in capsys.readouterr().err
        assert not out.exists()


def test_value_out_of_range_is_a_failed_run(tmp_path):
    """In the library a run whose value is refused is a failed row; the others run."""
    out = tmp_path / "s"
    runs = build_runs([parse_grid("marble.chi=1,1000,1.5")])
    res = run_sweep("setup1", runs, out, InProcessExecutor(), duration_s=1.0)
    rows = read_table(out / "results.csv")
    assert [r["status"] for r in rows] == ["ok", "failed", "ok"] and res.n_failed == 1
    bad = rows[1]
    assert bad["error"] == "marble.chi = 1000.0 is invalid: allowed [0, 100]"
    assert bad["mae_mm"] == ""
    assert float(rows[2]["mae_mm"]) > 0
    # per-run folders for the runs that ran
    assert (out / "runs" / rows[0]["run_id"] / "metrics.json").exists()


@pytest.mark.parametrize("spec, words", [
    (["--grid", "marble.beta"], "expected key="),
    (["--grid", "marble.beta=1:2"], "start:stop:n"),
    (["--sample", "beta=gauss(1)"], "unknown distribution 'gauss'"),
    (["--grid", "marble.betta=1,2"], "unknown parameter 'marble.betta'"),
    (["--sample", "nope.key=uniform(0,1)"], "unknown parameter 'nope.key'"),
    (["--grid", "beta=1,2", "--set", "marble.chi=500"], "marble.chi = 500"),
    (["--grid", "beta=1,2", "--samples", "3"], "--samples needs"),
])
def test_bad_spec_is_one_line_exit_2(tmp_path, capsys, spec, words):
    out = tmp_path / "s"
    rc = main(["sweep", "setup1", *spec, "--workers", "1", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("sandbox: error: ")
    assert words in err
    assert not (out / "results.csv").exists()


def test_dask_missing_is_one_line(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "dask", None)
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    with pytest.raises(ConfigError, match="dask is not installed"):
        make_executor(2, "local")
    rc = main(["sweep", "setup1", "--grid", "beta=1,2", "--scheduler", "tcp://127.0.0.1:1",
               "--out", str(tmp_path / "s")])
    assert rc == 2
    assert capsys.readouterr().err == f"sandbox: error: {DASK_MISSING}\n"


def test_flatten_metrics_skips_events_and_counts_kinds():
    m = {"scenario": "x", "seed": 3, "mae_mm": 0.5, "marbles": {"0": {"mae_mm": 0.5}},
         "actuators": {"coil_current_a": {"min": -1.0, "max": 1.0}},
         "events": [{"t": 1.0, "kind": "attach"}, {"t": 2.0, "kind": "attach"},
                    {"t": 3.0, "kind": "captured"}], "stopped_by": ""}
    f = flatten_metrics(m)
    assert f["actuators.coil_current_a.min"] == -1.0
    assert f["marbles.0.mae_mm"] == 0.5
    assert (f["n_events"], f["n_captured"], f["event_kinds"]) == (3, 1, "attach:2 captured:1")
    assert "events" not in f and "scenario" not in f and "seed" not in f


def test_parquet_and_plot(tmp_path):
    pytest.importorskip("pyarrow", reason="pyarrow is not installed")
    import pyarrow.parquet as pq

    out = tmp_path / "s"
    assert main(["sweep", "setup1", "--grid", "beta=0.8,1.6", "--seeds", "2", *SHORT,
                 "--workers", "1", "--no-run-dirs", "--quiet", "--plot", "--out",
                 str(out)]) == 0
    t = pq.read_table(out / "results.parquet")
    assert t.num_rows == 4
    assert t.column("marble.beta").to_pylist() == [0.8, 0.8, 1.6, 1.6]
    assert (out / "sweep_mae_mm.png").stat().st_size > 1000
    assert main(["sweep-plot", str(out), "--x", "beta", "--metric", "energy_j"]) == 0
    assert (out / "sweep_energy_j_marble.beta.png").exists()
    assert main(["sweep-plot", str(out), "--x", "beta", "--metric", "nope"]) == 2


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_progress_bar_on_a_terminal_only():
    from sandbox.cli.sweep import SweepProgress

    t = iter([0.0, 10.0, 20.0])
    s = _Tty()
    bar = SweepProgress("sweep", stream=s, clock=lambda: next(t))
    bar(0, 0, 4)
    bar(2, 1, 4)
    bar.close()
    text = s.getvalue()
    assert "2/4 done, 1 failed, 20 s left" in text and text.endswith("\n")
    plain = io.StringIO()
    bar = SweepProgress("sweep", stream=plain, clock=lambda: 0.0)
    bar(1, 0, 4)
    bar.close()
    assert plain.getvalue() == ""
