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
        (["forcemap", "--setup", "3", "--theta", "0", "--out", "x.csv"], "2 angle(s)"),
        (["forcemap", "--setup", "1", "--current", "9", "--out", "x.csv"], "--current"),
        (["compare", "--periods", "50,-1"], "> 0 s"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert needle in one_line_error(capsys)
    assert not Path("runs").exists() or not any(Path("runs").iterdir())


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
