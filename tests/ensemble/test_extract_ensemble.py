"""Issue 25 item 3: ``extract`` (Fig 11) as an ensemble. Each member's task logic (the
protocol's sequencer: the press, its stop, its metrics) is its own, called on the tick as
run_loop calls it; the members' steps, the needle's uptake included (needle.c), go to the
kernel in one call. Each member's log.csv, metrics and params are those of its run alone."""

from __future__ import annotations

import json

import pytest

from sandbox.ensemble import Ensemble, batching_note, check_supported
from sandbox.params import override
from sandbox.tasks import get
from sandbox.tasks.runner import jsonable, params_document, run_scenario

MACHINE = {"wall_s", "realtime_factor"}  # the machine's

# a short extract: contact at about 5 s, the shell penetrated, the core taken up at a
# constant rate (about 3 s), the run ends 1 s after (or the needle fills first)
SHORT = {"task.duration_s": 12.0, "task.approach_s": 3.0, "needle.tip_x_m": 0.02,
         "needle.mode": "constant", "needle.rate_m3_s": 5e-9,
         "needle.finite_capacity": False}


def _members():
    module = get("extract")
    base = override(module.default_params(), SHORT)
    ps = [override(base, {"sim.seed": s, "control.kp_per_c": -2.0 - 0.2 * s}) for s in range(4)]
    qs = [override(ps[s], {"marble.volume_m3": 1.41e-8 * (1 + 0.04 * s)}) for s in range(4)]
    # a needle whose uptake law is not in needle.c: that member's needle steps in Python
    ps[2] = qs[2] = override(qs[2], {"needle.mode": "washburn", "needle.washburn_radius_m": 2e-3})
    # the last member's needle fills before the core is drained: the other way to end
    ps[3], qs[3] = (override(x, {"needle.finite_capacity": True}) for x in (ps[3], qs[3]))
    return module, ps, qs


def test_extract_members_are_their_runs_alone(tmp_path):
    module, ps, qs = _members()
    check_supported("extract")
    ens = Ensemble(module, ps, qs)
    paths = [tmp_path / f"e{i}.csv" for i in range(len(ps))]
    res = ens.run(log_paths=paths)
    outcomes = set()
    for i, r in enumerate(res):
        assert not r.error
        alone = run_scenario(module, ps[i], tmp_path / f"m{i}", plant=module.make_world(qs[i]),
                             plots=False, screenshots_s=(), lean=False)
        a = {k: v for k, v in jsonable(alone.metrics).items() if k not in MACHINE}
        b = {k: v for k, v in jsonable(r.metrics).items() if k not in MACHINE}
        assert json.dumps(b) == json.dumps(a)  # the same keys in the same order, bit for bit
        assert paths[i].read_bytes() == (tmp_path / f"m{i}" / "log.csv").read_bytes()
        m = r.metrics
        assert m["contact_at_s"] < m["penetration_at_s"] < 12.0  # the press broke the shell
        assert m["extracted_fraction"] > 0.1 and m["kernel"] == alone.metrics["kernel"]
        outcomes.add(m["stopped_by"])
        # the needle's uptake in the kernel (needle.c) but for the washburn member's
        assert m["kernel"] == ("c+python" if i == 2 else "c")
    assert outcomes == {"extraction_complete", "needle_full"}  # both early stops, per member


def test_extract_members_on_the_lean_loop_are_their_runs_alone(tmp_path):
    """Without a needle of Python's the members go on the lean loop (their needles' uptake in
    C, their sequencers in the tick): pipette and constant needles, both early stops."""
    module, ps, qs = _members()
    keep = [0, 1, 3]  # not the washburn member
    ps = [override(ps[0], {"needle.mode": "pipette"}), ps[1], ps[3]]
    qs = [override(qs[0], {"needle.mode": "pipette"}), qs[1], qs[3]]
    ens = Ensemble(module, ps, qs)
    assert ens.lean_refusal() == ""
    paths = [tmp_path / f"e{i}.csv" for i in keep]
    res = ens.run(log_paths=paths)
    assert ens.last is not None  # the lean loop's
    outcomes = set()
    for j, r in enumerate(res):
        assert not r.error and r.metrics["kernel"] == "lean"
        d = tmp_path / f"m{j}"
        alone = run_scenario(module, ps[j], d, plant=module.make_world(qs[j]), plots=False,
                             screenshots_s=(), lean=False)  # run_loop's path
        a = {k: v for k, v in jsonable(alone.metrics).items() if k not in MACHINE | {"kernel"}}
        b = {k: v for k, v in jsonable(r.metrics).items() if k not in MACHINE | {"kernel"}}
        assert json.dumps(b) == json.dumps(a)  # the same keys in the same order, bit for bit
        assert paths[j].read_bytes() == (d / "log.csv").read_bytes()
        doc = json.loads((d / "params.json").read_text())
        assert json.loads(json.dumps(params_document(ps[j], module.NAME))) == doc
        assert r.metrics["contact_at_s"] < r.metrics["penetration_at_s"]
        outcomes.add(r.metrics["stopped_by"])
    assert {"extraction_complete", "needle_full"} <= outcomes


def test_a_washburn_needle_keeps_extract_on_the_per_tick_path():
    module, ps, qs = _members()
    ens = Ensemble(module, ps, qs)
    assert "needle" in ens.lean_refusal() and ens.lockstep() is None
    note = batching_note(module, ps[2])
    assert "needle" in note and len(note.splitlines()) == 1


def test_extract_ensemble_says_what_runs_member_by_member():
    module = get("extract")
    note = batching_note(module, module.default_params())
    assert note.startswith("extract: ") and "member by member" in note
    assert "batched" in note and len(note.splitlines()) == 1


@pytest.mark.parametrize("cmd", ["sweep", "robust"])
def test_sweep_and_robust_of_extract_with_ensembles_give_the_same_results(cmd, tmp_path,
                                                                          capsys):
    import csv

    from sandbox.cli import main

    sets = [x for k, v in SHORT.items() for x in ("--set", f"{k}={v}")]
    common = ([cmd, "extract", *sets, "--workers", "1", "--quiet"]
              + (["--seeds", "3"] if cmd == "sweep" else
                 ["--runs", "3", "--uncertain", "marble.volume_m3=5%", "--no-plot"]))
    assert main([*common, "--out", str(tmp_path / "a")]) == 0
    capsys.readouterr()
    assert main([*common, "--out", str(tmp_path / "b"), "--ensemble", "3"]) == 0
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("--ensemble")]
    assert len(err) == 1 and "extract: " in err[0] and "member by member" in err[0]
    a, b = (list(csv.DictReader((tmp_path / x / "results.csv").read_text().splitlines()))
            for x in ("a", "b"))
    assert len(a) == len(b) == 3 and list(a[0]) == list(b[0])
    bb = {r["run_id"]: r for r in b}
    for r in a:
        assert {c for c in r if r[c] != bb[r["run_id"]][c]} <= MACHINE
        assert r["stopped_by"] == "extraction_complete"


def test_extract_ensemble_names_a_map_that_does_not_stack():
    module = get("extract")
    note = batching_note(module, override(module.default_params(), {"control.map": "axis"}))
    assert "its actuation map (Setup3Map, control.map 'axis')" in note
