"""``sandbox hw run --protocol FILE`` on the emulated rig (issue 28)."""

from __future__ import annotations

import json

from sandbox.cli import main

SHORT = """
name = "short"
setup = 3
[[marbles]]
id = "fm"
kind = "ferrofluid"
x_m = 0.0
[[steps]]
do = "move"
marble = "fm"
to_m = 0.001
speed_m_s = 0.002
tol_m = 0.003
[[steps]]
do = "hold"
marble = "fm"
duration_s = 0.3
"""
#: the rig's safety ending a run on a machine starved of the CPU (test_controllers_rig.py)
LOAD_ENDINGS = ("NOT_ENABLED", "safe stop: runaway")


def _run(emu, f, out, capsys) -> int:
    rc = main(["hw", "run", "--protocol", str(f), "--port", emu.info["PORT"],
               "--camera", emu.info["CAMERA"], "--calib", emu.info["CALIB"],
               "--out", str(out), "--quiet", "--no-plots", "--seed", "5"])
    err = capsys.readouterr().err
    assert rc == 0 or any(e in err for e in LOAD_ENDINGS), err
    return rc


def test_a_protocol_runs_on_the_emulated_rig_step_by_step(emulators, tmp_path, capsys):
    f = tmp_path / "short.toml"
    f.write_text(SHORT)
    emu = emulators("--protocol-file", str(f), seed=5)
    out = tmp_path / "hw"
    if _run(emu, f, out, capsys) != 0:  # once more: ended by the rig's safety under load
        out = tmp_path / "hw-again"
        assert _run(emu, f, out, capsys) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "completed" and m["protocol"]["status"] == "completed"
    assert [s["status"] for s in m["protocol"]["steps"]] == ["done", "done"]
    assert m["hardware"]["zero_sent"] and m["hardware"]["exit_reason"] == "stopped: protocol_done"
    kinds = [e["kind"] for e in m["step_events"]]
    assert kinds == ["step_started", "step_done", "step_started", "step_done"]


def test_the_rig_refuses_a_protocol_the_check_fails_before_the_port(tmp_path, capsys):
    f = tmp_path / "fast.toml"
    f.write_text(SHORT.replace("speed_m_s = 0.002", "speed_m_s = 0.05").replace(
        "to_m = 0.001", "to_m = 0.03"))
    rc = main(["hw", "run", "--protocol", str(f), "--port", str(tmp_path / "no-such-port"),
               "--camera", "none", "--out", str(tmp_path / "no"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1  # not the missing port: never opened
    assert "the check predicts step 1 (move) to fail" in err and "not run on the rig" in err
    assert not (tmp_path / "no").exists()
