"""A batched vector environment: N simulated pools, a step array-first over them.

``gymnasium.make_vec("fm_sandbox/Setup1-v0", num_envs=8, vectorization_mode="vector_entry_point")``
(or ``MarbleVectorEnv("setup1", num_envs=8, ...)``) for the scenarios of
:data:`sandbox.gym.env.BATCHED`: the ensemble's (:data:`sandbox.ensemble.SUPPORTED`: one
marble, no task logic) and two-marbles.

Each sub-environment is a :class:`~sandbox.gym.env.MarbleEnv` of its own (its own generator,
plant and episode), so its observations, rewards, ends and infos are those of a single
environment with the same seed and actions (``tests/gym/test_vector.py``,
``tests/gym/test_vector_batched.py``); a step of the members with a valid frame is one pass
over their arrays (:meth:`MarbleVectorEnv._step_many`):

* the physics: the worlds to their next frame in one call of the compiled kernel
  (:meth:`sandbox.ensemble.WorldBatch.advance_together` when their clocks are one: the step
  count worked out once; else :meth:`~sandbox.ensemble.WorldBatch.advance`, ``fm_run_many``
  by clock); two-marbles' worlds so while no bond holds (a bonded world steps in Python);
* Setup 1's actuation map (force mode) for all members at once (the members' maps stacked,
  :meth:`Setup1Map.command_many`: the single map's own arithmetic on (N,) arrays) and its
  set-points (:meth:`~sandbox.ensemble.WorldBatch.command_currents`; each member's
  :class:`ActuatorCommand` made only when it steps alone, :meth:`MarbleVectorEnv._own`);
  the two-marble map (the paper's model) likewise (:meth:`TwoMarbleMap.command_batch`, what
  its single ``command`` calls for one member), its angles set with the currents
  (``command_currents``' ``angles_deg``); other maps member by member;
* the measurement at once on the plain camera (:meth:`WorldBatch.measure`: one
  :func:`~sandbox.world.camera.measured_m` call; a frame without a world's marbles, several
  marbles: each world's own measure);
* the observation, reward, ends and info by the single environment's own functions on
  ``(N, ...)`` arrays (:func:`~sandbox.gym.env.step_outcome`,
  :meth:`~sandbox.control.policy.StateEncoder.encode_many`, :func:`~sandbox.gym.env.
  tick_infos`, :func:`~sandbox.gym.env.true_states`), the info in the vector form
  ``SyncVectorEnv`` makes (``VectorEnv._add_info``).

The copies' episode state (ticks done, the start, the actuators' energy, the last two
actions, the held and measured x, the frame's validity, the set-point rows, the events) is
the vector env's arrays over copies; a member's own attributes are written from them only
when it steps or resets alone or is read (``envs``: :meth:`MarbleVectorEnv._sync`, and read
back after, ``_pull``), so a read member is its single env's, bit for bit.

The worlds' kernel structs are read and written in one compiled call each (the marbles'
true state, the actuators' energies, the coil set-points: :meth:`WorldBatch.marbles`,
:meth:`~WorldBatch.energies`, :meth:`~WorldBatch.command_currents`; ``batch.c``), and worlds
whose clocks were one take one new clock and their frames' rows at once. Per member still
(plain Python a member, no numpy on it): the ``apply`` of maps other than Setup 1's
(two-marbles' angles), the reads of the events, volumes and needles, each world's clock
and camera fields written after the kernel run (the ensemble's), and each reset's plant
(``MarbleEnv._begin``: the world renewed to its start, bit for bit a fresh one,
:func:`sandbox.world.snapshot.renew`; else a fresh world). A reset of every copy, and
the copies an autoreset resets on one step, take their first observations at once
(:meth:`MarbleVectorEnv._first_many`: the step's measurement, encoding and info). A member
whose step cannot be batched (no valid frame this tick: the hold / safe-command path) takes
its single environment's own step; a step with members out of step unpacks the batch's rows
(:func:`~sandbox.gym.env.info_row`) and merges them as ``SyncVectorEnv`` does.

Autoreset (``autoreset_mode=``, in ``metadata["autoreset_mode"]``), as ``SyncVectorEnv``
does each of Gymnasium 1.x's modes:

* ``NEXT_STEP`` (the default): the step after a sub-environment's episode ended resets it
  (seed ``None``: its generator goes on), returns the reset observation with reward 0 and
  ``terminated = truncated = False``, and ignores that sub-environment's action;
* ``SAME_STEP``: the ending step resets it at once and returns the reset observation, the
  final one in ``infos["final_obs"]`` and ``infos["final_info"]``;
* ``DISABLED``: no reset; stepping an ended sub-environment is ``ResetNeeded`` until
  ``reset(options={"reset_mask": mask})`` resets it.

``reset(seed=s)`` seeds sub-environment ``i`` with ``s + i`` (as ``SyncVectorEnv``); a list
of seeds is taken as it is.
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import chain
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from sandbox.ensemble import SUPPORTED, WorldBatch
from sandbox.errors import ConfigError, ParameterError, SandboxError
from sandbox.gym.env import (
    BATCHED,
    MarbleEnv,
    SimBackend,
    _event_dict,
    info_row,
    step_outcome,
    tick_infos,
    true_states,
)
from sandbox.magnetics.actuation import Setup1Map, TwoMarbleMap
from sandbox.magnetics.plant_io import ActuationResult, ActuatorCommand

#: Of :data:`sandbox.gym.env.BATCHED`, those whose physics the ensemble batches (one marble;
#: two-marbles' worlds on the kernel's whole steps while no bond holds).
_BATCHED_PHYSICS = frozenset(SUPPORTED) | {"two-marbles"}


class MarbleVectorEnv(VectorEnv):
    """``num_envs`` copies of one scenario's :class:`MarbleEnv`, stepped in one batch.

    Parameters
    ----------
    scenario : str
        One of :data:`sandbox.gym.env.BATCHED`.
    num_envs : int
        Sub-environments, >= 1.
    autoreset_mode : AutoresetMode or str
        ``NEXT_STEP`` (default), ``SAME_STEP`` or ``DISABLED`` (see the module docstring).
    **env_kwargs
        Every keyword of :class:`MarbleEnv` (the same for every sub-environment), except
        ``plant="rig"`` (one rig is one pool).
    """

    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, scenario: str = "setup1", num_envs: int = 1, *,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 **env_kwargs: Any):
        from sandbox.tasks import get

        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ParameterError("autoreset_mode", autoreset_mode, "",
                                 "one of " + ", ".join(m.value for m in AutoresetMode)) from None

        if scenario not in BATCHED:
            raise ConfigError(f"batched vector env: scenario {scenario!r} is not batched; "
                              f"allowed {', '.join(BATCHED)} "
                              "(vectorization_mode='sync' or 'async' runs every scenario)")
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ParameterError("num_envs", num_envs, "", "an integer >= 1")
        if env_kwargs.get("plant", "sim") != "sim":
            raise ConfigError("batched vector env: plant='sim' only (one rig is one pool)")
        if env_kwargs.get("backend") is not None:
            raise ConfigError("batched vector env: a custom backend is not batched")
        env_kwargs.pop("max_episode_steps", None)  # make_vec's; the episode is duration_s
        self._envs = [MarbleEnv(get(scenario).NAME, **env_kwargs) for _ in range(num_envs)]
        e0 = self._envs[0]
        self.num_envs = num_envs
        self.single_observation_space = e0.observation_space
        self.single_action_space = e0.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.render_mode = e0.render_mode
        self.metadata = {**self.metadata, "render_fps": e0.metadata["render_fps"],
                         "autoreset_mode": mode}
        self.autoreset_mode = mode
        shape = tuple(e0.observation_space.shape or ())  # a Box: the batch is (n, *shape)
        self._obs: np.ndarray = np.zeros((num_envs, *shape), e0.observation_space.dtype)
        self.scenario_name = e0.scenario_name
        self._batch = WorldBatch([])
        self._autoreset = np.zeros(num_envs, bool)
        self._started = False
        self._n_action = e0.decoder.n_action
        self._force = e0.decoder.mode == "force"
        self._map_cache: dict[tuple[int, ...], Any] = {}
        # each member's force_scale_n (N) a row: (num_envs, n_controlled)
        self._scale = np.array([e.decoder.force_scale_n for e in self._envs], float)
        self._task_logic = any(e._task_logic for e in self._envs)
        self._batched_physics = e0.scenario_name in _BATCHED_PHYSICS
        # set at each reset: the worlds on the plain camera model (no task logic), of one marble
        self._plain = self._one_marble = False
        self._shared_traj = False
        # the batched set-points: member i's last command is the current _held_a[i]
        # while _held[i] (its ActuatorCommand made only when it steps alone, _own)
        self._held = np.zeros(num_envs, bool)
        # each member's held x (its _x, m) for the maps: rows refreshed wherever _x is set
        self._xv = np.zeros((num_envs, e0.n_controlled))
        self._held_a = np.zeros(num_envs)
        # and its magnet angle commands _held_ang[i] (deg) when the map commands them
        # (two-marbles; None until then)
        self._held_ang: np.ndarray | None = None
        # The copies' episode state as arrays over copies (each MarbleEnv's attribute of that
        # name in brackets): the batched step reads and writes these; a member's own
        # attributes are written from them only when it steps or resets alone or is read
        # (_sync, the envs property) and read back after (_pull). _xv above is its _x.
        na, nc, nm = e0.decoder.n_action, e0.n_controlled, e0.n_marbles
        self._kv = np.zeros(num_envs, np.int64)  # ticks done (_k)
        self._t0v = np.zeros(num_envs)  # the episode's start, plant time (_t0), s
        self._e0v = np.zeros(num_envs)  # the actuators' energy at the last tick (_energy0), J
        self._la = np.zeros((num_envs, na))  # the last action's float32 values (_last_action_l)
        self._pa = np.zeros((num_envs, na))  # the one before (_prev_action_l)
        self._xhv = np.zeros((num_envs, nc))  # the held x (_x_hold), m
        self._xallv = np.zeros((num_envs, nm))  # every marble's measured x (_x_all), m
        self._trel = np.zeros(num_envs)  # the tick's time in the episode (_t_rel), s
        self._validv = np.zeros(num_envs, bool)  # the frame valid (_valid)
        self._donev = np.ones(num_envs, bool)  # the episode over (_done)
        self._skipv = np.zeros(num_envs, np.int64)  # (skipped_ticks)
        # and per copy (_rows, _raw_events, _events, _obs_clipped)
        self._rows_l: list[Any] = [None] * num_envs
        self._raw_l: list[Any] = [[] for _ in range(num_envs)]
        self._ev_l: list[Any] = [[] for _ in range(num_envs)]
        self._oc_l: list[Any] = [()] * num_envs
        self._lazy = np.zeros(num_envs, bool)  # the member's own attributes behind these
        self._every = list(range(num_envs))
        self.closed = False

    @property
    def envs(self) -> list[MarbleEnv]:
        """The sub-environments, each one's episode state (which the batched step keeps in
        the vector env's arrays) written to its own attributes first."""
        for i in np.flatnonzero(self._lazy | self._held).tolist():
            self._sync(i)
        return self._envs

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | Sequence[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every sub-environment (seeds ``seed + i``, or the list given), or those of
        ``options["reset_mask"]`` (a bool array of ``num_envs``; the others keep their episode
        and their last observation), as ``SyncVectorEnv``."""
        if self.closed:
            raise gym.error.ClosedEnvironmentError("reset() on a closed vector environment")
        n = self.num_envs
        mask = np.ones(n, bool)
        if options is not None and "reset_mask" in options:
            options = dict(options)
            mask = options.pop("reset_mask")
            if not (isinstance(mask, np.ndarray) and mask.shape == (n,)
                    and mask.dtype == np.bool_ and mask.any()):
                raise ParameterError("options['reset_mask']", mask, "",
                                     f"a bool array of shape ({n},) with a True")
            if not self._started and not mask.all():
                raise gym.error.ResetNeeded("the first reset() resets every sub-environment")
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, (int, np.integer)):
            super().reset(seed=int(seed))
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ParameterError("seed", seeds, "", f"an int or a list of {n} seeds")
        items: list[tuple[int, dict[str, Any]]] = []
        obs = self._obs.copy()
        together = bool(mask.all())  # every copy: their first observations at once
        begun: list[MarbleEnv] = []
        envs = self._envs
        try:
            for i, (env, s) in enumerate(zip(envs, seeds, strict=True)):
                if not mask[i]:
                    continue
                if together:  # each one's reset up to its first observation
                    env._begin(s, options)
                    begun.append(env)
                    self._pull(i, observed=False)
                else:
                    obs[i], info = env.reset(seed=s, options=options)
                    self._pull(i)
                    items.append((i, info))
            self._batch.worlds = [env._plant for env in envs]
            self._map_cache.clear()
            self._new_members()
            first = self._first_many(list(range(n))) if together else None
            if together and first is None:  # each one's own first observation
                for i, env in enumerate(envs):
                    obs[i], info = env._first()
                    self._pull(i)
                    items.append((i, info))
        except BaseException:  # as each one's reset: stopped, the next world a fresh one
            for env in begun:
                env._failed()
            self._donev = np.array([e._done for e in envs], bool)
            raise
        self._autoreset[mask] = False
        self._held[mask] = False
        self._started = True
        if first is not None:
            obs, info_v = first
        else:
            info_v = _merge(items, n)
        self._obs = obs
        return obs.copy(), info_v

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                          dict[str, Any]]:
        """One tick of every sub-environment (see the module docstring for autoreset)."""
        if not self._started:
            raise gym.error.ResetNeeded("call reset() before step()")
        n, envs = self.num_envs, self._envs
        acts = self._check(actions)
        resetting = self._autoreset.tolist()
        if self.autoreset_mode == AutoresetMode.DISABLED and any(resetting):
            i = resetting.index(True)
            raise gym.error.ResetNeeded(f"sub-environment {i}'s episode has ended: reset it "
                                        "(reset(options={'reset_mask': mask}))")
        if self._validv.all() and not (self._autoreset.any() or self._donev.any()):
            fast, alone = self._every, []  # the usual step: every copy batched
        else:
            live = ~self._autoreset
            stopped = live & self._donev  # ended by an exception in an earlier step
            if stopped.any():  # (before anyone acts)
                i = int(np.flatnonzero(stopped)[0])
                raise gym.error.ResetNeeded(f"sub-environment {i} stopped on an error: "
                                            "call reset()")
            # members with a valid frame take the batched path; the others their own step
            fast = np.flatnonzero(live & self._validv).tolist()
            alone = np.flatnonzero(live & ~self._validv).tolist()
        outs: list[Any] = [None] * n
        for i in alone:
            self._sync(i)
            try:
                outs[i] = envs[i].step(acts[i])
            finally:  # its state, also where the step raised (then it is done)
                self._pull(i)
        block = None
        if fast:
            try:
                block = self._step_many(fast, acts)
            except BaseException:  # acted, not yet observed: made safe
                for i in fast:
                    envs[i]._abort("exception")
                self._donev[fast] = True
                raise
        same_step = self.autoreset_mode == AutoresetMode.SAME_STEP
        if block is not None and len(fast) == n:  # the usual step: the block is the step
            obs_b, rew_b, te_b, tr_b, info_b = block
            if not (same_step and (te_b.any() or tr_b.any())):
                self._autoreset = np.zeros(n, bool) if same_step else te_b | tr_b
                self._obs = obs_b
                return obs_b.copy(), rew_b, te_b, tr_b, info_b
        if block is not None:  # members out of step: each one's own row, merged
            obs_b, rew_b, te_b, tr_b, info_b = block
            for j, i in enumerate(fast):
                outs[i] = (obs_b[j], float(rew_b[j]), bool(te_b[j]), bool(tr_b[j]),
                           info_row(info_b, j))
        obs: list[Any] = [None] * n
        rew, term, trunc = [0.0] * n, [False] * n, [False] * n
        infos_l: list[Any] = [None] * n
        ridx = [i for i in range(n) if resetting[i]]  # next-step autoreset
        if ridx:  # reset together (their first observations at once)
            r_obs, r_info = self._reset_many(ridx)
            if len(ridx) == n:  # every copy (episodes of one length): the reset is the step
                self._autoreset = np.zeros(n, bool)
                self._obs = r_obs
                return r_obs.copy(), np.zeros(n), np.zeros(n, bool), np.zeros(n, bool), r_info
            for j, i in enumerate(ridx):
                obs[i], infos_l[i] = r_obs[j], info_row(r_info, j)
        ended = []
        for i in range(n):
            if not resetting[i]:
                obs[i], rew[i], term[i], trunc[i], infos_l[i] = outs[i]
                if same_step and (term[i] or trunc[i]):
                    ended.append(i)
        if ended:  # as SyncVectorEnv: the final observation and info, then the reset's
            r_obs, r_info = self._reset_many(ended)
            for j, i in enumerate(ended):
                final = {"final_obs": obs[i], "final_info": infos_l[i]}
                obs[i], infos_l[i] = r_obs[j], {**final, **info_row(r_info, j)}
        te, tr = np.array(term, bool), np.array(trunc, bool)
        self._autoreset = np.zeros(n, bool) if same_step else te | tr
        self._obs = np.stack(obs)
        return self._obs.copy(), np.array(rew, float), te, tr, merge_infos(infos_l, n)

    def _step_many(self, idx: list[int], acts: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One tick of sub-environments ``idx`` (each with a valid frame), array-first over
        them: their commands, the physics (one ensemble call for one-marble worlds), the
        measurement, then the observations, rewards, ends and the info of the members in the
        vector form, by the single environment's own functions (:func:`step_outcome`,
        :meth:`StateEncoder.encode_many`, :func:`tick_infos`, :func:`true_states`) on
        ``(len(idx), ...)`` arrays; the members' episode state kept in the vector env's
        arrays (their own attributes written when read: :meth:`_sync`)."""
        envs = self._envs
        m = len(idx)
        every = m == self.num_envs  # the usual step: slices, the lists as they are
        ix: Any = slice(None) if every else np.array(idx)
        sub = envs if every else [envs[i] for i in idx]
        worlds: list[Any] = (self._batch.worlds if every  # SimBackend's: each a World
                             else [self._batch.worlds[i] for i in idx])
        a = acts[ix]
        a32 = a.astype(np.float32)
        now = a32.astype(float)  # the action's float32 values (MarbleEnv._apply's a32_l)
        prev = self._la[ix].copy()
        # commands: Setup 1's map for all at once, else each member's own map
        stops = [""] * m
        supervised = np.zeros(m, bool)
        held = False  # the set-points set for all at once: kept here (_own makes them)
        stacked = self._commands(idx, acts)
        if stacked is not None:
            cur, ang, sat = stacked
            command = {"coil_current_a": cur}
            if ang is not None:  # two-marbles: angles too (ActuatorCommand.as_dict's keys)
                command.update(magnet1_angle_deg=ang[:, 0], magnet2_angle_deg=ang[:, 1])
            # the set-points for all at once (Actuators.command's, same bits), else each
            # member's own apply
            held = self._batch.command_currents(idx, cur, ang)
            if held:
                self._held_a[ix] = cur
                if ang is not None:
                    if self._held_ang is None:
                        self._held_ang = np.zeros((self.num_envs, ang.shape[1]))
                    self._held_ang[ix] = ang
            else:
                angs = [()] * m if ang is None else [tuple(r) for r in ang.tolist()]
                for e, c, aj in zip(sub, cur.tolist(), angs, strict=True):
                    e._command(ActuatorCommand(c, aj))
            # MarbleEnv._apply's count of the tick, over the members
            self._pa[ix] = prev
            self._la[ix] = now
            self._kv[ix] += 1
            self._lazy[ix] = True
        else:  # each member's own map (and task logic) on its own state
            self._sync_many(idx)
            a32_l = a32.tolist()
            results: list[ActuationResult] = []
            for j, e in enumerate(sub):
                if e._task_logic:
                    res, supervised[j], stops[j] = e._act(a[j])
                else:
                    e._missing = 0
                    res = e._result(a[j])
                    e._apply(res.command, a32_l[j])
                results.append(res)
            self._pull_many(idx)
            dicts = [r.command.as_dict() for r in results]
            command = {k: np.array([d[k] for d in dicts], float) for k in dicts[0]}
            sat = np.array([r.saturated for r in results], bool)
        self._held[ix] = held
        # the physics to the tick (MarbleEnv._observe's t)
        t0 = self._t0v[ix]
        tv = t0 + self._kv[ix] * envs[0].period_s
        if self._batched_physics:
            errs = None
            if (tv == tv[0]).all():  # the usual tick: every member's clock one
                errs = self._batch.advance_together(idx, float(tv[0]))
            if errs is None:
                errs = self._batch.advance(idx, tv.tolist())
            for i, msg in errs.items():
                raise SandboxError(f"sub-environment {i}: {msg}")
        else:
            for e, t in zip(sub, tv.tolist(), strict=True):
                e._live().advance_to(t)
        t_rel = tv - t0
        # the measurement (the world's measure, batched on the plain camera)
        meas = self._measure_many(idx, ix, worlds)
        if meas is not None:
            x_all, x, valid, raws, events = meas
        else:  # each member's own _observe
            self._sync_many(idx)
            for e in sub:
                e._observe(advance=False)
            self._pull_many(idx)
            x_all, x, valid = self._xallv[ix], self._xv[ix], self._validv[ix]
            raws = [e._raw_events for e in sub]
            events = [e._events for e in sub]
        rows_a, rows = self._rows(t_rel, sub)
        # reward, ends (the single env's step_outcome on the members' arrays)
        ts = true_states(worlds, self._batch.marbles(idx, envs[0].n_marbles))
        xc = ts["x_m"][:, envs[0].controlled]
        # SimBackend.energy_j's value (the vector env is the simulated pool's), no dicts
        e_now = self._batch.energies(idx)
        d_e = e_now - self._e0v[ix]
        self._e0v[ix] = e_now
        captured = (np.array([bool(ev) and any(v["kind"] == "captured" for v in ev)
                              for ev in events], bool) if any(events) else np.zeros(m, bool))
        e0 = envs[0]
        out = step_outcome(e0.weights, xc, rows_a[:, :, 0], x, now, prev, d_e, captured,
                           stops, self._kv[ix], e0.n_ticks, e0._exit_x_m)
        te = np.asarray(out.terminated, bool)
        tr = np.asarray(out.truncated, bool)
        done = te | tr
        if done.any():
            for j in np.flatnonzero(done).tolist():
                sub[j]._done = True
                self._donev[idx[j]] = True
                sub[j].backend.end_episode(sub[j]._plant, out.end[j])
        obs, oc = self._encode(t_rel, x, rows_a, now)
        self._observed(idx, ix, t_rel, x_all, valid, rows, raws, events, oc)
        if obs is None:  # pixels: each member's own _obs
            self._sync_many(idx)
            obs = np.stack([e._obs() for e in sub])
            oc = [e._obs_clipped for e in sub]
            self._put(self._oc_l, idx, oc)
        info = {"true_state": ts, "_true_state": np.ones(m, np.bool_)}
        info.update(tick_infos(
            m, t_rel, x_all, rows_a[:, :, 0], valid, self._skipv[ix], oc, events,
            command=command, saturated=sat, supervised=supervised,
            parts=(out.error_mm, d_e, out.action_change), end=out.end))
        return obs, np.asarray(out.reward, float), te, tr, info

    def _measure_many(self, idx: list[int], ix: Any, worlds: list[Any]
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[Any], list[Any]
                                 ] | None:
        """Members ``idx``' (``ix``: their rows of the state arrays) measurement at once on
        the plain camera (``World.measure`` of each, :meth:`WorldBatch.measure`), as their
        ``_observe`` takes it: each one's measured x of every marble ``(m, n_marbles)``, its
        controlled ones' x, held where the frame is not valid (the last held x; a finite one
        held anew: the held rows ``_xhv`` and ``_xv`` set), whether it is valid, and the
        events popped (raw, and as the info's dicts); None where the measurement is not
        batched (then each member's own ``_observe``; nothing popped or set)."""
        if not self._plain:
            return None
        e0 = self._envs[0]
        meas = (self._batch.measure(idx) if self._one_marble  # no frame of it: held x
                else self._batch.measure(idx, e0.n_marbles, fallback=True))
        if meas is None:
            return None
        xm, got = meas
        x_all = xm.reshape(len(idx), -1)
        x = x_all if self._one_marble else x_all[:, e0.controlled]
        finite = np.isfinite(x).all(axis=1)
        valid = got & finite
        if not finite.all():  # the last held x where it is not finite
            x = x.copy()
            x[~finite] = self._xhv[ix][~finite]
        self._xhv[ix] = x  # held anew where finite, else what was held
        self._xv[ix] = x
        raws = SimBackend.pop_events_many(worlds)  # each member's backend's
        events = [[_event_dict(v) for v in r] if r else [] for r in raws]
        return x_all, x, valid, raws, events

    def _observed(self, idx: list[int], ix: Any, t_rel: np.ndarray, x_all: np.ndarray,
                  valid: np.ndarray, rows: list[Any], raws: list[Any], events: list[Any],
                  clipped: list[tuple[str, ...]]) -> None:
        """Members ``idx``' state after a batched measurement and observation, in the state
        arrays (``ix`` their rows): what each one's ``_observe`` and ``_obs`` would have left
        (its held x and x set by :meth:`_measure_many`); their own attributes behind."""
        self._trel[ix] = t_rel
        self._xallv[ix] = x_all
        self._validv[ix] = valid
        put = self._put
        put(self._rows_l, idx, rows)
        put(self._raw_l, idx, raws)
        put(self._ev_l, idx, events)
        put(self._oc_l, idx, clipped)
        self._lazy[ix] = True

    def _put(self, lst: list[Any], idx: list[int], vals: list[Any]) -> None:
        """``lst[idx[j]] = vals[j]`` (the whole list at once where ``idx`` is every copy)."""
        if len(idx) == self.num_envs:
            lst[:] = vals
        else:
            for i, v in zip(idx, vals, strict=True):
                lst[i] = v

    def _sync(self, i: int) -> None:
        """Sub-environment ``i``'s own attributes from the state arrays (what its single
        steps would have left: the batched read made no Measurement, only task logic reads
        it) and its last command made its own (:meth:`_own`), before it steps or is read
        alone."""
        if self._lazy[i]:
            e = self._envs[i]
            e._k = int(self._kv[i])
            e._energy0 = float(self._e0v[i])
            e._last_action_l = self._la[i].tolist()
            e._prev_action_l = self._pa[i].tolist()
            e._missing = 0  # a batched step's frame was valid
            e._t_rel = float(self._trel[i])
            e._meas = None  # type: ignore[assignment]  # only task logic reads it: none here
            e._x_all = self._xallv[i].copy()
            e._x = self._xv[i].copy()
            e._x_hold = self._xhv[i].copy()
            e._valid = bool(self._validv[i])
            e._rows = self._rows_l[i]
            e._raw_events = self._raw_l[i]
            e._events = self._ev_l[i]
            e._obs_clipped = self._oc_l[i]
            self._lazy[i] = False
        self._own(i)

    def _sync_many(self, idx: list[int]) -> None:
        for i in idx:
            self._sync(i)

    def _pull(self, i: int, observed: bool = True) -> None:
        """The state arrays' rows of sub-environment ``i`` from its own attributes, after it
        stepped or reset alone (``observed=False``: reset up to its first observation)."""
        e = self._envs[i]
        self._kv[i] = e._k
        self._t0v[i] = e._t0
        self._e0v[i] = e._energy0
        self._la[i] = e._last_action_l
        self._pa[i] = e._prev_action_l
        self._xhv[i] = e._x_hold
        self._skipv[i] = e.skipped_ticks
        self._donev[i] = e._done
        if observed:
            self._xv[i] = e._x
            self._xallv[i] = e._x_all
            self._trel[i] = e._t_rel
            self._validv[i] = e._valid
            self._rows_l[i] = e._rows
            self._raw_l[i] = e._raw_events
            self._ev_l[i] = e._events
            self._oc_l[i] = e._obs_clipped
        self._lazy[i] = False

    def _pull_many(self, idx: list[int]) -> None:
        for i in idx:
            self._pull(i)

    def _encode(self, t_rel: np.ndarray, x: np.ndarray, rows_a: np.ndarray, now: np.ndarray
                ) -> tuple[np.ndarray | None, list[tuple[str, ...]]]:
        """The state observations of members at ``t_rel`` (s) with held x ``x``, set-point
        rows ``rows_a`` ``(m, n, 3)`` and last actions ``now`` (``StateEncoder.encode_many``:
        the single ``_obs``'s kernel) and each one's clipped entries' names; None (pixels:
        each member's own ``_obs``) and no names otherwise."""
        e0 = self._envs[0]
        oc: list[tuple[str, ...]] = [()] * len(t_rel)
        if e0.obs_mode != "state":
            return None, oc
        obs, clipped_l = e0.encoder.encode_many(t_rel, x, rows_a, now)
        clipped = np.asarray(clipped_l, bool)
        if clipped.any():
            names = e0.obs_names
            for j in np.flatnonzero(clipped.any(axis=1)).tolist():
                oc[j] = tuple(nm for nm, c in zip(names, clipped[j].tolist(), strict=True)
                              if c)
        return obs, oc

    def _first_many(self, idx: list[int]) -> tuple[np.ndarray, dict[str, Any]] | None:
        """Copies ``idx``' first observations and infos after their ``MarbleEnv._begin``, at
        once: what each one's ``_first`` gives (the frame of tick 0 by :meth:`_measure_many`,
        the set-points, :meth:`_encode`, :func:`tick_infos` and :func:`true_states` in the
        vector form ``_merge`` makes of the single infos; no events in the info); None,
        having taken no frame, where the measurement or the observation is not batched (then
        each one's own ``_first``)."""
        envs = self._envs
        if not self._plain or envs[0].obs_mode != "state":
            return None
        m = len(idx)
        ix: Any = slice(None) if m == self.num_envs else np.array(idx)
        sub = [envs[i] for i in idx]
        worlds: list[Any] = [self._batch.worlds[i] for i in idx]
        t0 = self._t0v[ix]
        ticks = t0 + self._kv[ix] * envs[0].period_s  # _observe's tick (k = 0)
        for w, t in zip(worlds, ticks.tolist(), strict=True):
            w.advance_to(t)
        meas = self._measure_many(idx, ix, worlds)
        if meas is None:  # its frames taken, the same frames for each one's own measure
            return None
        x_all, x, valid, raws, events = meas
        t_rel = ticks - t0
        rows_a, rows = self._rows(t_rel, sub)
        obs, oc = self._encode(t_rel, x, rows_a, self._la[ix].copy())
        assert obs is not None  # the state observation (checked above)
        self._observed(idx, ix, t_rel, x_all, valid, rows, raws, events, oc)
        info = {"true_state": true_states(worlds, self._batch.marbles(idx, envs[0].n_marbles)),
                "_true_state": np.ones(m, np.bool_)}
        info.update(tick_infos(m, t_rel, x_all, rows_a[:, :, 0], valid, self._skipv[ix], oc,
                               [[] for _ in sub]))
        return obs, info

    def _rows(self, t_rel: np.ndarray, sub: list[MarbleEnv]) -> tuple[np.ndarray, list[Any]]:
        """The members' set-point rows at their ``t_rel`` (s): ``(m, n, 3)`` (x_d, v_d, a_d
        per controlled marble) and each one's list of them (its ``_rows``); computed once per
        distinct time when the members' trajectories are one."""
        m = len(sub)
        t_l = t_rel.tolist()
        if self._shared_traj and (t_rel == t_rel[0]).all():  # the usual tick: once for all
            r = [tr(t_l[0]) for tr in sub[0]._scenario.trajectories]
            one = np.array(list(chain.from_iterable(r)), float).reshape(1, -1, 3)
            return np.repeat(one, m, axis=0), [r] * m
        out: list[Any] = []
        if not self._shared_traj:
            for e, t in zip(sub, t_l, strict=True):
                out.append([tr(t) for tr in e._scenario.trajectories])
        else:
            cache: dict[float, list[Any]] = {}
            trajs = sub[0]._scenario.trajectories
            for t in t_l:
                rt = cache.get(t)
                if rt is None:
                    rt = cache[t] = [tr(t) for tr in trajs]
                out.append(rt)
        return _stacked(list(chain.from_iterable(out)), m).reshape(m, -1, 3), out

    def _own(self, i: int) -> None:
        """Sub-environment ``i``'s last command made its own (an :class:`ActuatorCommand`, as
        its single step keeps it) before it steps alone (the hold / safe-command path)."""
        if self._held[i]:
            ha = self._held_ang
            ang = () if ha is None else tuple(ha[i].tolist())
            self._envs[i]._last_cmd = ActuatorCommand(float(self._held_a[i]), ang)
            self._held[i] = False

    def _reset_many(self, idx: list[int]) -> tuple[np.ndarray, dict[str, Any]]:
        """Autoreset sub-environments ``idx`` (their generators go on): each one's
        ``MarbleEnv._begin``, then their first observations at once (:meth:`_first_many`;
        else each one's own ``_first``). Returns their observations ``(len(idx), ...)`` and
        infos in the vector form (:func:`info_row` gives each one's)."""
        envs = self._envs
        begun: list[MarbleEnv] = []
        try:
            for i in idx:
                e = envs[i]
                e._begin(None, None)
                begun.append(e)
                self._held[i] = False
                self._pull(i, observed=False)
                self._batch.worlds[i] = e._plant
            self._map_cache.clear()
            self._new_members()
            first = self._first_many(idx)
            if first is None:  # each one's own first observation
                items = []
                for j, i in enumerate(idx):
                    o, info = envs[i]._first()
                    self._pull(i)
                    items.append((j, info, o))
                obs = np.stack([o for _, _, o in items])
                return obs, _merge([(j, info) for j, info, _ in items], len(idx))
        except BaseException:  # as each one's reset: stopped, the next world a fresh one
            for e in begun:
                e._failed()
            self._donev = np.array([e._done for e in envs], bool)
            raise
        return first

    def _new_members(self) -> None:
        """What the batched step may take for the members' worlds and trajectories now: the
        measurement read for all at once (one marble, the plain camera model), the set-points
        computed once per time (the members' trajectories equal)."""
        from sandbox.world.camera import CameraModel

        envs = self._envs
        worlds: list[Any] = [e._plant for e in envs]  # SimBackend: each a World
        self._plain = not self._task_logic and all(
            w is not None and type(w.camera) is CameraModel for w in worlds)
        self._one_marble = self._plain and all(len(w.bodies.marbles) == 1 for w in worlds)
        tr0 = envs[0]._scenario.trajectories if envs[0]._scenario is not None else None
        self._shared_traj = all(e._scenario is not None and e._scenario.trajectories == tr0
                                for e in envs)

    def render(self) -> tuple[Any, ...] | None:
        """Each sub-environment's ``render()`` (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            return None
        return tuple(env.render() for env in self.envs)

    def close_extras(self, **kwargs: Any) -> None:
        for env in self._envs:
            env.close()

    # ------------------------------------------------------------------ internals
    def _check(self, actions: Any) -> np.ndarray:
        """Actions as a float array ``(num_envs, n_action)``; ParameterError (a ValueError)
        naming the sub-environment whose action is out of the box, before anything moves."""
        try:
            a = np.asarray(actions, dtype=float)
        except (TypeError, ValueError):
            raise ParameterError("actions", actions, "1",
                                 f"an array of shape ({self.num_envs}, {self._n_action})") from None
        if a.shape != (self.num_envs, self._n_action):
            raise ParameterError("actions shape", a.shape, "",
                                 f"({self.num_envs}, {self._n_action})")
        if not ((a >= -1.0) & (a <= 1.0)).all():  # NaN fails too; a resetting env's is ignored
            bad = ~self._autoreset & ~np.all((a >= -1.0) & (a <= 1.0), axis=1)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                self._envs[i].decoder.check(a[i], f"actions[{i}]")  # raises with the message
        return a

    def _commands(self, fast: list[int], acts: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray] | None:
        """Setup 1's map, or the two-marble map (the paper's model), for the ``fast`` members
        at once (force mode): the coil currents (len(fast),), the two magnets' angles
        (len(fast), 2) or None (Setup 1) and the saturation flags (len(fast),); else None
        (each member's own map)."""
        if not fast or not self._force or self._task_logic:
            return None
        envs = self._envs
        key = tuple(fast)
        if key not in self._map_cache:  # the members' maps as one (the same arithmetic)
            maps = [envs[i]._scenario.actuation_map for i in fast]
            stacked_map: Any = None
            if all(type(m) is Setup1Map and m.model != "vector" for m in maps):
                stacked_map = Setup1Map.stack(maps)
            elif (all(type(m) is TwoMarbleMap and m.model == "paper" for m in maps)
                  and all(envs[i].n_controlled == 2 for i in fast)):
                stacked_map = TwoMarbleMap.stack(maps)  # its command is command_batch's
            self._map_cache[key] = stacked_map
        stacked = self._map_cache[key]
        if stacked is None:
            return None
        ix: Any = slice(None) if len(fast) == self.num_envs else fast  # (every copy: views)
        if type(stacked) is TwoMarbleMap:
            # a * force_scale_n as MarbleEnv._act makes it, member by member (same bits);
            # solve_paper's command_batch on (2 N,) entries, member i's marbles at 2i, 2i+1
            f = (acts[ix] * self._scale[ix]).reshape(-1)  # the same products
            x = self._xv[ix].reshape(-1).copy()
            cur, ang, sat, _force, _code = stacked.command_batch(f, x)
            return np.asarray(cur, float), ang, sat
        # a * force_scale_n as MarbleEnv._act makes it, member by member (same bits)
        f = acts[ix, 0] * self._scale[ix, 0]
        cur, sat, _force, _code = stacked.command_many(f, self._xv[ix, 0].copy())
        return cur, None, sat


def _stacked(rows: Sequence[Sequence[Any]], m: int) -> np.ndarray:
    """``np.array(rows, float)`` of ``rows``, equal-length sequences of numbers, as ``(m,
    -1)``: made from the one flat list (numpy's shape discovery of nested lists costs about
    as much again; the same values)."""
    return np.array(list(chain.from_iterable(rows)), float).reshape(m, -1)


def merge_infos(infos: Sequence[dict[str, Any]], n: int) -> dict[str, Any]:
    """The sub-environments' infos as one vector info: what ``VectorEnv._add_info`` makes
    env by env (each key an array over the envs, ``_key`` the mask of the envs that have it,
    nested dicts merged alike; dtype from the first env that has the key), key by key."""
    return _merge(list(enumerate(infos)), n)


def _merge(items: list[tuple[int, dict[str, Any]]], n: int) -> dict[str, Any]:
    keys: dict[str, None] = {}
    for _, d in items:
        for k in d:
            keys.setdefault(k, None)
    out: dict[str, Any] = {}
    everyone = len(items) == n
    for key in keys:
        have = [(i, d[key]) for i, d in items if key in d]
        first = have[0][1]
        full = everyone and len(have) == n  # every env has it (the usual step): no scatter
        idx = None if full else [i for i, _ in have]
        arr: Any
        if key == "final_obs":  # as VectorEnv._add_info: an object array of observations
            arr = np.full(n, None, dtype=object)
            for i, v in have:
                arr[i] = v
        elif isinstance(first, dict):
            arr = _merge(have, n)
        elif type(first) in (int, float, bool) or isinstance(first, np.number):
            if full:
                arr = np.array([v for _, v in have], dtype=type(first))
            else:
                arr = np.zeros(n, dtype=type(first))
                arr[idx] = [v for _, v in have]
        elif isinstance(first, np.ndarray):
            if full and all(v.shape == first.shape for _, v in have):
                arr = np.array([v for _, v in have], dtype=first.dtype)
            else:
                arr = np.zeros((n, *first.shape), dtype=first.dtype)
                arr[[i for i, _ in have]] = [v for _, v in have]
        else:
            arr = np.full(n, None, dtype=object)
            for i, v in have:
                arr[i] = v
        if full:
            mask = np.ones(n, dtype=np.bool_)
        else:
            mask = np.zeros(n, dtype=np.bool_)
            mask[idx] = True
        out[key], out[f"_{key}"] = arr, mask
    return out


__all__ = ["MarbleVectorEnv", "merge_infos"]
