"""Issue 25: the Langevin susceptibility's Newton solve, read off its cycle when its iterates
repeat, gives the bits of the plain 60-iteration loop (kept here as the reference), in Python
(``fastfield.langevin_chi``) and in C (``magnetic.c`` ``fm_langevin_chis``: one field alone, or
several side by side as a world's marbles are solved)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from sandbox.magnetics.fastfield import NEWTON_MAX, langevin, langevin_chi


def reference_chi(b_t: float, chi0: float, sat_t: float, demag_c: float) -> tuple[float, int]:
    """The loop before issue 25 (every iteration run): chi and the iterations it took."""
    h = 3.0 * chi0 * b_t / sat_t
    lin = 1.0 + demag_c / 3.0
    if h <= 0.0:
        return chi0 / lin, 0
    x = h / lin
    n = 0
    for _ in range(NEWTON_MAX):
        lx, dl = langevin(x)
        dx = (x + demag_c * lx - h) / (1.0 + demag_c * dl)
        x = x - dx
        n += 1
        if not dx > 1e-15 * x and not dx < -1e-15 * x:
            break
    lx = langevin(x)[0]
    return 3.0 * chi0 * lx / h, n


def bits(v: float) -> bytes:
    return struct.pack("<d", v)


def cases() -> list[tuple[float, float, float, float]]:
    """Fields from 1e-7 T to 2 T (the series, the closed form, saturation) and many of
    0.1-3 mT (x near the series' 0.1, where L(x) cancels most and the iterates cycle most),
    for the default marble (chi0 1.5, 11 mT, demagnetisation) and others, without
    demagnetisation too."""
    rng = np.random.default_rng(25)
    out = []
    for chi0, sat in ((1.5, 0.011), (0.8, 0.02), (4.0, 0.011), (1.5 * 1.1, 0.011)):
        for c in (chi0, 0.0):
            b = np.concatenate([np.geomspace(1e-7, 2.0, 300), rng.uniform(1e-3, 0.1, 200),
                                rng.uniform(1e-4, 3e-3, 500)])
            out += [(float(v), chi0, sat, c) for v in b]
    out += [(0.0, 1.5, 0.011, 1.5), (1e-300, 1.5, 0.011, 1.5), (5e-324, 1.5, 0.011, 0.0)]
    return out


CASES = cases()
REF = [reference_chi(*a) for a in CASES]


def test_the_cases_include_cycling_iterates():
    # the shortcut is exercised: many cases ran all 60 iterations (their iterates cycle),
    # others stopped early, some after a long wander
    n = [k for _, k in REF]
    assert sum(k == NEWTON_MAX for k in n) > 100
    assert sum(0 < k < 5 for k in n) > 1000
    assert sum(10 < k < NEWTON_MAX for k in n) > 5


def test_python_gives_the_reference_bits():
    got = [bits(langevin_chi(*a)) for a in CASES]
    bad = [a for a, g, (r, _) in zip(CASES, got, REF, strict=True) if g != bits(r)]
    assert not bad, f"{len(bad)} differ, first {bad[:3]}"


def test_c_gives_the_reference_bits():
    from sandbox.world import kernel

    lib = kernel.load()
    if lib is None:
        pytest.skip(f"no C kernel: {kernel.status()['detail']}")
    got = [bits(susceptibilities(lib, [a[0]], *a[1:])[0]) for a in CASES]
    bad = [a for a, g, (r, _) in zip(CASES, got, REF, strict=True) if g != bits(r)]
    assert not bad, f"{len(bad)} differ, first {bad[:3]}"


def susceptibilities(lib, b, chi0, sat_t, demag_c):
    from sandbox.world.kernel import ffi

    out = ffi.new("double[]", len(b))
    lib.fm_susceptibilities(ffi.new("double[]", list(b)), len(b), chi0, sat_t, demag_c, out)
    return list(out)


def test_c_side_by_side_gives_each_fields_bits():
    # a world's marbles solved side by side (fm_force: up to FM_LANES at a time, then the
    # rest): each its own bits, whatever its neighbours do (one stops at once, at h = 0, or
    # after the series, another cycles for 60 iterations)
    from sandbox.world import kernel

    lib = kernel.load()
    if lib is None:
        pytest.skip(f"no C kernel: {kernel.status()['detail']}")
    rng = np.random.default_rng(7)
    sets: dict[tuple[float, ...], list[int]] = {}
    for j, a in enumerate(CASES):
        sets.setdefault(a[1:], []).append(j)
    bad = n = 0
    for law, idx in sets.items():
        idx = list(rng.permutation(idx))
        for size in (2, 3, 4, 5, 9):
            for i in range(0, len(idx), size):
                grp = idx[i:i + size]
                got = susceptibilities(lib, [CASES[j][0] for j in grp], *law)
                bad += sum(bits(g) != bits(REF[j][0]) for g, j in zip(got, grp, strict=True))
                n += len(grp)
    assert n == 5 * len(CASES)
    assert bad == 0


def test_reference_is_physical():
    # the reference itself: M -> Ms at large fields, chi -> chi_eff at small ones
    chi, _ = reference_chi(1.0, 1.5, 0.011, 1.5)
    assert 0.98 < chi * 1.0 / 0.011 < 1.0
    assert math.isclose(reference_chi(1e-7, 1.5, 0.011, 1.5)[0], 1.0, rel_tol=1e-9)
