"""The one definition of the marble's law against an oracle written here.

``sandbox.magnetics.fastfield.langevin_chi`` (Newton's method in the reduced variable, what
the world and ``magnetic.c`` run) is the only Langevin law in the package since issue 25
(the numpy bisection went). The oracle is that bisection, on the magnetisation itself:
``M = Ms L(3 chi0 (H0 - N M) / Ms)`` on ``[0, min(Ms, H0 / N)]``, in plain floats.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sandbox.magnetics.fastfield import langevin_chi
from sandbox.magnetics.force import MarbleMaterial, marble_force
from sandbox.physics import MU0

_SERIES = (1 / 3, -1 / 45, 2 / 945, -1 / 4725, 2 / 93555, -1382 / 638512875)


def _langevin(x: float) -> float:
    if abs(x) < 0.3:  # the closed form cancels (eps / x^2): the series, to 1e-15 here
        return sum(c * x ** (2 * k + 1) for k, c in enumerate(_SERIES))
    return 1.0 / math.tanh(x) - 1.0 / x


def _chi_by_bisection(b_t: float, chi0: float, sat_t: float, demag: bool) -> float:
    ms, h0 = sat_t / MU0, b_t / MU0
    nd = 1.0 / 3.0 if demag else 0.0
    lo, hi = 0.0, min(ms, h0 / nd) if nd else ms
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid - ms * _langevin(3.0 * chi0 * (h0 - nd * mid) / ms) < 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi) / h0


@pytest.mark.parametrize("chi0", [1.5, 4.0])
@pytest.mark.parametrize("demag", [True, False])
def test_langevin_chi_is_the_bisection_of_the_magnetisation(chi0: float, demag: bool) -> None:
    for b in np.geomspace(1e-6, 2.0, 60).tolist():
        want = _chi_by_bisection(b, chi0, 0.011, demag)
        got = langevin_chi(b, chi0, 0.011, chi0 if demag else 0.0)
        assert got == pytest.approx(want, rel=1e-10), b


def test_the_array_form_is_the_law_point_by_point() -> None:
    # F = chi V / mu0 J B with J = 1 and V = mu0: F = chi B, chi the secant susceptibility
    mat = MarbleMaterial(1.5, True, "langevin", 0.011)
    b = np.array([1e-5, 3e-3, 0.05])
    B = np.zeros((3, 3))
    B[:, 2] = b
    f = marble_force(B, np.broadcast_to(np.eye(3), (3, 3, 3)), np.full(3, MU0), mat)
    want = [_chi_by_bisection(v, 1.5, 0.011, True) * v for v in b.tolist()]
    np.testing.assert_allclose(f[:, 2], want, rtol=1e-10)
    assert np.all(f[:, :2] == 0.0)
