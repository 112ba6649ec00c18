"""The compiled step kernel (sandbox/world/kernel.c) against the Python path: same bits.

Both paths must give identical trajectories, actuator states, energies, events and camera
frames, for every scenario and for the special cases (disturbance, Langevin law, hard-wall
guard, capture, marble at a magnet, snapshot/restore, explicit dt).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from _world_helpers import params

from sandbox.errors import ConfigError
from sandbox.magnetics.model import build_field_model
from sandbox.magnetics.plant_io import ActuatorCommand
from sandbox.tasks import get
from sandbox.tasks.runner import resolve_params, run_scenario
from sandbox.world import World
from sandbox.world import kernel as kmod

HAVE_CC = shutil.which("cc") is not None


@pytest.fixture(autouse=True)
def _need_kernel():
    if not HAVE_CC:
        pytest.skip("no C compiler (cc): only the Python path can run here")
    assert kmod.status()["kernel"] == "c", kmod.status()["detail"]


def trace(w: World, steps: int, cmds=()):
    """Everything observable after each step, as exact floats."""
    out = []
    for k in range(steps):
        for at, c in cmds:
            if at == k:
                w.apply(c)
        w.step()
        st = w.state()
        out.append(
            (
                w.t_s,
                tuple(st["x_m"]),
                tuple(st["y_m"]),
                tuple(st["vx_m_s"]),
                tuple(st["vy_m_s"]),
                tuple(w.actuator_state().values()),
                tuple(w.energy_j().values()),
                tuple(map(tuple, w.forces()["magnetic"])),
                tuple(w.measure().x_m),
            )
        )
    return out, [(e.t_s, e.kind, str(e.data)) for e in w.events]


def both(make, steps, cmds=()):
    runs = []
    for kernel in ("c", "python"):
        w = make(kernel)
        assert w.kernel == kernel
        runs.append(trace(w, steps, cmds))
    return runs


def test_kernel_status_and_choice(monkeypatch):
    assert kmod.resolve("python") is None
    assert kmod.resolve("c") is not None
    monkeypatch.setenv("FM_SANDBOX_KERNEL", "python")
    assert World(params()).kernel == "python"
    monkeypatch.setenv("FM_SANDBOX_KERNEL", "c")
    assert World(params()).kernel == "c"
    with pytest.raises(ConfigError, match="kernel"):
        World(params(), kernel="fortran")
    monkeypatch.setenv("FM_SANDBOX_KERNEL", "fast")
    with pytest.raises(ConfigError, match="FM_SANDBOX_KERNEL"):
        World(params())


def test_no_compiler_falls_back_to_python(monkeypatch, tmp_path):
    monkeypatch.setattr(kmod, "_lib", None)
    monkeypatch.setattr(kmod, "_status", {})
    monkeypatch.setattr(kmod, "prebuilt", lambda: None)  # an install without the prebuilt one
    monkeypatch.setenv("CC", "no-such-compiler-here")
    monkeypatch.setenv("FM_SANDBOX_CACHE", str(tmp_path))
    assert kmod.status()["kernel"] == "python"
    assert "no-such-compiler-here" in kmod.status()["detail"]
    assert World(params()).kernel == "python"
    with pytest.raises(ConfigError, match="kernel = 'c'"):
        World(params(), kernel="c")


@pytest.mark.parametrize(
    "name, duration",
    [
        ("setup1", 8.0),
        ("setup2", 8.0),
        ("setup3", 8.0),
        ("two-marbles", 8.0),
        ("mixing-a", 8.0),
        ("carry", 86.0),  # attach, pull, push, carry to the dispense point, dispense, detach
        ("extract", 40.0),  # penetration, 20 s of the pipette's uptake
    ],
)
@pytest.mark.slow  # several seconds: handed out first (tests/conftest.py)
def test_scenarios_identical_on_both_paths(name, duration, tmp_path, monkeypatch):
    mod = get(name)
    res = {}
    for kernel in ("c", "python"):
        monkeypatch.setenv("FM_SANDBOX_KERNEL", kernel)
        p = resolve_params(mod, seed=3, duration_s=duration)
        r = run_scenario(mod, p, tmp_path / kernel, plots=False, screenshots_s=())
        m = dict(r.metrics)
        # the path taken: setup1's lean loop, a world's whole steps in C (or partly Python)
        want = {"python": {"python"}, "c": {"lean"} if name == "setup1" else
                {"lean", "c", "c+python"}}
        assert m.pop("kernel") in want[kernel]
        for k in ("wall_s", "realtime_factor"):
            m.pop(k)
        res[kernel] = (r.rows, m)
    assert res["c"][0] == res["python"][0]
    assert res["c"][1] == res["python"][1]
    if name in ("carry", "extract"):
        kinds = {e["kind"] for e in res["c"][1]["events"]}
        assert {"carry": {"attach", "detach"}, "extract": {"penetrate"}}[
            name
        ] <= kinds


def test_disturbance_and_langevin_identical():
    p = params(**{"disturbance.force_std_n": 2e-7, "marble.magnetisation": "langevin"})

    def make(kernel):
        w = World(p, build_field_model(p, 2), kernel=kernel)
        w.add_ferrofluid_marble(0.01)
        w.add_liquid_marble(-0.03)
        return w

    c, py = both(make, 600, [(0, ActuatorCommand(1.5, (40.0,)))])
    assert c == py


@pytest.mark.parametrize(
    "over",
    [
        {"magnets.model": "cylinder"},
        {"coil.model": "loops", "magnets.model": "cylinder", "marble.magnetisation": "linear"},
        {"coil.model": "loops", "coil.loop_radius_m": 0.1, "coil.turns": 202},
        # the tilted cylinder (its frame R_x(theta) R_y(tau)), with the other placement errors
        {"magnets.model": "cylinder", "placement.magnet_tilt_deg": 20.0},
        {"magnets.model": "cylinder", "placement.magnet_tilt_deg": -2.0,
         "placement.channel_angle_deg": 1.0, "placement.magnet_offset_y_m": 0.001},
    ],
)
def test_tabulated_fields_identical(over):
    """The tabulated cylinder / loop fields and the Langevin law (issue 17): C = Python, with
    two marbles and their induced pair force."""
    p = params(**over)

    def make(kernel):
        w = World(p, build_field_model(p, 3), kernel=kernel)
        w.add_ferrofluid_marble(0.004)
        w.add_ferrofluid_marble(-0.006)
        return w

    c, py = both(make, 400, [(0, ActuatorCommand(1.5, (30.0, 100.0))),
                             (200, ActuatorCommand(-1.0, (150.0, 20.0)))])
    assert c == py
    assert c[0][-1][1] != c[0][0][1]  # they moved


def test_capture_and_guard_identical():
    """A marble pulled onto Setup 2's magnet: the capture event, then pressed against the
    housing; another shot at the end wall at a speed where the guard must act."""
    p = params()

    def make(kernel):
        w = World(p, build_field_model(p, 2), kernel=kernel)
        w.add_ferrofluid_marble(-0.06)
        return w

    c, py = both(make, 300, [(0, ActuatorCommand(2.0, (0.0,)))])
    assert c == py
    assert [e[1] for e in c[1]] == ["captured"] and 0.1 < c[1][0][0] < 0.2
    # the same through advance_to, where the capture falls inside a batch of steps
    ws = [make(k) for k in ("c", "python")]
    for w in ws:
        w.apply(ActuatorCommand(2.0, (0.0,)))
        w.advance_to(0.5)
    assert [(e.t_s, e.kind) for e in ws[0].events] == [(e.t_s, e.kind) for e in ws[1].events]
    assert ws[0].events[0].t_s == c[1][0][0]

    def fast(kernel):
        w = World(p, kernel=kernel)
        i = w.add_liquid_marble(0.0)
        w.set_external_force(i, 3e-2, 2e-2)  # ~1e4 m/s^2: crosses the wall within one step
        return w

    c, py = both(fast, 50)
    assert c == py
    r = fast("c").state()["radius_m"][0]
    x_end = c[0][-1][1][0]
    assert x_end == pytest.approx(p.channel.half_length_m - r, abs=1e-12)  # held at the wall


@pytest.mark.parametrize("model", ["dipole", "cylinder"])
def test_marble_put_at_a_magnet_centre_is_held_at_the_end_on_both_paths(model):
    """A state with the marble inside a magnet (restored by hand): the force is evaluated at
    the channel's end, never at the singular centre (issue 27 item 2: the evaluation point is
    clamped), and the hard-wall guard puts the marble back against the end, the same bits on
    both paths."""
    p = params(**{"magnets.model": model})
    ends = []
    for kernel in ("c", "python"):
        fm = build_field_model(p, 1)
        w = World(p, fm, kernel=kernel)
        w.add_ferrofluid_marble(0.0)
        w.step()
        s = w.snapshot()
        s["marbles"][0]["x"] = float(fm.magnet_positions_m[0][0])
        s["marbles"][0]["y"] = float(fm.magnet_positions_m[0][1])
        w.restore(s)
        w.advance_to(1.0)
        st = w.state()
        ends.append((float(st["x_m"][0]), float(st["vx_m_s"][0]), w.n_steps))
    assert ends[0] == ends[1]
    r = p.marble.radius_m
    assert ends[0][0] == pytest.approx(-(p.channel.half_length_m - r), abs=1e-9)


def test_batched_advance_equals_single_steps():
    """advance_to hands whole runs of steps to fm_run; the same steps one by one agree."""
    p = params()

    def make():
        w = World(p, build_field_model(p, 1), kernel="c", rotating_magnets=(False,))
        w.add_ferrofluid_marble(0.01)
        w.apply(ActuatorCommand(0.8, (0.0,)))
        return w

    a, b = make(), make()
    xs_a, xs_b = [], []
    for k in range(1, 61):
        t = k / 30.0
        a.advance_to(t)
        while b.t_s + b.dt_s <= t + 1e-6 * b.dt_s:
            b.step()
        xs_a.append((a.t_s, a.n_steps, tuple(a.measure().x_m), tuple(a.state()["x_m"])))
        xs_b.append((b.t_s, b.n_steps, tuple(b.measure().x_m), tuple(b.state()["x_m"])))
    assert xs_a == xs_b


def test_snapshot_restore_and_explicit_dt_on_the_kernel():
    p = params()
    w = World(p, build_field_model(p, 3), kernel="c")
    w.add_ferrofluid_marble(0.01)
    w.apply(ActuatorCommand(1.0, (30.0, 60.0)))
    w.advance_to(0.5)
    snap = w.snapshot()
    w.advance_to(1.0)
    w.step(0.001)
    first = (w.state()["x_m"].copy(), w.energy_j(), w.actuator_state(), w.t_s)
    w.restore(snap)
    w.advance_to(1.0)
    w.step(0.001)
    second = (w.state()["x_m"], w.energy_j(), w.actuator_state(), w.t_s)
    assert np.array_equal(first[0], second[0]) and first[1:] == second[1:]


def test_kernel_k1_is_scipys():
    """The capillary law's K1 in the kernel is scipy's own compiled k1, bit for bit."""
    import ctypes

    from scipy.special import k1

    addr = kmod.scipy_k1_pointer()
    assert addr is not None
    f = ctypes.CFUNCTYPE(ctypes.c_double, ctypes.c_double, ctypes.c_int)(addr)
    rng = np.random.default_rng(1)
    xs = np.concatenate([np.geomspace(1e-6, 60.0, 5000), rng.uniform(0.0, 5.0, 5000)])
    assert all(f(float(x), 0) == float(k1(float(x))) for x in xs)


def test_many_marbles_with_pair_forces_identical():
    """Six FMs and two liquid marbles in a row: induced pair forces (some pairs beyond the
    cut-off), capillarity, contacts and bonds, on both paths."""
    p = params(**{"sim.interaction_cutoff_m": 0.012, "channel.half_length_m": 0.2})

    def make(kernel):
        w = World(p, build_field_model(p, 1), kernel=kernel, rotating_magnets=(False,))
        for k in range(6):
            w.add_ferrofluid_marble(-0.03 + 0.007 * k)
        w.add_liquid_marble(0.015)
        w.add_liquid_marble(0.0185)
        return w

    c, py = both(make, 900, [(0, ActuatorCommand(1.5, (0.0,)))])
    assert c == py
    assert "attach" in [e[1] for e in c[1]]
    # the kernel's first-step forces against the numpy field model, pair forces and cut-off
    # included (from rest, the mid-step points are the start positions)
    w = make("c")
    pts = np.column_stack([w.state()["x_m"][:6], np.zeros(6), np.zeros(6)])
    w.step()
    fm = build_field_model(p, 1)
    vol = np.full(6, p.marble.volume_m3)
    with_pairs = fm.marble_forces(pts, vol, interactions=True, cutoff_m=0.012)[:, :2]
    np.testing.assert_allclose(w.forces()["magnetic"][:6], with_pairs, rtol=1e-10, atol=0)
    alone = fm.marble_forces(pts, vol)[:, :2]
    assert np.all(np.abs(with_pairs - alone)[:, 0] > 1e-3 * np.abs(alone)[:, 0])


def test_cli_kernel_reports_the_build(capsys):
    from sandbox.cli import main

    assert main(["kernel"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("kernel: c (") and "fmkernel" in out
    assert "\nticks: " in out  # the ensembles' tick path (sandbox.jit)


def _prebuilt_or_skip() -> None:
    if not list(kmod.SOURCE.parent.glob("_fmkernel*.so")):
        # CI installs the package (pip install -e .), which builds it: there it must exist
        assert not os.environ.get("CI"), "the package build made no prebuilt kernel"
        pytest.skip("no prebuilt kernel in this checkout (pip install -e . builds it)")


def test_without_a_compiler_the_prebuilt_kernel_is_taken(tmp_path):
    """Issue 25: no C compiler on PATH (CC=/bin/false, PATH without cc or gcc) and an empty
    cache: the world still steps in C, on the library the package's build made, and says so."""
    _prebuilt_or_skip()
    env = {"HOME": str(tmp_path), "PATH": str(tmp_path / "nothing"), "CC": "/bin/false",
           "FM_SANDBOX_CACHE": str(tmp_path / "cache")}
    code = ("import shutil; from sandbox.world import kernel; from sandbox.tasks import get;"
            "from sandbox.world.world import World; m = get('setup1');"
            "w = m.make_world(m.default_params());"
            "print(shutil.which('cc'), shutil.which('gcc'), w.kernel, kernel.status()['detail'],"
            "kernel.FFI_DETAIL)")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120, check=True).stdout.split()
    assert out[:3] == ["None", "None", "c"], out
    assert out[3] == "prebuilt" and "_fmkernel" in out[4]
    # nothing was compiled: the cache holds only the declarations' module (no compiler needed)
    assert out[5] == "cached", out
    cached = [p.name for p in (tmp_path / "cache").rglob("*") if p.is_file()]
    assert len(cached) == 1 and cached[0].startswith("fmkernel-ffi-"), cached


def test_a_prebuilt_kernel_of_other_sources_is_not_taken(monkeypatch):
    _prebuilt_or_skip()
    assert kmod.prebuilt() is not None
    monkeypatch.setattr(kmod, "source_hash", lambda: "0123456789abcdef")  # an edited kernel.c
    assert kmod.prebuilt() is None
