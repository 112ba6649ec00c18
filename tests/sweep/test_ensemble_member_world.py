"""``sandbox robust ... --ensemble N`` with a drawn plant whose world cannot be built: the
rows of the runs without ``--ensemble`` (failed, with the error's line), one line that says
the group ran one by one, no traceback; exit 1 (runs that raised: README, "Exit status")."""

from __future__ import annotations

import csv

from sandbox.cli import main


def test_a_member_world_that_cannot_be_built_is_a_failed_row_as_alone(tmp_path, capsys):
    # beta drawn inside its range (0, 1e4] but so small that the drag underflows to 0 (the
    # world refuses it; a range wholly outside is refused before any run)
    common = ["robust", "setup1", "--runs", "2", "--uncertain", "beta=uniform(1e-322,2e-322)",
              "--duration", "0.5", "--workers", "1", "--quiet", "--no-plot"]
    assert main([*common, "--out", str(tmp_path / "a")]) == 1
    capsys.readouterr()
    assert main([*common, "--ensemble", "2", "--out", str(tmp_path / "b")]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    said = [ln for ln in err.splitlines() if ln.startswith("--ensemble")]
    assert len(said) == 1 and "2 members run one by one (a member's world" in said[0], said
    assert err.splitlines()[-1].startswith("sandbox robust: 2 of 2 runs failed (the first: ")
    a, b = (list(csv.DictReader((tmp_path / x / "results.csv").read_text().splitlines()))
            for x in "ab")
    assert a == b and [r["status"] for r in b] == ["failed", "failed"]
    assert b[0]["error"].startswith("marble.beta = 1.63e-322 is invalid (too small")
