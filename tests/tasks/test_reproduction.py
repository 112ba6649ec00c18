"""The paper's claims, checked on seeded full-length runs (see docs/reproduction.md)."""

import pytest

from sandbox.tasks import get
from sandbox.tasks.runner import resolve_params, run_scenario

_cache: dict = {}


def run(name, tmp_path_factory, **sets):
    key = (name, tuple(sorted(sets.items())))
    if key not in _cache:
        mod = get(name)
        params = resolve_params(mod, sets=[f"{k}={v}" for k, v in sets.items()], seed=0)
        out = tmp_path_factory.mktemp(name)
        _cache[key] = run_scenario(mod, params, out, plots=False, screenshots_s=()).metrics
    return _cache[key]


def within(value, paper, frac=0.25):
    return abs(value - paper) <= frac * abs(paper)


def test_setup1_tracks_within_a_millimetre(tmp_path_factory):
    m = run("setup1", tmp_path_factory)
    assert m["mae_mm"] < 1.0
    assert not [e for e in m["events"] if e["kind"] == "captured"]


def test_setup1_tracks_better_and_uses_less_energy(tmp_path_factory):
    m1, m2, m3 = (run(f"setup{i}", tmp_path_factory) for i in (1, 2, 3))
    assert m1["mae_mm"] < m2["mae_mm"]
    assert m1["energy_j"] < m2["energy_j"] and m1["energy_j"] < m3["energy_j"]


def test_actuator_ranges_match_the_paper(tmp_path_factory):
    a1 = run("setup1", tmp_path_factory)["actuators"]["coil_current_a"]
    assert within(a1["min"], -1.0) and within(a1["max"], 1.2)  # Fig 5c: -1 .. +1.2 A
    a2 = run("setup2", tmp_path_factory)["actuators"]["magnet1_angle_deg"]
    assert within(a2["min"], 30.0) and within(a2["max"], 150.0)  # Fig 6c: mostly 30 .. 150
    m3 = run("setup3", tmp_path_factory)["actuators"]
    for k in ("magnet1_angle_deg", "magnet2_angle_deg"):  # Fig 7c: within 0 .. 90 deg
        assert m3[k]["min"] >= 0.0 and within(m3[k]["max"], 90.0)


def test_two_marbles_track_their_own_trajectories(tmp_path_factory):
    m = run("two-marbles", tmp_path_factory)
    assert m["marbles"]["0"]["mae_mm"] < 1.5 and m["marbles"]["1"]["mae_mm"] < 1.5


def test_carry_attaches_follows_and_dispenses(tmp_path_factory):
    m = run("carry", tmp_path_factory)
    assert m["attached_at_s"] == m["attached_at_s"]  # not NaN
    assert m["attached_at_s"] < 60.0
    assert m["nm_mae_mm"] < 1.0
    assert m["detached_at_s"] >= 70.0 and m["dispensed"]
    assert m["stopped_by"] == "dispensed"


def test_extract_completes_and_conserves_volume(tmp_path_factory):
    m = run("extract", tmp_path_factory)
    assert m["contact_at_s"] < m["penetration_at_s"] < m["completed_at_s"]
    assert m["extracted_fraction"] >= 0.95
    assert m["volume_conservation_rel_error"] < 1e-9


@pytest.mark.parametrize("name", ["mixing-a", "mixing-b"])
def test_mixing_tracks_the_fast_oscillation(name, tmp_path_factory):
    m = run(name, tmp_path_factory)
    assert m["mae_mm"] < 1.0 and m["saturated_fraction"] < 0.05


def test_setup1_tracks_best_at_high_frequency(tmp_path):
    """Supplementary Note 3: Setup 1 handles fast reciprocating motion best, with less energy."""
    from sandbox.tasks.compare import compare, markdown

    table = compare([6.0], tmp_path, seed=0, cycles=4, min_duration_s=24.0, amplitude_m=0.01)
    by = {r["setup"]: r for r in table}
    assert by[1]["mae_mm"] < 1.0
    assert by[1]["mae_mm"] < 0.5 * min(by[2]["mae_mm"], by[3]["mae_mm"])
    assert by[1]["energy_j"] < min(by[2]["energy_j"], by[3]["energy_j"])
    assert "| 6 |" in markdown(table)
