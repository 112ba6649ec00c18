"""``sandbox run carry`` on the lean loop (issue 25): an ensemble of one with its supervisor
(the protocol's sequencer) in the tick; every output the bytes of run_loop's path (the log
with the dispense's commands and step events, the screenshots, the plots; metrics but for
the machine's fields and the path taken)."""

from __future__ import annotations

import pytest
from lean_pair import lean_and_loop, same_folders

from sandbox.params import override
from sandbox.tasks import get

MODULE = get("carry")
# a short carry: attached within a second, carried to -3 cm, held, dispensed (about 26 s)
SHORT = {"task.duration_s": 30.0, "task.liquid_x_m": 0.012, "task.dispense_s": 6.0,
         "task.period_s": 40.0, "task.settle_s": 1.0}


@pytest.mark.slow  # several seconds: handed out first (tests/conftest.py)
def test_a_carry_run_on_the_lean_loop_writes_run_loops_bytes(tmp_path):
    p = override(MODULE.default_params(), SHORT)
    out = lean_and_loop(tmp_path, MODULE, p, (0.0, 5.0, 20.0), plots=True)
    (rl, dl), (rr, dr) = out[True], out[False]
    assert rl.metrics["kernel"] == "lean" and rr.metrics["kernel"] == "c"
    assert rl.metrics["stopped_by"] == rr.metrics["stopped_by"] != ""  # the dispense's end
    ml = same_folders(dl, dr)
    assert len(list(dl.iterdir())) == 8
    assert any(e["kind"] == "detach" for e in ml["events"])
