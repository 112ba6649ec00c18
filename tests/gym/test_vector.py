"""The batched vector env (sandbox.gym.vector, on the ensemble's batched kernel call): each
sub-environment is bit for bit the single environment with the same seed and actions,
through Gymnasium 1.x's next-step autoreset; infos are SyncVectorEnv's; bad input."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import sandbox.gym  # noqa: E402
from sandbox.ensemble import SUPPORTED, Ensemble, WorldBatch  # noqa: E402
from sandbox.errors import ConfigError, ParameterError  # noqa: E402
from sandbox.gym.vector import MarbleVectorEnv, merge_infos  # noqa: E402

BATCHED = [i for i, name in sandbox.gym.ENV_IDS.items() if name in SUPPORTED]


def singles_next_step(env_id, n, seed, actions, **kw):
    """Reference: n single environments with Gymnasium's next-step autoreset done by hand."""
    envs = [gym.make(env_id, **kw) for _ in range(n)]
    obs = [[e.reset(seed=seed + i)[0]] for i, e in enumerate(envs)]
    rew, done_rows = [], []
    done = [False] * n
    for a in actions:
        r_row, d_row = [], []
        for i, e in enumerate(envs):
            if done[i]:
                o, _ = e.reset()
                r, d = 0.0, (False, False)
            else:
                o, r, *d, _ = e.step(a[i])
            done[i] = any(d)
            obs[i].append(o)
            r_row.append(r)
            d_row.append(tuple(d))
        rew.append(r_row)
        done_rows.append(d_row)
    return np.array(obs).swapaxes(0, 1), np.array(rew), np.array(done_rows)


def batched(env_id, n, seed, actions, **kw):
    v = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kw)
    assert isinstance(v, MarbleVectorEnv)
    obs = [v.reset(seed=seed)[0]]
    rew, done = [], []
    for a in actions:
        o, r, te, tr, _ = v.step(a)
        obs.append(o)
        rew.append(r)
        done.append(np.stack([te, tr], axis=1))
    v.close()
    return np.array(obs), np.array(rew), np.array(done)


@pytest.mark.parametrize(
    "env_id,kw",
    [
        # the exit 2 mm from the start: sub-env 0 gets there (terminated) mid-episode
        ("fm_sandbox/Setup1-v0", {"randomize": {"marble.beta": (0.7, 1.5)},
                                  "exit_margin_m": 0.0865, "duration_s": 1.0}),
        ("fm_sandbox/Setup2-v0", {}),
        ("fm_sandbox/Setup3-v0", {"action_mode": "actuators"}),
        ("fm_sandbox/MixingB-v0", {}),
        # dropped frames (the rendered camera's): the hold path, a batched command held
        ("fm_sandbox/Setup1-v0", {"overrides": {"camera.model": "rendered",
                                                "camera.drop_prob": 0.3,
                                                "camera.image_width_px": 128,
                                                "camera.image_height_px": 16}}),
        ("fm_sandbox/Mixing-v0", {"obs_mode": "pixels", "pixel_shape": (16, 64)}),
    ],
)
def test_each_sub_env_is_the_single_env_through_autoresets(env_id, kw):
    n, steps = 4, 40
    kw = {"duration_s": 0.5, **kw}  # 15-step episodes: two autoresets in 40 steps
    rng = np.random.default_rng(5)
    dim = gym.make(env_id, **kw).action_space.shape[0]
    acts = rng.uniform(-1, 1, (steps, n, dim)).astype(np.float32)
    acts[:, 0] = 1.0  # sub-env 0 pushes to the channel's end: terminated early, out of step
    o1, r1, d1 = batched(env_id, n, 7, acts, **kw)
    o2, r2, d2 = singles_next_step(env_id, n, 7, acts, **kw)
    assert o1.dtype == o2.dtype and np.array_equal(o1, o2)
    assert np.array_equal(r1, r2) and np.array_equal(d1, d2)
    assert d1.any(axis=2).any(axis=0).all()  # every sub-env's episode ended at least once
    if env_id.endswith("Setup1-v0") and "randomize" in kw:
        assert d1[:, 0, 0].any()  # and one terminated: the members were out of lockstep


