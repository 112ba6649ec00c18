"""The batched vector env's array-first step (sandbox.gym.vector._step_many): the single
environment's own functions on (N, ...) arrays, so each copy is bit for bit its single env;
TwoMarbles batched too (its worlds step each on its own); infos are SyncVectorEnv's."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from test_vector import _same_info, batched, same_step, singles_next_step  # noqa: E402  (tests/gym on sys.path)

import sandbox.gym  # noqa: E402,F401
from sandbox.gym.env import MarbleEnv, step_outcome  # noqa: E402
from sandbox.gym.vector import MarbleVectorEnv  # noqa: E402


@pytest.mark.parametrize("kw", [{}, {"action_mode": "actuators", "energy_weight": 2.0,
                                     "action_change_weight": 0.5}])
def test_two_marbles_sub_envs_are_the_single_env_through_autoresets(kw):
    n, steps = 3, 20
    kw = {"duration_s": 0.25, **kw}  # 8-step episodes: two autoresets
    env_id = "fm_sandbox/TwoMarbles-v0"
    dim = gym.make(env_id, **kw).action_space.shape[0]
    acts = np.random.default_rng(2).uniform(-1, 1, (steps, n, dim)).astype(np.float32)
    o1, r1, d1 = batched(env_id, n, 11, acts, **kw)
    o2, r2, d2 = singles_next_step(env_id, n, 11, acts, **kw)
    assert o1.dtype == o2.dtype and np.array_equal(o1, o2)
    assert np.array_equal(r1, r2) and np.array_equal(d1, d2)
    assert d1[:, :, 1].sum() >= 2 * n  # every copy truncated twice


@pytest.mark.parametrize("env_id,kw", [
    ("fm_sandbox/TwoMarbles-v0", {"duration_s": 0.2}),
    # dropped frames: a member steps alone on the hold path, its held batched command the
    # angles' too (MarbleVectorEnv._own)
    ("fm_sandbox/TwoMarbles-v0", {"duration_s": 0.2,
                                  "overrides": {"camera.model": "rendered",
                                                "camera.drop_prob": 0.3,
                                                "camera.image_width_px": 128,
                                                "camera.image_height_px": 16}}),
    # 70 mm from the set-point: the error clipped in the obs
    ("fm_sandbox/Setup1-v0", {"duration_s": 0.3, "overrides": {"task.x0_m": 0.07}}),
])
def test_infos_are_sync_vector_envs_also_out_of_step(env_id, kw):
    n = 3
    v = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kw)
    s = gym.make_vec(env_id, num_envs=n, vectorization_mode="sync", **kw)
    assert isinstance(v, MarbleVectorEnv)
    _same_info(v.reset(seed=2)[1], s.reset(seed=2)[1])
    dim = v.single_action_space.shape[0]
    acts = np.linspace(-1, 1, 14 * n * dim, dtype=np.float32).reshape(14, n, dim)
    acts[:, 0] = 1.0
    clipped, ended = False, np.zeros(n, bool)
    for a in acts:
        r1 = same_step(v, s, a)
        clipped |= any(r1[4]["obs_clipped"])
        ended |= r1[2] | r1[3]
    assert ended.all()
    if env_id.endswith("Setup1-v0"):
        assert clipped  # a clipped entry went through the batched path
    v.close()
    s.close()


@pytest.mark.parametrize("scenario,dim", [("setup1", 1), ("two-marbles", 2)])
def test_the_batched_step_observes_the_members_at_once(monkeypatch, scenario, dim):
    calls = []
    orig = MarbleEnv._observe

    def spy(self, advance=True):
        calls.append(advance)
        return orig(self, advance)

    monkeypatch.setattr(MarbleEnv, "_observe", spy)
    v = MarbleVectorEnv(scenario, num_envs=4, duration_s=0.1)  # 3-step episodes
    v.reset(seed=0)
    calls.clear()
    for _ in range(9):  # two autoresets of every copy
        v.step(np.zeros((4, dim), np.float32))
    # no member's own measurement, observation, reward or info, nor first observation
    assert calls == []
    v.close()


_STATE = ("_k", "_t0", "_energy0", "_last_action_l", "_prev_action_l", "_missing", "_t_rel",
          "_x_all", "_x", "_x_hold", "_valid", "_rows", "_raw_events", "_events",
          "_obs_clipped", "skipped_ticks", "_done")


@pytest.mark.parametrize("scenario,kw", [
    ("setup1", {"duration_s": 0.3}),
    ("two-marbles", {"duration_s": 0.3, "action_mode": "actuators"}),
    # dropped frames: members stepping alone between batched steps
    ("setup1", {"duration_s": 0.3, "overrides": {
        "camera.model": "rendered", "camera.drop_prob": 0.3, "camera.image_width_px": 128,
        "camera.image_height_px": 16}}),
])
def test_each_members_own_state_read_is_its_single_envs(scenario, kw):
    """The vector env keeps its copies' episode state in arrays over copies; a member read
    (``envs``) has its single env's attributes, bit for bit, at every step and through
    autoresets (the last command too where the batch holds it)."""
    n = 3
    v = MarbleVectorEnv(scenario, num_envs=n, **kw)
    singles = [MarbleEnv(scenario, **kw) for _ in range(n)]
    v.reset(seed=4)
    for i, e in enumerate(singles):
        e.reset(seed=4 + i)
    dim = v.single_action_space.shape[0]
    acts = np.random.default_rng(3).uniform(-1, 1, (22, n, dim)).astype(np.float32)
    done = [False] * n
    for k, a in enumerate(acts):
        v.step(a)
        for i, e in enumerate(singles):
            if done[i]:
                e.reset()
                done[i] = False
            else:
                done[i] = any(e.step(a[i])[2:4])
        for i, (mine, ref) in enumerate(zip(v.envs, singles, strict=True)):
            for name in _STATE:
                got, want = getattr(mine, name), getattr(ref, name)
                where = f"step {k} copy {i} {name}"
                if isinstance(want, np.ndarray):
                    assert got.dtype == want.dtype and got.tobytes() == want.tobytes(), where
                else:
                    assert type(got) is type(want) and got == want, where
            assert mine._last_cmd == ref._last_cmd, f"step {k} copy {i} _last_cmd"
    v.close()


def test_step_outcome_is_per_copy():
    """N copies in one call give what each gives alone (the single env is N = 1)."""
    rng = np.random.default_rng(0)
    n = 5
    x = rng.uniform(-0.09, 0.09, (n, 2))
    x[1, 0] = np.nan  # the rig lost a marble: the held x instead
    xd, held = rng.uniform(-0.05, 0.05, (n, 2)), rng.uniform(-0.05, 0.05, (n, 2))
    a, ap = rng.uniform(-1, 1, (n, 3)), rng.uniform(-1, 1, (n, 3))
    de = rng.uniform(0, 1, n)
    cap = np.array([False, False, True, False, False])
    stop = ["", "", "", "dispensed", ""]
    k = np.array([3, 10, 4, 5, 10])
    args = ((1.0, 2.0, 0.5), x, xd, held, a, ap, de, cap, stop, k, 10, 0.08)
    all_ = step_outcome(*args)
    for i in range(n):
        one = step_outcome(*(v[i : i + 1] if isinstance(v, np.ndarray) else
                             [v[i]] if isinstance(v, list) else v for v in args))
        for f in ("reward", "error_mm", "action_change", "terminated", "truncated"):
            a1, an = np.asarray(getattr(one, f)), np.asarray(getattr(all_, f))
            assert a1[0].tobytes() == an[i].tobytes(), (f, i)
        assert one.end[0] == all_.end[i]
    assert np.isfinite(all_.error_mm).all()  # copy 1's from its held x
    assert all_.end[2] == "captured" and all_.end[3] == "dispensed"
    assert [bool(v) for v in all_.truncated] == [e == "duration" for e in all_.end]


@pytest.mark.parametrize("kw", [
    {"overrides": {"task.x0_m": 0.07}},  # 70 mm from the set-point: the error entry clipped
    {"exit_margin_m": 0.0865},  # the exit 2 mm from the start: sub-env 0 terminates early
])
def test_eight_copies_take_the_compiled_kernels_with_the_same_bits(kw):
    """From sandbox.jit.THRESHOLD copies on, the kernels run compiled (numba, when it is
    installed): each copy still its single env."""
    from sandbox import jit

    n, steps = jit.THRESHOLD, 32
    kw = {"duration_s": 1.0, "randomize": {"marble.beta": (0.7, 1.5)},
          "action_change_weight": 0.3, **kw}
    acts = np.random.default_rng(4).uniform(-1, 1, (steps, n, 1)).astype(np.float32)
    acts[:, 0] = 1.0
    o1, r1, d1 = batched("fm_sandbox/Setup1-v0", n, 3, acts, **kw)
    o2, r2, d2 = singles_next_step("fm_sandbox/Setup1-v0", n, 3, acts, **kw)
    assert np.array_equal(o1, o2) and np.array_equal(r1, r2) and np.array_equal(d1, d2)
    if "overrides" in kw:
        assert (np.abs(o1) == 10.0).any()
    else:
        assert d1[:, 0, 0].any()


def test_two_marbles_touching_in_one_kernel_call_is_the_single_env(monkeypatch):
    """TwoMarbles' worlds go to the tick in one fm_run_many call, bonded or not (the kernel's
    step filters a bond's tension); the step in which the marbles touch stops a world's run,
    and it goes on alone (its bond made, World.advance_to): each copy is still bit for bit its
    single env."""
    from sandbox.ensemble import WorldBatch
    from sandbox.magnetics.model import build_field_model
    from sandbox.tasks import two_marbles
    from sandbox.world import World

    def make_world(params):  # the second FM 1 mm from the first: they touch within a second
        w = World(params, field_model=build_field_model(params, 3))
        w.add_ferrofluid_marble(0.03)
        w.add_ferrofluid_marble(0.03 - 2 * params.marble.radius_m - 2e-3)
        return w

    monkeypatch.setattr(two_marbles, "make_world", make_world)
    together = []
    orig = WorldBatch.advance_together

    def spy(self, idx, t_s):
        def bonded():
            return any(self.worlds[i].bonds.joints for i in idx)

        before = bonded()
        out = orig(self, idx, t_s)
        together.append((before, out is not None, bonded()))
        return out

    monkeypatch.setattr(WorldBatch, "advance_together", spy)
    env_id, n, kw = "fm_sandbox/TwoMarbles-v0", 3, {"duration_s": 0.5}
    acts = np.random.default_rng(5).uniform(-1, 1, (20, n, 2)).astype(np.float32)
    o1, r1, d1 = batched(env_id, n, 4, acts, **kw)
    o2, r2, d2 = singles_next_step(env_id, n, 4, acts, **kw)
    assert np.array_equal(o1, o2) and np.array_equal(r1, r2) and np.array_equal(d1, d2)
    # a run in one call stopped on the contact, its world went on alone and made its bond;
    # a bonded world runs in the one call too
    assert (False, True, True) in together
    assert any(ok for before, ok, _ in together if before)


def test_a_capture_mid_tick_is_the_single_envs_step():
    """Setup1 pushed into the left magnet: the kernel's run stops at the capture, and the copy
    still reaches the tick before it is observed (it was observed short of it before)."""
    env_id, n = "fm_sandbox/Setup1-v0", 3
    kw = {"duration_s": 3.0, "overrides": {"task.x0_m": -0.07}}
    acts = -np.ones((60, n, 1), np.float32)
    o1, r1, d1 = batched(env_id, n, 1, acts, **kw)
    o2, r2, d2 = singles_next_step(env_id, n, 1, acts, **kw)
    assert d1[:, :, 0].any()  # captured: terminated
    assert np.array_equal(o1, o2) and np.array_equal(r1, r2) and np.array_equal(d1, d2)


def test_the_total_energy_the_vector_env_reads_is_energy_js_total():
    """Actuators.total_energy_j (the vector env's per-tick read, and energy_j()'s "total") is
    the sum of energy_j()'s per-actuator entries bit for bit, with the magnets' energy in it
    (Setup 3 turns its magnets)."""
    from sandbox.magnetics.plant_io import ActuatorCommand
    from sandbox.tasks import setup3

    w = setup3.make_world(setup3.default_params())
    a = w.actuators
    for k in range(12):
        w.apply(ActuatorCommand(0.3 * (-1) ** k, tuple(40.0 + 9.0 * k + j for j in
                                                        range(a.n_magnets))))
        w.advance_to((k + 1) / 30.0)
        e = a.energy_j()
        parts = sum(v for key, v in e.items() if key != "total")  # coil, then the magnets
        assert np.float64(a.total_energy_j()).tobytes() == np.float64(parts).tobytes()
        assert e["total"] == a.total_energy_j()
    assert a.n_magnets >= 1 and all(e[f"magnet{j + 1}"] > 0.0 for j in range(a.n_magnets))
    assert e["coil"] > 0.0


def test_two_marble_worlds_stepped_together_are_each_world_alone():
    """WorldBatch.advance_together's bookkeeping after the one kernel call (the ensemble's
    _after_runs, several marbles a world: their clocks and camera frames, not each world's
    Stepper.after_kernel_run) leaves every world as World.advance_to alone does: the same
    clock, frames (ids, times, true positions, noise draws) and generator state."""
    import sandbox.ensemble as ens
    from sandbox.ensemble import WorldBatch
    from sandbox.magnetics.plant_io import ActuatorCommand
    from sandbox.params import override
    from sandbox.tasks import two_marbles

    def worlds():
        p = two_marbles.default_params()
        return [two_marbles.make_world(override(p, {"sim.seed": s})) for s in (3, 4, 5)]

    def state(w):
        st, cam = w.stepper, w.camera
        frames = [(f.index, f.t_s, f.ids, list(f.x_true_list_m), list(f.y_true_list_m),
                   None if f.noise is None else f.noise.tobytes()) for f in cam.frames]
        return (st.t, st.n_since, st.n_steps, st.frame_t, cam.next_index, frames,
                w.rng.bit_generator.state, [(m.s.x, m.s.y, m.s.vx, m.s.vy)
                                            for m in w.bodies.marbles])

    together, alone = worlds(), worlds()
    batch = WorldBatch(together)
    runs = []
    orig = ens._after_runs

    def spy(ws, res, xy=None):
        rest = orig(ws, res, xy)
        runs.append((len(ws), len(rest)))
        return rest

    ens._after_runs = spy
    try:
        for k in range(1, 40):
            cmd = ActuatorCommand(0.4 * np.sin(k / 5.0), (30.0 + k, 60.0 - k))
            for w in together + alone:
                w.apply(cmd)
            if batch.advance_together([0, 1, 2], k / 30.0) is None:
                assert not batch.advance([0, 1, 2], [k / 30.0] * 3)
            for w in alone:
                w.advance_to(k / 30.0)
            assert [state(w) for w in together] == [state(w) for w in alone]
    finally:
        ens._after_runs = orig
    assert (3, 0) in runs  # worlds of two marbles done in _after_runs' one pass
    assert all(len(w.bodies.marbles) == 2 for w in together)


@pytest.mark.parametrize("scenario", ["setup3", "two-marbles"])
def test_the_worlds_structs_read_in_one_call_are_each_worlds_own_reads(monkeypatch, scenario):
    """WorldBatch.marbles, energies and command_currents (batch.c: the structs of every world
    in one kernel call, the vector env's step) are each world's own reads and writes bit for
    bit: the marbles' x, y, vx, vy, radius, Actuators.total_energy_j (magnets' energies in it:
    Setup 3 and two-marbles turn theirs), and the clipped coil set-point; a world of another
    marble count, or a world without the compiled kernel, takes each world's own read."""
    from sandbox.ensemble import WorldBatch
    from sandbox.gym.env import true_states
    from sandbox.magnetics.plant_io import ActuatorCommand
    from sandbox.params import override
    from sandbox.tasks import get

    sc = get(scenario)
    ws = [sc.make_world(override(sc.default_params(), {"sim.seed": s})) for s in (1, 2, 3)]
    if ws[0].backend.lib is None:
        pytest.skip("no compiled kernel")
    b = WorldBatch(ws)
    nm, na = len(ws[0].bodies.marbles), ws[0].actuators.n_magnets
    for k in range(1, 9):
        for j, w in enumerate(ws):
            ang = tuple(30.0 + 7.0 * k + j if i == 0 else 60.0 for i in range(na))
            w.apply(ActuatorCommand(0.2 * (j + 1) * (-1) ** k, ang))
            w.advance_to(k / 30.0)
        pos = b.marbles([0, 1, 2], nm)
        assert pos is not None
        own = [(m.s.x, m.s.y, m.s.vx, m.s.vy, m.s.radius) for w in ws for m in w.bodies.marbles]
        assert pos.tobytes() == np.array(own, float).tobytes()
        ts1, ts2 = true_states(ws, pos), true_states(ws)
        assert ts1.keys() == ts2.keys()
        assert all(np.asarray(ts1[key]).tobytes() == np.asarray(ts2[key]).tobytes()
                   for key in ts1)
        e = b.energies([0, 1, 2])
        assert e.tobytes() == np.array([w.actuators.total_energy_j() for w in ws]).tobytes()
        assert b.marbles([0, 1, 2], nm + 1) is None  # not that many marbles: each its own
    assert all(e > 0.0)
    cur = np.array([0.5, -1e3, 1e3])  # clipped to each coil's limit, as Actuators.command
    assert b.command_currents([0, 1, 2], cur)
    for w, c in zip(ws, cur.tolist(), strict=True):
        a = w.actuators
        assert a.commanded_current_a == min(max(c, -a.max_current_a), a.max_current_a)
    before = ws[1].actuators.commanded_current_a
    assert b.command_currents([2, 0], np.array([0.25, -0.125]))  # a subset, in its order
    assert [w.actuators.commanded_current_a for w in ws] == [-0.125, before, 0.25]
    monkeypatch.setenv("FM_SANDBOX_KERNEL", "python")
    py = WorldBatch([sc.make_world(sc.default_params())])
    assert py.worlds[0].backend.lib is None
    assert py.marbles([0], nm) is None
    assert py.energies([0]).tolist() == [py.worlds[0].actuators.total_energy_j()]
