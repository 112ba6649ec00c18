"""The Gymnasium environments: API conformance, determinism, parity with the loop runner,
rewards, episode ends, domain randomisation, vector envs and bad input."""

from __future__ import annotations

import math
import tempfile

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

import sandbox.gym  # noqa: E402
from sandbox.control.policy import PolicyScenario  # noqa: E402
from sandbox.errors import ParameterError  # noqa: E402
from sandbox.params import override  # noqa: E402
from sandbox.tasks import get  # noqa: E402
from sandbox.tasks.runner import run_scenario  # noqa: E402

IDS = list(sandbox.gym.ENV_IDS)
SETUP1 = "fm_sandbox/Setup1-v0"


def make(env_id=SETUP1, **kw):
    kw.setdefault("duration_s", 2.0)
    return gym.make(env_id, **kw)


@pytest.mark.parametrize("obs_mode", ["state", "pixels"])
@pytest.mark.parametrize("action_mode", ["force", "actuators"])
@pytest.mark.parametrize("env_id", IDS)
def test_check_env_passes_for_every_id_and_mode(env_id, action_mode, obs_mode):
    env = make(env_id, action_mode=action_mode, obs_mode=obs_mode, render_mode="rgb_array",
               duration_s=1.0)
    check_env(env.unwrapped)  # warnings are errors in this suite
    env.close()


def test_every_experiment_of_the_paper_has_an_id():
    from sandbox.tasks import SCENARIOS

    paper = {"setup1", "setup2", "setup3", "two-marbles", "mixing-a", "mixing-b", "carry",
             "extract"}
    assert set(sandbox.gym.ENV_IDS.values()) == paper and paper <= set(SCENARIOS)
    assert all(env_id in gym.registry for env_id in sandbox.gym.ENV_IDS)


def _rollout(env, seed, actions):
    obs, info = env.reset(seed=seed)
    out = [obs]
    xs = [info["true_state"]["x_m"]]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append(obs)
        xs.append(info["true_state"]["x_m"])
        if term or trunc:
            break
    return np.array(out), np.array(xs)


def test_same_seed_and_actions_give_the_same_bits_and_another_seed_does_not():
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1, 1, (40, 1)).astype(np.float32)
    env = make(randomize={"marble.beta": (0.7, 1.5)})
    o1, x1 = _rollout(env, 11, actions)
    _rollout(env, 99, actions[:5])  # something else in between
    o2, x2 = _rollout(env, 11, actions)
    o3, _ = _rollout(env, 12, actions)
    assert np.array_equal(o1, o2) and np.array_equal(x1, x2)
    assert o1.dtype == np.float32 and o1.shape == (41, 7)
    assert not np.array_equal(o1, o3)  # camera noise and beta come from the seed


def _policy(n):
    def pol(obs):
        return np.clip(np.full(n, -0.8 * obs[1] + 0.3 * math.sin(7 * obs[-1])), -1, 1)

    return pol


@pytest.mark.parametrize(
    "name,mode", [("setup1", "force"), ("setup3", "actuators"), ("two-marbles", "force"),
                  ("carry", "force")]
)
def test_the_env_and_the_loop_runner_with_the_same_policy_give_the_same_trajectory(name, mode):
    env_id = next(k for k, v in sandbox.gym.ENV_IDS.items() if v == name)
    env = make(env_id, action_mode=mode, duration_s=2.0)
    u = env.unwrapped
    pol = _policy(u.action_space.shape[0])
    obs, info = env.reset(seed=5)
    xs = [info["true_state"]["x_m"]]
    while True:
        obs, _, term, trunc, info = env.step(pol(obs))
        xs.append(info["true_state"]["x_m"])
        if term or trunc:
            break
    p = override(u.params, {"sim.seed": u.plant_params.sim.seed})
    with tempfile.TemporaryDirectory() as d:
        res = run_scenario(PolicyScenario(get(name), pol, mode), p, d, plots=False)
    xr = np.array([[row[f"x{i}_true_m"] for i in range(u.n_marbles)] for row in res.rows])
    assert len(xr) == len(xs) == u.n_ticks + 1
    assert np.array_equal(xr, np.array(xs))  # bit for bit


