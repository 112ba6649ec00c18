"""The plain scalar reference: Setup 1 as a researcher would script it to be quick.

One marble on the channel axis, ``m x'' = F(x, I) - c x'`` with the on-axis force in closed
form (the paper's Eq 8 with the magnet's axial field, ``F = 3 chi_eff V |m| (k I - mu0 |m| /
(4 pi r^3)) / (4 pi r^4)`` pushing away from the magnet), no coil lag (the current is the
command), a PI + feed-forward controller at 30 Hz (Eq 14, integral clamp, current clipped),
zero-order hold and :func:`scipy.integrate.solve_ivp` (RK45) from tick to tick, the position
seen one frame late, no camera noise. Plain Python floats; nothing of ``sandbox`` is used
(the parameters are read from the tree only to run the same case).

Run alone: ``python benchmarks/plain.py [duration_s]`` prints its realtime factor (this is
the whole-process figure of ``python -m benchmarks``).

Examples
--------
>>> from sandbox.tasks import setup1
>>> from sandbox.params import override
>>> t, x = run_plain(override(setup1.default_params(), {"task.duration_s": 0.2}))
>>> len(t), x[0]
(7, 0.0)
"""

from __future__ import annotations

import math
import sys
import time

from scipy.integrate import solve_ivp

MU0 = 4e-7 * math.pi  # vacuum permeability, T m/A (the value sandbox.physics uses)


def run_plain(params=None, _params: dict[str, float] | None = None, **kw: float):
    """Setup 1 closed loop; tick times (s) and the true x at each tick (m), two lists.

    ``params`` (a :class:`sandbox.params.Params` tree, default setup1's) only supplies the
    numbers; keyword arguments override them (``duration_s``...).
    """
    c = dict(_params) if _params is not None else _constants(params)
    c.update(kw)
    chi, vol, mom = c["chi_eff"], c["volume_m3"], c["moment_a_m2"]
    xm, k, imax = c["magnet_x_m"], c["k_t_per_a"], c["max_current_a"]
    mass, drag = c["mass_kg"], c["drag_n_s_per_m"]
    kp, ki, ilim = c["kp"], c["ki"], c["integral_limit_n"]
    amp, per, dur = c["amplitude_m"], c["period_s"], c["duration_s"]
    a = 3.0 * chi * vol * mom / (4.0 * math.pi)
    b_pm0 = MU0 * mom / (4.0 * math.pi)

    def rhs(t: float, s, i: float) -> list[float]:
        x, v = s
        rs = x - xm
        r = abs(rs)
        f = a * (k * i - b_pm0 / r**3) / r**4
        if rs < 0.0:
            f = -f
        return [v, (f - drag * v) / mass]

    period = 1.0 / c["fps"]
    n = int(round(dur / period))
    w = 2.0 * math.pi / per
    x, v = c["x0_m"], 0.0
    seen = [x, x]  # one frame of latency; the pool is still before t = 0
    integ, t_prev = 0.0, None
    ts, xs = [], []
    for j in range(n + 1):
        t = j * period
        ts.append(t)
        xs.append(x)
        seen = [seen[1], x]
        e = seen[0] - amp * math.sin(w * t)
        if t_prev is not None:
            integ += e * (t - t_prev)
            integ = min(max(integ, -ilim / abs(ki)), ilim / abs(ki))
        t_prev = t
        f = (
            kp * e
            + ki * integ
            + drag * amp * w * math.cos(w * t)
            - mass * amp * w * w * math.sin(w * t)
        )
        rs = seen[0] - xm
        r = abs(rs)
        i = ((f if rs >= 0.0 else -f) * r**4 / a + b_pm0 / r**3) / k
        i = min(max(i, -imax), imax)
        if j == n:
            break
        sol = solve_ivp(
            rhs, (t, t + period), [x, v], method="RK45", rtol=1e-8, atol=1e-12, args=(i,)
        )
        x, v = float(sol.y[0, -1]), float(sol.y[1, -1])
    return ts, xs


def _constants(params) -> dict[str, float]:
    if params is None:
        from sandbox.tasks import setup1

        params = setup1.default_params()
    mk, co, ctl = params.marble, params.coil, params.control
    drag = mk.drag_n_s_per_m
    return dict(
        chi_eff=mk.chi_eff,
        volume_m3=mk.volume_m3,
        mass_kg=mk.mass_kg,
        drag_n_s_per_m=drag,
        moment_a_m2=params.magnets.moment_a_m2,
        magnet_x_m=-params.magnets.distance_m,
        k_t_per_a=co.k_t_per_a,
        max_current_a=co.max_current_a,
        kp=ctl.kp_per_c * drag,
        ki=ctl.ki_per_c * drag,
        integral_limit_n=ctl.integral_limit_n,
        amplitude_m=params.task.amplitude_m,
        period_s=params.task.period_s,
        duration_s=params.task.duration_s,
        x0_m=params.task.x0_m,
        fps=params.camera.fps,
    )


# setup1's defaults written out, so the script run alone imports scipy only (as a researcher's
# script would); tests/benchmarks checks they equal _constants(setup1.default_params())
SETUP1 = {
    "chi_eff": 1.0,
    "volume_m3": 1.4137166941154068e-08,
    "mass_kg": 1.6964600329384882e-05,
    "drag_n_s_per_m": 2.8274333882308137e-05,
    "moment_a_m2": 3.25,
    "magnet_x_m": -0.1,
    "k_t_per_a": 0.001817,
    "max_current_a": 2.0,
    "kp": -5.6548667764616275e-05,
    "ki": -2.8274333882308137e-05,
    "integral_limit_n": 1e-06,
    "amplitude_m": 0.03,
    "period_s": 50.0,
    "duration_s": 50.0,
    "x0_m": 0.0,
    "fps": 30.0,
}


def run_constants(c: dict[str, float]) -> tuple[list[float], list[float]]:
    """:func:`run_plain` on a dict of numbers (the keys of :data:`SETUP1`)."""
    return run_plain(_params=c)


if __name__ == "__main__":
    dur = float(sys.argv[1]) if len(sys.argv) > 1 else 50.0
    t0 = time.perf_counter()
    run_constants({**SETUP1, "duration_s": dur})
    print(f"realtime_factor {dur / (time.perf_counter() - t0):.2f}")
