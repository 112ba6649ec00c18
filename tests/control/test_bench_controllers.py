"""sandbox bench-controllers on a tiny case (no timing assertions: a benchmark is no test)."""

import csv

from sandbox.cli import main


def test_bench_writes_table_plot_and_one_row_per_run(tmp_path, capsys):
    out = tmp_path / "b"
    rc = main(["bench-controllers", "--scenarios", "setup1", "--controllers", "pi_ff,mpc",
               "--maps", "paper", "--conditions", "nominal,uncertain,latency3", "--runs", "2",
               "--duration", "1", "--workers", "1", "--out", str(out)])
    assert rc == 0
    for f in ("results.csv", "summary.csv", "bench.md", "bench.png"):
        assert (out / f).is_file(), f
    with (out / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * 3 * 2 and all(r["status"] == "ok" for r in rows)
    # the same plant draws for both controllers: the runs differ only by the controller
    unc = [r for r in rows if r["condition"] == "uncertain"]
    assert {r["seed"] for r in unc} == {"0", "1"}
    md = (out / "bench.md").read_text()
    assert md.count("| setup1 |") == 6 and "tick (us)" in md
    assert "| setup1 | latency3 | mpc |" in capsys.readouterr().out


def test_bench_bad_input_is_one_line(tmp_path, capsys):
    for bad in (["--controllers", "pi_ff,fuzzy"], ["--conditions", "windy"], ["--maps", "x"],
                ["--scenarios", "nope"], ["--runs", "0"]):
        rc = main(["bench-controllers", *bad, "--out", str(tmp_path / "x")])
        assert rc == 2, bad
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1, err


def test_the_bench_has_pi_ff_behind_the_kalman_observer(tmp_path):
    """Issue 24: without this row the table credited the new laws with what the observer
    alone gives PI + FF."""
    from sandbox.cli.bench import CONTROLLER_SETS, build_tasks
    from sandbox.control.controller import build_controller
    from sandbox.control.observer import MarbleKalman, Observed
    from sandbox.params import default_params, override

    tasks = build_tasks(["setup1"], list(CONTROLLER_SETS), ["paper"], ["nominal"], 1)
    assert any(t.controller == "pi_ff_kalman" for t in tasks)  # in the default set
    ctl = build_controller(override(default_params(), CONTROLLER_SETS["pi_ff_kalman"]), 1)
    assert isinstance(ctl, Observed) and isinstance(ctl.observer, MarbleKalman)
    out = tmp_path / "b"
    rc = main(["bench-controllers", "--scenarios", "setup1", "--controllers", "pi_ff,pi_ff_kalman",
               "--maps", "paper", "--conditions", "nominal", "--runs", "1", "--duration", "2",
               "--workers", "1", "--no-plot", "--quiet", "--out", str(out)])
    assert rc == 0
    with (out / "results.csv").open() as fh:
        rows = {r["controller"]: r for r in csv.DictReader(fh)}
    assert set(rows) == {"pi_ff", "pi_ff_kalman"}
    assert all(r["status"] == "ok" for r in rows.values())
    assert rows["pi_ff"]["mae_mm"] != rows["pi_ff_kalman"]["mae_mm"]