def test_an_episode_is_the_duration_in_ticks_and_truncates_once():
    env = make(duration_s=1.0)
    env.reset(seed=0)
    flags = []
    while True:
        _, _, term, trunc, info = env.step(np.zeros(1, np.float32))
        flags.append((term, trunc))
        if term or trunc:
            break
    assert len(flags) == 30 and flags[-1] == (False, True) and info["end"] == "duration"
    assert math.isclose(info["t_s"], 1.0)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(1, np.float32))


def test_reward_is_minus_the_tracking_error_plus_the_weighted_energy_and_action_change():
    env = make(energy_weight=100.0, action_change_weight=0.5)
    env.reset(seed=3)
    a_prev = np.zeros(1)
    for a in (0.2, -0.4, 0.9):
        _, r, _, _, info = env.step(np.array([a], np.float32))
        err = abs(info["true_state"]["x_m"][0] - info["x_d_m"][0]) * 1e3
        assert math.isclose(info["error_mm"], err, rel_tol=1e-12)
        assert info["energy_j"] > 0
        assert math.isclose(info["action_change"], float((np.float32(a) - a_prev[0]) ** 2),
                            rel_tol=1e-6)
        want = -(err + 100.0 * info["energy_j"] + 0.5 * info["action_change"])
        assert math.isclose(r, want, rel_tol=1e-9)
        a_prev = np.array([np.float32(a)])


def test_the_force_action_is_a_fraction_of_the_map_reach_and_the_map_clips_it():
    env = make()
    u = env.unwrapped
    env.reset(seed=0)
    amap = u._scenario.actuation_map
    _, _, _, _, info = env.step(np.ones(1, np.float32))  # the most the map reaches at x0
    i_full = info["command"]["coil_current_a"]
    assert math.isclose(abs(i_full), u.params.coil.max_current_a, rel_tol=2e-2)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.full(1, 0.25, np.float32))
    assert 0 < abs(info["command"]["coil_current_a"]) < abs(i_full)
    assert u.force_scale_n[0] == np.max(np.abs([amap.force(c, [0.0]) for c in (
        sandbox.gym.env.ActuatorCommand(-2.0, ()), sandbox.gym.env.ActuatorCommand(2.0, ()))]))


def test_the_actuators_action_maps_to_current_and_angles():
    env = make("fm_sandbox/Setup3-v0", action_mode="actuators")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.5, -1.0, 0.0], np.float32))
    c = info["command"]
    assert c["coil_current_a"] == 0.5 * env.unwrapped.params.coil.max_current_a
    assert (c["magnet1_angle_deg"], c["magnet2_angle_deg"]) == (0.0, 90.0)


def test_pushing_at_full_force_ends_the_episode_at_the_magnet_or_the_channel_end():
    ends = {}
    for a in (-1.0, 1.0):
        env = make(duration_s=60.0)
        env.reset(seed=0)
        while True:
            _, _, term, trunc, info = env.step(np.array([a], np.float32))
            if term or trunc:
                break
        assert term and not trunc
        ends[a] = (info["end"], info["true_state"]["x_m"][0])
    assert ends[-1.0][0] in ("captured", "left_channel") and ends[-1.0][1] < -0.08
    assert ends[1.0][0] == "left_channel" and ends[1.0][1] > 0.08


def test_extract_ends_on_the_task_own_success():
    # a 25 um tip and a 1 mPa s core: the pipette drains the core in about 25 s, not 9 min
    fast = {"needle.tip_radius_m": 25e-6, "needle.liquid_viscosity_pa_s": 1e-3}
    env = make("fm_sandbox/Extract-v0", duration_s=90.0, overrides=fast)
    obs, _ = env.reset(seed=0)
    kinds = []
    while True:  # a P controller on the observation, the supervisor presses and extracts
        a = np.clip(np.array([-0.3 * obs[1] + 0.5 * obs[3]], np.float32), -1, 1)
        obs, _, term, trunc, info = env.step(a)
        kinds += [e["kind"] for e in info["events"]]
        if term or trunc:
            break
    # the paper's pipette (26.8 uL) takes up the whole 14.1 uL core (issue 27 item 1)
    assert term and info["end"] == "extraction_complete", info.get("end")
    assert "penetrate" in kinds and "extraction_complete" in kinds


