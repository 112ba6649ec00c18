"""Protocols (issue 28): the format's errors, the physical check, the runs of the examples."""

from __future__ import annotations

import copy
import csv
import json
import math
from pathlib import Path

import pytest

from sandbox.cli import main
from sandbox.protocol import Protocol, ProtocolError
from sandbox.protocol.physcheck import build_plan, table
from sandbox.protocol.runtime import make_world, protocol_params, run_protocol

EX = Path(__file__).resolve().parents[2] / "examples" / "protocols"
#: A needle that fills in about a second (the default pipette takes 9 min of simulated time)
FAST_NEEDLE = {"needle.mode": "constant", "needle.rate_m3_s": 2e-9}


def _doc(**over):
    doc = {
        "setup": 3,
        "marbles": [{"id": "fm", "kind": "ferrofluid", "x_m": 0.0},
                    {"id": "lm", "kind": "liquid", "x_m": 0.02}],
        "steps": [{"do": "move", "marble": "fm", "to_m": -0.01, "speed_m_s": 0.002}],
    }
    doc.update(over)
    return doc


def _step(**s):
    return _doc(steps=[s])


BAD = [
    (_step(do="jump", marble="fm"), "step 1: do = 'jump' is not a step"),
    (_step(do="move", marble="fm", to_m=0.01, speed_m_s=0.001, sped=2),
     "step 1 (move): unknown key 'sped'"),
    (_step(do="move", marble="ghost", to_m=0.01, speed_m_s=0.001),
     "step 1 (move): marble = 'ghost' is not a declared marble"),
    (_step(do="move", marble="lm", to_m=0.01, speed_m_s=0.001),
     "step 1 (move): marble = 'lm' is a liquid marble: no magnetic force moves it"),
    (_step(do="move", marble="fm", to_m=0.2, speed_m_s=0.001),
     "step 1 (move): to_m = 0.2 m is invalid: allowed [-0.0885, 0.0885] m"),
    (_step(do="move", marble="fm", to_m=0.01, speed_m_s=5.0),
     "step 1 (move): speed_m_s = 5.0 m/s is invalid: allowed (0, 0.05] m/s"),
    (_step(do="carry", marble="fm", cargo="nobody", to_m=0.01, speed_m_s=0.001),
     "step 1 (carry): cargo = 'nobody' is not a declared marble"),
    (_doc(setup=1, steps=[{"do": "parallel", "steps": [
        {"do": "hold", "marble": "fm", "duration_s": 1.0}]}]),
     "step 1 (parallel): Setup 1 cannot steer two marbles at once"),
    (_step(do="hold", marble="fm", duration_s=1.0, on_failure="retry 99"),
     "on_failure = 'retry 99' is invalid"),
    (_step(do="hold", marble="fm", duration_s=1.0, controller="lqr"),
     "step 1 (hold): controller = 'lqr' is invalid: allowed one of pi_ff, pid"),
    (_doc(marbles=[{"id": "fm", "kind": "ferrofluid", "x_m": 0.095}]),
     "marble 'fm': x_m = 0.095 m is invalid: allowed [-0.0885, 0.0885] m"),
]


@pytest.mark.parametrize(("doc", "msg"), BAD, ids=[m[:30] for _, m in BAD])
def test_every_schema_error_is_one_line_naming_step_key_unit_and_range(doc, msg):
    with pytest.raises(ProtocolError) as e:
        Protocol.from_dict(doc, "t.toml")
    text = str(e.value)
    assert "\n" not in text and text.startswith("protocol t.toml: ")
    assert msg in text


