"""A reset that renews the sub-environment's world (sandbox.world.snapshot.renew) gives the
bits a fresh world gives: observations, rewards, ends, infos and the trajectory after."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium", reason="gymnasium is not installed (extra 'gym')")

from sandbox.gym.env import MarbleEnv, SimBackend  # noqa: E402
from sandbox.gym.vector import MarbleVectorEnv  # noqa: E402

_SIM = SimBackend()


class _Fresh:
    """SimBackend's calls, not a SimBackend: a fresh world at every reset (the reference)."""

    stop_on_bad_action = False

    def __getattr__(self, name: str) -> Any:
        return getattr(_SIM, name)


def _same(a: Any, b: Any, where: str) -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, where
        if a.dtype == object:
            _same(a.tolist(), b.tolist(), where)
        else:
            assert a.tobytes() == b.tobytes(), where
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for k, (u, v) in enumerate(zip(a, b, strict=True)):
            _same(u, v, f"{where}[{k}]")
    elif isinstance(a, float):
        assert np.float64(a).tobytes() == np.float64(b).tobytes(), where
    else:
        assert a == b, where


def _episodes(env: MarbleEnv, seeds: list[int | None], acts: np.ndarray,
              fresh: bool = False) -> list[Any]:
    out: list[Any] = []
    k = 0
    for s in seeds:
        if fresh:  # the scenario built again too (the env keeps it without task logic)
            env._scenario = None
        out.append(env.reset(seed=s))
        done = False
        while not done:
            o, r, te, tr, info = env.step(acts[k % len(acts)])
            k += 1
            out.append((o, r, te, tr, info))
            done = te or tr
    return out


_ERRORS = {"actuators.noise_std_a": 0.01, "actuators.ripple_a": 0.02, "actuators.thermal": True,
           "actuators.dac_bits": 10, "drag.law": "schiller_naumann"}


@pytest.mark.parametrize("scenario,over,renewed", [
    ("setup1", {}, True),
    ("setup1", _ERRORS, True),  # the actuators' noise, ripple, heating; the drag law
    ("setup1", {"disturbance.force_std_n": 1e-6}, False),  # a marble's first draw at build
    ("two-marbles", {}, True),  # several shapes, numbered as a fresh space numbers them
])
def test_renewed_world_is_a_fresh_worlds_bits(scenario: str, over: dict[str, Any],
                                              renewed: bool) -> None:
    """Many resets (given seeds, repeated, and the generator going on), strong actions that
    drive the marble into the channel's ends and walls: the same bits as a fresh world each
    episode; setup1 renews its one world (not when building it draws from the generator),
    two-marbles builds fresh worlds."""
    kw = {"duration_s": 2.0, "overrides": over}
    env = MarbleEnv(scenario, **kw)
    ref = MarbleEnv(scenario, backend=_Fresh(), **kw)  # type: ignore[arg-type]
    rng = np.random.default_rng(5)
    dim = env.action_space.shape[0]  # type: ignore[index]
    acts = np.repeat(rng.choice([-1.0, 1.0, 0.3], (40, dim)), 4, axis=0).astype(np.float32)
    seeds: list[int | None] = [3, None, 3, 17, None, None, 0, 2**31]
    got, want = _episodes(env, seeds, acts), _episodes(ref, seeds, acts, fresh=True)
    assert len(got) == len(want)
    for k, (a, b) in enumerate(zip(got, want, strict=True)):
        _same(a, b, f"item {k}")
    assert (env._initial is not None) is renewed
    # the end of the last episode: the plants' own state, bit for bit
    _same(env._plant.true_x_m().tolist(), ref._plant.true_x_m().tolist(), "true x")
    assert env._plant.rng.bit_generator.state == ref._plant.rng.bit_generator.state


def test_renew_keeps_one_world_and_refuses_what_is_not_a_fresh_worlds() -> None:
    """setup1: the same world object episode after episode; an episode with parameter
    overrides, or drawn parameters, builds a fresh one (and is not kept for renewal)."""
    env = MarbleEnv("setup1", duration_s=0.5)
    env.reset(seed=1)
    w = env._plant
    env.step(np.ones(1, np.float32))
    env.reset(seed=2)
    assert env._plant is w
    env.reset(seed=2, options={"overrides": {"marble.chi": 1.0}})
    assert env._plant is not w and env._initial is None
    w2 = env._plant
    env.reset(seed=3)
    assert env._plant is not w2 and env._initial is not None
    r = MarbleEnv("setup1", duration_s=0.5, randomize={"marble.chi": (0.8, 1.2)})
    r.reset(seed=1)
    w3 = r._plant
    r.reset(seed=1)
    assert r._plant is not w3 and r._initial is None


class _FreshEnv(MarbleEnv):
    """A MarbleEnv that builds its world and scenario afresh every episode (the reference)."""

    def __init__(self, scenario: str, **kw: Any):
        super().__init__(scenario, backend=_Fresh(), **kw)  # type: ignore[arg-type]

    def reset(self, **kw: Any) -> Any:
        self._scenario = None
        return super().reset(**kw)


