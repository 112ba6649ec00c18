"""sandbox.ensemble.measure_frames, the one gathering of the worlds' delivered frames that
the ensemble (one marble) and the batched vector env (several) read: World.measure's bits,
and each caller's handling of a frame without a world's marbles."""

from __future__ import annotations

import numpy as np

from sandbox.ensemble import WorldBatch
from sandbox.params import override
from sandbox.tasks import setup1, two_marbles
from sandbox.tasks.base import magnets_world
from sandbox.world import World


def _world(seed: int, marbles: bool = True) -> World:
    p = override(setup1.default_params(), {"sim.seed": seed, "camera.noise_std_m": 2e-4})
    if marbles:
        return setup1.make_world(p)
    return magnets_world(p, 1)


def test_one_marble_is_world_measure_and_a_frame_without_the_marble_is_not_valid() -> None:
    """The ensemble's read (Ensemble._measure, through WorldBatch): each member's x the bits of
    its World.measure; a member whose delivered frame lacks its marble (the marble came after
    the frame) is NaN and not valid, the others untouched."""
    odd = _world(2, marbles=False)
    odd.advance_to(0.2)  # frames of no marble
    odd.add_ferrofluid_marble(0.0)
    ws = [_world(0), odd, _world(1)]
    for w in (ws[0], ws[2]):
        w.advance_to(0.2)
    b = WorldBatch(ws)
    x, valid = b._measure(np.array([0, 1, 2]))
    assert valid.tolist() == [True, False, True]
    assert np.isnan(x[1])
    for i in (0, 2):
        assert x[i].tobytes() == ws[i].measure().x_m[0].tobytes()
    got = b.measure([2, 1], fallback=True)  # the vector env's several-marble reading: none
    assert got is None
    x2, seen = b.measure([2, 1])  # (idx order)
    assert seen.tolist() == [True, False] and x2[0].tobytes() == x[2].tobytes()
    x3, valid3 = b._measure(np.array([2]))  # members not asked: NaN, not valid
    assert valid3.tolist() == [False, False, True] and np.isnan(x3[:2]).all()


def test_several_marbles_are_world_measure_or_the_callers_own_measure() -> None:
    """Two-marble worlds: the x of every marble the bits of World.measure's; a world whose
    frame lacks a marble (one added after it) makes the batch None with ``fallback`` (the
    vector env then measures each world itself), else that world alone not valid."""
    p = override(two_marbles.default_params(), {"camera.noise_std_m": 2e-4})
    ws = [two_marbles.make_world(override(p, {"sim.seed": s})) for s in range(3)]
    for w in ws:
        w.advance_to(0.1)
    b = WorldBatch(ws)
    x, seen = b.measure([0, 1, 2], 2, fallback=True)
    assert seen.all()
    want = np.concatenate([w.measure().x_m for w in ws])
    assert x.tobytes() == want.tobytes()
    ws[1].add_ferrofluid_marble(0.0)  # frames of two marbles, a world of three
    assert b.measure([0, 1, 2], 2, fallback=True) is None
    x, seen = b.measure([0, 1, 2], 2)
    assert seen.tolist() == [True, False, True]
    assert np.isnan(x[2:4]).all() and x[:2].tobytes() == want[:2].tobytes()
    ws[1].advance_to(0.3)  # now its frame is of its three marbles: not of two either
    assert len(ws[1].camera.frames[0].ids) == 3
    assert b.measure([0, 1, 2], 2, fallback=True) is None
    assert b.measure([0, 1, 2], 2)[1].tolist() == [True, False, True]
