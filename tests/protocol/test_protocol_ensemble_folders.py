"""``sandbox protocol run FILE --runs N --ensemble K``: each batched member's folder holds the
files of its run alone (``sandbox protocol run FILE --seed S --no-plots``), byte for byte, but
for the machine's fields of ``metrics.json``, whose ``kernel`` names the path the member took
(issue 25 item 3)."""

from __future__ import annotations

import json

from sandbox.cli import main

SHORT = """name = "short"
setup = 1

[[marbles]]
id = "fm"
kind = "ferrofluid"
x_m = 0.0

[[steps]]
do = "move"
marble = "fm"
to_m = 0.004
speed_m_s = 0.004
on_schedule = true

[[steps]]
do = "hold"
duration_s = 0.5
"""

MACHINE = {"wall_s", "realtime_factor", "kernel"}  # the machine's and the path taken


def _files(d):
    return sorted(p.name for p in d.iterdir() if p.name != ".lock")


def test_a_batched_members_folder_is_its_run_alone(tmp_path):
    f = tmp_path / "short.toml"
    f.write_text(SHORT)
    # no --uncertain: run i is the protocol at seed 3 + i, exactly what a run alone runs
    assert main(["protocol", "run", str(f), "--runs", "2", "--ensemble", "2", "--seed", "3",
                 "--quiet", "--out", str(tmp_path / "batched")]) == 0
    for i in range(2):
        alone = tmp_path / f"alone-{i}"
        assert main(["protocol", "run", str(f), "--seed", str(3 + i), "--no-plots", "--quiet",
                     "--out", str(alone)]) == 0
        member = tmp_path / "batched" / f"run-{i:04d}"
        assert _files(member) == _files(alone) == [
            "log.csv", "metrics.json", "params.json", "plan.json", "protocol.toml"]
        for name in ("log.csv", "params.json", "plan.json", "protocol.toml"):
            assert (member / name).read_bytes() == (alone / name).read_bytes(), name
        mb, ma = (json.loads((d / "metrics.json").read_text()) for d in (member, alone))
        assert {k: v for k, v in mb.items() if k not in MACHINE} == {
            k: v for k, v in ma.items() if k not in MACHINE}
        # the path each took: the ensemble's lean loop; alone, the per-tick loop
        assert mb["kernel"] == "lean" and ma["kernel"] in ("c", "python")
        assert [e["kind"] for e in mb["events"]][:2] == ["step_started", "step_done"]
    executed = json.loads((tmp_path / "batched" / "success.json").read_text())["executed"]
    assert executed == ("on the ensemble, 2 members at a time, each member's sequencer called "
                        "in the tick: 2 on the lean loop")
    # the folder's own params.json: the runs' nominal tree (seed 3), not the empty claim
    top = json.loads((tmp_path / "batched" / "params.json").read_text())
    assert top["scenario"] == "protocol" and top["seed"] == 3
