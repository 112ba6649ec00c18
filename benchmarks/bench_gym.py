"""Issue 13: the Gymnasium environment's cost per step above the plant, and steps per second.

What "overhead above the plant" means here (``python -m benchmarks.bench_gym``)
---------------------------------------------------------------------------------
The environment is ``gymnasium.make("fm_sandbox/Setup1-v0")`` (force actions, state
observation, full ``info``), stepped through episodes of ``steps`` ticks with a fixed action
sequence. Its plant, a :class:`~sandbox.world.World`, is wrapped in :class:`TimedPlant`,
which times (``perf_counter_ns``) the calls that make up *the plant's own step*, the calls the
loop runner makes on a plant every tick: ``advance_to`` (the physics to the next frame),
``measure`` (the camera frame), ``pop_events`` and ``apply`` (the new set-points). In the same
run, the whole ``env.step`` call is timed. Then

* ``env_step_us``: the ``env.step`` call (the gymnasium wrapper included), per step;
* ``plant_step_us``: the four plant calls inside those steps, per step;
* ``overhead_us = env_step_us - plant_step_us``: everything else the environment does on a
  step: checking and decoding the action, the scenario's actuation map (force -> coil
  current; the loop runner runs it too), the observation, the reward, ``info`` with the true
  state (the plant reads ``true_x_m``, ``energy_j`` and the marbles' state count as overhead:
  they are the environment's choice, not the plant's step), episode-end tests and the
  wrapper. ``actuation_map_us`` is the map's share, timed the same way.

Each step is timed on its own and each figure is the **median over all steps** of
``repeats`` episodes (``overhead_us`` the median of the per-step differences, with its 10th
and 90th percentiles): a step another process pre-empts is an outlier the median ignores,
which a total over an episode would not. The timers (two clock reads around each of
the four calls, the rest of the world untouched) are charged half to each side.
``separate_overhead_us`` is a cross-check by another route: least CPU time of the
environment's episode minus least CPU time of a bare plant loop making the same calls with
the same commands. Target: overhead <= 100 us. ``python -m benchmarks.bench_gym overhead``
for these alone.

Steps per second (wall clock, median; ``cpu_steps_per_s_*``: over the least process CPU
time, the figure load disturbs least; a vector counts every sub-environment's step): one
environment, ``SyncVectorEnv`` of 8, the batched :class:`sandbox.gym.vector.MarbleVectorEnv`
of 8 (``make_vec(..., vectorization_mode="vector_entry_point")``) and ``AsyncVectorEnv`` of 8:
``python -m benchmarks.bench_gym vector``. Each vector steps 150 ticks from ``reset(seed=0)``
with the same action sequence as the single environment (force mode, state observation),
the reset timed with them; ``cpu_steps_per_s_*_steps`` times the steps alone.
``python -m benchmarks.bench_gym vector fm_sandbox/TwoMarbles-v0 64``: another id, 64 copies
(``--no-async``: without ``AsyncVectorEnv``). ``python -m benchmarks.bench_gym autoreset``:
episodes ended and autoreset as a learner steps them (:func:`vector_autoreset`).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from benchmarks import median_time_s

PERIOD_S = 1.0 / 30.0
ENV_ID = "fm_sandbox/Setup1-v0"


def best_cpu_s(fn, repeats: int) -> float:
    """Least process CPU time of ``fn()`` over ``repeats`` calls, in s."""
    fn()
    times = []
    for _ in range(max(1, repeats)):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return min(times)


class TimedPlant:
    """Times a world's step calls (``advance_to``, ``measure``, ``pop_events``, ``apply``):
    their wall time adds up in ``ns``. The four methods are replaced on the world itself
    (instance attributes), so every other attribute the environment reads is the world's
    own, at its own cost; only these four calls carry a timer (two clock reads each)."""

    def __init__(self, world: Any):
        self.w = world
        self.ns = 0
        for name in ("advance_to", "measure", "pop_events", "apply"):
            setattr(world, name, self._timed(getattr(world, name)))

    def _timed(self, fn: Any) -> Any:
        clock = time.perf_counter_ns

        def call(*args: Any) -> Any:
            t0 = clock()
            out = fn(*args)
            self.ns += clock() - t0
            return out

        return call


class TimedMap:
    """An actuation map whose ``command`` adds its wall time to ``ns``."""

    def __init__(self, inner: Any):
        self.inner = inner
        self.ns = 0

    def command(self, f_des_n: Any, x_m: Any) -> Any:
        t0 = time.perf_counter_ns()
        r = self.inner.command(f_des_n, x_m)
        self.ns += time.perf_counter_ns() - t0
        return r

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


def _actions(n: int, dim: int = 1) -> np.ndarray:
    t = np.arange(n) * PERIOD_S
    return (0.3 * np.sin(2 * np.pi * t / 5.0)).astype(np.float32).reshape(n, 1).repeat(dim, 1)


def overhead(repeats: int = 15, steps: int = 600) -> dict[str, Any]:
    """The per-step figures of the module docstring (us)."""
    import gymnasium as gym

    import sandbox.gym  # noqa: F401
    from sandbox.gym.env import SimBackend
    from sandbox.magnetics.plant_io import ActuatorCommand
    from sandbox.tasks import setup1

    class TimedBackend(SimBackend):
        def new_plant(self, module: Any, params: Any, scenario: Any) -> Any:
            world = module.make_world(params)
            self.plant = TimedPlant(world)
            return world

    acts = _actions(steps)
    env = gym.make(ENV_ID, duration_s=(steps + 30) * PERIOD_S)
    u: Any = env.unwrapped  # the env's own parts, timed from outside
    backend = TimedBackend()
    u.backend = backend
    env_ns: list[int] = []
    plant_ns: list[int] = []
    map_ns: list[int] = []
    for r in range(repeats + 1):  # the first is a warm-up
        env.reset(seed=0)
        tmap = u._scenario.actuation_map = TimedMap(u._scenario.actuation_map)
        plant = backend.plant
        step = env.step
        for a in acts:
            p0, m0 = plant.ns, tmap.ns
            t0 = time.perf_counter_ns()
            step(a)
            t1 = time.perf_counter_ns()
            if r:
                env_ns.append(t1 - t0)
                plant_ns.append(plant.ns - p0)
                map_ns.append(tmap.ns - m0)
    e, p, m = (np.array(v, float) / 1e3 for v in (env_ns, plant_ns, map_ns))
    over = e - p
    out: dict[str, Any] = {
        "env_step_us": float(np.median(e)),
        "plant_step_us": float(np.median(p)),
        "overhead_us": float(np.median(over)),
        "overhead_p10_us": float(np.percentile(over, 10)),
        "overhead_p90_us": float(np.percentile(over, 90)),
        "actuation_map_us": float(np.median(m)),
    }
    out["overhead_without_map_us"] = float(np.median(over - m))

    # cross-check: the env's episode and a bare plant loop with the same commands, CPU time
    u.backend = SimBackend()
    env.reset(seed=0)
    cmds = []
    for a in acts:
        _, _, _, _, info = env.step(a)
        cmds.append(ActuatorCommand(info["command"]["coil_current_a"], ()))
    params = u.plant_params

    def env_loop() -> None:
        env.reset(seed=0)
        for a in acts:
            env.step(a)

    def plant_loop() -> None:
        w = setup1.make_world(params)
        for k, c in enumerate(cmds):
            w.advance_to(k * PERIOD_S)
            w.measure()
            w.pop_events()
            w.apply(c)
        w.advance_to(steps * PERIOD_S)
        w.measure()

    t_env = best_cpu_s(env_loop, repeats) - best_cpu_s(lambda: env.reset(seed=0), repeats)
    t_plant = best_cpu_s(plant_loop, repeats) - best_cpu_s(lambda: setup1.make_world(params),
                                                           repeats)
    out["separate_overhead_us"] = (t_env - t_plant) / steps * 1e6
    out["steps_per_s_1env"] = steps / median_time_s(env_loop, repeats)
    out["cpu_steps_per_s_1env"] = steps / best_cpu_s(env_loop, repeats)
    env.close()
    return out


def vector_rates(repeats: int = 15, steps: int = 600, n_vec: int = 8,
                 with_async: bool = True, env_id: str = ENV_ID) -> dict[str, Any]:
    """Steps per second of the vector environments of ``n_vec`` (every sub-env's step).

    ``steps_per_s_*`` and ``cpu_steps_per_s_*`` time ``reset(seed=0)`` and ``steps // 4``
    steps together (the figures as they always were); ``cpu_steps_per_s_*_steps`` the steps
    alone (least CPU time over ``repeats``: the reset builds every copy's world, about as
    long as 75 steps of 64 copies). ``env_id``: any id (``fm_sandbox/TwoMarbles-v0``); an id
    without a batched vector env reports ``batched: none``.
    """
    import gymnasium as gym

    import sandbox.gym  # noqa: F401

    vsteps = max(1, steps // 4)
    out: dict[str, Any] = {}
    modes = ["sync", "vector_entry_point"] + (["async"] if with_async else [])
    names = {"sync": "sync", "vector_entry_point": "batched", "async": "async"}
    for mode in modes:
        name = f"{names[mode]}{n_vec}"
        try:
            venv = gym.make_vec(env_id, num_envs=n_vec, vectorization_mode=mode,
                                duration_s=(vsteps + 30) * PERIOD_S)
        except OSError as e:  # no processes allowed (async)
            out[f"steps_per_s_{name}"] = f"skipped: {e}"
            continue
        except gym.error.Error as e:  # no vector entry point for this id
            out[f"steps_per_s_{name}"] = f"none: {e}"
            continue
        dim = int(venv.single_action_space.shape[0])  # type: ignore[index]  # a Box
        vacts = np.repeat(_actions(vsteps, dim)[:, None, :], n_vec, axis=1)

        def loop(venv=venv, vacts=vacts) -> None:
            venv.reset(seed=0)
            for k in range(vsteps):
                venv.step(vacts[k])

        out[f"steps_per_s_{name}"] = n_vec * vsteps / median_time_s(loop, repeats)
        if mode != "async":  # one process: its CPU time is the whole cost
            out[f"cpu_steps_per_s_{name}"] = n_vec * vsteps / best_cpu_s(loop, repeats)
            cpu = []
            for _ in range(max(1, repeats)):
                venv.reset(seed=0)
                t0 = time.process_time()
                for k in range(vsteps):
                    venv.step(vacts[k])
                cpu.append(time.process_time() - t0)
            out[f"cpu_steps_per_s_{name}_steps"] = n_vec * vsteps / min(cpu)
        venv.close()
    return out


def vector_floor(repeats: int = 5, steps: int = 300, n_vec: int = 64,
                 env_id: str = ENV_ID) -> dict[str, Any]:
    """Where the batched vector env's CPU goes (``python -m benchmarks.bench_gym floor
    [ENV_ID [N_VEC]]``): ``vector_rates``' loop of ``n_vec`` copies (``reset(seed=0)`` and
    ``steps // 4`` steps), each part's process CPU time summed over ``repeats`` loops and
    given in us a copy-step: ``kernel_us`` the compiled physics (the ``fm_run_many`` calls,
    ``sandbox.ensemble._run_many`` with its cffi arrays), ``step_us`` the whole ``step``
    calls, ``reset_us`` the resets (spread over the steps). ``kernel_floor_steps_per_s`` is
    the rate if everything but the kernel call took no time (the physics' floor);
    ``cpu_steps_per_s_steps`` and ``cpu_steps_per_s`` the rates without and with resets."""
    import gymnasium as gym

    import sandbox.ensemble as ens
    import sandbox.gym  # noqa: F401

    vsteps = max(1, steps // 4)
    venv = gym.make_vec(env_id, num_envs=n_vec, vectorization_mode="vector_entry_point",
                        duration_s=(vsteps + 30) * PERIOD_S)
    dim = int(venv.single_action_space.shape[0])  # type: ignore[index]  # a Box
    vacts = np.repeat(_actions(vsteps, dim)[:, None, :], n_vec, axis=1)
    kernel = [0.0]
    inner = ens._run_many

    def timed(*args: Any) -> Any:
        t0 = time.process_time()
        out = inner(*args)
        kernel[0] += time.process_time() - t0
        return out

    t_reset = t_step = 0.0
    ens._run_many = timed  # type: ignore[assignment]  # advance_together and Ensemble._advance look it up by name
    try:
        for r in range(repeats + 1):  # the first is a warm-up
            if r == 1:
                kernel[0] = t_reset = t_step = 0.0
            t0 = time.process_time()
            venv.reset(seed=0)
            t1 = time.process_time()
            for k in range(vsteps):
                venv.step(vacts[k])
            t2 = time.process_time()
            t_reset += t1 - t0
            t_step += t2 - t1
    finally:
        ens._run_many = inner
        venv.close()
    per = 1e6 / (repeats * vsteps * n_vec)  # s -> us a copy-step
    return {"kernel_us": kernel[0] * per, "step_us": t_step * per,
            "step_without_kernel_us": (t_step - kernel[0]) * per, "reset_us": t_reset * per,
            "kernel_floor_steps_per_s": 1e6 / (kernel[0] * per) if kernel[0] else math.inf,
            "cpu_steps_per_s_steps": 1e6 / (t_step * per),
            "cpu_steps_per_s": 1e6 / ((t_step + t_reset) * per)}


def vector_autoreset(repeats: int = 3, steps: int = 300, n_vec: int = 64,
                     env_id: str = ENV_ID) -> dict[str, Any]:
    """Episodes with Gymnasium's next-step autoreset, as a learner steps them (``python -m
    benchmarks.bench_gym autoreset [ENV_ID [N_VEC]]``): ``SyncVectorEnv`` and the batched
    vector env of ``n_vec`` copies, episodes of ``steps // 4`` ticks, each loop ``steps // 4
    + 1`` steps (one episode and the step that autoresets every copy), least process CPU
    time over ``repeats`` loops after a warm one. ``cpu_steps_per_s_*`` counts every step
    (the autoreset's too), ``autoreset_us_*`` is that one step's CPU a copy."""
    import gymnasium as gym

    import sandbox.gym  # noqa: F401

    ep = max(1, steps // 4)
    out: dict[str, Any] = {}
    for mode, name in (("sync", "sync"), ("vector_entry_point", "batched")):
        venv = gym.make_vec(env_id, num_envs=n_vec, vectorization_mode=mode,
                            duration_s=ep * PERIOD_S)
        dim = int(venv.single_action_space.shape[0])  # type: ignore[index]  # a Box
        vacts = np.repeat(_actions(ep + 1, dim)[:, None, :], n_vec, axis=1)
        venv.reset(seed=0)
        best = (math.inf, math.inf)
        for r in range(repeats + 1):  # the first is a warm-up
            per = []
            for k in range(ep + 1):  # ends every episode at step ep - 1, autoresets at ep
                t0 = time.process_time()
                venv.step(vacts[k])
                per.append(time.process_time() - t0)
            if r:
                best = min(best, (sum(per), per[-1]))
        venv.close()
        out[f"cpu_steps_per_s_{name}{n_vec}"] = n_vec * (ep + 1) / best[0]
        out[f"autoreset_us_{name}{n_vec}"] = best[1] / n_vec * 1e6
    return out


def run(repeats: int = 15, steps: int = 600, n_vec: int = 8, with_async: bool = True
        ) -> dict[str, Any]:
    """All figures: :func:`overhead` and :func:`vector_rates`."""
    return {**overhead(repeats, steps), **vector_rates(repeats, steps, n_vec, with_async)}


if __name__ == "__main__":
    import os
    import sys

    # python -m benchmarks.bench_gym [overhead|vector|floor|autoreset [ENV_ID [N_VEC]]]
    # [--no-async]: both parts, or one (floor: the vector env's kernel call against the rest,
    # autoreset: episodes with next-step autoresets; 64 copies by default); --no-async
    # leaves AsyncVectorEnv out (N_VEC processes on a shared machine)
    usage = ("usage: python -m benchmarks.bench_gym [overhead|vector|floor|autoreset "
             "[ENV_ID [N_VEC]]] [--no-async]")
    args = [a for a in sys.argv[1:] if a != "--no-async"]
    part = args[0] if args else "all"
    parts = {"all": run, "overhead": overhead, "vector": vector_rates, "floor": vector_floor,
             "autoreset": vector_autoreset}
    if part not in parts or (len(args) > 2 and not args[2].isdigit()):
        helped = part in ("-h", "--help")
        print(usage, file=sys.stdout if helped else sys.stderr)
        sys.exit(0 if helped else 2)
    fn = parts[part]
    kw: dict[str, Any] = {}
    if "--no-async" in sys.argv[1:] and part in ("all", "vector"):
        kw["with_async"] = False
    if part in ("vector", "floor", "autoreset") and len(args) > 1:
        kw["env_id"] = args[1]
        if len(args) > 2:
            kw["n_vec"] = int(args[2])
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    for k, v in fn(**kw).items():
        print(f"{k:26s} {v:.1f}" if isinstance(v, float) else f"{k:26s} {v}")
    print(f"load average after: {os.getloadavg()[0]:.2f}")
