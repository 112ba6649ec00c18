"""System identification: the replay against the world, recovery of planted values, bad input."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sandbox.cli import main
from sandbox.control.loop import run_loop
from sandbox.params import override
from sandbox.sysid.fit import (
    Z95,
    choose_identifiable,
    combinations,
    fit_runs,
    resolve_fit_keys,
)
from sandbox.sysid.replay import Replayer, RunData, load_run
from sandbox.tasks import identify
from sandbox.tasks.runner import resolve_params, run_scenario

PLANT = {"marble.beta": 1.7, "magnets.moment_a_m2": 3.0, "coil.k_t_per_a": 1.9e-3}


def _record(out: Path, setup: int, duration: float, seed: int, planted: dict) -> Path:
    """An identify run: controller on the nominal params, world on the planted ones."""
    nom = override(
        identify.default_params(),
        {"task.setup": setup, "task.duration_s": duration, "sim.seed": seed},
    )
    run_scenario(identify, nom, out, plant=identify.make_world(override(nom, planted)), plots=False)
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("identify")
    planted = {**PLANT, "camera.latency_frames": 2}
    return {
        "s1": _record(d / "s1", 1, 24.0, 3, planted),
        "s1b": _record(d / "s1b", 1, 16.0, 4, planted),
        "s3": _record(d / "s3", 3, 12.0, 5, planted),
    }


def test_multisine_derivatives_match_finite_differences():
    tr = identify.trajectory(identify.default_params())
    h = 1e-5
    for t in (0.5, 1.9, 7.3, 31.0):
        x0, v0, a0 = tr(t)
        xp, vp, _ = tr(t + h)
        xm, vm, _ = tr(t - h)
        assert (xp - xm) / (2 * h) == pytest.approx(v0, rel=1e-6, abs=1e-9)
        assert (vp - vm) / (2 * h) == pytest.approx(a0, rel=1e-5, abs=1e-8)
    assert tr(0.0) == (0.0, 0.0, 0.0)  # faded in: starts at rest at the centre


def test_identify_rejects_an_unsafe_region():
    from sandbox.errors import ParameterError

    p = override(identify.default_params(), {"task.center_m": -0.03, "task.scale": 2.0})
    with pytest.raises(ParameterError, match="task"):
        identify.build(p)


@pytest.mark.parametrize(
    "setup, law", [(1, "linear"), (2, "linear"), (3, "linear"), (1, "langevin"), (3, "langevin")]
)
def test_replay_matches_the_world(setup, law):
    """The fast replay follows pymunk's trajectory through the logged actuators to < 10 nm,
    with the magnetisation law the run's parameters name."""
    p = override(identify.default_params(), {"task.setup": setup, "task.duration_s": 8.0})
    p = override(p, {"marble.beta": 1.4, "coil.k_t_per_a": 2.0e-3, "marble.magnetisation": law})
    w = identify.make_world(p)
    sc = identify.build(p)
    vel: list[float] = []
    res = run_loop(
        w,
        sc.controller,
        sc.actuation_map,
        sc.trajectories,
        duration_s=8.0,
        period_s=1 / 30,
        sink=lambda row: vel.append(float(w.state()["vx_m_s"][0])),
    )
    rows = res.rows
    nm = 2 if setup == 3 else 1

    def col(k):
        return np.array([r[k] for r in rows], float)

    act = np.column_stack(
        [col("act_coil_current_a")] + [col(f"act_magnet{j + 1}_angle_deg") for j in range(nm)]
    )
    cmd = np.column_stack(
        [col("cmd_coil_current_a")]
        + [
            col(f"cmd_magnet{j + 1}_angle_deg")
            if f"cmd_magnet{j + 1}_angle_deg" in rows[0]
            else act[:, 1 + j]
            for j in range(nm)
        ]
    )
    xt = col("x0_true_m")
    rd = RunData(Path("."), "identify", p, setup, col("t_s"), col("x0_meas_m"), xt, act, cmd)
    rp = Replayer(rd)
    starts = np.arange(0, 240, 60)
    out = rp.integrate([rp.variant(p)], starts, 60, xt[starts][None], np.array(vel)[starts][None])
    moved = max(np.ptp(xt[s : s + 60]) for s in starts)
    err = max(np.max(np.abs(out[0, i] - xt[s : s + 60])) for i, s in enumerate(starts))
    assert moved > 1e-3  # the marble really moved (mm) ...
    assert err < 1e-8  # ... and the replay follows it to 10 nm
    if law == "langevin":  # ... where the linear law would not (the saturation matters here)
        q = override(p, {"marble.magnetisation": "linear"})
        lin = rp.integrate(
            [rp.variant(q)], starts, 60, xt[starts][None], np.array(vel)[starts][None]
        )
        off = max(np.max(np.abs(lin[0, i] - xt[s : s + 60])) for i, s in enumerate(starts))
        assert off > 1e-5


