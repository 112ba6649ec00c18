"""Issue 13: the Gymnasium environment's cost per step, and steps per second (1 env, 8 envs).

``overhead_us`` is what a step of ``gymnasium.make("fm_sandbox/Setup1-v0")`` costs on top of
the plant itself: the same number of ticks of the bare plant calls the step makes
(``apply``, ``advance_to``, ``measure``, ``pop_events``) with the same commands, subtracted
from the environment's time. Target: <= 100 us. ``python -m benchmarks.bench_gym``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from benchmarks import median_time_s

PERIOD_S = 1.0 / 30.0


def _actions(n: int, dim: int = 1) -> np.ndarray:
    t = np.arange(n) * PERIOD_S
    return (0.3 * np.sin(2 * np.pi * t / 5.0)).astype(np.float32).reshape(n, 1).repeat(dim, 1)


def run(repeats: int = 5, steps: int = 1500) -> dict[str, Any]:
    """Median figures over ``repeats``: us per step (env, bare plant, overhead), steps/s."""
    import gymnasium as gym

    import sandbox.gym  # noqa: F401
    from sandbox.tasks import setup1

    dur = steps * PERIOD_S
    acts = _actions(steps)
    env = gym.make("fm_sandbox/Setup1-v0", duration_s=dur + 1.0)

    # the commands the environment sends, recorded once, for the bare plant loop
    env.reset(seed=0)
    cmds = []
    for a in acts:
        _, _, _, _, info = env.step(a)
        cmds.append(info["command"]["coil_current_a"])
    from sandbox.magnetics.commands import ActuatorCommand

    commands = [ActuatorCommand(i, ()) for i in cmds]
    params = env.unwrapped.plant_params

    def env_loop() -> None:
        env.reset(seed=0)
        for a in acts:
            env.step(a)

    def plant_loop() -> None:
        w = setup1.make_world(params)
        for k, c in enumerate(commands):
            w.advance_to(k * PERIOD_S)
            w.measure()
            w.pop_events()
            w.apply(c)
        w.advance_to(steps * PERIOD_S)
        w.measure()

    def reset_only() -> None:
        env.reset(seed=0)

    t_env = median_time_s(env_loop, repeats)
    t_plant = median_time_s(plant_loop, repeats)
    t_reset = median_time_s(reset_only, repeats)
    out = {
        "env_step_us": (t_env - t_reset) / steps * 1e6,
        "plant_tick_us": (t_plant - t_reset) / steps * 1e6,
        "reset_ms": t_reset * 1e3,
    }
    out["overhead_us"] = out["env_step_us"] - out["plant_tick_us"]
    out["steps_per_s_1env"] = steps / t_env
    env.close()

    n = 8
    venv = gym.make_vec("fm_sandbox/Setup1-v0", num_envs=n, vectorization_mode="sync",
                        duration_s=dur + 1.0)
    vacts = np.repeat(acts[:, None, :], n, axis=1)
    vsteps = max(1, steps // 4)

    def vec_loop() -> None:
        venv.reset(seed=0)
        for k in range(vsteps):
            venv.step(vacts[k])

    t_vec = median_time_s(vec_loop, repeats)
    out["steps_per_s_sync8"] = n * vsteps / t_vec
    venv.close()
    try:
        avenv = gym.make_vec("fm_sandbox/Setup1-v0", num_envs=n, vectorization_mode="async",
                             duration_s=dur + 1.0)

        def avec_loop() -> None:
            avenv.reset(seed=0)
            for k in range(vsteps):
                avenv.step(vacts[k])

        t_avec = median_time_s(avec_loop, repeats)
        out["steps_per_s_async8"] = n * vsteps / t_avec
        avenv.close()
    except OSError as e:  # no processes allowed
        out["steps_per_s_async8"] = f"skipped: {e}"
    return out


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k:22s} {v:.1f}" if isinstance(v, float) else f"{k:22s} {v}")
