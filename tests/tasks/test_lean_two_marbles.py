"""``sandbox run two-marbles`` on the lean loop (issue 25, ``twom2``): the bytes of run_loop's
path, also when its marbles touch and bond (the bond is made inside the lean loop)."""

from __future__ import annotations

import pytest
from lean_pair import lean_and_loop, same_metrics
from touching_marbles import touching

from sandbox.params import override
from sandbox.tasks import get
from sandbox.tasks.runner import run_scenario

MODULE = get("two-marbles")


def _module(x2_m=None):
    """two-marbles, or with its second marble started at ``x2_m`` beside the first one (at
    3 cm): the two touch on their way."""
    if x2_m is None:
        return MODULE
    return touching(x2_m)


def _both(tmp_path, module, sets, shots):
    return lean_and_loop(tmp_path, module, override(MODULE.default_params(), sets), shots)


@pytest.mark.parametrize(
    ("x2_m", "attach", "want"),
    [
        (None, True, "lean"),  # Fig 8: the marbles never touch
        (0.0335, True, "lean"),  # they touch and a bond is made: the lean loop goes on
        (0.0335, False, "lean"),  # they touch, nothing is made: the lean loop goes on
    ],
)
def test_two_marbles_on_the_lean_loop_write_the_same_bytes(tmp_path, x2_m, attach, want):
    sets = {"task.duration_s": 2.0, "capillary.attach": attach}
    out = _both(tmp_path, _module(x2_m), sets, (0.0, 1.5))
    (rl, dl), (rr, dr) = out[True], out[False]
    assert rl.metrics["kernel"] == want and rr.metrics["kernel"] in ("c", "c+python")
    assert (dl / "log.csv").read_bytes() == (dr / "log.csv").read_bytes()
    assert rl.metrics["wall_s"] > 0 and rl.metrics["realtime_factor"] > 0
    ml = same_metrics(dl, dr)
    assert rl.rows == rr.rows and rl.events == rr.events
    pngs = sorted(p.name for p in dr.glob("*.png"))
    assert len(pngs) == 2 and sorted(p.name for p in dl.glob("*.png")) == pngs
    for name in pngs:
        assert (dl / name).read_bytes() == (dr / name).read_bytes()
    kinds = [e["kind"] for e in ml["events"]]
    assert ("attach" in kinds) == (attach and x2_m is not None)


def test_a_callers_plant_of_two_marbles_takes_the_lean_loop_with_the_same_bytes(tmp_path):
    """A plant the caller made: the lean loop (nothing is made again since the bond is made
    inside it), the bytes of run_loop's path on an equal plant."""
    p = override(MODULE.default_params(), {"task.duration_s": 0.5})
    a, b = tmp_path / "lean", tmp_path / "loop"
    r = run_scenario(MODULE, p, a, plant=MODULE.make_world(p), plots=False, screenshots_s=())
    q = run_scenario(MODULE, p, b, plant=MODULE.make_world(p), plots=False, screenshots_s=(),
                     lean=False)
    assert r.metrics["kernel"] == "lean" and q.metrics["kernel"] == "c"
    assert (a / "log.csv").read_bytes() == (b / "log.csv").read_bytes()