@pytest.mark.parametrize("scenario", ["setup1", "two-marbles"])
def test_the_batched_vector_env_renewing_is_sync_vector_env_of_fresh_worlds(
        scenario: str) -> None:
    """Autoresets (next step) of the batched vector env, its worlds renewed: every step's
    observations, rewards, ends and infos the bits of SyncVectorEnv's of fresh worlds."""
    n, kw = 3, {"duration_s": 0.4, "exit_margin_m": 0.08}  # short episodes, early exits
    v = MarbleVectorEnv(scenario, num_envs=n, **kw)
    s = gym.vector.SyncVectorEnv([lambda: _FreshEnv(scenario, **kw) for _ in range(n)])
    _same(v.reset(seed=7), s.reset(seed=7), "reset")
    worlds = [e._plant for e in v.envs]
    dim = v.single_action_space.shape[0]  # type: ignore[index]
    acts = np.linspace(-1, 1, 40 * n * dim, dtype=np.float32).reshape(40, n, dim)
    ends = 0
    for k, a in enumerate(acts):
        r1, r2 = v.step(a), s.step(a)
        _same(list(r1), list(r2), f"step {k}")
        ends += int((r1[2] | r1[3]).sum())
    assert ends >= 2 * n
    assert [e._plant for e in v.envs] == worlds  # renewed, not built again
    # every copy reset at once: their first observations measured together (no Measurement
    # made), the bits of SyncVectorEnv's resets
    for seeds in ([3, 3, 40], None, 11):
        _same(v.reset(seed=seeds), s.reset(seed=seeds), f"reset {seeds}")
        assert all(e._meas is None for e in v.envs)
        _same(list(v.step(acts[0])), list(s.step(acts[0])), f"after reset {seeds}")
    v.close()
    s.close()


@pytest.mark.parametrize("scenario", ["setup1", "two-marbles"])
def test_a_world_renewed_after_a_contact_steps_as_a_fresh_one(scenario: str) -> None:
    """A world whose episode ends with its marbles held against a magnet's housing (a
    contact solved on the last step: bias velocities left for the next step, arbiters
    cached) renewed by ``snapshot.renew``: its shapes numbered as a fresh world's, and the
    next 200 ticks with commands the bits of a fresh world's (true x, velocities, events)."""
    from sandbox.magnetics.plant_io import ActuatorCommand
    from sandbox.params import override
    from sandbox.tasks import get
    from sandbox.world import snapshot

    mod = get(scenario)
    params = override(mod.default_params(), {"sim.seed": 3})
    angles = (90.0, 90.0) if scenario == "two-marbles" else ()

    def run(w: Any, n: int) -> list[tuple[bytes, bytes, bytes, int]]:
        out = []
        for k in range(1, n):
            w.apply(ActuatorCommand(0.4 * float(np.sin(k / 7.0)), angles))
            w.advance_to(k / 30.0)
            st = w.bodies.state()
            out.append((st["x_m"].tobytes(), st["vx_m_s"].tobytes(), st["vy_m_s"].tobytes(),
                        len(w.event_log.log)))
        return out

    fresh = mod.make_world(params)
    want_numbers = snapshot.shape_numbers(fresh)
    want = run(fresh, 200)
    w = mod.make_world(params)
    snap = snapshot.initial_state(w)
    assert snap is not None and snap["shape_numbers"] == want_numbers
    for k in range(1, 400):  # no command: the marbles drift onto the magnets and stay
        w.advance_to(k / 30.0)
    assert any(e.kind == "captured" for e in w.event_log.log)
    bias = snapshot._body_bias(w)
    assert bias is not None and any(b.v_bias.x != 0.0 for b in bias)
    for _ in range(2):  # renewed twice: the numbers a fresh space's each time
        assert snapshot.renew(w, snap, params)
        assert snapshot.shape_numbers(w) == want_numbers
        assert [type(s).__name__ for s in w.bodies.space.shapes] == [
            type(s).__name__ for s in fresh.bodies.space.shapes]
        assert run(w, 200) == want


def test_with_seed_is_override_of_the_seed() -> None:
    """A reset's plant parameters (``with_seed``) are ``override``'s for ``sim.seed``: equal
    trees, the seed an int as given (above 2**53 too), a bad seed refused alike."""
    from sandbox.gym.env import with_seed
    from sandbox.params import override
    from sandbox.tasks import get

    for name in ("setup1", "two-marbles", "carry"):
        p = override(get(name).default_params(), {"marble.beta": 1.25})
        for seed in (0, 7, 2**53 + 1, 2**63 - 2):
            got, want = with_seed(p, seed), override(p, {"sim.seed": seed})
            assert got == want and type(got.sim.seed) is int and got.sim.seed == seed
            assert got.marble is p.marble and got.forces == want.forces
    with pytest.raises(ValueError):
        override(p, {"sim.seed": -1})
    with pytest.raises(ValueError):
        with_seed(p, -1)


@pytest.mark.parametrize("mode", ["force", "actuators"])
def test_the_episode_after_a_capture_is_a_fresh_worlds(mode: str) -> None:
    """An episode that ends captured (the marble held against the magnet's housing: a
    contact solved on its last step), then a reset that renews the world: the next episode's
    observations and rewards are a fresh world's (on main before this test they differed
    from the next episode's first steps: the bias velocity the contact left)."""
    kw = {"duration_s": 6.0, "action_mode": mode}
    env = MarbleEnv("setup1", **kw)
    ref = MarbleEnv("setup1", backend=_Fresh(), **kw)  # type: ignore[arg-type]
    push, calm = np.full(1, -1.0, np.float32), np.full(1, 0.2, np.float32)
    for e in (env, ref):
        e.reset(seed=1)
        while True:
            *_, te, tr, info = e.step(push)
            if te or tr:
                break
        assert info["end"] == "captured"
    ref._scenario = None
    got, want = [env.reset(seed=2)], [ref.reset(seed=2)]
    for _ in range(40):
        got.append(env.step(calm))
        want.append(ref.step(calm))
    _same(got, want, "after the capture")
    assert env._initial is not None  # renewed, not built again
