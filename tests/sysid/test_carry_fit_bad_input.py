"""``sandbox fit`` on a carry run whose ``log.csv`` has a cell that is not a number: one line
naming the file, the column and the row, exit 2, no traceback, nothing written."""

from __future__ import annotations

import shutil
from pathlib import Path

from sandbox.cli import main

DATA = Path(__file__).parent / "data" / "carry_rendered_s0"


def test_a_non_numeric_cell_is_one_line_naming_file_column_and_row(tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(DATA, run)
    lines = (run / "log.csv").read_text().splitlines(keepends=True)
    header = lines[0].strip().split(",")
    cells = lines[3].rstrip("\n").split(",")
    cells[header.index("x1_meas_m")] = "abc"
    lines[3] = ",".join(cells) + "\n"  # data row 3, the file's line 4
    (run / "log.csv").write_text("".join(lines))
    rc = main(["fit", str(run), "--fit", "liquid.beta,capillary.scale", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert str(run / "log.csv") in err and "column x1_meas_m, row 3 (line 4)" in err, err
    assert "'abc' is not a number" in err, err
    assert not (run / "fit.json").exists() and not (run / "fitted.toml").exists()
