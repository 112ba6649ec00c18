"""Issue 25: the needle's step in C (sandbox/world/needle.c) gives the Python step's bits."""

from __future__ import annotations

import hashlib
import json
import struct

import numpy as np
import pytest
from _world_helpers import quiet

from sandbox.magnetics.model import build_field_model
from sandbox.magnetics.plant_io import ActuatorCommand
from sandbox.world import World
from sandbox.world import kernel as kmod
from sandbox.world.capillary_law import pipette_volume_m3

lib = kmod.load()
pytestmark = pytest.mark.skipif(lib is None, reason="no C kernel")


def _bits(x: float) -> bytes:
    return struct.pack("<d", x)


@pytest.mark.parametrize(
    "kv",
    [
        {},  # the paper's pipette
        {"needle.tip_radius_m": 25e-6, "needle.pull_length_m": 3e-3,
         "needle.wetting_angle_deg": 45.0},
        {"needle.liquid_viscosity_pa_s": 1e-3, "needle.capillary_id_m": 1.2e-3},
        {"needle.pull_length_m": 0.05},  # all cone
    ],
)
def test_pipette_uptake_bits_over_states(kv):
    """fm_needle_pipette_dv against Microneedle._pipette_dv: fills from empty through the
    cone into the capillary, marbles from nearly drained to large, steps short and long."""
    p = quiet(**kv)
    w = World(p)
    w.add_needle()
    nd = w.needle
    k = nd._kernel_struct()
    nd_p = p.needle
    cap = float(nd.capacity_m3)
    cone = pipette_volume_m3(nd_p.pull_length_m, nd_p.tip_radius_m, 0.5 * nd_p.capillary_id_m,
                             nd_p.pull_length_m)
    rng = np.random.default_rng(7)
    fills = [0.0, 1e-15, 1e-12, min(cone, cap), *map(float, rng.uniform(0.0, min(cone, cap), 30)),
             *map(float, rng.uniform(0.0, cap, 20)), 0.99 * cap]
    marbles = [1e-12, 1e-10, 1.4e-8, 5e-8, *map(float, rng.uniform(1e-11, 3e-8, 10))]
    n = 0
    for v0 in fills:
        for mv in marbles:
            for dt in (1.0 / 300.0, 1e-5, 0.01):
                nd.volume_m3 = v0
                want = nd._pipette_dv(dt, mv)
                got = lib.fm_needle_pipette_dv(k, v0, mv, dt)
                assert _bits(got) == _bits(want), (v0, mv, dt, got, want)
                n += 1
    assert n > 1000


def _pressed(kernel, factor=1.5, x_other=None, **kv):
    """A ferrofluid marble pressed onto the needle (as tests/world/test_world_needle.py's)."""
    p = quiet(**kv)
    w = World(p, build_field_model(p, 1), initial_command=ActuatorCommand(1.0, (0.0,)),
              kernel=kernel)
    x0 = p.needle.tip_x_m - p.marble.radius_m - 0.2e-3
    i = w.add_ferrofluid_marble(x0)
    if x_other is not None:
        w.add_liquid_marble(x_other)
    w.add_needle()
    w.set_external_force(i, p.needle.penetration_threshold_n(p.marble.radius_m) * factor)
    return w


def _trace(w, t_end, tick=1.0 / 30.0):
    """The world's state, marbles' needle fields and events at each tick (exact bytes)."""
    out = []
    n = int(round(t_end / tick))
    for j in range(1, n + 1):
        w.advance_to(j * tick)
        st = w.state()
        ms = w.bodies.marbles
        row = [w.t_s, w.needle.volume_m3, *st["x_m"], *st["y_m"], *st["vx_m_s"],
               *[getattr(m, f) for m in ms for f in ("volume", "radius", "mass", "c", "magvol",
                                                      "needle_force", "needle_raw", "t_pen")],
               *[float(getattr(m, f)) for m in ms for f in ("penetrated", "extracting")],
               *[float(m.body.mass) for m in ms], *[float(m.shape.radius) for m in ms]]
        out.append(struct.pack(f"<{len(row)}d", *row))
    ev = [(_bits(e.t_s), e.kind, repr(sorted(e.data.items()))) for e in w.events]
    return hashlib.sha256(b"".join(out)).hexdigest(), ev


