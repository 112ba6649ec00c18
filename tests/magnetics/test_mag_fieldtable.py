"""Tabulated exact fields (sandbox/magnetics/fieldtable.py) against the direct models.

The fast path interpolates the finite cylinder and the finite loop pair from tables; it must
agree with the direct field model (the cylinder's closed form and the loops' elliptic
integrals every point) to 1e-4 relative in force over the workspace |x| <= 5 cm and 1e-3 up
to the housings, at any actuator state. Neither needs magpylib (test_mag_cylinder.py checks
the closed form against it).
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from sandbox.errors import ParameterError
from sandbox.magnetics import fieldtable
from sandbox.magnetics.fastfield import fast_kernel_for
from sandbox.magnetics.force import MarbleMaterial
from sandbox.magnetics.model import FieldModel, build_field_model
from sandbox.params import default_params, override

VOL = 1.4137e-8  # m^3, the default marble


def _worst(p, setup: int, rng, states: int = 12, n: int = 40) -> tuple[float, float]:
    """Largest relative force error of the tabulated path inside |x| <= 5 cm and beyond."""
    fm = build_field_model(p, setup)
    fast = fast_kernel_for(fm)
    assert fast is not None and (fast.tables is not None or fast.loop is not None)
    reach = p.channel.half_length_m - p.marble.radius_m  # a marble centre up to the housing
    side = p.channel.width_m / 2 - p.marble.radius_m
    inner = outer = 0.0
    for _ in range(states):
        i = rng.uniform(-2.0, 2.0)
        ang = rng.uniform(0.0, 360.0, fm.n_magnets)
        fm.set_actuators(i, ang)
        fast.set_actuators(i, ang)
        xs = np.concatenate([rng.uniform(-reach, reach, n), [-reach, reach, -0.05, 0.05]])
        ys = rng.uniform(-side, side, xs.size)
        pts = np.c_[xs, ys, np.zeros(xs.size)]
        ref = fm.marble_forces(pts, np.full(xs.size, VOL))
        got = np.array([fast.force(*q, VOL) for q in pts])
        err = np.linalg.norm(got - ref, axis=1) / np.linalg.norm(ref, axis=1)
        ws = np.abs(xs) <= 0.05
        inner = max(inner, float(err[ws].max()))
        outer = max(outer, float(err.max()))
    return inner, outer


@pytest.mark.parametrize("setup", [1, 2, 3])
@pytest.mark.parametrize("law", ["langevin", "linear"])
def test_tabulated_cylinder_agrees_with_the_direct_cylinder(setup, law, rng):
    p = override(default_params(), {"magnets.model": "cylinder", "marble.magnetisation": law})
    inner, outer = _worst(p, setup, rng)
    assert inner < 1e-4
    assert outer < 1e-3


@pytest.mark.parametrize("setup", [1, 3])
@pytest.mark.parametrize("tilt_deg", [2.0, 20.0, -20.0])
def test_tilted_tabulated_cylinder_agrees_with_the_direct_cylinder(setup, tilt_deg, rng):
    """``placement.magnet_tilt_deg``: the table's frame R_x(theta) R_y(tau) against the direct
    backend, whose axis is the tilted moment itself (with the rig's 1 mm offset in y, which
    widens the range the table must cover)."""
    p = override(default_params(), {"magnets.model": "cylinder", "marble.magnetisation": "linear",
                                    "placement.magnet_tilt_deg": tilt_deg,
                                    "placement.magnet_offset_y_m": 0.001})
    inner, outer = _worst(p, setup, rng, states=6)
    assert inner < 1e-4
    assert outer < 1e-3


def test_tilted_cylinder_far_field_is_the_tilted_dipole():
    """Far from the magnet the tabulated tilted cylinder tends to the tilted point dipole: the
    difference is the octupole, (a/r)^2 relative, the same r^2 * error at 10 and 19 cm; the
    untilted dipole stays 59 % away at 20 deg (so the tilt is what is compared)."""
    over = {"placement.magnet_tilt_deg": 20.0}
    fast = fast_kernel_for(build_field_model(override(default_params(), {
        **over, "magnets.model": "cylinder"}), 1))
    tilted = build_field_model(override(default_params(), over), 1)
    flat = build_field_model(default_params(), 1)
    for ang in (0.0, 60.0, 90.0):
        for fm in (fast, tilted, flat):
            fm.set_actuators(0.0, [ang])
        pts = np.array([[0.0, 5e-4, 0.0], [0.088, 5e-4, 0.0]])
        r = pts[:, 0] + 0.1
        got = np.array([fast.field_and_jacobian(*q) for q in pts])
        for k, (b_d, j_d) in enumerate(zip(*tilted.field_and_gradient(pts), strict=True)):
            jd = j_d[[0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]]
            rel_b = np.linalg.norm(got[k, :3] - b_d) / np.linalg.norm(b_d)
            rel_j = np.linalg.norm(got[k, 3:] - jd) / np.linalg.norm(jd)
            assert rel_b * r[k] ** 2 == pytest.approx(7.55e-5, rel=0.01)  # m^2
            assert rel_j < 6.0 * rel_b
            assert np.linalg.norm(flat.field(pts[k:k + 1])[0] - b_d) / np.linalg.norm(b_d) > 0.5
        assert rel_b < 2.5e-3


def test_table_ranges_cover_the_tilted_frame(rng):
    """magnet_ranges against the tilted local coordinates (the frame of fastfield._cylinder)
    of grid points at every angle: inside, and the bound reached at 90 deg in a corner."""
    spec = fieldtable.TableSpec(0.09, 2.8e-3)
    pos = np.array([-0.1, 0.001, 0.0])
    for tilt in (0.0, 2.0, -20.0, 45.0):
        rho_min, rho_max, w_max = fieldtable.magnet_ranges(spec, pos, 0.02, tilt)
        tau = np.radians(tilt)
        th = np.radians(np.r_[rng.uniform(0.0, 360.0, 400), 90.0, 270.0, 90.0, 270.0])
        d = np.c_[rng.uniform(-0.09, 0.09, th.size), rng.uniform(-2.8e-3, 2.8e-3, th.size),
                  np.zeros(th.size)]
        d[-4:, 1] = [-2.8e-3, -2.8e-3, 2.8e-3, 2.8e-3]  # the corners nearest the magnet
        d[-4:, 0] = -0.09
        d = d - pos
        n = np.c_[np.full(th.size, np.sin(tau)), -np.cos(tau) * np.sin(th),
                  np.cos(tau) * np.cos(th)]
        z = np.einsum("ic,ic->i", d, n)
        rho = np.sqrt(np.einsum("ic,ic->i", d, d) - z * z)
        assert rho.min() >= rho_min * (1 - 1e-12) and rho.max() <= rho_max
        assert np.abs(z / rho).max() <= w_max * (1 + 1e-12)
        if tilt != 0.0:  # the tilted corner at 90 deg reaches the bounds
            assert rho.min() == pytest.approx(rho_min, rel=1e-9)
            assert np.abs(z / rho).max() == pytest.approx(w_max, rel=1e-9)


def test_a_tilt_the_table_cannot_cover_is_refused(capsys, tmp_path):
    from sandbox.cli import main

    over = {"magnets.model": "cylinder", "field_table.half_width_m": 0.02,
            "placement.magnet_tilt_deg": 20.0}  # the grid's corner 63 deg off x
    with pytest.raises(ParameterError, match=r"placement\.magnet_tilt_deg.*deg.*16\.6"):
        fast_kernel_for(build_field_model(override(default_params(), over), 1))
    rc = main(["run", "setup1", *(a for k, v in over.items() for a in ("--set", f"{k}={v}")),
               "--no-plots", "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and "placement.magnet_tilt_deg" in err[0] and " deg" in err[0]
    # untilted, a grid 84 deg wide as seen from the magnet is still tabulated, as before
    spec = fieldtable.TableSpec(0.09, 0.1)
    assert fieldtable.magnet_ranges(spec, np.array([-0.1, 0.0, 0.0]), 0.02) == pytest.approx(
        (0.01, np.hypot(0.19, 0.1), 10.0), rel=1e-15)
    with pytest.raises(ParameterError, match=r"placement\.magnet_tilt_deg = 0\.5 .*allowed 0 "):
        fieldtable.magnet_ranges(spec, np.array([-0.1, 0.0, 0.0]), 0.02, 0.5)


@pytest.mark.parametrize("radius_m, turns", [(0.5, 1010), (0.1, 202)])
@pytest.mark.parametrize("setup", [1, 3])
def test_tabulated_loops_agree_with_the_elliptic_integrals(radius_m, turns, setup, rng):
    # the old 0.10 m pair too: its field varies by 43 % over the channel
    p = override(
        default_params(),
        {"coil.model": "loops", "coil.loop_radius_m": radius_m, "coil.turns": turns},
    )
    inner, outer = _worst(p, setup, rng)
    assert inner < 1e-4
    assert outer < 1e-3


def test_both_tabulated_together(rng):
    p = override(default_params(), {"coil.model": "loops", "magnets.model": "cylinder"})
    inner, outer = _worst(p, 3, rng, states=6)
    assert inner < 1e-4 and outer < 1e-3


def test_a_turned_cylinder_is_not_a_cos_sin_mix_of_two():
    """Why the table is in the magnet's frame: the cos/sin combination of the 0 and 90 deg
    fields, exact for a dipole, misses a turned cylinder (its shape turns with it: the
    octupole part turns with 3 theta) by 6e-4 at the housing; the turned table does not."""
    p = override(default_params(), {"magnets.model": "cylinder"})
    fm = build_field_model(p, 1)
    pts = np.array([[0.0, 0.0003, 0.0], [-0.0885, 0.0003, 0.0]])
    t = np.radians(70.0)
    fields = []
    for a in (0.0, 90.0, 70.0):
        fm.set_actuators(0.0, [a])
        fields.append(fm.field(pts))
    mix = np.cos(t) * fields[0] + np.sin(t) * fields[1]
    rel = np.linalg.norm(mix - fields[2], axis=1) / np.linalg.norm(fields[2], axis=1)
    assert rel[0] < 1e-6 < 1e-4 < rel[1]  # dipole-like far away, not near the magnet
    fast = fast_kernel_for(fm)
    fast.set_actuators(0.0, [70.0])
    got = np.array([fast.field_and_jacobian(*q)[:3] for q in pts])
    rel_t = np.linalg.norm(got - fields[2], axis=1) / np.linalg.norm(fields[2], axis=1)
    assert rel_t.max() < 1e-5


def test_grid_must_cover_the_channel():
    p = override(default_params(), {"magnets.model": "cylinder", "field_table.half_length_m": 0.05})
    with pytest.raises(ParameterError, match=r"field_table\.half_length_m.*m.*>= 0\.09"):
        build_field_model(p, 1)
    p = override(default_params(), {"coil.model": "loops", "field_table.half_width_m": 1e-3})
    with pytest.raises(ParameterError, match=r"field_table\.half_width_m.*>= 0\.0018"):
        build_field_model(p, 1)
    # a grid reaching the magnet's centre is refused too
    p = override(default_params(), {"magnets.model": "cylinder", "field_table.half_length_m": 0.2})
    with pytest.raises(ParameterError, match=r"field_table\.half_length_m"):
        fast_kernel_for(build_field_model(p, 1))
    # the direct path needs no grid
    p = override(
        default_params(),
        {"magnets.model": "cylinder", "field_table.mode": "direct",
         "field_table.half_length_m": 0.05},
    )
    assert fast_kernel_for(build_field_model(p, 1)) is None


def test_cli_bad_grid_is_one_line_exit_2(capsys, tmp_path):
    from sandbox.cli import main

    rc = main(["run", "setup1", "--set", "magnets.model=cylinder", "--set",
               "field_table.half_length_m=0.05", "--no-plots", "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and "field_table.half_length_m" in err[0] and " m" in err[0]


def test_tables_are_cached_by_geometry(tmp_path, monkeypatch):
    monkeypatch.setenv("FM_SANDBOX_CACHE", str(tmp_path))
    monkeypatch.setattr(fieldtable, "_MEMO", {})
    spec = fieldtable.TableSpec(0.09, 1.8e-3, 0.02)
    pos = [np.array([-0.1, 0.0, 0.0])]
    a = fieldtable.cylinder_table(spec, pos, 0.02, 0.01)
    assert fieldtable.cylinder_table(spec, pos, 0.02, 0.01) is a  # in the process
    assert len(list((tmp_path / "fieldtables").glob("*.npz"))) == 1
    monkeypatch.setattr(fieldtable, "_MEMO", {})
    b = fieldtable.cylinder_table(spec, pos, 0.02, 0.01)  # from disk
    assert b is not a and np.array_equal(a.values, b.values)
    c = fieldtable.cylinder_table(spec, pos, 0.02, 0.005)  # another geometry
    assert not np.array_equal(a.values, c.values)
    monkeypatch.setattr(fieldtable, "MEMO_SIZE", 2)  # the process keeps the newest few
    fieldtable.cylinder_table(spec, pos, 0.02, 0.004)
    assert len(fieldtable._MEMO) == 2 and fieldtable.cylinder_table(spec, pos, 0.02, 0.005) is c


def test_disk_cache_keeps_only_the_newest_tables(tmp_path, monkeypatch):
    monkeypatch.setenv("FM_SANDBOX_CACHE", str(tmp_path))
    monkeypatch.setattr(fieldtable, "DISK_SIZE", 3)
    d = tmp_path / "fieldtables"
    for i in range(5):
        fieldtable._disk_save(f"k{i}", np.full(4, float(i)))
        os.utime(d / f"k{i}.npz", ns=(i * 10**9, i * 10**9))  # mtimes in save order, 1 s apart
    fieldtable._disk_save("k5", np.zeros(4))
    assert sorted(f.stem for f in d.glob("*.npz")) == ["k3", "k4", "k5"]
    assert fieldtable._disk_load("k4")["values"][0] == 4.0


def test_default_loop_pair_is_uniform_over_the_workspace():
    """Item 4: a radius large against the workspace, and the field constant of coil.k."""
    p = override(default_params(), {"coil.model": "loops"})
    fm = build_field_model(p, 1)
    coil = fm.coil
    assert coil.k_t_per_a == pytest.approx(p.coil.k_t_per_a, rel=1e-3)
    u = coil.uniformity(p.channel.half_length_m)
    assert u["max_rel_deviation"] < 1e-3
    # the coil's own gradient against the ~100 nN control forces, at 1.5 A, at x = 5 cm
    alone = FieldModel([], coil, fm.material)
    alone.set_actuators(1.5, [])
    f = alone.marble_forces(np.array([[0.05, 0.0, 0.0]]), np.array([p.marble.volume_m3]))[0, 0]
    assert abs(f) < 1e-9
    # the old 0.10 m pair pulled 236 nN there (the audit's figure, linear law)
    old = override(p, {"coil.loop_radius_m": 0.10, "coil.turns": 202})
    alone = FieldModel([], build_field_model(old, 1).coil, MarbleMaterial(1.5))
    alone.set_actuators(1.5, [])
    f_old = alone.marble_forces(np.array([[0.05, 0.0, 0.0]]), np.array([p.marble.volume_m3]))
    assert f_old[0, 0] == pytest.approx(-236e-9, rel=0.01)


def test_ensemble_members_on_the_tables_match_single_runs(tmp_path):
    """The batched kernel (fm_run_many) with the tabulated fields: bit for bit per member."""
    from sandbox.ensemble import Ensemble
    from sandbox.tasks import get
    from sandbox.tasks.runner import jsonable, run_scenario

    module = get("setup2")
    base = override(module.default_params(), {
        "task.duration_s": 1.5, "magnets.model": "cylinder", "coil.model": "loops"})
    ps = [override(base, {"sim.seed": s, "control.kp_per_c": -2.0 - 0.1 * s}) for s in range(3)]
    res = Ensemble(module, ps, ps).run()
    machine = {"wall_s", "realtime_factor"}
    for i, p in enumerate(ps):
        alone = run_scenario(module, p, tmp_path / f"m{i}", plant=module.make_world(p),
                             plots=False, screenshots_s=(), quiet=True)
        got = {k: v for k, v in jsonable(res[i].metrics).items() if k not in machine}
        assert got == {k: v for k, v in jsonable(alone.metrics).items() if k not in machine}
    assert len({r.metrics["mae_mm"] for r in res}) == 3