def test_structure_pins_the_products():
    p = identify.default_params()
    fitted, pinned = choose_identifiable(
        p, ["marble.beta", "marble.chi", "magnets.moment_a_m2", "coil.k_t_per_a"]
    )
    assert pinned == ["marble.chi"]
    fitted, pinned = choose_identifiable(p, ["marble.beta", "marble.volume_m3"])
    assert len(pinned) == 1  # volume only scales c/m (R^-2) like beta
    # along the pinned direction the combinations do not move
    c0 = combinations(p)
    chi = 2.1
    ce = 3 * chi / (3 + chi) / p.marble.chi_eff
    q = override(
        p,
        {
            "marble.chi": chi,
            "magnets.moment_a_m2": 3.25 / math.sqrt(ce),
            "coil.k_t_per_a": 1.817e-3 / math.sqrt(ce),
        },
    )
    for k, v in combinations(q).items():
        assert v == pytest.approx(c0[k], rel=1e-12)


def test_fit_recovers_planted_values(runs):
    run = load_run(runs["s1"])
    keys, lat = resolve_fit_keys("beta,moment,k", run.params)
    base = override(run.params, {"camera.latency_frames": 2})
    res = fit_runs([run], base, keys, lat)
    for k, v in PLANT.items():
        est, se = res.estimate[k], res.se[k]
        assert abs(est - v) < 4 * se + 1e-12, (k, est, se)
        assert se / v < 0.03
    assert res.residual_rms_m == pytest.approx(2.0e-4, rel=0.1)  # the camera noise
    # 24 s in 4 s segments is 5 segments: too few for the segment sandwich; the white-noise
    # intervals, and the fit says so
    assert res.interval.startswith("white residuals") and res.interval_quantile == Z95
    assert any(w.startswith("only 5 segment(s): the intervals assume white") for w in res.warnings)
    # in 3 s segments (7): the sandwich, its t(6) quantile in the intervals; on the camera's
    # white noise its se are near the white-noise ones
    res7 = fit_runs([run], base, keys, lat, segment_s=3.0)
    assert res7.interval == "segment sandwich over 7 segments, t(6)"
    assert res7.interval_quantile == pytest.approx(2.4469, abs=1e-4)
    est, se = res7.estimate["marble.beta"], res7.se["marble.beta"]
    lo_t = est * math.exp(-2.4469 * se / est)
    assert res7.ci95["marble.beta"][0] == pytest.approx(lo_t, rel=1e-4)
    for k, v in PLANT.items():
        assert 0.4 < res7.se[k] / res7.se_white[k] < 2.5
        assert abs(res7.estimate[k] - v) < 4 * res7.se[k]
    # beta is conditional on the volume, density and viscosity (the run gives c/m)
    assert res.beta_assumes == {
        k: float(getattr(run.params.marble, k.split(".")[1]))
        for k in ("marble.volume_m3", "marble.density_kg_m3", "marble.viscosity_pa_s")
    }
    import io

    from sandbox.cli.fit import print_report

    buf = io.StringIO()
    print_report(res, {}, out=buf)
    assert "marble.beta is for marble.volume_m3 = " in buf.getvalue()
    assert "se and intervals: white residuals" in buf.getvalue()


def test_latency_profile_finds_the_planted_frames(runs):
    run = load_run(runs["s1b"])
    res = fit_runs([run], run.params, list(PLANT), True, latency_range=(1, 3))
    assert res.latency_frames == 2
    assert min(res.latency_profile, key=res.latency_profile.get) == 2


