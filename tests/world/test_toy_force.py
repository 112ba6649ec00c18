"""A force registered from outside the package acts on the marbles (no sandbox file edited)."""

from __future__ import annotations

import math
import shutil
import sys
from pathlib import Path

import pytest

from sandbox.world.forces import registered

sys.path.insert(0, str(Path(__file__).with_name("toyforce_pkg")))
from toyforce import SpringToOrigin, toy_world  # noqa: E402

KERNELS = ("c", "python") if shutil.which("cc") else ("python",)


@pytest.mark.parametrize("kernel", KERNELS)
def test_toy_spring_pulls_the_marble_back_at_its_analytic_rate(kernel: str) -> None:
    spring = SpringToOrigin(k_n_per_m=2e-6)
    free = toy_world(kernel)
    free.advance_to(2.0)
    assert free.true_x_m()[0] == 0.01  # nothing acts without the spring
    with registered(spring):
        w = toy_world(kernel)
    w.advance_to(2.0)  # the world keeps its forces after the block
    # m x'' + c x' + k x = 0 from rest at x0 (overdamped: k < c^2 / 4m)
    st = w.state()
    c, m, k = w.params.marble.drag_n_s_per_m, float(st["mass_kg"][0]), spring.k_n_per_m
    root = math.sqrt(c * c - 4.0 * m * k)
    r1, r2 = (-c + root) / (2.0 * m), (-c - root) / (2.0 * m)
    expect = 0.01 * (r2 * math.exp(r1 * 2.0) - r1 * math.exp(r2 * 2.0)) / (r2 - r1)
    assert expect < 0.0095  # the spring moved it a visible amount
    assert w.true_x_m()[0] == pytest.approx(expect, rel=1e-5)
    f = w.forces()["spring_to_origin"]
    assert f[0, 0] < 0.0 and f[0, 1] == 0.0
    assert "spring_to_origin" not in toy_world(kernel).forces()  # unregistered again


def test_toy_force_same_bits_on_both_paths() -> None:
    if len(KERNELS) < 2:
        pytest.skip("no C compiler")
    xs = []
    with registered(SpringToOrigin()):
        for kernel in KERNELS:
            w = toy_world(kernel)
            w.advance_to(1.0)
            xs.append((w.true_x_m()[0], w.state()["vx_m_s"][0]))
    assert xs[0] == xs[1]
