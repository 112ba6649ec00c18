"""Train a linear policy for Setup 1 with the cross-entropy method (numpy only), then run it
as the controller of ``sandbox run``.

Usage (the ``gym`` extra)::

    python examples/cem_setup1.py --iterations 15 --out runs/cem_setup1
    CEM_WEIGHTS=runs/cem_setup1/weights.npy \\
        sandbox run setup1 --policy examples/cem_setup1.py:policy --duration 50

The policy is ``a = clip(w . obs + b, -1, 1)`` on the ``state`` observation of
``fm_sandbox/Setup1-v0`` (force mode): 8 numbers. Training episodes are 10 s of a faster sine
(period 10 s, amplitude 2 cm); the policy then runs on the paper's Fig 5 trajectory.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

ENV_KW = {"duration_s": 10.0, "overrides": {"task.period_s": 10.0, "task.amplitude_m": 0.02}}


def episode_return(env, w: np.ndarray, seed: int) -> float:
    obs, _ = env.reset(seed=seed)
    total = 0.0
    while True:
        a = np.clip(np.dot(w[:-1], obs) + w[-1], -1.0, 1.0)
        obs, r, term, trunc, _ = env.step(np.array([a], np.float32))
        total += r
        if term or trunc:
            return total


def train(iterations: int, population: int = 24, elite: int = 6, seed: int = 0):
    import gymnasium as gym

    import sandbox.gym  # noqa: F401  (registers fm_sandbox/*)

    env = gym.make("fm_sandbox/Setup1-v0", **ENV_KW)
    rng = np.random.default_rng(seed)
    dim = env.observation_space.shape[0] + 1
    mean, std = np.zeros(dim), np.full(dim, 0.5)
    history = []
    for it in range(iterations):
        pop = mean + std * rng.standard_normal((population, dim))
        rets = np.array([episode_return(env, w, 1000 + it) for w in pop])
        best = pop[np.argsort(rets)[-elite:]]
        mean, std = best.mean(axis=0), best.std(axis=0) + 0.01
        history.append(episode_return(env, mean, 99))
        print(f"iteration {it + 1:2d}: elite mean return {np.sort(rets)[-elite:].mean():8.1f}, "
              f"mean policy {history[-1]:8.1f}")
    return mean, history


_W = None


def policy(obs: np.ndarray) -> np.ndarray:
    """``--policy examples/cem_setup1.py:policy`` with the weights in ``$CEM_WEIGHTS``."""
    global _W
    if _W is None:
        _W = np.load(os.environ.get("CEM_WEIGHTS", "runs/cem_setup1/weights.npy"))
    return np.clip(np.array([np.dot(_W[:-1], obs) + _W[-1]], np.float32), -1.0, 1.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=15)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="runs/cem_setup1")
    args = ap.parse_args()
    w, _ = train(args.iterations, seed=args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    np.save(out / "weights.npy", w)
    print(f"wrote {out / 'weights.npy'}: w = {np.array2string(w, precision=3)}")


if __name__ == "__main__":
    main()
