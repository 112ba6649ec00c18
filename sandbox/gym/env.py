"""The environment: one scenario, one plant (the simulated pool or the rig), one tick a step.

See :class:`MarbleEnv` for the spaces, the reward, the end of an episode and the options.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple, Protocol

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sandbox.control.loop import Tick, held, supervise
from sandbox.control.plant import Measurement, Plant
from sandbox.control.policy import (
    ACTION_MODES,
    OBS_BOUND,
    PIXEL_SHAPE,
    ActionDecoder,
    SimFrames,
    StateEncoder,
    make_decoder,
    pixel_observation,
    trajectory_start,
)
from sandbox.errors import ConfigError, ParameterError
from sandbox.jit import THRESHOLD, Kernel
from sandbox.magnetics.plant_io import ActuationResult, ActuatorCommand
from sandbox.params import Params, override, valid_keys

OBS_MODES = ("state", "pixels")
#: The scenarios with a batched vector env (:class:`sandbox.gym.vector.MarbleVectorEnv`):
#: the ensemble's (their physics in one ensemble call a tick) and two-marbles (its worlds
#: step each on its own; the rest of a step is batched as for the others).
BATCHED = ("setup1", "setup2", "setup3", "mixing-a", "mixing-b", "two-marbles")
PLANTS = ("sim", "rig")


class ParamSampler(Protocol):
    """Domain randomisation: plant parameter overrides drawn from the episode's generator.

    ``sampler(rng) -> {"marble.beta": 1.2, ...}`` (dotted keys of ``sandbox params``, SI
    values). :class:`RangeSampler` is the one for ``randomize={key: (lo, hi)}``,
    :class:`FitSampler` the one for ``from_fit="fitted.toml"``.
    """

    def __call__(self, rng: np.random.Generator) -> dict[str, float]: ...


class RangeSampler:
    """Each key drawn uniformly from its ``(lo, hi)`` range, in sorted key order.

    Raises
    ------
    ParameterError (a ValueError)
        An unknown key (the message lists the nearest valid ones), a key that is not a float
        parameter, a range that is not two finite numbers with ``lo <= hi``, or an end
        outside the parameter's own allowed range.
    """

    def __init__(self, ranges: Mapping[str, Sequence[float]], params: Params):
        self.ranges: dict[str, tuple[float, float]] = {}
        keys = set(valid_keys(params))
        for key in sorted(ranges):
            rng = ranges[key]
            if key not in keys:
                override(params, {key: 0.0})  # raises UnknownParameterError with the near keys
            if key == "sim.seed":
                raise ParameterError("randomize key", key, "", "a plant parameter (not sim.seed)")
            block, _, name = key.partition(".")
            current = getattr(getattr(params, block), name)
            if isinstance(current, bool) or not isinstance(current, float):
                raise ParameterError(
                    f"randomize[{key!r}]", current, "", "a float parameter (see `sandbox params`)"
                )
            try:
                lo, hi = (float(v) for v in rng)
            except (TypeError, ValueError):
                raise ParameterError(f"randomize[{key!r}]", rng, "", "a pair (lo, hi)") from None
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ParameterError(f"randomize[{key!r}]", rng, "", "finite (lo, hi), lo <= hi")
            override(params, {key: lo})  # each end inside the parameter's own range
            override(params, {key: hi})
            self.ranges[key] = (lo, hi)

    def __call__(self, rng: np.random.Generator) -> dict[str, float]:
        return {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in self.ranges.items()}


class FitSampler:
    """Plant parameters drawn from a system-identification fit (``sandbox fit``'s
    ``fitted.toml``): the log parameters from the multivariate normal of the fit's estimate
    and covariance (positive draws, correlations kept; a set outside a parameter's allowed
    range is drawn again), on top of the fit's other plant values.

    Parameters
    ----------
    posterior : sandbox.sysid.posterior.FitPosterior
        ``keys``, ``mean_log`` (P,), ``cov_log`` (P, P) and ``fixed`` (every value in the
        file; ``task.*``, ``control.*`` and ``sim.*`` keys and keys this scenario does not
        have are left out: the fit is of the plant).
    params : Params
        The nominal tree the draws are checked against.
    """

    def __init__(self, posterior: Any, params: Params):
        self.params = params
        self.keys = tuple(str(k) for k in posterior.keys)
        self.mean_log = np.asarray(posterior.mean_log, float)
        self.cov_log = np.asarray(posterior.cov_log, float)
        known = set(valid_keys(params))
        self.fixed = {
            k: v for k, v in dict(posterior.fixed).items()
            if k in known and k not in self.keys and not k.startswith(("task.", "control.", "sim."))
        }
        override(params, self.fixed)  # a fit of another layout is an error now, not per reset

    def __call__(self, rng: np.random.Generator) -> dict[str, float]:
        for _ in range(1000):
            z = rng.multivariate_normal(self.mean_log, self.cov_log, method="cholesky")
            d = {k: float(math.exp(v)) for k, v in zip(self.keys, z.tolist(), strict=True)}
            try:
                override(self.params, {**self.fixed, **d})
                break
            except ParameterError:
                continue
        return {**self.fixed, **d}


def sampler_from_fit(path: str, params: Params) -> ParamSampler:
    """A :class:`FitSampler` from ``fitted.toml`` (``sandbox.sysid.posterior.load_fit``)."""
    from sandbox.sysid.posterior import load_fit

    return FitSampler(load_fit(path), params)


# ----------------------------------------------------------------------------- backends


class Backend(Protocol):
    """Where an episode runs: makes its plant and reports what only it knows."""

    stop_on_bad_action: bool
    """End the episode (and make the plant safe) when an action is rejected."""

    def new_plant(self, module: Any, params: Params, scenario: Any) -> Plant: ...

    def true_x_m(self, plant: Plant, meas: Measurement) -> np.ndarray: ...

    def pop_events(self, plant: Plant) -> list[Any]: ...

    def apply(self, plant: Plant, command: ActuatorCommand) -> None: ...

    def info(self, plant: Plant) -> dict[str, Any]: ...

    def energy_j(self, plant: Plant) -> float: ...

    def frame_rgb(self, plant: Plant, overlays: Mapping[str, Any], size: tuple[int, int]
                  ) -> np.ndarray: ...

    def end_episode(self, plant: Plant | None, reason: str) -> None: ...

    def close(self, plant: Plant | None, reason: str) -> None: ...


class SimBackend:
    """The simulated pool: a :class:`~sandbox.world.World` every episode (the last one
    renewed to its start when that gives a fresh world's bits: :meth:`MarbleEnv.reset`)."""

    stop_on_bad_action = False

    def new_plant(self, module: Any, params: Params, scenario: Any) -> Plant:
        return module.make_world(params)

    def true_x_m(self, plant: Any, meas: Measurement) -> np.ndarray:
        return plant.true_x_m()

    def pop_events(self, plant: Any) -> list[Any]:
        return plant.pop_events()

    @staticmethod
    def pop_events_many(worlds: Sequence[Any]) -> list[list[Any]]:
        """:meth:`pop_events` of each world (``World.pop_events``: its event log's new
        entries), an empty list without the call where its log has nothing new (most
        worlds, most ticks: the batched vector env's)."""
        out: list[list[Any]] = []
        for w in worlds:
            ev = w.event_log
            out.append(ev.pop() if ev.popped != len(ev.log) else [])
        return out

    def apply(self, plant: Plant, command: ActuatorCommand) -> None:
        plant.apply(command)

    def info(self, plant: Any) -> dict[str, Any]:
        return {"true_state": true_state(plant)}

    def energy_j(self, plant: Any) -> float:
        return float(plant.energy_j()["total"])

    def frame_rgb(self, plant: Any, overlays: Mapping[str, Any], size: tuple[int, int]
                  ) -> np.ndarray:
        return SimFrames(plant)(overlays, size)

    def end_episode(self, plant: Plant | None, reason: str) -> None:
        return None

    def close(self, plant: Plant | None, reason: str) -> None:
        return None


# ----------------------------------------------------------------------------- environment


class MarbleEnv(gym.Env):
    """A scenario of the sandbox as a Gymnasium environment (``fm_sandbox/<Name>-v0``).

    One step is one control tick (one camera frame, ``1 / camera.fps`` s); an episode is the
    scenario's duration (``duration_s`` to change it), ``round(duration / period)`` steps.

    Spaces
    ------
    action (``action_mode``)
        ``"force"``: ``Box(-1, 1, (n_controlled,))``, the desired force on each controlled
        marble as a fraction of the largest force the scenario's actuation map reaches at the
        trajectory's start (``force_scale_n``); the map turns it into a command and clips it.
        ``"actuators"``: ``Box(-1, 1, (1 + n_angles,))``: coil current over
        ``+-coil.max_current_a``, then each magnet angle over 0..180 deg
        (``angle = 90 (a + 1)``). An action outside the box, of the wrong shape or with NaN
        raises ParameterError (a ValueError) before any command is made; on the simulated
        pool the episode goes on as if the call had not happened, on the rig the coils are
        zeroed and the episode is over (``reset`` to go on).
    observation (``obs_mode``)
        ``"state"``: ``Box(-10, 10, (5 n + n_action + 1,), float32)``, see
        :class:`sandbox.control.policy.StateEncoder` (``obs_names`` and ``obs_scale`` give
        each entry's meaning and its SI value per unit). Every entry is clipped to the
        box's +-10 (the error ``(x - x_d) / 5 mm`` beyond 50 mm, a position beyond 10
        half-lengths); ``info["obs_clipped"]`` names the entries clipped on the step.
        ``"pixels"``: the rendered pool with the set-points drawn, downscaled to
        ``pixel_shape`` (H, W), RGB ``uint8``
        ``Box(0, 255, (H, W, 3))``; on the rig, the camera frame warped onto the same view.

    Reward
    ------
    ``r = -(tracking_weight * e_mm + energy_weight * dE_j + action_change_weight * |a - a'|^2)``
    with ``e_mm`` the RMS over the controlled marbles of true x (measured on the rig) minus
    x_d after the step, in mm; ``dE_j`` the actuator energy used during the step, in J;
    ``a'`` the previous action (zeros after a reset).

    End of an episode
    -----------------
    ``terminated``: a marble captured by a magnet (event ``captured``), a controlled marble at
    the end of the channel (``|x| > half_length - radius - exit_margin_m``), or the task's
    own stop (``dispensed``, ``extraction_complete``); ``info["end"]`` says which.
    ``truncated``: the duration reached (``spec.max_episode_steps`` of a made env is that
    step count, :attr:`n_ticks`).

    Info
    ----
    ``t_s``, ``x_meas_m``, ``x_d_m``, ``frame_valid``, ``obs_clipped`` (the names of the
    state observation's entries clipped to +-10 on this step, e.g. ``err0_m`` beyond
    50 mm; empty for pixels), ``command`` (the applied set-points),
    ``saturated``, ``supervised`` (the task's supervisor replaced the command: dispense,
    press), ``events`` (dicts with ``t_s``, ``kind``, ...), ``error_mm``, ``energy_j``,
    ``true_state`` (simulation: the world's state).

    Parameters
    ----------
    scenario : str
        Scenario name (``sandbox list``).
    action_mode, obs_mode : str
        See above.
    render_mode : {None, "rgb_array"}
        ``render()`` returns the renderer's frame (RGB, ``render_size`` W x H) on the
        simulated pool, the last camera frame on the rig.
    params : Params, optional
        The nominal parameter tree (default: the scenario's defaults); the controller side
        (actuation map, trajectories) always uses it.
    overrides : dict, optional
        Dotted keys on top of ``params`` (``{"marble.beta": 2.0}``).
    duration_s : float, optional
        Episode length in s.
    randomize : dict or ParamSampler, optional
        Plant parameters drawn per reset: ``{"marble.beta": (0.7, 1.5), ...}`` (uniform) or a
        sampler. Only the plant sees them.
    from_fit : str, optional
        A ``fitted.toml`` of ``sandbox fit`` to draw the plant from (:class:`FitSampler`).
    tracking_weight, energy_weight, action_change_weight : float
        Reward weights (per mm, per J, per unit action change squared).
    use_supervisor : bool
        Keep the scenario's own task logic (carry's dispense, extract's press), which
        overrides the action when it acts. Default True.
    exit_margin_m : float
        See "End of an episode".
    pixel_shape : (int, int)
        (H, W) of the pixel observation.
    render_size : (int, int)
        (W, H) of ``render()``.
    plant : {"sim", "rig"}
        ``"rig"``: the real rig (or its emulator) in real time, with ``port``, ``camera``,
        ``calib`` and ``rig_options`` (see :mod:`sandbox.gym.rig_backend`).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(
        self,
        scenario: str = "setup1",
        *,
        action_mode: str = "force",
        obs_mode: str = "state",
        render_mode: str | None = None,
        params: Params | None = None,
        overrides: Mapping[str, Any] | None = None,
        duration_s: float | None = None,
        randomize: Mapping[str, Sequence[float]] | ParamSampler | None = None,
        from_fit: str | None = None,
        tracking_weight: float = 1.0,
        energy_weight: float = 0.0,
        action_change_weight: float = 0.0,
        use_supervisor: bool = True,
        exit_margin_m: float = 1e-3,
        pixel_shape: tuple[int, int] = PIXEL_SHAPE,
        render_size: tuple[int, int] = (1280, 360),
        plant: str = "sim",
        port: str | None = None,
        camera: str | None = None,
        calib: str | None = None,
        rig_options: Mapping[str, Any] | None = None,
        backend: Backend | None = None,
    ):
        from sandbox.tasks import SCENARIOS, get

        if scenario not in SCENARIOS:
            raise ParameterError("scenario", scenario, "", "one of " + ", ".join(SCENARIOS))
        self.module = get(scenario)
        if action_mode not in ACTION_MODES:
            raise ParameterError("action_mode", action_mode, "", "one of force, actuators")
        if obs_mode not in OBS_MODES:
            raise ParameterError("obs_mode", obs_mode, "", "one of state, pixels")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ParameterError("render_mode", render_mode, "", "None or rgb_array")
        if plant not in PLANTS:
            raise ParameterError("plant", plant, "", "one of sim, rig")
        for name, w in (("tracking_weight", tracking_weight), ("energy_weight", energy_weight),
                        ("action_change_weight", action_change_weight)):
            if not (math.isfinite(float(w)) and float(w) >= 0.0):
                raise ParameterError(name, w, "", ">= 0")
        self.scenario_name = self.module.NAME
        self.action_mode, self.obs_mode, self.render_mode = action_mode, obs_mode, render_mode
        base = params if params is not None else self.module.default_params()
        if overrides:
            _no_seed(overrides, "overrides")
            base = override(base, dict(overrides))
        if duration_s is not None:
            base = override(base, {"task.duration_s": duration_s})
        self.params = base
        if randomize is not None and from_fit is not None:
            raise ConfigError("randomize and from_fit: give one of them")
        self.sampler: ParamSampler | None
        if isinstance(randomize, Mapping):
            self.sampler = RangeSampler(randomize, base)
        elif callable(randomize):
            self.sampler = randomize
        elif randomize is not None:
            raise ParameterError("randomize", randomize, "",
                                 "{key: (lo, hi)} or a callable rng -> {key: value}")
        elif from_fit is not None:
            self.sampler = sampler_from_fit(from_fit, base)
        else:
            self.sampler = None
        self.weights = (float(tracking_weight), float(energy_weight), float(action_change_weight))
        self.use_supervisor = bool(use_supervisor)
        self.exit_margin_m = float(exit_margin_m)
        from sandbox.checks import channel_half_length_m

        # the ends where placement errors put them (issue 27 item 2), as the world has them
        hl = channel_half_length_m(base)[0]
        self._exit_x_m = hl - base.marble.radius_m - self.exit_margin_m
        self.period_s = 1.0 / base.camera.fps
        self.metadata = {**self.metadata, "render_fps": base.camera.fps}

        sc = self.module.build(base)  # the nominal scenario: spaces and scales from it
        self.controlled = list(sc.controlled)
        self.n_controlled = len(self.controlled)
        self.n_marbles = int(sc.n_marbles)
        self.duration_s = float(sc.duration_s)
        self.n_ticks = max(1, int(round(self.duration_s / self.period_s)))
        self.decoder: ActionDecoder = make_decoder(
            action_mode, sc.actuation_map, trajectory_start(sc), base.coil.max_current_a,
            self.n_controlled,
        )
        self.force_scale_n = self.decoder.force_scale_n.copy()
        self.encoder = StateEncoder(self.n_controlled, self.decoder.n_action,
                                    base.channel.half_length_m, self.duration_s)
        self.action_space = spaces.Box(-1.0, 1.0, (self.decoder.n_action,), np.float32)
        if obs_mode == "state":
            self.observation_space = spaces.Box(-OBS_BOUND, OBS_BOUND, (self.encoder.size,),
                                                np.float32)
        else:
            h, w = (int(v) for v in pixel_shape)
            if h < 4 or w < 4:
                raise ParameterError("pixel_shape", pixel_shape, "px", "(H, W), each >= 4")
            self.observation_space = spaces.Box(0, 255, (h, w, 3), np.uint8)
        self.pixel_shape: tuple[int, int] = (int(pixel_shape[0]), int(pixel_shape[1]))
        self.render_size: tuple[int, int] = (int(render_size[0]), int(render_size[1]))
        self.obs_names = self.encoder.names() if obs_mode == "state" else []
        self.obs_scale = self.encoder.scale if obs_mode == "state" else np.zeros(0)

        if backend is not None:
            self.backend: Backend = backend
        elif plant == "rig":
            from sandbox.gym.rig_backend import RigBackend

            self.backend = RigBackend(self.module, base, sc, port=port, camera=camera,
                                      calib=calib, options=rig_options)
        else:
            self.backend = SimBackend()
        self.plant_kind = plant
        # the scenario's task logic (supervisor, stop) needs a Tick each step; most have none
        self._task_logic = sc.stop is not None or (
            self.use_supervisor and sc.supervisor is not None)
        self._plant: Plant | None = None
        self._initial: dict[str, Any] | None = None  # the world's start (snapshot.renew)
        self._scenario: Any = None
        self._done = True
        self._closed = False
        self._obs_clipped: tuple[str, ...] = ()
        self._spec: Any = None

    # The registry cannot know the episode's step count (duration_s and the overrides set
    # it), so the made environment's spec carries it: gymnasium.make sets ``spec`` on the
    # unwrapped env (max_episode_steps None) and every wrapper copies it from here.
    @property
    def spec(self) -> Any:
        """The :class:`gymnasium.envs.registration.EnvSpec` given by ``gymnasium.make``, with
        ``max_episode_steps`` = this episode's step count (:attr:`n_ticks`); None otherwise."""
        sp = self._spec
        if sp is None or sp.max_episode_steps == self.n_ticks:
            return sp
        from dataclasses import replace

        sp = self._spec = replace(sp, max_episode_steps=self.n_ticks)
        return sp

    @spec.setter
    def spec(self, value: Any) -> None:
        self._spec = value

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode: a fresh plant (parameters drawn if randomised), the first frame.

        On the simulated pool (:class:`SimBackend`) the last episode's world is renewed
        instead of built again when that is bit for bit a fresh world
        (:func:`sandbox.world.snapshot.renew`: nothing drawn in building it, no bond or
        needle, no parameter overrides or draws beside the seed, the last episode not
        stopped by an error; several marbles' shapes numbered as a fresh space numbers
        them); else a fresh world.

        ``options={"overrides": {key: value}}`` sets plant parameters for this episode
        (not ``sim.seed``: the world's seed is drawn from ``seed``, a ParameterError says so).
        """
        self._begin(seed, options)
        try:
            return self._first()
        except BaseException:
            self._failed()
            raise

    def _begin(self, seed: int | None, options: dict[str, Any] | None) -> None:
        """:meth:`reset` up to the first observation (:meth:`_first`): the generator, the
        plant and the episode's counters (the batched vector env observes its copies at
        once after this)."""
        super().reset(seed=seed)
        if self._closed:
            raise gym.error.ClosedEnvironmentError("reset() on a closed environment")
        if self._plant is not None:
            self.backend.end_episode(self._plant, "reset")
        try:
            self._reset(options)
        except BaseException:
            self._failed()
            raise

    def _failed(self) -> None:
        """A reset stopped by an exception: the episode over, the next world a fresh one."""
        if self._plant is not None:
            self.backend.end_episode(self._plant, "exception")
        self._done = True
        self._initial = None

    def _first(self) -> tuple[np.ndarray, dict[str, Any]]:
        """The episode's first observation and info (the end of :meth:`reset`): the frame of
        tick 0, no events in the info."""
        self._observe()
        obs = self._obs()
        return obs, self._info(events=[], reward_parts=None)

    def _reset(self, options: dict[str, Any] | None) -> None:
        rng = self.np_random
        overrides: dict[str, Any] = {}
        if self.sampler is not None:
            overrides.update(self.sampler(rng))
        if options and "overrides" in options:
            _no_seed(options["overrides"], "options['overrides']")
            overrides.update(dict(options["overrides"]))
        seed = overrides["sim.seed"] = int(rng.integers(0, 2**63 - 1))
        self.plant_params = (override(self.params, overrides) if len(overrides) > 1
                             else with_seed(self.params, seed))
        if self._scenario is None or self._task_logic:  # fresh task logic, nominal model
            # (without task logic the env reads the scenario's map and trajectories only,
            # built from the nominal params alone: the same every episode)
            self._scenario = self.module.build(self.params)
        # the simulated pool's last world back to its start with the new seed when that is
        # a fresh world's bits (snapshot.renew says when: nothing drawn building it, no
        # bond), else a fresh world; a world built with other overrides than the seed is not
        # kept
        from sandbox.world.snapshot import initial_state, renew  # with the first world's
        from sandbox.world.world import World  # modules (import sandbox.gym stays light)

        p: Any = self._plant
        only_seed = len(overrides) == 1 and isinstance(self.backend, SimBackend)
        if not (only_seed and self._initial is not None and p is not None
                and renew(p, self._initial, self.plant_params)):
            self._plant = self._initial = None
            p = self._plant = self.backend.new_plant(self.module, self.plant_params,
                                                     self._scenario)
            if only_seed and type(p) is World:
                self._initial = initial_state(p)
        self._t0 = p.t_s
        self._k = 0
        self._last_action_l = self._prev_action_l = [0.0] * self.decoder.n_action
        self._last_cmd: ActuatorCommand | None = None
        self._missing = 0
        self.skipped_ticks = 0
        self._x_hold = trajectory_start(self._scenario)
        self._energy0 = self.backend.energy_j(p)
        self._done = False

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One control tick with ``action`` (see the class docstring)."""
        if self._plant is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        if self._done:
            raise gym.error.ResetNeeded("the episode has ended: call reset()")
        try:
            a = self.decoder.check(action)  # before anything reaches a plant
        except ParameterError:
            if self.backend.stop_on_bad_action:  # the rig: coils off, the episode is over
                self._abort("invalid action")
            raise  # the simulated pool: nothing happened, the episode goes on
        try:
            return self._step(a)
        except BaseException:
            self._abort("exception")
            raise

    def _live(self) -> Plant:
        """The episode's plant (ResetNeeded before the first reset)."""
        if self._plant is None:
            raise gym.error.ResetNeeded("call reset() first")
        return self._plant

    def _abort(self, reason: str) -> None:
        self.backend.end_episode(self._plant, reason)  # the rig: coils off at once
        self._done = True
        self._initial = None  # stopped on an error: the next episode's world is a fresh one

    def _step(self, a: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        res, supervised, stop = self._act(a)
        self._observe()
        return self._finish(res, supervised, stop)

    def _act(self, a: np.ndarray, res: ActuationResult | None = None
             ) -> tuple[ActuationResult, bool, str]:
        """The first half of a step: the command for the checked action ``a``, the task's
        supervisor, ``apply``, the task's stop test. ``res``: the actuation map's result for
        ``a`` when the caller computed it (the batched vector env, force mode, valid frame).
        Returns the applied result, whether the supervisor replaced it, and the stop."""
        # Plain floats and lists where n is 1 or 2 (numpy's per-call cost would dominate)
        p, sc, dec = self._live(), self._scenario, self.decoder
        if self._valid:
            self._missing = 0
            f_des = dec.force_n(a) if dec.mode == "force" else np.full(self.n_controlled, np.nan)
            if res is None:
                res = self._result(a)
        else:  # as the loop runner: hold one tick, then the safe command
            self._missing += 1
            f_des = np.full(self.n_controlled, np.nan)
            res = held(self._last_cmd, self._missing, self.n_controlled)
        supervised = False
        stop = ""
        if self._task_logic:
            tick = Tick(self._k, self._t_rel, self._meas, self._x_d(), f_des, res,
                        self._raw_events, p)
            if self.use_supervisor:
                res, supervised = supervise(sc.supervisor, tick)
        self._apply(res.command, a.astype(np.float32).tolist())
        if self._task_logic and sc.stop is not None:
            stop = sc.stop(tick)
        return res, supervised, stop

    def _result(self, a: np.ndarray) -> ActuationResult:
        """The actuation map's result for the checked action ``a`` on a valid frame."""
        sc, dec, x = self._scenario, self.decoder, self._x
        if dec.mode == "force":
            return sc.actuation_map.command(dec.force_n(a), x)
        cmd = dec.command(a)
        return ActuationResult(cmd, False, np.asarray(sc.actuation_map.force(cmd, x)), "")

    def _apply(self, cmd: ActuatorCommand | None, a32_l: list[float]) -> None:
        """Apply ``cmd`` and count the tick, ``a32_l`` the action's float32 values as floats.
        ``cmd=None``: the caller applied the command already and keeps it (the batched vector
        env: :meth:`WorldBatch.command_currents`, the command made an
        :class:`ActuatorCommand` only when this env steps alone)."""
        if cmd is not None:
            self._command(cmd)
        self._prev_action_l = self._last_action_l
        self._last_action_l = a32_l
        self._k += 1

    def _command(self, cmd: ActuatorCommand) -> None:
        """Apply ``cmd`` to the plant and keep it (the hold path's last command)."""
        self.backend.apply(self._live(), cmd)
        self._last_cmd = cmd

    def _finish(self, res: ActuationResult, supervised: bool, stop: str
                ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """The second half of a step, after :meth:`_observe`: reward, episode end, info, obs
        (:func:`step_outcome` and :func:`tick_infos` for one copy, as the vector env's)."""
        p = self._live()
        events = self._events
        xt = self.backend.true_x_m(p, self._meas)
        xt_l = xt.tolist() if type(xt) is np.ndarray else list(xt)
        xc = [xt_l[i] for i in self.controlled] if xt_l else self._x.tolist()
        e_now = self.backend.energy_j(p)
        d_e = e_now - self._energy0
        self._energy0 = e_now
        captured = bool(events) and any(ev["kind"] == "captured" for ev in events)
        out = step_outcome(self.weights, [xc], [[r[0] for r in self._rows]], [self._x],
                           [self._last_action_l], [self._prev_action_l], [d_e], [captured],
                           [stop], [self._k], self.n_ticks, self._exit_x_m)
        terminated, truncated = bool(out.terminated[0]), bool(out.truncated[0])
        end = out.end[0]
        self._done = terminated or truncated
        if self._done:
            self.backend.end_episode(p, end)
        obs = self._obs()
        info = self._info(events, (out.error_mm[0], d_e, out.action_change[0]), res=res,
                          supervised=supervised, end=end)
        return obs, float(out.reward[0]), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """The renderer's frame (RGB, ``render_size``) with ``render_mode="rgb_array"``."""
        if self.render_mode is None or self._plant is None:
            return None
        return self.backend.frame_rgb(self._plant, self._overlays(text=True), self.render_size)

    def close(self) -> None:
        """Release the plant; on the rig the coils are zeroed first (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self.backend.close(self._plant, "closed")
        self._plant = None

    # ------------------------------------------------------------------ internals
    def _observe(self, advance: bool = True) -> None:
        """Reach tick ``k``, take the measurement and the events (as the loop runner).
        ``advance=False``: the plant is there already (the batched vector env stepped it)."""
        p, sc = self._live(), self._scenario
        t = self._t0 + self._k * self.period_s
        if advance:
            p.advance_to(t)
        behind = p.t_s - t
        if behind >= self.period_s:  # the rig, a period or more late: as the loop runner,
            due = min(self._k + int(math.floor(behind / self.period_s)), self.n_ticks)
            self.skipped_ticks += due - self._k  # skip to the newest due tick, no burst
            self._k = due
            t = self._t0 + due * self.period_s
        meas: Measurement = p.measure()
        self._t_rel = t_rel = t - self._t0
        self._rows = [tr(t_rel) for tr in sc.trajectories]  # (x_d, v_d, a_d) each
        x_all = np.asarray(meas.x_m, dtype=float)
        x = x_all[self.controlled] if x_all.size else np.full(self.n_controlled, np.nan)
        xl = x.tolist()
        finite = all(math.isfinite(v) for v in xl)  # plain floats: n is 1 or 2
        self._valid = bool(meas.valid) and finite
        if finite:
            self._x_hold = x
        self._x = x if self._valid else self._x_hold
        self._meas, self._x_all = meas, x_all
        self._raw_events = raw = self.backend.pop_events(p)  # the supervisor's (Event objects)
        self._events = [_event_dict(e) for e in raw] if raw else []

    def _x_d(self) -> np.ndarray:
        """The controlled marbles' set-points at this tick, m (a fresh array)."""
        return np.array([float(r[0]) for r in self._rows])

    def _left_channel(self, x: Sequence[float]) -> bool:
        lim = self._exit_x_m
        return any(abs(v) > lim for v in x)

    def _obs(self) -> np.ndarray:
        """The observation; sets ``_obs_clipped`` (the entries at the +-OBS_BOUND clip)."""
        if self.obs_mode == "state":
            obs, self._obs_clipped = self.encoder.encode_rows_clipped(
                self._t_rel, self._x.tolist(), self._rows, self._last_action_l)
            return obs
        self._obs_clipped = ()
        plant, backend = self._live(), self.backend
        return pixel_observation(lambda ov, size: backend.frame_rgb(plant, ov, size),
                                 self._overlays(text=False)["x_d_m"], self.pixel_shape)

    def _overlays(self, text: bool) -> dict[str, Any]:
        xd = {int(i): float(r[0]) for i, r in zip(self.controlled, self._rows, strict=True)}
        return {"x_d_m": xd, "text": text}

    def _info(self, events, reward_parts, res: ActuationResult | None = None,
              supervised: bool = False, end: str = "") -> dict[str, Any]:
        """This step's info: the backend's (``true_state`` on the simulated pool) and
        :func:`tick_infos` of this one copy."""
        info: dict[str, Any] = self.backend.info(self._live())  # a fresh dict every call
        stepped = res is not None
        info.update(tick_infos(
            1, [self._t_rel], [self._x_all], [[float(r[0]) for r in self._rows]],
            [self._valid], [self.skipped_ticks], [self._obs_clipped], [events],
            command=({k: [v] for k, v in res.command.as_dict().items()} if res is not None
                     else None),
            saturated=[res.saturated] if res is not None else None,
            supervised=[supervised] if stepped else None,
            parts=None if reward_parts is None else (
                [reward_parts[0]], [reward_parts[1]], [reward_parts[2]]),
            end=[end] if stepped else None, vector=False))
        return info


class StepOutcome(NamedTuple):
    """:func:`step_outcome`'s results over the copies: (N,) arrays (lists of plain values
    below :data:`sandbox.jit.THRESHOLD` copies) and N end strings."""

    reward: Any
    error_mm: Any
    action_change: Any
    end: list[str]
    terminated: Any
    truncated: Any


def _outcome(x_c, x_d, x_held, act, prev, d_e, captured, stopped, k, n_ticks, exit_x_m,
             w_e, w_j, w_u, reward, err, du2, left, term, trunc):
    """:func:`step_outcome`'s kernel, copy by copy in plain floats (see :mod:`sandbox.jit`:
    this source for a single env, numba's compilation of it for a vector of 8 or more)."""
    for i in range(len(d_e)):
        xc, xd = x_c[i], x_d[i]
        n = len(xc)
        s = 0.0
        out = False
        for j in range(n):
            d = xc[j] - xd[j]
            s += d * d
            if abs(xc[j]) > exit_x_m:
                out = True
        e = math.sqrt(s / n) * 1e3  # RMS over the controlled marbles, mm
        if not math.isfinite(e):  # the rig lost the marble: the held position
            xh = x_held[i]
            s = 0.0
            for j in range(n):
                d = xh[j] - xd[j]
                s += d * d
            e = math.sqrt(s / n) * 1e3
        a, ap = act[i], prev[i]
        u2 = 0.0
        for j in range(len(a)):
            u = a[j] - ap[j]
            u2 += u * u
        reward[i] = -(w_e * e + w_j * d_e[i] + w_u * u2)
        err[i] = e
        du2[i] = u2
        left[i] = out
        t = captured[i] or out or stopped[i]
        term[i] = t
        trunc[i] = (not t) and k[i] >= n_ticks


_OUTCOME = Kernel(_outcome)


def step_outcome(weights: tuple[float, float, float], x_c_m: Any, x_d_m: Any, x_held_m: Any,
                 action: Any, prev_action: Any, d_energy_j: Any, captured: Any,
                 stop: Sequence[str], k: Any, n_ticks: int, exit_x_m: float) -> StepOutcome:
    """Reward and episode end of N copies' steps: the one definition, a single environment
    is N = 1 (:class:`MarbleEnv` and :class:`sandbox.gym.vector.MarbleVectorEnv`; the
    kernel :func:`_outcome`).

    Parameters
    ----------
    weights : (tracking, energy, action change)
        Per mm, per J, per unit action change squared.
    x_c_m, x_d_m, x_held_m : (N, n) arrays (or N lists of n floats)
        The controlled marbles' true x after the step (NaN where the rig lost one), their
        set-points and the positions the environment holds (measured, else the last held),
        m; the error falls back to ``x_held_m`` where the true one is not finite.
    action, prev_action : (N, n_action)
        This step's action and the previous one (float32 values).
    d_energy_j : (N,)
        The actuators' energy during the step, J.
    captured : (N,) bools
        A ``captured`` event in the step.
    stop : N str
        The task's own stop ("" for none).
    k, n_ticks : (N,) ints, int
        Ticks done and the episode's count (truncated at ``k >= n_ticks``).
    exit_x_m : float
        A controlled marble beyond ``|x| > exit_x_m`` has left the channel.

    The error is ``sqrt(sum (x - x_d)^2 / n)`` in mm, the action change ``sum (a - a')^2``
    (each square ``d * d``, added in order), ``reward = -(w_e e + w_j dE + w_u du2)``;
    ``terminated`` by a capture, a marble out of the channel or the task's stop (``end``
    says which, in that order), else ``truncated`` at the episode's last tick
    (``"duration"``).
    """
    n = len(stop)
    small = n < THRESHOLD  # the Python source on lists (a single env), else arrays
    reward, err, du2 = ([0.0] * n, [0.0] * n, [0.0] * n) if small else (
        np.empty(n), np.empty(n), np.empty(n))
    left, term, trunc = ([False] * n, [False] * n, [False] * n) if small else (
        np.empty(n, bool), np.empty(n, bool), np.empty(n, bool))
    stopped = [bool(s) for s in stop] if small else np.array([bool(s) for s in stop], bool)
    w_e, w_j, w_u = weights
    _OUTCOME(n, x_c_m, x_d_m, x_held_m, action, prev_action, d_energy_j, captured, stopped, k,
             n_ticks, exit_x_m, float(w_e), float(w_j), float(w_u), reward, err, du2, left,
             term, trunc)
    end = [""] * n
    if any(term) or any(trunc):
        for i in range(n):
            if term[i] or trunc[i]:
                end[i] = ("captured" if captured[i] else "left_channel" if left[i]
                          else stop[i] if stopped[i] else "duration")
    return StepOutcome(reward, err, du2, end, term, trunc)


def tick_infos(n: int, t_s: Any, x_meas_m: Any, x_d_m: Any, frame_valid: Any,
               skipped_ticks: Any, obs_clipped: Sequence[tuple[str, ...]],
               events: Sequence[list[dict[str, Any]]], *,
               command: dict[str, Any] | None = None, saturated: Any = None,
               supervised: Any = None, parts: tuple[Any, Any, Any] | None = None,
               end: Sequence[str] | None = None, vector: bool = True) -> dict[str, Any]:
    """The info of N copies' ticks (beside the backend's ``true_state``): the one definition
    of its keys, in order, for a single environment (``vector=False``, N = 1: the plain
    dict) and the vector env (the vector form: what ``VectorEnv._add_info`` makes of the N
    single infos, each key an array over the copies, ``_key`` the mask of the copies that
    have it, a dict merged alike; :func:`info_row` gives one copy's back).

    Each argument is one value per copy (a sequence or an array over the copies):
    ``t_s`` s since the episode's start; ``x_meas_m`` (n_marbles,) and ``x_d_m``
    (n_controlled,) m; ``frame_valid``; ``skipped_ticks``; ``obs_clipped``; ``events``
    (copied); after a step (not a reset) ``command`` (key -> the set-points), ``saturated``,
    ``supervised``, ``parts`` (error mm, energy J, action change) and ``end`` ("" for none:
    the key only where it is set).
    """
    # the keys, in order: (key, one value per copy, kind); a dict is merged alike
    cols: list[tuple[str, Any, str]] = [
        ("t_s", t_s, "f"), ("x_meas_m", x_meas_m, "a"), ("x_d_m", x_d_m, "a"),
        ("frame_valid", frame_valid, "b"), ("skipped_ticks", skipped_ticks, "i"),
        ("obs_clipped", obs_clipped, "o"),
        ("events", [[dict(x) for x in e] if e else [] for e in events], "o")]
    if command is not None:
        cols.append(("command", [(key, v, "f") for key, v in command.items()], "d"))
    if saturated is not None:
        cols.append(("saturated", saturated, "b"))
    if supervised is not None:
        cols.append(("supervised", supervised, "b"))
    if parts is not None:
        cols += [(key, v, "f") for key, v in
                 zip(("error_mm", "energy_j", "action_change"), parts, strict=True)]
    if end is not None and any(end):
        cols.append(("end", end, "e"))
    return _pack_vector(n, cols) if vector else _pack_one(cols)


def _pack_one(cols: list[tuple[str, Any, str]]) -> dict[str, Any]:
    """:func:`tick_infos`' single info: each key's value of copy 0, a number as a Python
    scalar, an array as a fresh one."""
    out: dict[str, Any] = {}
    for key, v, kind in cols:
        if kind == "d":
            out[key] = _pack_one(v)
        else:
            f = _ONE_KINDS[kind]
            out[key] = v[0] if f is None else f(v[0])
    return out


def _pack_vector(n: int, cols: list[tuple[str, Any, str]]) -> dict[str, Any]:
    """:func:`tick_infos`' vector form: each key an array over the copies, ``_key`` its
    mask (as ``VectorEnv._add_info``: an object array for other values, ``end`` only where
    it is set)."""
    out: dict[str, Any] = {}
    ones = np.ones(n, np.bool_)
    for key, v, kind in cols:
        mask = ones.copy()
        arr: Any
        if kind == "d":
            arr = _pack_vector(n, v)
        elif kind == "o":  # each copy's object as it is (a tuple, a list: not unpacked)
            arr = np.fromiter(v, dtype=object, count=n)
        elif kind == "e":
            arr = np.full(n, None, dtype=object)
            for i, s in enumerate(v):
                if s:
                    arr[i] = s
                else:
                    mask[i] = False
        else:
            arr = np.array(v, _VEC_KINDS[kind])
        out[key], out["_" + key] = arr, mask
    return out


_VEC_KINDS: dict[str, Any] = {"f": np.float64, "b": np.bool_, "i": np.int64, "a": np.float64}
_ONE_KINDS: dict[str, Any] = {"f": float, "b": bool, "i": int, "o": None, "e": None,
                              "a": lambda x: np.array(x, np.float64)}


def info_row(info: dict[str, Any], i: int) -> dict[str, Any]:
    """Copy ``i``'s single info out of a vector-form one (:func:`tick_infos`,
    :func:`true_states`): the keys it has, a number as a Python scalar, an array row as a
    fresh array, an object as it is."""
    out: dict[str, Any] = {}
    for key, v in info.items():
        if key[:1] == "_" or not info["_" + key][i]:
            continue
        if isinstance(v, dict):
            out[key] = info_row(v, i)
        elif v.dtype == object:
            out[key] = v[i]
        elif v.ndim == 1:
            out[key] = v[i].item()
        else:
            out[key] = v[i].copy()
    return out


_TRUE_STATE = ("t_s", "x_m", "y_m", "vx_m_s", "vy_m_s", "volume_m3", "radius_m",
               "needle_volume_m3")
_TRUE_MASKS = tuple("_" + k for k in _TRUE_STATE)  # the vector form's masks' keys


def _true_columns(worlds: Sequence[Any], structs: np.ndarray | None = None
                  ) -> tuple[list[float], np.ndarray, list[float]]:
    """The worlds' times, their marbles' x, y, vx, vy, volume, radius as a (6, N * marbles)
    array (fresh, each row contiguous: world after world) and their needles' volumes, read
    in one pass; ``structs``: the marbles' x, y, vx, vy, radius as their structs hold them,
    ``(N * marbles, 5)`` (:meth:`sandbox.ensemble.WorldBatch.marbles`, one kernel call),
    so that only the volumes, times and needles are read here."""
    if structs is not None:
        a = np.empty((6, len(structs)))
        a[:4] = structs[:, :4].T
        a[4] = [m.volume for w in worlds for m in w.bodies.marbles]
        a[5] = structs[:, 4]
        return ([w.stepper.t for w in worlds], a,  # World.t_s
                [w.needle.volume_m3 for w in worlds])  # World.needle_volume_m3
    vals: list[float] = []
    ts: list[float] = []
    needle: list[float] = []
    add_t, add_needle = ts.append, needle.append
    for w in worlds:
        for m in w.bodies.marbles:
            s = m.s  # the marble's hot fields (what its properties read)
            vals += (s.x, s.y, s.vx, s.vy, m.volume, s.radius)
        add_t(w.stepper.t)  # World.t_s
        add_needle(w.needle.volume_m3)  # World.needle_volume_m3
    return ts, np.array(vals, float).reshape(-1, 6).T.copy(), needle


def true_states(worlds: Sequence[Any], structs: np.ndarray | None = None) -> dict[str, Any]:
    """The worlds' ``{k: world.state()[k] for k in _TRUE_STATE}`` in the vector form (each
    key an array over the worlds, ``_key`` its mask); one world's is :func:`true_state`.
    The worlds have the same number of marbles (``structs``: :func:`_true_columns`')."""
    ts, a, needle = _true_columns(worlds, structs)
    n = len(worlds)
    out: dict[str, Any] = {}
    ones = np.ones(n, np.bool_)
    for key, mask, v in zip(_TRUE_STATE, _TRUE_MASKS,
                            (np.array(ts, float), *a.reshape(6, n, -1), np.array(needle, float)),
                            strict=True):
        out[key], out[mask] = v, ones.copy()
    return out


def true_state(world: Any) -> dict[str, Any]:
    """``{k: world.state()[k] for k in _TRUE_STATE}`` (fresh arrays): :func:`true_states`
    of one world, as plain values.

    ``World.state`` builds fifteen entries a step; ``info`` wants these eight (parity:
    ``tests/gym/test_env.py``).
    """
    ts, a, needle = _true_columns([world])
    return {"t_s": ts[0], "x_m": a[0], "y_m": a[1], "vx_m_s": a[2], "vy_m_s": a[3],
            "volume_m3": a[4], "radius_m": a[5], "needle_volume_m3": needle[0]}


def with_seed(params: Params, seed: int) -> Params:
    """``override(params, {"sim.seed": seed})`` for an int ``seed`` (what ``override`` makes
    of it: the same blocks, the ``sim`` block's seed replaced, checked by its own
    ``__post_init__``), without looking the key up: a reset's one override."""
    from dataclasses import replace

    return replace(params, sim=replace(params.sim, seed=seed))


def _no_seed(overrides: Any, name: str) -> None:
    """Refuse ``sim.seed`` among parameter overrides: Gymnasium seeds through ``reset``."""
    if isinstance(overrides, Mapping) and "sim.seed" in overrides:
        raise ParameterError(f"{name}['sim.seed']", overrides["sim.seed"], "",
                             "not settable here: seed the episode with reset(seed=...)")


def _event_dict(e: Any) -> dict[str, Any]:
    d: dict[str, Any] = {"t_s": float(e.t_s), "kind": str(e.kind)}
    for k, v in (getattr(e, "data", None) or {}).items():
        d[k] = v if isinstance(v, (int, float, str, bool)) or v is None else str(v)
    return d

