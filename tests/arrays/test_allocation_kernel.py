"""Issue 25: the array allocator's tick kernel (``_alloc_tick``) compiled by numba gives the
bits of its Python source, member by member: an ensemble's ``StackedArrayMap.command_batch``
(10 members, the compiled path) against each member's own ``ArrayMap.command`` (one member,
the Python source), over ticks that saturate, fail (a NaN force) and move the warm start.
Skipped without numba (``pip install 'fm-sandbox[fast]'``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sandbox import jit
from sandbox.arrays.allocation import ArrayMap, array_map_for
from sandbox.params import override
from sandbox.tasks import get

pytestmark = pytest.mark.skipif(jit._load() is None, reason=jit.status() or "numba missing")

N = 10  # >= jit.THRESHOLD: the stack takes the compiled kernel


def _maps():
    m = get("three-marbles")
    base = m.default_params()
    lay = m.layout_of(base)
    ps = [override(base, {"marble.volume_m3": 5e-9 * (1 + 0.04 * i)}) for i in range(N)]
    # member 4 on the linear law (the kernel's other branch), the rest Langevin
    return [array_map_for(lay, p, **({"law": None} if i == 4 else {})) for i, p in enumerate(ps)]


# both on one worker: the first compiles the allocator kernel (about 17 s of CPU, cold), the
# second loads it from numba's cache
@pytest.mark.xdist_group("allocator_kernel")
def test_compiled_stack_is_each_members_python_command_bit_for_bit():
    solo, stack = _maps(), ArrayMap.stack(_maps())
    assert jit.path(N) == "numba"
    rng = np.random.default_rng(3)
    x = np.tile([-0.04, 0.0, 0.04], (N, 1))
    seen = set()
    for t in range(25):
        x = x + rng.normal(0.0, 7e-4, x.shape)
        f = rng.normal(0.0, 3e-8, x.shape)
        f[2] *= 400.0  # member 2 wants far more than the array gives: saturated
        if t == 6:
            f[7, 1] = math.nan  # member 7 fails this tick (and goes on from its warm start)
        cur, ang, sat, force, reason = stack.command_batch(f.ravel(), x.ravel())
        for i in range(N):
            r = solo[i].command(f[i], x[i])
            assert r.command.coil_current_a == cur[i]
            assert list(r.command.magnet_angles_deg) == ang[i].tolist()
            assert r.saturated == bool(sat[i])
            assert np.array_equal(r.force_n, force[3 * i:3 * i + 3], equal_nan=True)
            assert stack.reasons[reason[i]] == r.reason
            seen.add(r.reason)
    assert {"", "nonfinite"} <= seen and seen & {"slew", "angle_limit", "angle_limit+slew"}
