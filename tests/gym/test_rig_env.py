"""The environment on the rig, against ``sandbox hw emulate`` on a pseudo-terminal (real time,
short episodes): episodes, zeroing, an invalid action that never reaches the coils, and
``sandbox hw run --policy``."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from emulated_rig import ROOT, Emulator  # noqa: E402 - tests/ is on sys.path (conftest)

import sandbox.gym  # noqa: E402, F401
from sandbox.errors import ParameterError  # noqa: E402

POLICIES = ROOT / "tests" / "gym" / "_policies.py"


@pytest.fixture(scope="module")
def emulator(tmp_path_factory):
    """One emulator for the module (a reconnect boots it again, as an Arduino); each test
    looks only at the lines it caused (``since``)."""
    emu = Emulator(tmp_path_factory.mktemp("emu"), seed=3)
    yield emu
    emu.stop()


def verbs(rx):
    """The verb of each received line (``12 SET 0.5 90 90`` or ``12 ZERO*0765B4`` -> the verb)."""
    return [r["line"].split()[1].split("*")[0] for r in rx]


def safe_end(v):
    """The last three commands with each run of one verb as one: a safety command whose
    reply came late was sent again (a new seq; driver.SAFE_ATTEMPTS), which a loaded machine
    does, so ``ZERO DISABLE ZERO ZERO`` ends safe as ``ZERO DISABLE ZERO`` does."""
    runs = [a for i, a in enumerate(v) if i == 0 or a != v[i - 1]]
    return runs[-3:]


def segments(rx):
    """The received lines cut at each ENABLE (an episode's start): the lines of each."""
    out: list[list[dict]] = [[]]
    for r in rx:
        if verbs([r]) == ["ENABLE"]:
            out.append([])
        out[-1].append(r)
    return out


def set_args(seg):
    """The SET lines' arguments of a segment (without their sequence numbers)."""
    return [r["line"].split("*")[0].split(" ", 1)[1] for r in seg if verbs([r]) == ["SET"]]


def track(obs):
    return np.clip(np.array([-0.6 * obs[1] + 0.5 * obs[3]], np.float32), -1, 1)


def test_episodes_on_the_rig_zero_the_coils_and_a_bad_action_never_reaches_them(emulator):
    n0 = len(emulator.received())
    env = gym.make("fm_sandbox/Setup1-v0", plant="rig", port=emulator.info["PORT"],
                   camera=emulator.info["CAMERA"], calib=emulator.info["CALIB"],
                   duration_s=1.0, render_mode="rgb_array")
    try:
        obs, info = env.reset(seed=0)
        assert obs.shape == (7,) and "rig" in info
        n, errs = 0, []
        while True:
            obs, r, term, trunc, info = env.step(track(obs))
            n += 1
            errs.append(info["error_mm"])
            if term or trunc:
                break
        # 1 s of ticks, each stepped or (a loaded machine's late ones) skipped, counted
        assert (trunc, info["end"]) == (True, "duration") and n + info["skipped_ticks"] == 30
        assert max(errs) < 10.0
        assert env.render().shape == (360, 1280, 3)
        v = verbs(emulator.received(n0))
        # one SET per step (a SET whose reply came late is sent again: more, never fewer)
        assert v.count("SET") >= n and safe_end(v) == ["ZERO", "DISABLE", "ZERO"]

        env.reset(seed=1)  # a second episode on the same port: ZERO, ENABLE again
        for _ in range(3):
            env.step(np.array([0.2], np.float32))
        for bad in (np.array([np.nan], np.float32), np.array([2.0], np.float32)):
            with pytest.raises(ParameterError):
                env.step(bad)
            with pytest.raises(gym.error.ResetNeeded):
                env.step(np.array([0.2], np.float32))
            env.reset(seed=2)
    finally:
        env.close()
    rx = emulator.received(n0)
    v = verbs(rx)
    # only the valid actions were ever sent: from the second episode's ENABLE on, its three
    # steps of 0.2 (0.63 A each, within a few mA; sent once a step or again after a late
    # reply) and nothing else; the episodes that began with a bad action never enabled the
    # coils (ENABLE goes with the first valid step), and a NaN (0 A) or a 2.0 (the limit)
    # that got through would be a SET of another current
    seg = segments(rx)
    assert len(seg) == 3, [verbs(x) for x in seg]  # before, and the two ENABLEs' episodes
    amps = [float(a.split()[1]) for a in set_args(seg[2])]
    assert len(amps) >= 3 and max(amps) - min(amps) < 0.05 and min(amps) > 0.3, amps
    assert not any("nan" in r["line"].lower() for r in rx)
    assert safe_end(v) == ["ZERO", "DISABLE", "ZERO"]
    assert float(emulator.wait_host_gone()[-1]["current_a"]) == 0.0


def test_pixels_on_the_rig_show_the_marble_where_the_simulator_would_draw_it(emulator):
    from sandbox.world.render import pixel_mapping

    env = gym.make("fm_sandbox/Setup1-v0", plant="rig", port=emulator.info["PORT"],
                   camera=emulator.info["CAMERA"], calib=emulator.info["CALIB"],
                   duration_s=1.0, obs_mode="pixels")
    try:
        obs, _ = env.reset(seed=0)
        for _ in range(28):  # (fewer where a loaded machine skips late ticks: the episode
            obs, _, term, trunc, info = env.step(np.array([1.0], np.float32))  # is 1 s)
            if term or trunc:
                break
        assert obs.shape == (32, 256, 3) and obs.dtype == np.uint8
        h, w, _ = obs.shape
        a, b = pixel_mapping(w, h, env.unwrapped.backend.view_m)
        band = obs[h // 2 - 1 : h // 2 + 2].sum(axis=(0, 2)).astype(float)
        lo, hi = (int(a * s * 0.08 + b) for s in (-1, 1))
        u = lo + int(np.argmin(band[lo:hi]))
        x = info["x_meas_m"][0]
        assert abs(x) > 0.001 and abs(u - (a * x + b)) <= 2.0  # it moved, and is drawn there
    finally:
        env.close()
    assert safe_end(verbs(emulator.received())) == ["ZERO", "DISABLE", "ZERO"]


def test_hw_run_with_a_policy_and_with_a_bad_one(emulator, tmp_path, capsys):
    from sandbox.cli import main

    n0 = len(emulator.received())
    base = ["hw", "run", "setup1", "--port", emulator.info["PORT"], "--camera",
            emulator.info["CAMERA"], "--calib", emulator.info["CALIB"], "--duration", "1",
            "--quiet", "--no-plots"]
    rc = main([*base, "--out", str(tmp_path / "ok"), "--policy", f"{POLICIES}:track"])
    assert rc == 0, capsys.readouterr().err
    import json

    m = json.loads((tmp_path / "ok" / "metrics.json").read_text())
    assert m["hardware"]["zero_sent"] and np.isfinite(m["mae_mm"])
    rx_ok = emulator.received(n0)
    n_set = verbs(rx_ok).count("SET")
    # the loop runner's ticks 0..30, each logged, or skipped (late under load: left out of
    # the log and never sent); one SET per logged tick (again, with a new sequence number,
    # after a late reply: more, never fewer)
    n_rows = len((tmp_path / "ok" / "log.csv").read_text().splitlines()) - 1
    assert n_rows + m["hardware"]["skipped_ticks"] == 31
    assert n_rows >= 1 and n_set >= n_rows

    rc = main([*base, "--out", str(tmp_path / "bad"), "--policy", f"{POLICIES}:nan_action"])
    err = capsys.readouterr().err
    assert rc == 2 and "policy action" in err and len(err.strip().splitlines()) == 1
    v = verbs(emulator.received(n0))
    assert v.count("SET") == n_set and safe_end(v) == ["ZERO", "DISABLE", "ZERO"]


def test_hw_run_with_a_pixel_policy_sees_the_camera_frame(emulator, tmp_path, capsys):
    """``--policy-obs pixels`` on the rig: the policy gets the camera frame warped onto the
    simulator's view (a black or missing picture makes ``pixel_track`` answer NaN, which
    would end the run with exit 2), and its commands follow the marble."""
    import csv
    import json

    from sandbox.cli import main

    n0 = len(emulator.received())
    rc = main(["hw", "run", "setup1", "--port", emulator.info["PORT"], "--camera",
               emulator.info["CAMERA"], "--calib", emulator.info["CALIB"], "--duration", "1",
               "--quiet", "--no-plots", "--out", str(tmp_path / "px"),
               "--policy", f"{POLICIES}:pixel_track", "--policy-obs", "pixels"])
    assert rc == 0, capsys.readouterr().err
    m = json.loads((tmp_path / "px" / "metrics.json").read_text())
    assert m["policy_obs"] == "pixels" and m["hardware"]["zero_sent"]
    with open(tmp_path / "px" / "log.csv") as fh:
        cur = [float(r["cmd_coil_current_a"]) for r in csv.DictReader(fh)]
    # one SET per logged tick (each of the 31 logged or, late under load, skipped)
    assert len(cur) + m["hardware"]["skipped_ticks"] == 31
    assert verbs(emulator.received(n0)).count("SET") >= len(cur)
    assert len(set(cur)) > 2  # the policy answered the pictures, not a constant