@pytest.mark.parametrize(
    "kv, t_end, want",
    [
        # the pipette, a 0.6 uL one with a short wide taper: it fills before the core drains
        ({"needle.length_m": 0.01, "needle.capillary_id_m": 0.3e-3, "needle.tip_radius_m": 40e-6,
          "needle.pull_length_m": 2e-3}, 2.0, ["penetrate", "needle_full"]),
        # constant rate into an ideal sink: the core drains
        ({"needle.mode": "constant", "needle.finite_capacity": False, "needle.rate_m3_s": 5e-9},
         4.0, ["penetrate", "extraction_complete"]),
        # fixed threshold, a prefilled pipette mid-cone
        ({"needle.penetration_model": "fixed", "needle.penetration_n": 0.5e-6,
          "needle.prefill_m3": 0.3e-9}, 3.0, ["penetrate"]),
    ],
)
def test_world_with_needle_same_bits_on_c_and_python(kv, t_end, want):
    """The whole run with the needle: state, the marbles' needle fields, the pymunk body's
    mass and circle's radius, the events, tick by tick the same bytes; and the C path
    really took the kernel (the needle's steps in C, not Python's)."""
    res = {}
    for kernel in ("c", "python"):
        w = _pressed(kernel, **kv)
        res[kernel] = _trace(w, t_end)
        if kernel == "c":  # Python's steps: the pressing ones (and a fresh world's first)
            t_pen = next(e.t_s for e in w.events if e.kind == "penetrate")
            assert 0 < w.n_steps_py <= t_pen / w.dt_s + 1
    assert [e[1] for e in res["c"][1]] == want
    assert res["c"] == res["python"]


def test_two_marbles_one_not_through_same_bits():
    """A second marble that never reaches the needle: the contact callback stays on in the
    kernel runs (a marble not through its shell), the arrays follow the marbles' order."""
    res = {}
    for kernel in ("c", "python"):
        w = _pressed(kernel, x_other=-0.02, **{"needle.mode": "constant"})
        res[kernel] = _trace(w, 3.0)
        if kernel == "c":
            assert w.n_steps_py < 0.05 * w.n_steps
    assert [e[1] for e in res["c"][1]] == ["penetrate"]
    assert res["c"] == res["python"]


def test_needle_source_is_hashed_and_built():
    """needle.c is one of the kernel's sources: in the cache key and the package's hash."""
    assert kmod.NEEDLE_SOURCE in kmod.FORCE_SOURCES
    others = b"".join(q.read_bytes() for q in (kmod.SOURCE, *kmod.FORCE_SOURCES)
                      if q != kmod.NEEDLE_SOURCE)
    assert hashlib.sha256(others).hexdigest()[:16] != kmod.source_hash()
    assert '#include "needle.c"' in kmod.SOURCE.read_text()
    assert "fm_needle_pipette_dv" in dir(lib)


def test_extract_run_same_bytes_as_python_path(tmp_path, monkeypatch):
    """The extract scenario through penetration and 6 s of uptake: log.csv and params.json
    byte for byte as on the Python path, metrics.json too but for the wall clock and the
    path, which says "c" (all steps in the kernel but the pressing ones)."""
    from sandbox.tasks import get
    from sandbox.tasks.runner import resolve_params, run_scenario

    mod = get("extract")
    out = {}
    for kernel in ("c", "python"):
        monkeypatch.setenv("FM_SANDBOX_KERNEL", kernel)
        p = resolve_params(mod, seed=0, duration_s=25.0)
        d = tmp_path / kernel
        run_scenario(mod, p, d, plots=False, screenshots_s=(), quiet=True, lean=False)
        m = json.loads((d / "metrics.json").read_text())
        path = m.pop("kernel")
        for k in ("wall_s", "realtime_factor"):
            m.pop(k)
        out[kernel] = ((d / "log.csv").read_bytes(), (d / "params.json").read_bytes(), m, path)
    assert out["c"][3] == "c" and out["python"][3] == "python"
    assert "penetrate" in {e["kind"] for e in out["c"][2]["events"]}
    assert out["c"][:3] == out["python"][:3]


def test_contact_during_uptake_leaves_that_step_to_python_same_bits():
    """A second marble pushed onto the one being drained: the kernel run stops on the contact
    (FM_CONTACT) and Python does that step's bonds, then its needle (Python's order); the
    bond then holds, and the needle's steps are Python's (needle.c resizes no joint)."""
    res = {}
    for kernel in ("c", "python"):
        w = _pressed(kernel, x_other=0.0324, **{"needle.mode": "constant",
                                                "needle.rate_m3_s": 1e-9})
        w.set_external_force(w.bodies.marbles[1].id, 3e-7)
        res[kernel] = _trace(w, 2.0)
        if kernel == "c":
            assert w.bonds.joints and not w.backend.needle_run
            assert w.n_steps_py < w.n_steps
    kinds = [e[1] for e in res["c"][1]]
    assert kinds == ["penetrate", "attach", "needle_full"]
    assert res["c"] == res["python"]


def test_callback_back_on_after_restore():
    """Every marble through: pymunk's needle callback is off in the kernel runs; a snapshot
    from before the pressing, restored, has it back on (the backend's rebind), so the run
    after the restore is the Python path's after its restore, bit for bit, the penetration
    included (a restore is not itself bit-exact on either path: World.restore)."""
    res = {}
    for kernel in ("c", "python"):
        w = _pressed(kernel, **{"needle.mode": "constant"})
        snap = w.snapshot()
        first = _trace(w, 1.0)
        assert [e[1] for e in first[1]] == ["penetrate"]
        assert w.needle._post_off == (kernel == "c")
        w.restore(snap)
        assert not w.needle._post_off
        res[kernel] = (first, _trace(w, 1.0))
    assert [e[1] for e in res["c"][1][1]] == ["penetrate"]
    assert res["c"] == res["python"]
