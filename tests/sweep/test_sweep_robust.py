"""Monte Carlo robustness: perturbations reach the plant only; reports; lost definition."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _sweep_helpers import SHORT, read_table

import sandbox.tasks.runner as runner
from sandbox.cli import main
from sandbox.errors import ConfigError, UnknownParameterError
from sandbox.sweep.executors import InProcessExecutor
from sandbox.sweep.robust import (
    Uncertainty,
    draw_perturbations,
    is_lost,
    parse_uncertain,
    robust,
)
from sandbox.tasks import setup1


def test_parse_uncertain_forms():
    assert parse_uncertain("beta=20%") == Uncertainty("marble.beta", "rel_normal", 0.2)
    assert parse_uncertain("chi=±10%") == Uncertainty("marble.chi", "rel_uniform", 0.1)
    assert parse_uncertain("k=+-5%") == Uncertainty("coil.k_t_per_a", "rel_uniform", 0.05)
    assert parse_uncertain("beta=1.2:0.1") == Uncertainty("marble.beta", "abs_normal", 1.2, 0.1)
    assert parse_uncertain("moment=uniform(3,3.5)") == Uncertainty(
        "magnets.moment_a_m2", "uniform", 3.0, 3.5)
    for bad, words in (("beta", "expected key=spec"), ("beta=0%", "> 0"),
                       ("beta=1:0", "std > 0"), ("beta=wide", "expected 20%"),
                       ("beta=gauss(1,2)", "unknown distribution")):
        with pytest.raises(ConfigError, match=words):
            parse_uncertain(bad)


def test_draws_reproducible_and_inside_the_range():
    p = setup1.default_params()
    specs = [parse_uncertain("beta=300%"), parse_uncertain("chi=±10%")]
    a = draw_perturbations(p, specs, 200, sample_seed=1)
    assert a == draw_perturbations(p, specs, 200, sample_seed=1)
    assert a != draw_perturbations(p, specs, 200, sample_seed=2)
    beta = np.array([d["marble.beta"] for d in a])
    chi = np.array([d["marble.chi"] for d in a])
    assert (beta > 0).all()  # truncated: beta is in (0, 1e4]
    assert (np.abs(chi - 1.5) <= 0.15 + 1e-12).all()
    with pytest.raises(UnknownParameterError):
        draw_perturbations(p, [parse_uncertain("marble.bta=10%")], 3)


def test_lost_definition():
    ok = dict(mae_mm=0.2, max_error_mm=1.0, saturated_fraction=0.0, n_captured=0)
    assert not is_lost(ok)
    assert is_lost({**ok, "n_captured": 1})
    # carry's dispense pulls the FM onto the left magnet by design: not lost
    assert not is_lost({**ok, "n_captured": 1, "capture_expected": True})
    assert is_lost({**ok, "n_captured": 1, "capture_expected": False})
    assert not is_lost({**ok, "n_captured": "1", "capture_expected": "True"} | {"n_captured": 1})
    assert is_lost({**ok, "saturated_fraction": 0.6})
    assert is_lost({**ok, "max_error_mm": 12.0})
    assert is_lost({**ok, "mae_mm": math.nan})


def test_perturbations_only_reach_the_plant(tmp_path, monkeypatch):
    seen = []
    original = runner.run_scenario

    def spy(module, params, out_dir, **kw):
        scenario = module.build(params)
        plant = kw["plant"]
        seen.append(dict(
            nominal=params.marble.volume_m3,
            map_volume=scenario.actuation_map.volume_m3,
            plant_volume=float(plant.state()["volume_m3"][0]),
            plant_beta=plant.params.marble.beta,
            controller_c=float(scenario.controller.c) if np.ndim(scenario.controller.c) == 0
            else float(np.ravel(scenario.controller.c)[0]),
        ))
        return original(module, params, out_dir, **kw)

    monkeypatch.setattr(runner, "run_scenario", spy)
    specs = [parse_uncertain("volume=10%"), parse_uncertain("beta=20%")]
    res = robust(["setup1"], specs, 3, tmp_path / "r", InProcessExecutor(), duration_s=2.0,
                 plot=False)
    nominal = setup1.default_params()
    assert len(seen) == 3
    rows = res["rows"]
    for s, row in zip(seen, rows, strict=True):
        assert s["nominal"] == nominal.marble.volume_m3
        assert s["map_volume"] == nominal.marble.volume_m3  # controller: nominal model
        assert s["controller_c"] == pytest.approx(nominal.marble.drag_n_s_per_m, rel=1e-12)
        assert s["plant_volume"] == pytest.approx(row["marble.volume_m3"], rel=1e-9)
        assert s["plant_volume"] != pytest.approx(nominal.marble.volume_m3, rel=1e-6)
        assert s["plant_beta"] == row["marble.beta"] != nominal.marble.beta
    assert [r["seed"] for r in rows] == [0, 1, 2]
    assert {r["status"] for r in rows} == {"ok"}


def test_robust_cli_three_setups_same_perturbations(tmp_path, capsys):
    out = tmp_path / "r"
    rc = main(["robust", "--setups", "1,3", "--uncertain", "beta=20%", "--uncertain", "k=5%",
               "--set", "disturbance.force_std_n=2e-8", "--runs", "3", *SHORT,
               "--workers", "1", "--out", str(out)])
    assert rc == 0
    rows = read_table(out / "results.csv")
    by = {}
    for r in rows:
        by.setdefault(r["scenario"], []).append((r["index"], r["marble.beta"],
                                                 r["coil.k_t_per_a"], r["seed"]))
    assert sorted(by) == ["setup1", "setup3"]
    assert sorted(by["setup1"]) == sorted(by["setup3"])
    md = (out / "robust.md").read_text()
    assert "| setup1 | 3 |" in md and "| setup3 | 3 |" in md
    assert (out / "robust.png").exists() and (out / "robust_summary.csv").exists()
    assert "setup3: 3 runs" in capsys.readouterr().out
    assert main(["robust", "setup1", "--uncertain", "beta=wide", "--out", str(out)]) == 2
    assert main(["robust", "--uncertain", "beta=5%", "--out", str(out)]) == 2


@pytest.mark.parametrize("spec, words", [
    ("beta=uniform(-2,-1)", "support [-2, -1] lies wholly outside"),
    ("beta=uniform(-1,1)", "support [-1, 1] lies partly outside"),
    ("beta=±150%", "support [-0.5, 2.5] lies partly outside"),
    ("beta=normal(-5,0.1)", "support all reals, 0 % of it inside"),
    ("coil.max_current_a=uniform(40,60)", "range (0, 50] of coil.max_current_a (A)"),
])
def test_robust_refuses_a_distribution_outside_the_range_before_any_run(tmp_path, capsys,
                                                                       spec, words):
    """A support outside the parameter's range (wholly or partly; a normal with most of its
    mass outside) is one line naming the parameter, its unit, its range and the support,
    exit 2, before any run: no draw is clipped to the bound."""
    out = tmp_path / "r"
    rc = main(["robust", "setup1", "--uncertain", spec, "--runs", "3", "--workers", "1",
               "--duration", "0.05", "--out", str(out), "--no-plot", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and words in err, err
    if "beta" in spec:
        assert "the allowed range (0, 10000] of marble.beta (dimensionless)" in err
    assert not (out / "results.csv").exists()


def test_a_normal_s_tails_outside_the_range_are_drawn_again_and_counted(tmp_path):
    p = setup1.default_params()
    again: dict[str, int] = {}
    draws = draw_perturbations(p, [parse_uncertain("beta=100%")], 400, 3, again)
    beta = np.array([d["marble.beta"] for d in draws])
    # about 16 % of N(1, 1) is below 0: drawn again, never clipped onto the bound
    assert 30 < again["marble.beta"] < 110 and (beta > 1e-9).all()
    res = robust(["setup1"], [parse_uncertain("beta=100%")], 40, tmp_path / "r",
                 InProcessExecutor(), duration_s=0.05, plot=False)
    n = res["redrawn"]["marble.beta"]
    assert n > 0 and f"marble.beta: {n} draws outside the allowed range were drawn again" in (
        tmp_path / "r" / "robust.md").read_text()