def test_randomisation_draws_the_plant_per_reset_and_leaves_the_controller_nominal():
    env = make(randomize={"marble.beta": (0.7, 1.5), "marble.volume_m3": (1.2e-8, 1.6e-8)})
    u = env.unwrapped
    betas = []
    for s in range(5):
        env.reset(seed=s)
        b = u.plant_params.marble.beta
        assert 0.7 <= b <= 1.5
        assert 1.2e-8 <= u.plant_params.marble.volume_m3 <= 1.6e-8
        assert u._scenario.actuation_map.volume_m3 == u.params.marble.volume_m3  # nominal
        betas.append(b)
    assert len(set(betas)) == 5 and u.params.marble.beta == 1.0
    env.reset(seed=2)
    assert u.plant_params.marble.beta == betas[2]


@pytest.mark.parametrize(
    "randomize,match",
    [
        ({"marble.betta": (0.7, 1.5)}, "did you mean marble.beta"),
        ({"marble.beta": (1.5, 0.7)}, "lo <= hi"),
        ({"marble.beta": (0.7, math.nan)}, "finite"),
        ({"marble.beta": (-1.0, 1.0)}, "marble.beta"),
        ({"marble.beta": 3.0}, "pair"),
        ({"camera.latency_frames": (0, 2)}, "float parameter"),
        ({"sim.seed": (0.0, 1.0)}, "not sim.seed"),
        ([("marble.beta", 0.7, 1.5)], "or a callable"),
    ],
)
def test_a_bad_randomisation_is_a_clear_value_error(randomize, match):
    with pytest.raises(ValueError, match=match):
        make(randomize=randomize)


def test_from_fit_draws_the_plant_from_the_fit_estimate_and_covariance(monkeypatch):
    import sys
    import types

    mean = np.log([1.2, 1.8e-3])
    cov = np.array([[0.01, 0.008], [0.008, 0.01]])  # strongly correlated
    post = types.SimpleNamespace(
        keys=("marble.beta", "coil.k_t_per_a"), mean_log=mean, cov_log=cov,
        fixed={"marble.viscosity_pa_s": 1.1e-3, "task.duration_s": 7.0, "marble.beta": 1.2},
    )
    fake = types.ModuleType("sandbox.sysid.posterior")
    fake.load_fit = lambda path: post
    monkeypatch.setitem(sys.modules, "sandbox.sysid.posterior", fake)
    env = make(from_fit="fitted.toml")
    u = env.unwrapped
    draws = []
    for s in range(200):
        env.reset(seed=s)
        pp = u.plant_params
        assert pp.marble.viscosity_pa_s == 1.1e-3 and pp.task.duration_s == 2.0
        draws.append((pp.marble.beta, pp.coil.k_t_per_a))
    z = np.log(np.array(draws))
    assert np.allclose(z.mean(axis=0), mean, atol=0.03)
    assert np.corrcoef(z.T)[0, 1] > 0.6
    assert u.params.marble.beta == 1.0  # the controller side stays nominal


@pytest.mark.parametrize(
    "kw,match",
    [
        ({"action_mode": "torque"}, "action_mode = 'torque'.*force, actuators"),
        ({"obs_mode": "rgb"}, "obs_mode = 'rgb'.*state, pixels"),
        ({"render_mode": "human"}, "render_mode"),
        ({"plant": "real"}, "plant = 'real'"),
        ({"energy_weight": -1.0}, "energy_weight"),
    ],
)
def test_unknown_modes_are_clear_value_errors(kw, match):
    with pytest.raises(ValueError, match=match):
        sandbox.gym.MarbleEnv("setup1", **kw)  # make() would wrap render_mode="human"
    if "render_mode" not in kw:
        with pytest.raises(ValueError, match=match):
            make(**kw)


