"""The fit's intervals when the residuals are not white (a rig's timing jitter, issue 27 item 6)."""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import t as student_t

from sandbox.sysid.fit import Z95, segment_sandwich

G, N = 8, 40  # segments, ticks per segment (small: the Monte Carlo runs in a second)


def _coverage(rho: float, draws: int = 300) -> tuple[float, float, float]:
    """Monte Carlo of a shooting-like least-squares problem: per segment a free offset and
    slope (its state), one shared parameter whose regressor varies slowly along the segment,
    residuals AR(1) with coefficient ``rho`` per tick plus white noise. Returns the coverage
    of the white-noise and of the sandwich 95 % intervals, and the ratio of their widths."""
    rng = np.random.default_rng(7)
    t = np.arange(N) / N
    n = G * N
    J = np.zeros((n, 1 + 2 * G))
    for g in range(G):
        rows = slice(g * N, (g + 1) * N)
        J[rows, 0] = np.sin(2 * math.pi * (t * 1.3 + 0.37 * g))  # the shared parameter
        J[rows, 1 + 2 * g] = 1.0
        J[rows, 2 + 2 * g] = t
    segments = [np.arange(g * N, (g + 1) * N) for g in range(G)]
    q = float(student_t.ppf(0.975, G - 1))
    pinv = np.linalg.pinv(J)
    bread00 = float(np.linalg.pinv(J.T @ J)[0, 0])
    hit_w = hit_s = 0
    ratio = []
    for _ in range(draws):
        e = np.empty(n)
        for g in range(G):
            a = rng.normal(size=N)
            x = 0.0
            for k in range(N):  # AR(1) along the segment, unit variance
                x = rho * x + math.sqrt(1 - rho * rho) * a[k]
                e[g * N + k] = x
        e = 0.5 * rng.normal(size=n) + e
        z = pinv @ e  # least squares; the truth is 0
        r = e - J @ z
        s2 = float(r @ r) / (n - J.shape[1])
        se_w = math.sqrt(s2 * bread00)
        se_s = math.sqrt(segment_sandwich(J, r, segments)[0, 0])
        hit_w += abs(z[0]) <= Z95 * se_w
        hit_s += abs(z[0]) <= q * se_s
        ratio.append(q * se_s / (Z95 * se_w))
    return hit_w / draws, hit_s / draws, float(np.median(ratio))


def test_white_residuals_keep_the_sandwich_near_the_white_noise_interval():
    cov_w, cov_s, ratio = _coverage(0.0)
    assert cov_w > 0.9 and cov_s > 0.9
    assert 0.9 < ratio < 1.5  # honest without being much wider (t(9) is 2.26 against 1.96)


def test_correlated_residuals_the_sandwich_covers_where_the_white_noise_interval_does_not():
    cov_w, cov_s, ratio = _coverage(0.8)
    assert cov_w < 0.8  # the white-noise interval, s^2 (J^T J)^-1, is overconfident
    assert cov_s >= 0.9
    assert ratio > 1.5
