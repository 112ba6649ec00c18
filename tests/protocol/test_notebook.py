"""``sandbox.run(...)``: the result in memory, the same run as the command line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import sandbox
import sandbox.errors
import sandbox.notebook  # `import sandbox` does not import it; a test must not rely on another
from sandbox.cli import main

ROOT = Path(__file__).resolve().parents[2]


def test_a_scenario_run_in_memory_is_the_command_lines_run(tmp_path, monkeypatch):
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", None)  # TMPDIR is read again
    r = sandbox.run("setup1", seed=3, set={"task.duration_s": 1.0})
    assert r.out is None and not any((tmp_path / "tmp").iterdir())  # nothing left on disk
    assert main(["run", "setup1", "--seed", "3", "--duration", "1", "--out",
                 str(tmp_path / "cli"), "--no-plots", "--quiet"]) == 0
    m = json.loads((tmp_path / "cli" / "metrics.json").read_text())
    assert r.metrics["mae_mm"] == m["mae_mm"] and r.params.sim.seed == 3
    assert isinstance(r.log["t_s"], np.ndarray) and len(r.log["t_s"]) == 31
    assert r.log["x0_true_m"].dtype == float and r.plot() is not None


def test_a_protocol_run_in_memory_keeps_its_folder_only_when_asked(tmp_path):
    p = ROOT / "examples" / "protocols" / "parallel_two_carries.toml"
    r = sandbox.run(p, seed=0, out=tmp_path / "kept")
    assert r.out == tmp_path / "kept" and (r.out / "log.csv").is_file()
    assert r.metrics["protocol"]["status"] == "completed" and len(r.steps) == 2
    assert [e["kind"] for e in r.events].count("attach") == 2
    assert r.render(5.0).shape == (360, 1280, 3)  # from the kept folder
    with pytest.raises(sandbox.errors.ConfigError, match="needs the run folder"):
        sandbox.notebook.Result({}, {}, None, []).render(1.0)


def run_notebook(path: Path) -> dict:
    """Execute a notebook's code cells in order in one namespace, as a kernel would (in this
    process: no Jupyter kernel needed); the namespace at the end."""
    nbformat = pytest.importorskip("nbformat")  # the [notebook] extra
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    ns: dict = {"__name__": "__main__"}
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            exec(compile(cell.source, f"{path.name}[cell {i}]", "exec"), ns)  # noqa: S102
    return ns


def test_the_example_notebook_compares_two_protocols_and_plots_them(tmp_path, capsys):
    ns = run_notebook(ROOT / "examples" / "compare_protocols.ipynb")
    slow, fast = ns["out"]["carry-1mm-s"], ns["out"]["carry-2mm-s"]
    assert slow["status"] == fast["status"] == "completed"
    assert fast["margin"] < slow["margin"] and fast["carry_mae_mm"] > slow["carry_mae_mm"]
    assert "carry-2mm-s: check" in capsys.readouterr().out
    ns["fig"].savefig(tmp_path / "cmp.png")
    assert (tmp_path / "cmp.png").stat().st_size > 1000
    assert len(ns["fig"].axes) == 2


def test_to_pandas_says_what_to_install_without_pandas():
    pytest.importorskip("sandbox")
    r = sandbox.notebook.Result({"t_s": np.zeros(2)}, {}, None, [])
    try:
        import pandas  # noqa: F401
    except ImportError:
        with pytest.raises(sandbox.errors.ConfigError, match="pip install pandas"):
            r.to_pandas()
    else:
        assert list(r.to_pandas().columns) == ["t_s"]
