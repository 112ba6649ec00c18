"""Proof that the environment can be learned: the cross-entropy method on a linear policy over
the state observation of Setup 1 (numpy only, seeded, a few seconds)."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import sandbox.gym  # noqa: E402, F401


def episode_return(env, w: np.ndarray, seed: int) -> float:
    """Return of the policy ``a = clip(w[:-1] . obs + w[-1])`` over one seeded episode."""
    obs, _ = env.reset(seed=seed)
    total = 0.0
    while True:
        a = np.clip(np.dot(w[:-1], obs) + w[-1], -1.0, 1.0)
        obs, r, term, trunc, _ = env.step(np.array([a], np.float32))
        total += r
        if term or trunc:
            return total


def test_the_cross_entropy_method_improves_a_linear_policy_on_setup1():
    # a faster sine than Fig 5 (6 s period) over 3 s: 90 steps an episode
    env = gym.make("fm_sandbox/Setup1-v0", duration_s=3.0,
                   overrides={"task.period_s": 6.0, "task.amplitude_m": 0.01})
    rng = np.random.default_rng(0)
    dim = env.observation_space.shape[0] + 1
    mean, std = np.zeros(dim), np.full(dim, 0.5)
    eval_seeds = (100, 101)

    def score(w):
        return float(np.mean([episode_return(env, w, s) for s in eval_seeds]))

    start = score(mean)
    for it in range(6):
        pop = mean + std * rng.standard_normal((16, dim))
        seed = 1000 + it  # one training episode seed per iteration, the same for all members
        rets = np.array([episode_return(env, w, seed) for w in pop])
        elite = pop[np.argsort(rets)[-4:]]
        mean, std = elite.mean(axis=0), elite.std(axis=0) + 0.02
    end = score(mean)
    print(f"CEM on Setup1: return {start:.1f} -> {end:.1f} (per episode of 90 steps)")
    # the zero policy leaves the marble behind the reference: learning must close much of it
    assert end > start + 0.3 * abs(start)
