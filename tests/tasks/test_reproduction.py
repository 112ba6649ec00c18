"""The paper's claims, checked on seeded full-length runs (see docs/reproduction.md)."""

import pytest
from seeded_runs import ON_ONE_WORKER, seeded_run  # tests/ is on sys.path (tests/conftest.py)

pytestmark = ON_ONE_WORKER  # the golden checksums' runs, made once


def run_result(name, tmp_path_factory, **sets):
    """The seeded run (seed 0, defaults + ``sets``) of ``name``, once per session (shared with
    the golden checksums: tests/seeded_runs.py)."""
    return seeded_run(name, 0, tuple(f"{k}={v}" for k, v in sorted(sets.items())))


def run(name, tmp_path_factory, **sets):
    return run_result(name, tmp_path_factory, **sets).metrics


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
    assert m["n_detach"] == 1  # one detach, at the dispense: no snap-back while carrying
    assert m["detached_at_s"] >= m["dispense_at_s"] > 70.0
    # the liquid marble is released; what it then does is test_carry_dispense's (the
    # attraction's tail draws it to the FM at the magnet: docs/fidelity.md)
    assert m["outcome"] in ("dispensed", "reattached") and m["stopped_by"] == m["outcome"]


def test_extract_penetrates_and_takes_up_the_whole_core(tmp_path_factory):
    m = run("extract", tmp_path_factory)
    assert m["contact_at_s"] < m["penetration_at_s"] < m["completed_at_s"]
    assert m["outcome"] == "extraction_complete" and m["stopped_by"] == "extraction_complete"
    assert m["needle_full_at_s"] != m["needle_full_at_s"]  # NaN: the pipette never filled
    assert m["needle_capacity_m3"] > 14.137e-9  # the paper's pipette holds the core
    assert m["extracted_fraction"] >= 0.99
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
    # 1.03 mm with the Langevin plant (issue 17 item 4: the marble gives 2-4 % less force at
    # the coil's 2.7-3.6 mT than the controller's linear map expects), 0.67 mm with the linear
    assert by[1]["mae_mm"] < 1.2
    assert by[1]["mae_mm"] < 0.5 * min(by[2]["mae_mm"], by[3]["mae_mm"])
    assert by[1]["energy_j"] < min(by[2]["energy_j"], by[3]["energy_j"])
    assert "| 6 |" in markdown(table)


REGENERATE = "regenerate with: sandbox reproduce --out runs/reproduce --write-docs"


def test_docs_reproduction_is_generated_from_its_figures():
    """docs/reproduction.md is exactly the generator's text for docs/reproduction.json."""
    from sandbox.cli.reproduce import DOC, FIGURES, load_figures, reproduction_markdown

    assert DOC.read_text() == reproduction_markdown(load_figures(FIGURES)), REGENERATE


def test_seeded_runs_give_the_documented_figures(tmp_path_factory):
    """The scenario and force-map figures of the document, recomputed from seeded runs (the
    same runs as the tests above), print the same as the stored ones. The compare and robust
    figures are checked through the stored figures only (minutes of runs)."""
    from sandbox.cli.reproduce import (
        SCENARIO_NAMES,
        feasibility_figures,
        forcemap_figures,
        load_figures,
        reproduction_markdown,
        scenario_figures,
    )

    stored = load_figures()
    fresh = scenario_figures({n: run_result(n, tmp_path_factory) for n in SCENARIO_NAMES})
    fresh |= feasibility_figures() | forcemap_figures()
    assert set(fresh) <= set(stored), sorted(set(fresh) - set(stored))
    assert reproduction_markdown(stored | fresh) == reproduction_markdown(stored), REGENERATE


def test_reproduction_markdown_prints_the_figures():
    """The generator puts each figure where the document says it is (not a copy of a file)."""
    from sandbox.cli.reproduce import load_figures, reproduction_markdown

    f = load_figures()
    f2 = f | {"setup1.mae_mm": 0.4711, "setup1.coil_current_a.p2": -0.8581,
              "carry.fm_mae_carrying_mm": 0.1679, "robust.c.setup3.mae_mm_p95": 12.34}
    text = " ".join(reproduction_markdown(f2).split())  # line breaks as spaces
    assert "| MAE 0.471 mm (max" in text
    assert "2nd-98th percentile -0.86 .." in text
    assert "FM MAE 0.168 mm over the same span" in text
    assert "p95 12.3 mm against" in text
