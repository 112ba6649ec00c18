"""``metrics.percentiles`` against numpy's own ``np.percentile`` (the oracle), bit for bit."""

from __future__ import annotations

import numpy as np

from sandbox.control.metrics import percentiles


def test_percentiles_are_numpys_bit_for_bit():
    rng = np.random.default_rng(7)
    ps = (0.0, 2.0, 25.0, 50.0, 97.5, 98.0, 100.0)
    for n in [*range(1, 40), 1501, 3001]:
        for kind in ("normal", "ties", "zeros"):
            if kind == "normal":
                v = rng.normal(0.0, 1.5, (n, 3))
            elif kind == "ties":  # saturated actuators: many equal values
                v = np.round(rng.uniform(-2, 2, (n, 3)), 1)
            else:  # signed zeros and a step
                v = np.where(rng.uniform(size=(n, 3)) < 0.5, -0.0, 0.0) + (
                    rng.uniform(size=(n, 3)) < 0.1) * 1.25
            ref = np.percentile(v, ps, axis=0)
            got = percentiles(v, ps)
            for k, p in enumerate(ps):
                assert np.array_equal(got[k], ref[k]), (n, kind, p)
                assert np.asarray(got[k]).tobytes() == np.asarray(ref[k]).tobytes(), (n, kind, p)
                for j in range(3):  # the 1-D form, as actuator_ranges calls it
                    one = percentiles(v[:, j], (p,))[0]
                    assert float(one) == float(np.percentile(v[:, j], p)), (n, kind, p)


def test_a_wrong_interpolation_is_caught():
    """The oracle sees the difference between numpy's interpolation and (n - 1) q rounded."""
    v = np.arange(10.0) ** 2
    assert percentiles(v, (55.0,))[0] == np.percentile(v, 55.0) != v[round(9 * 0.55)]