def test_an_unknown_id_or_scenario_is_a_clear_error():
    with pytest.raises(gym.error.Error, match="Setup9"):
        gym.make("fm_sandbox/Setup9-v0")
    with pytest.raises(ValueError, match="scenario = 'setup9'.*setup1, setup2"):
        sandbox.gym.MarbleEnv("setup9")


@pytest.mark.parametrize(
    "action,match",
    [
        (np.array([1.5], np.float32), r"entries in \[-1, 1\]"),
        (np.array([np.nan], np.float32), "finite"),
        (np.array([0.1, 0.2], np.float32), r"shape.*\(1,\)"),
        (np.array([[0.1]], np.float32), r"shape.*\(1,\)"),
        ("left", "shape"),
    ],
)
def test_a_bad_action_is_rejected_before_the_plant_sees_it(action, match):
    env = make()
    u = env.unwrapped
    env.reset(seed=0)
    env.step(np.array([0.3], np.float32))
    plant = u._plant
    applied = []
    apply = plant.apply
    plant.apply = lambda c: (applied.append(c), apply(c))
    t, state = plant.t_s, plant.actuator_state()
    with pytest.raises(ParameterError, match=match):
        env.step(action)
    assert applied == [] and plant.t_s == t and plant.actuator_state() == state
    env.step(np.array([0.3], np.float32))  # nothing happened: the episode goes on
    assert len(applied) == 1