def test_the_cli_prints_one_line_and_exits_2_before_anything_runs(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text(Protocol.from_dict(_doc()).to_toml().replace('"move"', '"mvoe"'))
    out = tmp_path / "run"
    assert main(["protocol", "run", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "do = 'mvoe' is not a step" in err
    assert not out.exists()  # refused before the folder was made


def test_python_api_and_toml_build_the_same_protocol(tmp_path):
    p = Protocol(setup=3, name="same")
    p.ferrofluid("fm_a", x_m=0.02).liquid("lm_a", x_m=0.04)
    p.ferrofluid("fm_b", x_m=-0.02).liquid("lm_b", x_m=-0.04)
    with p.parallel(name="both"):
        p.step("fetch", marble="fm_a", target="lm_a", speed_m_s=0.001)
        p.step("fetch", marble="fm_b", target="lm_b", speed_m_s=0.001)
    f = tmp_path / "same.toml"
    f.write_text(p.to_toml())
    assert Protocol.load(f).check() == p.check()
    assert p.check().steps[0].steps[1].label == "1.2"


def test_check_rejects_the_fast_mix_with_the_force_and_a_feasible_amplitude(tmp_path, capsys):
    f = EX / "rejected_fast_mix.toml"
    assert main(["protocol", "check", str(f), "--out", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert "fail" in out and "nearest feasible change: amplitude_m <=" in out
    pl = json.loads((tmp_path / "plan.json").read_text())
    (st,) = pl["steps"]
    assert st["verdict"] == "fail" and st["margin"] < 1.0
    assert (tmp_path / "timeline.png").stat().st_size > 1000
    # the suggested amplitude passes the same check
    amp = float(st["change"].split("<=")[1].split()[0])
    doc = Protocol.load(f).doc
    doc["steps"][0]["amplitude_m"] = amp
    p2 = Protocol.from_dict(doc)
    assert build_plan(p2.check(), protocol_params(p2.check()))["steps"][0]["verdict"] != "fail"
    # and the run agrees: the rejected mix saturates the coil, the suggested one does not
    runs = {}
    for name, proto in (("rejected", Protocol.load(f)), ("suggested", p2)):
        parsed = proto.check()
        runs[name] = run_protocol(parsed, protocol_params(parsed, seed=0), tmp_path / name,
                                  plots=False).metrics
    assert runs["rejected"]["saturated_fraction"] > 0.3
    assert runs["suggested"]["saturated_fraction"] < 0.05
    assert runs["suggested"]["max_error_mm"] < runs["rejected"]["max_error_mm"] / 3


def test_check_finds_the_setup_1_magnets_capture_range():
    """Setup 1's fixed magnet at -10 cm outpulls the coil within about 4.5 cm of it (the
    crossover distance): a move there fails, naming where the marble can be held."""
    p = Protocol(setup=1).ferrofluid("fm", x_m=0.0)
    p.step("move", marble="fm", to_m=-0.08, speed_m_s=0.001)
    st = build_plan(p.check(), protocol_params(p.check()))["steps"][0]
    assert st["verdict"] == "fail" and st["margin"] == 0.0 and "capture range" in st["reason"]
    lo = float(st["change"].split("x = ")[1].split()[0])
    assert -6.0 < lo < -5.0  # cm
    p.doc["steps"][0]["to_m"] = -0.05  # outside it: fine
    assert build_plan(p.check(), protocol_params(p.check()))["steps"][0]["verdict"] == "ok"


def test_check_compares_the_needle_capacity_with_the_volume_asked():
    doc = {"setup": 3, "marbles": [{"id": "fm", "kind": "ferrofluid", "x_m": 0.0}],
           "needles": [{"id": "n", "tip_x_m": 0.04, "length_m": 0.01}],
           "steps": [{"do": "extract", "marble": "fm", "needle": "n", "volume_m3": 1.2e-8}]}
    parsed = Protocol.from_dict(doc).check()
    st = build_plan(parsed, protocol_params(parsed))["steps"][0]
    assert st["verdict"] == "fail" and st["reason"].startswith("the needle holds")
    assert "longer needle (length_m >=" in st["change"]
    doc["needles"][0]["length_m"] = 0.05  # the default pipette: 26.8 uL
    parsed = Protocol.from_dict(doc).check()
    assert build_plan(parsed, protocol_params(parsed))["steps"][0]["verdict"] == "ok"


def _metrics(path: Path) -> dict:
    return json.loads((path / "metrics.json").read_text())


def test_carry_protocol_reproduces_the_carry_scenario(tmp_path):
    """Fig 10 as a protocol: the attach time within 0.5 s and the tracking error within 5 %
    of ``sandbox run carry``; its dispense ends as the scenario's does (re-attached)."""
    assert main(["run", "carry", "--seed", "0", "--out", str(tmp_path / "s"), "--no-plots",
                 "--quiet"]) == 0
    rc = main(["protocol", "run", str(EX / "carry_fig10.toml"), "--seed", "0", "--out",
               str(tmp_path / "p"), "--no-plots", "--quiet"])
    s, p = _metrics(tmp_path / "s"), _metrics(tmp_path / "p")
    assert abs(p["attached_at_s"] - s["attached_at_s"]) < 0.5
    assert p["mae_mm"] == pytest.approx(s["mae_mm"], rel=0.05)
    steps = p["protocol"]["steps"]
    assert [x["status"] for x in steps[:4]] == ["done"] * 4
    assert s["outcome"] == "reattached"  # the scenario's dispense (issue 27 item 4)
    assert steps[4]["status"] == "failed" and "re-attached" in steps[4]["reason"]
    assert rc == 1 and p["status"] == "failed" and p["error"].startswith("step 5 (dispense)")
    # the check planned the attach (the liquid marble drawn in by its attraction) within 1 s
    parsed = Protocol.load(EX / "carry_fig10.toml").check()
    plan = build_plan(parsed, protocol_params(parsed))
    assert abs(plan["steps"][0]["t_end_s"] - p["attached_at_s"]) < 1.0
    # per-step events in the log, at their ticks
    with open(tmp_path / "p" / "log.csv", newline="") as fh:
        ev = [r["events"] for r in csv.DictReader(fh)]
    assert "step_started" in ev[0] and sum("step_done" in e for e in ev) == 4


def test_extract_protocol_reproduces_the_extract_scenario(tmp_path):
    sets = [f"--set={k}={v}" for k, v in FAST_NEEDLE.items()]
    assert main(["run", "extract", "--seed", "0", "--out", str(tmp_path / "s"), "--no-plots",
                 "--quiet", *sets]) == 0
    assert main(["protocol", "run", str(EX / "extract_fig11.toml"), "--seed", "0", "--out",
                 str(tmp_path / "p"), "--no-plots", "--quiet", *sets]) == 0
    s, p = _metrics(tmp_path / "s"), _metrics(tmp_path / "p")
    assert p["extracted_fraction"] == pytest.approx(s["extracted_fraction"], abs=0.01)
    assert p["extracted_fraction"] > 0.05
    assert p["mae_mm"] == pytest.approx(s["mae_mm"], rel=0.05)


def test_two_fms_each_fetch_and_carry_a_liquid_marble_in_parallel(tmp_path):
    proto = Protocol.load(EX / "parallel_two_carries.toml")
    parsed = proto.check()
    r = run_protocol(parsed, protocol_params(parsed, seed=0), tmp_path, plots=False)
    pr = r.metrics["protocol"]
    assert pr["status"] == "completed" and pr["n_done"] == 2
    assert sum(e.kind == "attach" for e in r.events) == 2  # each FM has its liquid marble
    last = r.rows[-1]
    assert last["x1_true_m"] - last["x0_true_m"] > 0 > last["x3_true_m"] - last["x2_true_m"]
    assert abs(last["x0_true_m"] - 0.015) < 3e-3 and abs(last["x2_true_m"] + 0.015) < 3e-3
    # the run folder's plan.json is the viewer's plan (docs/viewer.md): its steps and paths
    from sandbox.view.rundir import read_plan

    plan, why = read_plan(tmp_path)
    assert why == "" and plan is not None
    assert [(s["index"], s["kind"]) for s in plan["steps"]] == [(1, "parallel"), (2, "parallel")]
    assert plan["steps"][0]["end_s"] == plan["steps"][1]["start_s"] > 0
    assert set(plan["marbles"]) == {"fm_a", "lm_a", "fm_b", "lm_b"}


def test_mix_then_extract_runs(tmp_path):
    proto = Protocol.load(EX / "mix_then_extract.toml")
    parsed = proto.check(FAST_NEEDLE)
    r = run_protocol(parsed, protocol_params(parsed, FAST_NEEDLE, 0), tmp_path, plots=False)
    pr = r.metrics["protocol"]
    assert pr["status"] == "completed", pr
    mix = pr["steps"][0]
    assert mix["duration_s"] == pytest.approx(24.0, abs=0.05) and mix["mae_mm"] < 1.0
    assert r.metrics["extracted_fraction"] > 0.05


def _unreachable(on_failure: str) -> dict:
    """A fetch that cannot attach within its 1 s timeout, then a hold."""
    return _doc(steps=[
        {"do": "fetch", "marble": "fm", "target": "lm", "speed_m_s": 0.0005, "timeout_s": 1.0,
         "on_failure": on_failure},
        {"do": "hold", "marble": "fm", "duration_s": 0.5},
    ])


@pytest.mark.parametrize("policy", ["abort", "skip", "retry 1"])
def test_on_failure_abort_skip_and_retry(tmp_path, policy):
    parsed = Protocol.from_dict(_unreachable(policy)).check()
    r = run_protocol(parsed, protocol_params(parsed, seed=0), tmp_path, plots=False)
    m = r.metrics
    first, second = m["protocol"]["steps"]
    fails = [e for e in m["step_events"] if e["kind"] == "step_failed"]
    assert all("timeout after 1 s" in e["reason"] for e in fails)
    if policy == "abort":
        assert first["status"] == "failed" and second["status"] == "not_run"
        assert m["status"] == "failed" and m["error"].startswith("step 1 (fetch): timeout")
    elif policy == "skip":
        assert first["status"] == "skipped" and second["status"] == "done"
        assert m["status"] == "completed"
    else:
        assert first["attempts"] == 2 and len(fails) == 2 and m["status"] == "failed"
        assert r.rows[-1]["t_s"] == pytest.approx(2.0, abs=0.05)


def test_a_stopped_protocol_records_its_step_and_its_log_to_that_tick(tmp_path):
    doc = _doc(steps=[{"do": "hold", "marble": "fm", "duration_s": 1.0},
                      {"do": "move", "marble": "fm", "to_m": -0.01, "speed_m_s": 0.002},
                      {"do": "hold", "marble": "fm", "duration_s": 1.0}])
    parsed = Protocol.from_dict(doc).check()
    params = protocol_params(parsed, seed=0)
    world = make_world(parsed, params)
    advance = world.advance_to

    def ctrl_c_at_2s(t_s):
        if t_s > 2.0:
            raise KeyboardInterrupt
        advance(t_s)

    world.advance_to = ctrl_c_at_2s
    with pytest.raises(KeyboardInterrupt):
        run_protocol(parsed, params, tmp_path, plant=world, plots=False)
    m = _metrics(tmp_path)
    assert m["status"] == "interrupted" and m["protocol"]["status"] == "interrupted"
    assert m["protocol"]["current_step"] == "2"
    st = m["protocol"]["steps"]
    assert [x["status"] for x in st] == ["done", "interrupted", "not_run"]
    with open(tmp_path / "log.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 61  # every tick of 0..2 s at 30 frames a second
    assert float(rows[-1]["t_s"]) == pytest.approx(2.0, abs=1e-9)
    assert not math.isnan(float(rows[-1]["x0_true_m"]))


def test_a_changed_document_is_checked_again():
    p = Protocol.from_dict(_doc())
    doc = copy.deepcopy(p.doc)
    doc["steps"][0]["to_m"] = "far"
    with pytest.raises(ProtocolError, match=r"to_m = 'far' is invalid"):
        Protocol.from_dict(doc)
    assert "verdict" in table(build_plan(p.check(), protocol_params(p.check())))


def test_a_protocol_run_watched_live_and_viewed_afterwards(tmp_path, capsys):
    """``--live`` runs it with the viewer's hook; ``sandbox view DIR`` re-renders its frames
    from ``protocol.toml`` (four marbles where the log has them)."""
    pytest.importorskip("aiohttp")
    from sandbox.view.rundir import RunDir

    out = tmp_path / "live"
    assert main(["protocol", "run", str(EX / "parallel_two_carries.toml"), "--live",
                 "--view-port", "0", "--out", str(out), "--no-plots", "--quiet"]) == 0
    assert "live view: http://127.0.0.1:" in capsys.readouterr().out
    assert (out / "protocol.toml").is_file()
    rd = RunDir(out)
    world, _ = rd._template_world()
    assert len(world.true_x_m()) == 4
    assert rd.frame(5.0).shape == (360, 1280, 3)


def test_the_shared_dispense_works_for_a_cargo_on_the_left_and_ignores_other_pairs():
    """steps.Dispense (the dispense step's, the carry scenario's): the release of its own pair
    only, on either side of the FM."""
    from types import SimpleNamespace

    import numpy as np

    from sandbox.protocol.steps import Dispense

    d = Dispense(1.0, 1.5, gap_m=0.004, settle_s=2.0, radii_m=0.003, fm=2, lm=1, side=-1.0,
                 angles_deg=(0.0, 180.0))
    assert d.command().command.magnet_angles_deg == (0.0, 180.0)

    def tick(t, events=(), x=(0.0, -0.01, -0.005)):
        return SimpleNamespace(t_s=t, events=list(events), measurement=SimpleNamespace(
            x_m=np.array(x)))

    other = SimpleNamespace(t_s=1.5, kind="detach", data={"ids": (0, 3)})
    assert d.stop(tick(1.5, [other])) == "" and d.t_release is None
    ours = SimpleNamespace(t_s=2.0, kind="detach", data={"ids": (1, 2)})
    assert d.stop(tick(2.0, [ours])) == "" and d.t_release == 2.0
    assert d.stop(tick(4.0)) == "dispensed"
    d2 = Dispense(0.0, 1.5, 0.004, 1.0, 0.003, fm=2, lm=1, side=-1.0)
    assert d2.stop(tick(0.5, x=(0.0, -0.0125, -0.005))) == ""  # gap 4.5 mm: apart (rig)
    assert d2.t_release == 0.5


def test_success_rates_count_each_steps_failures(tmp_path):
    from sandbox.protocol.success import success_runs
    from sandbox.sweep.robust import draw_perturbations, parse_uncertain

    parsed = Protocol.from_dict(_unreachable("abort")).check()
    params = protocol_params(parsed, seed=0)
    specs = [parse_uncertain("beta=20%")]
    draws = draw_perturbations(params, specs, 3, 0)
    s1 = success_runs(parsed, params, tmp_path / "w1", specs, 3, draws=draws)
    assert s1["success_rate"] == 0.0 and s1["runs"] == 3
    first, second = s1["steps"]
    assert first["success_rate"] == 0.0 and first["statuses"] == {"failed": 3}
    assert first["failure_reasons"] == {"timeout after # s ('lm' not attached)": 3}
    assert second["statuses"] == {"not_run": 3}
    assert (tmp_path / "w1" / "run-0002" / "metrics.json").is_file()
    assert "| 1 | fetch | 0.0 % |" in (tmp_path / "w1" / "success.md").read_text()


def test_a_step_may_run_its_own_controller(tmp_path):
    """``controller = "pid"`` on one step: that step's ticks are the PID's, the others the
    run's PI + FF (the same set-point, other commands)."""
    from sandbox.protocol.runtime import Switching

    steps = [{"do": "move", "marble": "fm", "to_m": 0.004, "speed_m_s": 0.002, "tol_m": 0.003},
             {"do": "move", "marble": "fm", "to_m": 0.0, "speed_m_s": 0.002, "tol_m": 0.003}]
    runs = {}
    for kind in (None, "pid"):
        doc = _doc(steps=copy.deepcopy(steps))
        if kind:
            doc["steps"][1]["controller"] = kind
        parsed = Protocol.from_dict(doc).check()
        r = run_protocol(parsed, protocol_params(parsed, seed=0), tmp_path / str(kind),
                         plots=False)
        assert r.metrics["status"] == "completed"
        runs[kind] = r
    from sandbox.protocol.runtime import ProtocolModule

    parsed = Protocol.from_dict(_doc(steps=[dict(steps[0], controller="pid")])).check()
    mod = ProtocolModule(parsed, protocol_params(parsed))
    assert isinstance(mod.build(mod.params).controller, Switching)
    t2 = runs[None].metrics["protocol"]["steps"][1]["t_start_s"]
    a = [r["fdes0_n"] for r in runs[None].rows if r["t_s"] < t2]
    b = [r["fdes0_n"] for r in runs["pid"].rows if r["t_s"] < t2]
    assert a == b  # the first step: the same controller, the same bits
    a2 = [r["fdes0_n"] for r in runs[None].rows if r["t_s"] > t2 + 0.1][:30]
    b2 = [r["fdes0_n"] for r in runs["pid"].rows if r["t_s"] > t2 + 0.1][:30]
    assert a2 != b2


def test_the_check_plans_an_attach_awaited_by_a_wait_step():
    """A liquid marble within the attraction's reach attaches while the FM holds: the check
    bonds the pair at the planned time, so a carry after it is not refused."""
    p = Protocol(setup=3).ferrofluid("fm", x_m=0.0).liquid("lm", x_m=-0.012)
    p.step("wait", event="attach", timeout_s=30)
    p.step("carry", marble="fm", cargo="lm", to_m=-0.01, speed_m_s=0.0005)
    wait, carry = build_plan(p.check(), protocol_params(p.check()))["steps"]
    assert 0.0 < wait["t_end_s"] < 5.0 and "planned to attach" in wait["notes"][0]
    assert carry["verdict"] != "fail"
    p.doc["marbles"][1]["x_m"] = -0.06  # beyond the cut-off (4 cm): it never comes
    wait, carry = build_plan(p.check(), protocol_params(p.check()))["steps"]
    assert wait["verdict"] == "fail" and "no pair is expected to attach" in wait["reason"]


def test_a_protocol_ended_by_an_exception_records_the_step_it_was_in(tmp_path):
    """A fault mid-run (here the plant raises, as a lost rig link does): metrics.json says
    failed with the error, the protocol's steps done and the one it was in; the log is kept."""
    doc = _doc(steps=[{"do": "hold", "marble": "fm", "duration_s": 0.5},
                      {"do": "hold", "marble": "fm", "duration_s": 2.0}])
    parsed = Protocol.from_dict(doc).check()
    params = protocol_params(parsed, seed=0)
    world = make_world(parsed, params)
    advance = world.advance_to

    def fault_at_1s(t_s):
        if t_s > 1.0:
            raise RuntimeError("link lost")
        advance(t_s)

    world.advance_to = fault_at_1s
    with pytest.raises(RuntimeError):
        run_protocol(parsed, params, tmp_path, plant=world, plots=False)
    m = _metrics(tmp_path)
    assert m["status"] == "failed" and "link lost" in m["error"]
    pr = m["protocol"]
    assert pr["status"] == "failed" and pr["current_step"] == "2"
    assert [x["status"] for x in pr["steps"]] == ["done", "interrupted"]
    with open(tmp_path / "log.csv", newline="") as fh:
        assert len(list(csv.DictReader(fh))) == 31  # 0..1 s
