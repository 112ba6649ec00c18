"""Issue 17 item 9: the needle holds pi a^2 L; uptake stops there with an event."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from sandbox.errors import ParameterError
from sandbox.magnetics.commands import ActuatorCommand
from sandbox.magnetics.model import build_field_model
from sandbox.world import World
from tests.world._world_helpers import quiet


def _pressed(**kv):
    p = quiet(**{"needle.finite_capacity": True, **kv})
    w = World(p, build_field_model(p, 1), initial_command=ActuatorCommand(1.0, (0.0,)))
    i = w.add_ferrofluid_marble(p.needle.tip_x_m - p.marble.radius_m - 0.2e-3)
    w.add_needle()
    w.set_external_force(i, 1.5 * p.needle.penetration_n)
    return p, w


def test_uptake_stops_at_the_bore_volume_with_needle_full() -> None:
    p, w = _pressed()
    cap = math.pi * p.needle.washburn_radius_m**2 * p.needle.length_m
    assert cap == pytest.approx(0.628e-9, rel=1e-3)  # the 0.63 uL
    w.advance_to(6.0)
    kinds = [e.kind for e in w.events]
    assert kinds == ["penetrate", "needle_full"]
    pen, full = w.events
    # constant rate: full after cap / rate, on the step grid
    assert full.t_s - pen.t_s == pytest.approx(cap / p.needle.rate_m3_s, abs=2 * p.sim.dt_s)
    s = w.state()
    assert s["needle_volume_m3"] == cap
    assert s["volume_m3"][0] + s["needle_volume_m3"] == pytest.approx(p.marble.volume_m3, rel=1e-12)
    w.advance_to(8.0)  # no more flow
    assert w.state()["needle_volume_m3"] == cap


def test_a_bore_that_holds_the_core_completes() -> None:
    p, w = _pressed(**{"needle.washburn_radius_m": 0.5e-3, "needle.rate_m3_s": 2e-9})
    w.advance_to(12.0)
    assert [e.kind for e in w.events] == ["penetrate", "extraction_complete"]


def test_full_before_penetration_is_one_line(tmp_path) -> None:
    with pytest.raises(ParameterError, match=r"needle\.prefill_m3.*m\^3"):
        _pressed(**{"needle.prefill_m3": 1e-9})
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "sandbox",
            "run",
            "extract",
            "--no-plots",
            "--out",
            str(tmp_path / "x"),
            "--set",
            "needle.finite_capacity=true",
            "--set",
            "needle.prefill_m3=1e-9",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1
    assert "needle.prefill_m3" in r.stderr
