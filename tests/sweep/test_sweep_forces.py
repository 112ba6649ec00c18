"""Issue 26 item 2 / issue 25 item 3: sweeps, Monte Carlos and tuning take added forces
(``--force``, ``--set forces.NAME.KEY``, ``--uncertain forces.NAME.KEY``), batched by
``--ensemble`` as a run alone would take them."""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import pytest

from sandbox.cli import main

sys.path.insert(0, str(Path(__file__).parents[1] / "world" / "toyforce_pkg"))
FORCE = ["--force", "spring=toyforce:SpringToOrigin", "--set", "forces.spring.k_n_per_m=4e-5"]
COMMON = ["--duration", "4", "--no-plot", "--quiet", "--workers", "1"]


def _rows(out: Path) -> list[dict[str, str]]:
    with (out / "results.csv").open() as fh:
        return list(csv.DictReader(fh))


def test_robust_with_a_force_batched_equals_member_by_member_and_the_force_acts(tmp_path):
    args = ["robust", "setup1", "--uncertain", "forces.spring.k_n_per_m=20%", "--runs", "4"]
    assert main([*args, *FORCE, *COMMON, "--ensemble", "4", "--out", str(tmp_path / "e")]) == 0
    assert main([*args, *FORCE, *COMMON, "--out", str(tmp_path / "m")]) == 0
    e, m = _rows(tmp_path / "e"), _rows(tmp_path / "m")
    ks = [float(r["forces.spring.k_n_per_m"]) for r in e]
    assert len(set(ks)) == 4 and all(2e-5 < k < 6e-5 for k in ks)  # drawn around 4e-5
    assert [r["mae_mm"] for r in e] == [r["mae_mm"] for r in m]  # same bits, printed
    base = ["robust", "setup1", "--uncertain", "marble.beta=1%", "--runs", "1", *COMMON]
    assert main([*base, "--out", str(tmp_path / "none")]) == 0
    assert main([*base, *FORCE, "--out", str(tmp_path / "with")]) == 0
    # a spring of 4e-5 N/m pulling to the origin moves the run: its error is not the same
    assert _rows(tmp_path / "none")[0]["mae_mm"] != _rows(tmp_path / "with")[0]["mae_mm"]


def test_sweep_over_a_forces_parameter(tmp_path):
    out = tmp_path / "s"
    assert main(["sweep", "setup1", "--grid", "forces.spring.k_n_per_m=0,4e-5", *FORCE[:2],
                 "--duration", "4", "--quiet", "--workers", "1", "--out", str(out)]) == 0
    rows = _rows(out)
    assert [float(r["forces.spring.k_n_per_m"]) for r in rows] == [0.0, 4e-5]
    assert rows[0]["mae_mm"] != rows[1]["mae_mm"]


@pytest.mark.parametrize(("extra", "needle"), [
    (["--force", "wind=nomod:Nope"], "forces.wind.impl = 'nomod:Nope': cannot import nomod"),
    (["--force", "wind"], "--force wind: no installed force of that name"),
    ([*FORCE[:2], "--uncertain", "forces.spring.nope=10%"], "forces.spring.nope"),
])
def test_a_bad_force_is_one_line_exit_2(tmp_path, capsys, extra, needle):
    args = ["robust", "setup1", "--runs", "2", *COMMON, "--out", str(tmp_path / "b")]
    if "--uncertain" not in extra:
        args += ["--uncertain", "marble.beta=5%"]
    assert main([*args, *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "b").exists()  # refused before any run
