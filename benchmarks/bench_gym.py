"""Issue 13: the Gymnasium environment's cost per step, and steps per second (1 env, 8 envs).

``overhead_us`` is what a step of ``gymnasium.make("fm_sandbox/Setup1-v0")`` costs on top of
the plant itself: the same number of ticks of the bare plant calls the step makes
(``apply``, ``advance_to``, ``measure``, ``pop_events``) with the same commands, subtracted
from the environment's time. Target: <= 100 us. ``python -m benchmarks.bench_gym``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from benchmarks import median_time_s

PERIOD_S = 1.0 / 30.0


def best_cpu_s(fn, repeats: int) -> float:
    """Least process CPU time of ``fn()`` over ``repeats`` calls, in s.

    CPU time, and the least of several (as ``timeit``), because the figures are
    single-threaded and other processes on the cores only ever add to them.
    """
    fn()
    times = []
    for _ in range(max(1, repeats)):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return min(times)


def _actions(n: int, dim: int = 1) -> np.ndarray:
    t = np.arange(n) * PERIOD_S
    return (0.3 * np.sin(2 * np.pi * t / 5.0)).astype(np.float32).reshape(n, 1).repeat(dim, 1)


def run(repeats: int = 15, steps: int = 600, n_vec: int = 8, with_async: bool = True
        ) -> dict[str, Any]:
    """Figures over ``repeats``: us per step (env, bare plant, overhead; least CPU time),
    steps/s (wall clock; the vector of 8 counts every sub-environment's step)."""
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
    u = env.unwrapped
    amap = u._scenario.actuation_map
    f_x = [(u.decoder.force_n(a), np.array([0.01 * np.sin(0.01 * k)])) for k, a in enumerate(acts)]

    def map_loop() -> None:
        for f, x in f_x:
            amap.command(f, x)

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

    t_env = best_cpu_s(env_loop, repeats)
    t_plant = best_cpu_s(plant_loop, repeats)
    t_reset = best_cpu_s(reset_only, repeats)
    t_world = best_cpu_s(lambda: setup1.make_world(params), repeats)
    out = {
        "env_step_us": (t_env - t_reset) / steps * 1e6,
        "plant_tick_us": (t_plant - t_world) / steps * 1e6,
        "reset_ms": t_reset * 1e3,
    }
    out["overhead_us"] = out["env_step_us"] - out["plant_tick_us"]
    # of which the scenario's actuation map (the paper's map, which the loop runner runs too)
    out["actuation_map_us"] = best_cpu_s(map_loop, repeats) / steps * 1e6
    out["overhead_without_map_us"] = out["overhead_us"] - out["actuation_map_us"]
    out["steps_per_s_1env"] = steps / median_time_s(env_loop, repeats)
    env.close()

    n = n_vec
    venv = gym.make_vec("fm_sandbox/Setup1-v0", num_envs=n, vectorization_mode="sync",
                        duration_s=dur + 1.0)
    vacts = np.repeat(acts[:, None, :], n, axis=1)
    vsteps = max(1, steps // 4)

    def vec_loop() -> None:
        venv.reset(seed=0)
        for k in range(vsteps):
            venv.step(vacts[k])

    t_vec = median_time_s(vec_loop, repeats)
    out[f"steps_per_s_sync{n}"] = n * vsteps / t_vec
    venv.close()
    if not with_async:
        return out
    try:
        avenv = gym.make_vec("fm_sandbox/Setup1-v0", num_envs=n, vectorization_mode="async",
                             duration_s=dur + 1.0)

        def avec_loop() -> None:
            avenv.reset(seed=0)
            for k in range(vsteps):
                avenv.step(vacts[k])

        t_avec = median_time_s(avec_loop, repeats)
        out[f"steps_per_s_async{n}"] = n * vsteps / t_avec
        avenv.close()
    except OSError as e:  # no processes allowed
        out[f"steps_per_s_async{n}"] = f"skipped: {e}"
    return out


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k:22s} {v:.1f}" if isinstance(v, float) else f"{k:22s} {v}")