@pytest.mark.slow  # several seconds: handed out first (tests/conftest.py)
def test_fit_setup3_two_runs_and_fitted_toml(runs, tmp_path):
    out = tmp_path / "f" / "fitted.toml"
    rc = main(
        [
            "fit",
            str(runs["s3"]),
            str(runs["s3"]),
            "--fit",
            "beta,moment,k",
            "--set",
            "camera.latency_frames=2",
            "--bootstrap",
            "2",
            "--out",
            str(out),
            "--no-plots",
            "--quiet",
        ]
    )
    assert rc == 0
    p = resolve_params(identify, str(out))
    assert p.camera.latency_frames == 2
    # beta is reported with the volume it assumes (issue 27 item 6)
    text = out.read_text()
    beta_line = next(ln for ln in text.splitlines() if ln.startswith("beta = "))
    assert f"marble.volume_m3 = {p.marble.volume_m3:.6g}" in beta_line
    assert p.marble.beta == pytest.approx(1.7, rel=0.05)
    # Setup 3 at a fixed current separates moment from k only weakly in 12 s: within its se
    import json

    rep = json.loads((tmp_path / "f" / "fit.json").read_text())
    se = rep["se"]["coil.k_t_per_a"]
    assert abs(p.coil.k_t_per_a - 1.9e-3) < 4 * se
    # the segment bootstrap: resampled refits scatter about the estimate
    b = rep["bootstrap"]
    assert b["n"] == 2
    assert any("bootstrap over only 4 segments" in w for w in rep["warnings"])
    lo, hi = b["ci95"]["marble.beta"]
    assert 0 < b["se"]["marble.beta"] and lo < hi


def _second_marble_column(d: Path) -> None:
    """A two-marble log under one-marble params: another scenario's log."""
    lines = (d / "log.csv").read_text().splitlines()
    out = [lines[0] + ",x1_meas_m"] + [ln + ",0.01" for ln in lines[1:]]
    (d / "log.csv").write_text("\n".join(out) + "\n")


def _scenario_carry(d: Path) -> None:
    import json

    meta = json.loads((d / "params.json").read_text())
    meta["scenario"] = "carry"
    (d / "params.json").write_text(json.dumps(meta))