def test_infos_are_those_of_sync_vector_env_and_the_merge_is_add_info():
    kw = {"duration_s": 0.3}
    n = 3
    v = gym.make_vec("fm_sandbox/Setup1-v0", num_envs=n, vectorization_mode="vector_entry_point",
                     **kw)
    s = gym.make_vec("fm_sandbox/Setup1-v0", num_envs=n, vectorization_mode="sync", **kw)
    pairs = [(v.reset(seed=1)[1], s.reset(seed=1)[1])]
    acts = np.linspace(-1, 1, 12 * n, dtype=np.float32).reshape(12, n, 1)
    for a in acts:
        pairs.append((v.step(a)[4], s.step(a)[4]))
    for a, b in pairs:
        _same_info(a, b)
    # merge_infos against Gymnasium's own env-by-env merge on ragged infos
    infos = [{"a": 1, "b": np.ones(2), "c": {"d": 1.5}}, {"e": "x"}, {"a": 2, "c": {"f": [1]}}]
    ref: dict = {}
    for i, d in enumerate(infos):
        ref = s._add_info(ref, d, i)
    _same_info(merge_infos(infos, 3), ref)
    v.close()
    s.close()


def _same_info(a, b):
    assert list(a) == list(b)
    for k in a:
        if isinstance(a[k], dict):
            _same_info(a[k], b[k])
            continue
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        if a[k].dtype == object:
            assert [repr(x) for x in a[k]] == [repr(x) for x in b[k]], k
        else:
            assert np.array_equal(a[k], b[k], equal_nan=True), k


def same_step(v, s, a):
    """One step of vector envs ``v`` and ``s`` with actions ``a``: obs, rewards and ends equal
    bit for bit, infos equal (:func:`_same_info`); returns ``v``'s step."""
    r1, r2 = v.step(a), s.step(a)
    for x, y in zip(r1[:4], r2[:4], strict=True):
        assert np.array_equal(x, y)
    _same_info(r1[4], r2[4])
    return r1


def test_one_batched_physics_call_per_step(monkeypatch):
    calls = []
    orig = Ensemble._advance

    def spy(self, t_s, alive, *rest):
        calls.append(int(alive.sum()))
        return orig(self, t_s, alive, *rest)

    together = WorldBatch.advance_together

    def spy_together(self, idx, t_s):
        out = together(self, idx, t_s)
        if out is not None:  # the members' clocks one: one kernel call for all of them
            calls.append(len(idx))
        return out

    monkeypatch.setattr(Ensemble, "_advance", spy)
    monkeypatch.setattr(WorldBatch, "advance_together", spy_together)
    v = MarbleVectorEnv("setup1", num_envs=8, duration_s=1.0)
    v.reset(seed=0)
    for _ in range(10):
        v.step(np.zeros((8, 1), np.float32))
    assert calls == [8] * 10  # all eight members in one call each tick
    assert all(w.backend.fast for w in v._batch.worlds)  # and those calls went to the C kernel


def test_the_autoreset_step_ignores_the_action_and_returns_the_reset_observation():
    v = MarbleVectorEnv("setup1", num_envs=2, duration_s=0.1)  # 3-step episodes
    obs0, _ = v.reset(seed=3)
    for _ in range(3):
        _, _, term, trunc, _ = v.step(np.zeros((2, 1), np.float32))
    assert trunc.all() and not term.any()
    bad = np.array([[np.nan], [np.nan]], np.float32)  # not checked: both are resetting
    obs, r, term, trunc, info = v.step(bad)
    assert np.array_equal(r, [0.0, 0.0]) and not term.any() and not trunc.any()
    assert np.all(obs[:, -1] == 0.0)  # t / duration: a new episode
    assert "error_mm" not in info  # the reset info
    assert not np.array_equal(obs, obs0)  # a new seed drawn from each generator
    v.close()


