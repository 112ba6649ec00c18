"""Uncertainty carried on: draws from a fit's estimate and covariance (robust, sweep)."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from sandbox.cli import main
from sandbox.params import default_params
from sandbox.sysid.posterior import load_fit

TOML = """
[marble]
beta = 1.7

[coil]
k_t_per_a = 0.0019

[camera]
latency_frames = 2

[__fit]
keys = ["marble.beta", "coil.k_t_per_a"]
mean_log = [{b}, {k}]
cov_log = [[4e-4, -2e-4], [-2e-4, 9e-4]]
latency_frames = 2
"""


@pytest.fixture
def fitted(tmp_path):
    p = tmp_path / "fitted.toml"
    p.write_text(TOML.format(b=math.log(1.7), k=math.log(1.9e-3)))
    return p


def test_draws_have_the_fitted_mean_and_covariance(fitted):
    post = load_fit(fitted)
    d = post.draw(4000, seed=1, params=default_params())
    z = np.log([[x["marble.beta"], x["coil.k_t_per_a"]] for x in d])
    assert np.allclose(z.mean(0), post.mean_log, atol=4 * math.sqrt(9e-4 / 4000))
    c = np.cov(z.T)
    assert c[0, 0] == pytest.approx(4e-4, rel=0.1)
    assert c[1, 1] == pytest.approx(9e-4, rel=0.1)
    assert c[0, 1] / math.sqrt(c[0, 0] * c[1, 1]) == pytest.approx(-1 / 3, abs=0.05)
    assert post.draw(3, seed=7) == post.draw(3, seed=7)  # one seeded generator


def test_config_ignores_the_fit_table(fitted):
    from sandbox.tasks import get
    from sandbox.tasks.runner import resolve_params

    p = resolve_params(get("setup1"), str(fitted))
    assert (p.marble.beta, p.coil.k_t_per_a, p.camera.latency_frames) == (1.7, 1.9e-3, 2)


def test_robust_and_sweep_from_fit(fitted, tmp_path):
    out = tmp_path / "rob"
    rc = main(
        [
            "robust",
            "setup1",
            "--from-fit",
            str(fitted),
            "--runs",
            "2",
            "--duration",
            "0.5",
            "--out",
            str(out),
            "--workers",
            "1",
            "--quiet",
            "--no-plot",
        ]
    )
    assert rc == 0
    with (out / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    betas = {float(r["marble.beta"]) for r in rows}
    assert len(betas) == 2 and all(1.5 < b < 1.9 for b in betas)
    out = tmp_path / "sw"
    rc = main(
        [
            "sweep",
            "setup1",
            "--sample-from-fit",
            str(fitted),
            "--samples",
            "2",
            "--duration",
            "0.5",
            "--out",
            str(out),
            "--workers",
            "1",
            "--quiet",
            "--no-run-dirs",
        ]
    )
    assert rc == 0
    with (out / "results.csv").open() as fh:
        rows2 = list(csv.DictReader(fh))
    # same sample seed, same draws as robust
    assert {float(r["marble.beta"]) for r in rows2} == betas


def test_from_fit_without_a_fit_table_is_one_line(tmp_path, capsys):
    p = tmp_path / "plain.toml"
    p.write_text("[marble]\nbeta = 2.0\n")
    rc = main(["robust", "setup1", "--from-fit", str(p), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "no [__fit] table" in err and len(err.strip().splitlines()) == 1