def test_pixels_show_the_marble_where_it_is():
    env = make(obs_mode="pixels")
    env.reset(seed=0)
    for _ in range(20):
        obs, _, _, _, info = env.step(np.array([0.8], np.float32))
    h, w, _ = obs.shape
    from sandbox.world.render import default_view_m, pixel_mapping

    a, b = pixel_mapping(w, h, default_view_m(env.unwrapped._plant))
    band = obs[h // 2 - 1 : h // 2 + 2].sum(axis=(0, 2)).astype(float)  # the channel's rows
    lo, hi = (int(a * s * 0.08 + b) for s in (-1, 1))  # inside the channel, off the magnets
    u = lo + int(np.argmin(band[lo:hi]))
    x = info["true_state"]["x_m"][0]
    assert abs(x) > 0.002 and abs(u - (a * x + b)) <= 1.5


def test_render_returns_the_renderer_frame():
    env = make(render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (360, 1280, 3) and img.dtype == np.uint8
    plain = make()
    plain.reset(seed=0)
    assert plain.render() is None


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_vector_envs_step_like_the_single_envs(mode):
    n, steps = 3, 5
    cls = gym.vector.SyncVectorEnv if mode == "sync" else gym.vector.AsyncVectorEnv
    venv = cls([lambda: make(duration_s=1.0) for _ in range(n)])
    try:
        obs, _ = venv.reset(seed=40)
        acts = np.linspace(-0.5, 0.5, n * steps, dtype=np.float32).reshape(steps, n, 1)
        vobs = [obs]
        for k in range(steps):
            obs, *_ = venv.step(acts[k])
            vobs.append(obs)
    finally:
        venv.close()
    for i in range(n):
        single, _ = _rollout(make(duration_s=1.0), 40 + i, acts[:, i])
        assert np.array_equal(np.array(vobs)[:, i], single)


def test_make_vec_with_eight_envs_runs():
    venv = gym.make_vec(SETUP1, num_envs=8, vectorization_mode="sync", duration_s=0.5)
    obs, _ = venv.reset(seed=0)
    for _ in range(20):  # past the end: autoreset
        obs, r, term, trunc, _ = venv.step(np.zeros((8, 1), np.float32))
    assert obs.shape == (8, 7) and np.all(np.isfinite(r))
    venv.close()


@pytest.mark.parametrize("env_id", ["fm_sandbox/Setup1-v0", "fm_sandbox/Carry-v0"])
def test_the_one_pass_true_state_is_the_worlds_state(env_id):
    from sandbox.gym.env import _TRUE_STATE, true_state

    env = make(env_id, duration_s=3.0)
    env.reset(seed=4)
    w = env.unwrapped._plant
    for k in range(60):
        env.step(np.full(env.action_space.shape, 0.5, np.float32))
        if k % 20 == 19:
            ref, fast = w.state(), true_state(w)
            assert list(fast) == list(_TRUE_STATE)
            for key in _TRUE_STATE:
                assert np.array_equal(fast[key], ref[key]), key
                assert type(fast[key]) is type(ref[key])
            assert fast["x_m"].flags.c_contiguous and fast["x_m"].shape == ref["x_m"].shape


@pytest.mark.parametrize("where", ["make", "reset"])
def test_sim_seed_in_overrides_is_refused_in_one_line_pointing_at_reset_seed(where):
    """Issue 24: the world's seed comes from reset(seed=...); an override of sim.seed used to
    be silently replaced by the episode generator's draw."""
    with pytest.raises(ParameterError, match=r"sim\.seed.*reset\(seed=\.\.\.\)") as err:
        if where == "make":
            make(overrides={"sim.seed": 9})
        else:
            make().reset(seed=0, options={"overrides": {"sim.seed": 9}})
    assert "\n" not in str(err.value)
    # the other plant overrides still go through
    env = make(overrides={"marble.beta": 1.1})
    env.reset(seed=0, options={"overrides": {"marble.beta": 1.2}})
    assert env.unwrapped.plant_params.marble.beta == 1.2


@pytest.mark.parametrize("duration", [None, 1.0, 2.5])
@pytest.mark.parametrize("env_id", [SETUP1, "fm_sandbox/Carry-v0"])
def test_spec_max_episode_steps_is_the_episode_step_count(env_id, duration):
    env = gym.make(env_id) if duration is None else gym.make(env_id, duration_s=duration)
    n = env.unwrapped.n_ticks
    assert env.spec.max_episode_steps == n == env.unwrapped.spec.max_episode_steps
    if duration is not None:
        assert n == round(duration * 30)
        env.reset(seed=0)
        a = np.zeros(env.action_space.shape, np.float32)
        steps = 0
        while True:
            *_, term, trunc, _ = env.step(a)
            steps += 1
            if term or trunc:
                break
        assert trunc and steps == n


def test_the_clipped_error_observation_is_reported_in_info():
    """The state observation clips every entry at +-10 (the error entry beyond 50 mm): the
    step's info names the entries clipped."""
    env = make(duration_s=30.0)
    _, info = env.reset(seed=0)
    assert info["obs_clipped"] == ()
    names = env.unwrapped.obs_names
    k = names.index("err0_m")
    seen = False
    for _ in range(900):
        obs, _, term, trunc, info = env.step(np.array([1.0], np.float32))
        assert env.observation_space.contains(obs)
        err_m = info["x_meas_m"][0] - info["x_d_m"][0]
        clipped = abs(err_m) > 10 * 0.005
        assert ("err0_m" in info["obs_clipped"]) == clipped
        if clipped:
            assert abs(float(obs[k])) == 10.0
            seen = True
        if term or trunc:
            break
    assert seen


def test_full_force_on_the_vector_map_saturates_instead_of_raising():
    """Issue 24: with control.map = vector the in-bounds action +1 divided by zero in the
    Setup 1 map's Langevin inverse at step 141; it must saturate at the current limit."""
    env = make(duration_s=6.0, overrides={"control.map": "vector"})
    env.reset(seed=0)
    sat = 0
    for _ in range(180):
        *_, term, trunc, info = env.step(np.array([1.0], np.float32))
        sat += info["saturated"]
        if term or trunc:
            break
    assert sat > 0 and abs(info["command"]["coil_current_a"]) <= 2.0
