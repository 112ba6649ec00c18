"""``sandbox run extract`` on the lean loop (issue 25): an ensemble of one with its supervisor
(the protocol's sequencer: the approach, the press, the early stop) in the tick and the
needle's uptake in C (``needle.c``, the needle's events and its Python steps handled where
the kernel stops); every output the bytes of run_loop's path (the log, the screenshots, the
plots; metrics but for the machine's fields and the path taken)."""

from __future__ import annotations

import pytest
from lean_pair import lean_and_loop, same_folders

from sandbox.params import override
from sandbox.tasks import get

MODULE = get("extract")
# a short extract: contact at about 5 s, the shell pressed through (the pressing force is
# Python's: FM_NEEDLE_PY steps), the core taken up (pipette: its law in needle.c; constant
# with a small needle: it fills first)
SHORT = {"task.duration_s": 12.0, "task.approach_s": 3.0, "needle.tip_x_m": 0.02}
MODES = {
    "pipette": {"task.duration_s": 14.0},
    "constant": {"needle.mode": "constant", "needle.rate_m3_s": 5e-9},
}


@pytest.mark.parametrize("mode", sorted(MODES))
@pytest.mark.slow  # several seconds: handed out first (tests/conftest.py)
def test_an_extract_run_on_the_lean_loop_writes_run_loops_bytes(tmp_path, mode):
    p = override(MODULE.default_params(), {**SHORT, **MODES[mode]})
    out = lean_and_loop(tmp_path, MODULE, p, (0.0, 3.0, 6.0), plots=True)
    (rl, dl), (rr, dr) = out[True], out[False]
    assert rl.metrics["kernel"] == "lean" and rr.metrics["kernel"] == "c"
    ml = same_folders(dl, dr)
    assert len(list(dl.iterdir())) >= 6
    assert ml["contact_at_s"] < ml["penetration_at_s"]  # the press broke the shell
    assert ml["extracted_fraction"] > 0.01
    kinds = [e["kind"] for e in ml["events"]]
    assert "penetrate" in kinds
