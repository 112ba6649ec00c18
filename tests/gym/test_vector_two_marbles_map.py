"""The batched vector env's two-marble map for all members at once (TwoMarbleMap.stack and
command_batch, numba's compilation from 8 copies on): each copy's steps and infos are
SyncVectorEnv's, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from test_vector import same_step  # noqa: E402  (tests/gym on sys.path)

import sandbox.gym  # noqa: E402,F401
from sandbox.gym.vector import MarbleVectorEnv  # noqa: E402
from sandbox.jit import THRESHOLD  # noqa: E402


def test_two_marbles_stacked_map_is_each_copys_own_map():
    n = max(THRESHOLD, 8)  # the compiled kernel's side of the threshold
    kw = {"duration_s": 0.2}  # 6-step episodes: an autoreset on the way
    env_id = "fm_sandbox/TwoMarbles-v0"
    v = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kw)
    s = gym.make_vec(env_id, num_envs=n, vectorization_mode="sync", **kw)
    assert isinstance(v, MarbleVectorEnv)
    v.reset(seed=5)
    s.reset(seed=5)
    dim = v.single_action_space.shape[0]
    acts = np.random.default_rng(4).uniform(-1, 1, (9, n, dim)).astype(np.float32)
    stacked = 0
    for a in acts:
        same_step(v, s, a)
        stacked += any(m is not None for m in v._map_cache.values())
    assert stacked >= 6  # the members' maps went as one
    v.close()
    s.close()
