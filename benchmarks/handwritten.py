"""The hand-written reference: Setup 1 as a researcher without a sandbox would script it.

One marble on the channel axis, the ODE of Eq 1-3

``m x'' = F_m(x, I) - c x'``, ``F_m = (chi_eff V / mu0) J^T B`` (Eq 3, the full vector dipole
model of one magnet plus the uniform coil ``B = (0, 0, k I)``),

with the coil current as a third state (first-order lag ``L / R`` under the driver's slew
limit), integrated by :func:`scipy.integrate.solve_ivp` (RK45) from one control tick to the
next with the command held. The controller and the actuation map are the sandbox's own
objects (:func:`~sandbox.control.controller.gains_from_params`,
:func:`~sandbox.magnetics.actuation.build_actuation_map`), the camera delivers the position
one frame late and, for the like-for-like check, without noise or quantisation. Nothing of
``sandbox.world`` is used.

Examples
--------
>>> from sandbox.tasks import setup1
>>> from sandbox.params import override
>>> p = override(setup1.default_params(), {"task.duration_s": 0.2})
>>> t, x = run_handwritten(p)
>>> len(t), float(x[0])
(7, 0.0)
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from sandbox.control.controller import gains_from_params
from sandbox.control.trajectories import Sine
from sandbox.magnetics.actuation import build_actuation_map
from sandbox.physics import (
    MU0,
    drag_coefficient_n_s_per_m,
    sphere_radius_m,
)


def dipole_field_and_jacobian(r_m: np.ndarray, moment: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Field (3,) in T and Jacobian ``dB_a/dx_b`` (3, 3) in T/m of a point dipole at the origin."""
    d = float(np.linalg.norm(r_m))
    u = r_m / d
    mu = float(moment @ u)
    b = MU0 / (4.0 * math.pi * d**3) * (3.0 * u * mu - moment)
    jac = (
        3.0
        * MU0
        / (4.0 * math.pi * d**4)
        * (np.outer(moment, u) + np.outer(u, moment) + mu * (np.eye(3) - 5.0 * np.outer(u, u)))
    )
    return b, jac


def run_handwritten(
    params, rtol: float = 1e-8, atol: float = 1e-12
) -> tuple[np.ndarray, np.ndarray]:
    """Setup 1 closed loop; returns tick times (s) and the true x at each tick (m).

    ``params`` is a :class:`sandbox.params.Params` tree (the scenario's ``task`` block gives
    duration, amplitude, period and start position); the camera noise and pixel size are
    ignored (the script has a perfect camera, one frame late).
    """
    mk, co, mg, cam, task = params.marble, params.coil, params.magnets, params.camera, params.task
    volume = mk.volume_m3
    chi_eff = mk.chi_eff
    radius = sphere_radius_m(volume)
    mass = mk.density_kg_m3 * volume
    drag = drag_coefficient_n_s_per_m(mk.beta, radius, mk.viscosity_pa_s)  # Eq 2
    magnet = np.array([-mg.distance_m, 0.0, 0.0])
    moment = np.array([0.0, 0.0, mg.moment_a_m2])  # Setup 1: fixed at 0 deg (+z)
    k_coil = co.k_t_per_a
    tau = co.inductance_h / co.resistance_ohm
    slew = co.slew_a_per_s
    i_max = co.max_current_a

    def force_x(x: float, current: float) -> float:
        b, jac = dipole_field_and_jacobian(np.array([x, 0.0, 0.0]) - magnet, moment)
        b = b + np.array([0.0, 0.0, k_coil * current])
        return float(chi_eff * volume / MU0 * (jac.T @ b)[0])  # Eq 3

    def rhs(t: float, s: np.ndarray, i_cmd: float) -> list[float]:
        x, v, current = s
        di = (i_cmd - current) / tau if tau > 0 else 0.0
        di = min(max(di, -slew), slew)
        return [v, (force_x(x, current) - drag * v) / mass, di]  # Eq 1

    controller = gains_from_params(params, n=1)
    amap = build_actuation_map(params, 1)
    ref = Sine(task.amplitude_m, task.period_s)
    period = 1.0 / cam.fps
    n_ticks = int(round(task.duration_s / period))
    latency = int(cam.latency_frames)
    state = np.array([task.x0_m, 0.0, 0.0])
    frames = [task.x0_m] * (latency + 1)  # the pool is still before t = 0
    ts = np.arange(n_ticks + 1) * period
    xs = np.empty(n_ticks + 1)
    for k, t in enumerate(ts):
        xs[k] = state[0]
        frames.append(state[0])
        x_meas = np.array([frames[-1 - latency]])
        x_d, v_d, a_d = ref(t)
        f_des = controller.update(t, x_meas, [x_d], [v_d], [a_d])
        res = amap.command(f_des, x_meas)
        controller.saturation(f_des, res.force_n, res.saturated)
        i_cmd = min(max(res.command.coil_current_a, -i_max), i_max)
        if k == n_ticks:
            break
        if tau <= 0.0:  # an ideal current source: the current is the command
            state[2] = i_cmd
        sol = solve_ivp(
            rhs, (t, ts[k + 1]), state, method="RK45", rtol=rtol, atol=atol, args=(i_cmd,)
        )
        state = sol.y[:, -1]
    return ts, xs
