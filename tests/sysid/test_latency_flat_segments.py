"""Issue 27 item 6: the flat-latency warning when the residuals are correlated.

With enough segments the fit compares the best latency with the next-best segment by segment
(:func:`sandbox.sysid.fit.latency_rise_t`), since a rig's timing correlates the residuals and
makes the white likelihood-ratio statistic too large."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import t as student_t

from sandbox.params import override
from sandbox.sysid.fit import CHI2_95_1, fit_runs, latency_rise_t
from sandbox.sysid.replay import load_run
from sandbox.tasks import identify
from sandbox.tasks.runner import run_scenario

G, M = 8, 60  # segments, rows per segment


def _segments() -> list[np.ndarray]:
    return [np.arange(g * M, (g + 1) * M) for g in range(G)]


def test_segment_statistic_is_not_fooled_where_the_white_one_is():
    """The other latency fits better in half the segments and worse in the rest, by a lot:
    the sum of squares rises far beyond the white 95 % level (a 'determined' latency), while
    the segments' differences, mixed in sign, say it is not determined."""
    rng = np.random.default_rng(0)
    r_best = rng.standard_normal(G * M)
    scale = np.repeat(np.where(np.arange(G) % 2 == 0, 1.6, 0.75), M)
    r_other = r_best * scale
    s2 = float(np.mean(r_best**2))
    rise = (np.sum(r_other**2) - np.sum(r_best**2)) / s2
    assert rise > 10 * CHI2_95_1
    assert latency_rise_t(r_other, r_best, _segments()) < student_t.ppf(0.95, G - 1)


def test_segment_statistic_finds_a_latency_that_is_worse_everywhere():
    """A latency that leaves a small extra error in every segment is rejected (t far above
    the critical value), and the statistic is the closed form mean(d) / (sd(d) / sqrt(G))."""
    rng = np.random.default_rng(1)
    r_best = rng.standard_normal(G * M)
    r_other = r_best + 1.0
    d = np.array([np.sum(r_other[g] ** 2) - np.sum(r_best[g] ** 2) for g in _segments()])
    expect = d.mean() / (d.std(ddof=1) / np.sqrt(G))
    t = latency_rise_t(r_other, r_best, _segments())
    assert abs(t - expect) <= 1e-9 * abs(expect)
    assert t > 3 * student_t.ppf(0.95, G - 1)


def test_a_barely_moving_run_warns_through_the_segment_test(tmp_path):
    """The run of the white test (5 % of the design amplitudes, 8 s) cut into 1-s segments:
    the fit takes the segment route and still says the latency is not determined."""
    nom = override(identify.default_params(), {"task.setup": 1, "sim.seed": 2,
                   "camera.latency_frames": 1, "task.scale": 0.05, "task.duration_s": 8.0})
    run_scenario(identify, nom, tmp_path / "weak", plant=identify.make_world(nom), plots=False)
    run = load_run(tmp_path / "weak")
    res = fit_runs([run], run.params, ["marble.beta"], True, latency_range=(0, 3),
                   segment_s=1.0)
    flat = [w for w in res.warnings if w.startswith("latency profile is flat")]
    assert len(flat) == 1 and "segments the next-best latency" in flat[0], res.warnings


@pytest.mark.slow  # several seconds: handed out first (tests/conftest.py)
def test_a_half_frame_delay_is_not_called_flat(tmp_path):
    """A rig's delay falls between frames: 2 and 3 whole frames with their fitted fractions
    (+-0.75) both reach the same 2.5-frame delay at equal cost. That is not a flat profile
    (a delay a frame away, 1.5 or 3.5 frames, fits far worse); the fit used to say it was on
    4 of 5 kept emulator logs. The log's measurements are mixed over two ticks (0.7 and 0.3: about
    a 2.3-frame delay of a 2-frame run)."""
    import dataclasses

    nom = override(identify.default_params(), {"task.setup": 1, "sim.seed": 3,
                   "camera.latency_frames": 2, "task.duration_s": 16.0})
    run_scenario(identify, nom, tmp_path / "r", plant=identify.make_world(nom), plots=False)
    run = load_run(tmp_path / "r")
    x = run.x_meas_m.copy()
    x[1:] = 0.7 * run.x_meas_m[1:] + 0.3 * run.x_meas_m[:-1]
    run = dataclasses.replace(run, x_meas_m=x)
    res = fit_runs([run], run.params, ["marble.beta"], True, latency_range=(1, 4),
                   fractional_latency=True)
    assert 2.0 < res.latency_frames + res.latency_fraction < 3.0
    assert not [w for w in res.warnings if w.startswith("latency profile is flat")], res.warnings
