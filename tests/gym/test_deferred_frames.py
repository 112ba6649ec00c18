"""The plain camera's frames kept as rows of one Exposures a kernel pass (the ensemble's
_after_runs) and made Frames only when read: every reader (a world's own measure on the hold
path, CameraModel.frames, snapshot, the batched measurement) sees what the eager Frames
(DEFER_FRAMES = False, each frame a Frame at once) give, bit for bit, and so does every
world's generator."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import sandbox.ensemble as ens  # noqa: E402
from sandbox.ensemble import WorldBatch  # noqa: E402
from sandbox.gym.vector import MarbleVectorEnv  # noqa: E402
from sandbox.magnetics.plant_io import ActuatorCommand  # noqa: E402
from sandbox.params import override  # noqa: E402
from sandbox.tasks import setup1, two_marbles  # noqa: E402
from sandbox.world import camera  # noqa: E402


def _frames(cam):
    return [(f.index, f.t_s, f.ids, list(f.x_true_list_m), list(f.y_true_list_m),
             None if f.noise is None else f.noise.tobytes(), f.sigma_m, f.pixel_m,
             f.x_m.tobytes(), f.y_m.tobytes()) for f in cam.frames]


def _world_state(w):
    st, cam = w.stepper, w.camera
    m = w.measure()
    return (st.t, st.n_since, st.n_steps, st.frame_t, cam.next_index, _frames(cam),
            m.t_s, m.x_m.tobytes(), m.y_m.tobytes(), w.rng.bit_generator.state)


def _run_vector(monkeypatch, defer, scenario, kw):
    """Nine 0.2-s episodes' worth of steps of three copies; copy 1 steps alone (the hold
    path: its own step and measure read its frames) at some steps, a copy's world read
    through ``envs`` (frames, measurement, snapshot, generator) at others."""
    monkeypatch.setattr(ens, "DEFER_FRAMES", defer)
    n = 3
    v = MarbleVectorEnv(scenario, num_envs=n, **kw)
    dim = v.single_action_space.shape[0]
    acts = np.random.default_rng(5).uniform(-1, 1, (20, n, dim)).astype(np.float32)
    out = [v.reset(seed=7)[0].tobytes()]
    rows = 0
    for k, a in enumerate(acts):
        if k in (3, 4, 11):  # mid-episode: copy 1 on the hold path, its frames read there
            v._validv[1] = False
        o, r, te, tr, info = v.step(a)
        out.append((k, o.tobytes(), r.tobytes(), te.tolist(), tr.tolist(),
                    info["true_state"]["x_m"].tobytes()))
        rows += sum(len(w.camera.due_rows) for w in v._batch.worlds)
        if k % 4 == 2:  # a world read through envs after batched steps
            w = v.envs[k % n]._plant
            out.append((k, _world_state(w), repr(w.snapshot()["camera"]["frames"])))
    out.append([_world_state(e._plant) for e in v.envs])
    v.close()
    return out, rows


@pytest.mark.parametrize("scenario,kw,fill", [
    ("setup1", {"duration_s": 0.2}, True),
    # without numpy's random_standard_normal_fill: each Generator's standard_normal
    ("setup1", {"duration_s": 0.2}, False),
    ("two-marbles", {"duration_s": 0.2, "action_mode": "actuators"}, True),
])
def test_vector_env_frames_made_when_read_are_the_eager_ones(monkeypatch, scenario, kw, fill):
    if not fill:
        monkeypatch.setattr(camera, "_FILL", None)
    else:
        assert camera._normal_fill() is not None  # (numpy's function is there)
    eager, rows0 = _run_vector(monkeypatch, False, scenario, kw)
    lazy, rows1 = _run_vector(monkeypatch, True, scenario, kw)
    assert rows0 == 0 and rows1 > 0  # the rows path was taken (and only when deferred)
    assert len(lazy) == len(eager)
    for a, b in zip(lazy, eager, strict=True):
        assert a == b


@pytest.mark.parametrize("module,latency", [(setup1, 1), (setup1, 2), (two_marbles, 0),
                                            (two_marbles, 2)])
def test_worlds_stepped_together_measure_and_read_their_frames_as_alone(module, latency):
    """WorldBatch.advance_together and its batched measurement (the Exposures rows read as
    they are), the frames read only every third tick (rows piling up and leaving the
    camera's deque): each world's measurement, frames, clock and generator are its own
    World.advance_to's and World.measure's, bit for bit."""
    p = override(module.default_params(), {"camera.latency_frames": latency})
    make = module.make_world

    def worlds():
        return [make(override(p, {"sim.seed": s})) for s in (3, 4, 5)]

    together, alone = worlds(), worlds()
    batch = WorldBatch(together)
    nm = len(together[0].bodies.marbles)
    hits = []
    orig = ens._delivered_rows

    def spy(ws, n):
        ex = orig(ws, n)
        hits.append(ex is not None)
        return ex

    ens._delivered_rows = spy
    try:
        for k in range(1, 25):
            cmd = ActuatorCommand(0.4 * np.sin(k / 5.0),
                                  () if nm == 1 else (30.0 + k, 60.0 - k))
            for w in together + alone:
                w.apply(cmd)
            if batch.advance_together([0, 1, 2], k / 30.0) is None:  # (the first tick)
                assert k == 1 and not batch.advance([0, 1, 2], [k / 30.0] * 3)
            for w in alone:
                w.advance_to(k / 30.0)
            x, seen = batch.measure([0, 1, 2], nm)
            assert seen.all()
            want = np.concatenate([w.measure().x_m for w in alone])
            assert x.tobytes() == want.tobytes()
            x2, _, y = ens._frames_xy(together, nm, False, True)  # the ensemble's x and y
            want_y = np.concatenate([w.measure().y_m for w in alone])
            assert x2.tobytes() == want.tobytes() and y.tobytes() == want_y.tobytes()
            if k % 3 == 0:
                assert [_world_state(w) for w in together] == [_world_state(w) for w in alone]
    finally:
        ens._delivered_rows = orig
    assert sum(hits) >= 4  # ticks between the reads: the rows read as they are