@pytest.mark.parametrize(
    "make, args, needle",
    [
        (lambda d: (d / "log.csv").unlink(), ["--fit", "beta"], "has no log.csv"),
        (lambda d: (d / "params.json").unlink(), ["--fit", "beta"], "has no params.json"),
        (_second_marble_column, ["--fit", "beta"], "not a log of identify"),
        (_scenario_carry, ["--fit", "beta"], "a carry run gives liquid.beta and capillary.scale"),
        (_scenario_carry, ["--fit", "liquid.beta,capillary.scale"], "is not a carry run's"),
        (lambda d: None, ["--fit", "noise"], "does not affect the plant"),
        (
            lambda d: None,
            ["--fit", "beta", "--set", "disturbance.force_std_n=1e-6"],
            "disturbance.force_std_n > 0",
        ),
        (
            lambda d: None,
            ["--fit", "beta", "--set", "placement.magnet_offset_x_m=0.001"],
            "placement.magnet_offset_x_m != 0",
        ),
        (lambda d: None, ["--fit", "beta", "--set", "walls.enabled=true"], "walls.enabled"),
        (lambda d: None, ["--fit", "control.kp_per_c"], "does not affect the plant"),
        (lambda d: None, ["--fit", "bogus"], "bogus"),
        (lambda d: None, ["--fit", "beta", "--segment-s", "60"], "too short"),
        (lambda d: None, ["--fit", "beta", "--set", "camera.fps=25"], "do not belong together"),
        (lambda d: None, ["--fit", "beta", "--set", "task.setup=3"], "not a log of identify"),
    ],
)
def test_bad_input_is_one_line_exit_2(runs, tmp_path, capsys, make, args, needle):
    import shutil

    d = tmp_path / "run"
    shutil.copytree(runs["s1b"], d)
    make(d)
    rc = main(["fit", str(d), *args, "--no-plots", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert needle in err
    assert len(err.strip().splitlines()) == 1


def test_warnings_for_an_unexcited_key_and_an_estimate_at_its_bound(runs):
    run = load_run(runs["s1b"])
    base = override(run.params, {"camera.latency_frames": 2})
    # Setup 1's magnet never turns: the servo rate does not enter the residuals at all
    res = fit_runs([run], base, ["marble.beta", "magnets.servo_rate_deg_s"], False)
    assert math.isinf(res.se["magnets.servo_rate_deg_s"])
    assert any("not excited by these runs at all" in w for w in res.warnings)
    assert "magnets.servo_rate_deg_s" in res.pinned and res.keys == ["marble.beta"]
    assert math.isfinite(res.se["marble.beta"])
    # a base value 40x too small: the bound (base x 20) stops the estimate
    low = override(base, {**PLANT, "marble.beta": 1.7 / 40})
    res = fit_runs([run], low, ["marble.beta"], False)
    assert any("marble.beta" in w and "at its bound" in w for w in res.warnings)


def test_fractional_latency_finds_a_whole_frame_delay(runs):
    """The rig's sub-frame delay term: on a simulated run (whole frames) it comes out ~0."""
    run = load_run(runs["s1"])
    assert not run.from_rig
    res = fit_runs(
        [run], run.params, list(PLANT), True, latency_range=(2, 2), fractional_latency=True
    )
    total = res.latency_frames + res.latency_fraction
    assert total == pytest.approx(2.0, abs=0.2)
    # fitted.toml carries the sub-frame part (issue 27 item 6), not only the whole frames
    from sandbox.cli.fit import fitted_toml

    toml = fitted_toml(res, ["run"])
    assert f"latency_fraction_frames = {res.latency_fraction!r}" in toml
    assert f"delay {total:.3f} frames" in toml
    for k, v in PLANT.items():
        assert abs(res.estimate[k] - v) < 4 * res.se[k]


def test_a_run_that_does_not_excite_says_which_parameter_and_why(tmp_path):
    """Amplitudes at 5 % of the design for 8 s: the fit still runs, and warns per key."""
    nom = override(
        identify.default_params(),
        {"task.setup": 1, "task.duration_s": 8.0, "sim.seed": 2, "task.scale": 0.05},
    )
    run_scenario(identify, nom, tmp_path / "weak", plant=identify.make_world(nom), plots=False)
    run = load_run(tmp_path / "weak")
    res = fit_runs([run], run.params, ["marble.beta", "magnets.moment_a_m2"], False)
    weak = [w for w in res.warnings if "poorly identified" in w]
    assert any(w.startswith("marble.beta is poorly identified") for w in weak)
    assert all("does not excite it enough" in w for w in weak)
    assert res.se["marble.beta"] / res.estimate["marble.beta"] > 0.2


def test_skipped_ticks_are_put_back_on_the_tick_grid(runs, tmp_path):
    """A rig loop that fell behind skips ticks (no log rows): the replay steps one period per
    tick, so the rows go back on the grid (no frame, the last command held), not closed up."""
    import shutil

    full = load_run(runs["s1b"])
    d = tmp_path / "gap"
    shutil.copytree(runs["s1b"], d)
    lines = (d / "log.csv").read_text().splitlines()
    del lines[1 + 200 : 1 + 202]  # ticks 200 and 201
    (d / "log.csv").write_text("\n".join(lines) + "\n")
    gap = load_run(d)
    assert gap.skipped_ticks == 2 and len(gap.t_s) == len(full.t_s)
    np.testing.assert_allclose(gap.t_s, full.t_s, atol=1e-9)
    keep = np.ones(len(full.t_s), bool)
    keep[200:202] = False
    np.testing.assert_array_equal(gap.act[keep], full.act[keep])
    np.testing.assert_array_equal(gap.cmd[keep], full.cmd[keep])
    assert np.isnan(gap.x_meas_m[200:202]).all()
    np.testing.assert_array_equal(gap.x_meas_m[keep], full.x_meas_m[keep])
    np.testing.assert_array_equal(gap.cmd[200:202], full.cmd[[199, 199]])  # held
    # the other plant values true: beta alone is recovered from the gapped log
    truth = {k: v for k, v in PLANT.items() if k != "marble.beta"}
    base = override(gap.params, {**truth, "camera.latency_frames": 2})
    res = fit_runs([gap], base, ["marble.beta"], False)
    assert any("2 tick(s) skipped" in w for w in res.warnings)
    assert abs(res.estimate["marble.beta"] - PLANT["marble.beta"]) < 4 * res.se["marble.beta"]


@pytest.mark.slow  # several seconds: handed out first (tests/conftest.py)
def test_a_flat_latency_profile_warns(tmp_path):
    """Issue 27 item 6: a run that barely moves (5 % of the design amplitudes, 8 s) does not
    determine the latency (planted 1, fitted 2 here): the profile's next-best cost is within
    the 95 % likelihood-ratio level of the best, and the fit says so; a full run does not."""
    out = {}
    for name, kv in (("weak", {"task.scale": 0.05, "task.duration_s": 8.0}),
                     ("full", {"task.duration_s": 16.0})):
        nom = override(identify.default_params(),
                       {"task.setup": 1, "sim.seed": 2, "camera.latency_frames": 1, **kv})
        run_scenario(identify, nom, tmp_path / name, plant=identify.make_world(nom), plots=False)
        run = load_run(tmp_path / name)
        out[name] = fit_runs([run], run.params, ["marble.beta"], True, latency_range=(0, 3))
    flat = [w for w in out["weak"].warnings if w.startswith("latency profile is flat")]
    assert len(flat) == 1 and "do not determine the latency" in flat[0]
    assert out["full"].latency_frames == 1
    assert not any(w.startswith("latency profile is flat") for w in out["full"].warnings)


def test_carry_fit_recovers_the_liquid_marbles_drag_and_the_bonds_strength(tmp_path):
    """Issue 27 item 5: a carry run with planted ``liquid.beta`` 3 and ``capillary.scale`` 0.8;
    ``sandbox fit`` starting from 1 and 1 recovers both within 5 % from the liquid marble's
    measured motion after the release (coasting, then drawn back), its 95 % intervals covering
    them, and the residual at the camera's noise (0.2 mm)."""
    import json

    from sandbox.tasks import get

    mod = get("carry")
    planted = resolve_params(mod, seed=0, sets=["liquid.beta=3", "capillary.scale=0.8"])
    run_scenario(mod, planted, tmp_path / "run", plots=False, screenshots_s=())
    rc = main(["fit", str(tmp_path / "run"), "--fit", "liquid.beta,capillary.scale",
               "--set", "liquid.beta=1", "--set", "capillary.scale=1", "--quiet"])
    assert rc == 0
    rep = json.loads((tmp_path / "run" / "fit.json").read_text())
    for k, v in (("liquid.beta", 3.0), ("capillary.scale", 0.8)):
        assert rep["estimate"][k] == pytest.approx(v, rel=0.05), k
        lo, hi = rep["ci95"][k]
        assert lo < v < hi, k
    assert rep["residual_rms_m"] < 0.3e-3 and not rep["warnings"]
    p = resolve_params(mod, str(tmp_path / "run" / "fitted.toml"))
    assert p.liquid.beta == rep["estimate"]["liquid.beta"]


@pytest.mark.slow  # several seconds: handed out first (tests/conftest.py)
def test_validate_replays_a_held_out_run_at_its_own_delay(runs):
    """Issue 27 item 6: with a rig fit's sub-frame delay (here a made-up 0.4 frame) the
    held-out run is replayed at the delay it has itself (a simulated run: whole frames, ~0),
    estimated with the fitted parameters, not at the fitted run's."""
    from sandbox.cli.fit import validate

    held = load_run(runs["s1b"])
    planted = load_run(runs["s1b"], {**PLANT, "camera.latency_frames": 2})
    v = validate(held, planted, 4.0, 0.4)
    assert v["fit_fraction_frames"] == 0.4
    assert abs(v["own_fraction_frames"]) < 0.1
