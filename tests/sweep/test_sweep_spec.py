"""Parsing of --grid / --sample and the deterministic run list."""

from __future__ import annotations

import pytest

from sandbox.errors import ConfigError, ParameterError, UnknownParameterError
from sandbox.params import valid_keys
from sandbox.sweep.spec import (
    build_runs,
    check_keys,
    make_run_id,
    parse_grid,
    parse_sample,
    resolve_key,
)
from sandbox.tasks import setup1


def test_grid_list_and_alias():
    assert parse_grid("marble.beta=1,2,4") == ("marble.beta", (1.0, 2.0, 4.0))
    assert parse_grid("beta=3") == ("marble.beta", (3.0,))
    assert parse_grid("marble.magnetisation=linear,langevin") == (
        "marble.magnetisation", ("linear", "langevin"))
    assert parse_grid("kp=-1,-2")[1] == (-1.0, -2.0)


def test_grid_range_inclusive_and_log():
    assert parse_grid("beta=0.5:1.5:3") == ("marble.beta", (0.5, 1.0, 1.5))
    key, vals = parse_grid("chi=1:100:3:log")
    assert key == "marble.chi"
    assert vals == pytest.approx((1.0, 10.0, 100.0))
    assert parse_grid("kp=-4:-1:4")[1] == (-4.0, -3.0, -2.0, -1.0)


@pytest.mark.parametrize("expr, words", [
    ("marble.beta", "expected key="),
    ("x=1:2", "start:stop:n"),
    ("beta=1:2:0", "n must be"),
    ("beta=1:2:2.5", "n must be"),
    ("beta=a:2:3", "numbers"),
    ("beta=1,,2", "empty value"),
    ("beta=1,1", "repeated"),
    ("beta=-1:1:3:lin", "start:stop:n"),
    ("beta=0:1:3:log", "log range"),
])
def test_bad_grid(expr, words):
    with pytest.raises(ConfigError, match=words) as e:
        parse_grid(expr)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("expr, words", [
    ("beta=gauss(1)", "unknown distribution 'gauss'"),
    ("beta=uniform(1)", "two finite numbers"),
    ("beta=uniform(2,1)", "a < b"),
    ("beta=loguniform(0,1)", "a > 0"),
    ("beta=normal(1,0)", "sigma > 0"),
    ("beta=normal(1,x)", "must be numbers"),
    ("beta=1.5", "expected a distribution"),
    ("beta", "expected key="),
])
def test_bad_sample(expr, words):
    with pytest.raises(ConfigError, match=words):
        parse_sample(expr)


def test_samples_reproducible_with_sample_seed():
    specs = [parse_sample("beta=uniform(0.5,2)"), parse_sample("chi=loguniform(0.1,10)"),
             parse_sample("k=normal(1.8e-3,1e-4)")]
    a = build_runs(samples=specs, n_samples=5, sample_seed=3)
    b = build_runs(samples=specs, n_samples=5, sample_seed=3)
    c = build_runs(samples=specs, n_samples=5, sample_seed=4)
    assert [r.values for r in a] == [r.values for r in b]
    assert [r.run_id for r in a] == [r.run_id for r in b]
    assert [r.values for r in a] != [r.values for r in c]
    for r in a:
        assert 0.5 <= r.values["marble.beta"] <= 2.0
        assert 0.1 <= r.values["marble.chi"] <= 10.0
    assert len({r.values["marble.beta"] for r in a}) == 5


def test_grid_times_samples_times_seeds():
    runs = build_runs([parse_grid("beta=1,2"), parse_grid("chi=1,1.5,2")],
                      [parse_sample("k=uniform(1e-3,2e-3)")], n_samples=2, n_seeds=3,
                      seed_base=10)
    assert len(runs) == 2 * 3 * 2 * 3
    assert [r.index for r in runs] == list(range(len(runs)))
    assert {r.seed for r in runs} == {10, 11, 12}
    assert len({r.run_id for r in runs}) == len(runs)
    # the same draws at every grid point (common random numbers)
    ks = {r.values["coil.k_t_per_a"] for r in runs}
    assert len(ks) == 2


def test_run_id_is_deterministic():
    assert make_run_id(3, {"marble.beta": 2.0}, 1) == make_run_id(3, {"marble.beta": 2.0}, 1)
    assert make_run_id(3, {"marble.beta": 2.0}, 1) != make_run_id(3, {"marble.beta": 2.0}, 2)
    assert make_run_id(3, {"marble.beta": 2.0}, 1).startswith("00003-")


def test_build_runs_errors():
    with pytest.raises(ConfigError, match="--samples needs"):
        build_runs([parse_grid("beta=1,2")], n_samples=4)
    with pytest.raises(ConfigError, match="more than once"):
        build_runs([parse_grid("beta=1,2"), parse_grid("marble.beta=3")])
    with pytest.raises(ConfigError, match="--seeds"):
        build_runs([parse_grid("beta=1")], n_seeds=0)
    with pytest.raises(ParameterError):
        build_runs([parse_grid("beta=1")], seed_base=-1)


def test_check_keys():
    keys = valid_keys(setup1.default_params())
    check_keys(["marble.beta", "task.duration_s", resolve_key("k")], keys)
    with pytest.raises(UnknownParameterError, match="did you mean marble.beta"):
        check_keys(["marble.betta"], keys)
    with pytest.raises(ConfigError, match="--seeds"):
        check_keys(["sim.seed"], keys)