def test_bad_input_is_a_clear_error_and_moves_nothing():
    v = MarbleVectorEnv("setup2", num_envs=3, duration_s=1.0)
    v.reset(seed=0)
    t0 = [w.t_s for w in v._batch.worlds]
    for acts, match in [
        (np.zeros((2, 1)), r"actions shape.*\(3, 1\)"),
        (np.array([[0.0], [np.nan], [0.0]]), r"actions\[1\].*finite"),
        (np.array([[0.0], [0.0], [1.5]]), r"actions\[2\].*\[-1, 1\]"),
    ]:
        with pytest.raises(ParameterError, match=match):
            v.step(acts)
    assert [w.t_s for w in v._batch.worlds] == t0
    v.step(np.zeros((3, 1)))  # the episode goes on
    with pytest.raises(ConfigError, match="setup1, setup2"):
        MarbleVectorEnv("carry", num_envs=2)
    with pytest.raises(gym.error.Error, match="vector entry point"):
        gym.make_vec("fm_sandbox/Carry-v0", num_envs=2, vectorization_mode="vector_entry_point")
    with pytest.raises(ParameterError, match="num_envs"):
        MarbleVectorEnv("setup1", num_envs=0)
    v.close()


def test_every_batched_id_makes_a_vector_env_with_batched_spaces():
    # every one-marble scenario the ensemble batches has an environment, but the
    # identification experiment (no reward to learn: it is an excitation for `sandbox fit`)
    assert {sandbox.gym.ENV_IDS[i] for i in BATCHED} == set(SUPPORTED) - {"identify"}
    for env_id in BATCHED:
        v = gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point",
                         duration_s=0.2)
        obs, _ = v.reset(seed=0)
        assert obs.shape == v.observation_space.shape == (2, *v.single_observation_space.shape)
        assert v.action_space.shape == (2, *v.single_action_space.shape)
        assert obs in v.observation_space
        v.close()


def test_an_error_mid_step_stops_the_half_stepped_members_until_reset():
    v = MarbleVectorEnv("setup1", num_envs=3, duration_s=1.0)
    v.reset(seed=0)
    v.step(np.zeros((3, 1)))

    def boom(*a, **k):
        raise RuntimeError("boom")

    v._batch.energies = boom  # the energies' read: after the physics, before any end
    with pytest.raises(RuntimeError, match="boom"):
        v.step(np.zeros((3, 1)))
    assert [e._done for e in v.envs] == [True, True, True]  # the batch acted, none finished
    with pytest.raises(gym.error.ResetNeeded, match="sub-environment 0"):
        v.step(np.zeros((3, 1)))
    del v._batch.energies
    obs, _ = v.reset(seed=0)  # new worlds
    v.step(np.zeros((3, 1)))
    v.close()


@pytest.mark.parametrize("mode", ["SameStep", "Disabled"])
def test_the_other_autoreset_modes_are_sync_vector_envs(mode):
    from gymnasium.vector import AutoresetMode

    n, kw = 3, {"duration_s": 0.3, "exit_margin_m": 0.0865}  # 9-step episodes, an early exit
    v = gym.make_vec("fm_sandbox/Setup1-v0", num_envs=n, vectorization_mode="vector_entry_point",
                     autoreset_mode=mode, **kw)
    s = gym.make_vec("fm_sandbox/Setup1-v0", num_envs=n, vectorization_mode="sync",
                     vector_kwargs={"autoreset_mode": AutoresetMode(mode)}, **kw)
    assert v.metadata["autoreset_mode"] == s.metadata["autoreset_mode"] == AutoresetMode(mode)
    (o1, i1), (o2, i2) = v.reset(seed=4), s.reset(seed=4)
    assert np.array_equal(o1, o2)
    acts = np.linspace(-1, 1, 30 * n, dtype=np.float32).reshape(30, n, 1)
    acts[:, 0] = 1.0
    ended = 0
    for a in acts:
        r1 = same_step(v, s, a)
        done = r1[2] | r1[3]
        ended += int(done.sum())
        if mode == "SameStep" and done.any():
            assert r1[4]["_final_obs"].tolist() == done.tolist()
        if mode == "Disabled" and done.any():
            with pytest.raises(gym.error.ResetNeeded, match="reset_mask"):
                v.step(a)
            (o1, i1), (o2, i2) = (e.reset(options={"reset_mask": done}) for e in (v, s))
            assert np.array_equal(o1, o2)
            _same_info(i1, i2)
    assert ended >= n
    v.close()
    s.close()
