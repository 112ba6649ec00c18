"""Fast replay of a logged run through the plant model, for system identification.

What is replayed
----------------
A run's ``log.csv`` holds, per control tick ``t_k``, the *applied* actuator values at the
tick's start (``act_*``), the commands sent then (``cmd_*``) and the measured position
(``x0_meas_m``). Inside a tick the actuators move towards the command with the world's own
dynamics (:class:`sandbox.world.actuators.Actuators`: the coil's L/R lag and slew limit, the
servo rate), re-anchored at every tick to the logged actual values. The marble then obeys the
world's integration (``sandbox/world/world.py``, Integration): per physics step ``sim.dt_s``,
the force at the predicted mid-step position, exact exponential drag over the step.

Why not step the world (pymunk)
-------------------------------
A fit integrates the run hundreds of times, for many parameter values and segments at once.
This module integrates the marble's ODE along the channel axis, vectorised over segments and
parameter variants. The force is the world's: :func:`sandbox.magnetics.force.marble_force`
on the fields of :func:`sandbox.magnetics.fields.dipole_field_and_gradient`. Eq 3 is bilinear
in the sources, ``F = (chi_eff V / mu0) J B`` with ``B = sum_p a_p B_p`` and ``J = sum_p a_p
J_p`` for unit sources ``p`` (the y and z moment of each magnet, the coil's unit field), so
``F_x = (chi_eff V / mu0) sum_pq a_p a_q G_pq(x)`` with ``G_pq = [J_p B_q]_x`` tabulated once
on a 10 um grid along the axis (linear interpolation: relative error below 1e-6 outside 7 cm
of a magnet). On the axis the transverse force is zero, so the marble stays at ``y = 0``, as
in the world. ``tests/sysid`` checks the replay against the world's trajectory.

Magnetisation: the run's own law (``marble.magnetisation`` in its ``params.json``). For the
linear law ``chi_eff`` is a constant. For the Langevin law the secant susceptibility depends on
the field magnitude at the marble, ``F = (chi(|B|) V / mu0) J B``: the unit-source fields
``B_p(x)`` are tabulated too, ``|B|`` is summed at every physics step, and ``chi(|B|) /
chi_eff`` is read from a table of the world's own law on a fine ``|B|`` grid (made with
:func:`~sandbox.magnetics.force.marble_force` and the material
:func:`sandbox.magnetics.model.build_field_model` gives the world, so whatever law and
parameters a run's ``params.json`` names are the ones replayed).

Scope: one ferrofluid marble in Setup 1, 2 or 3, point-dipole magnets at their nominal places,
the uniform coil, the linear or the Langevin magnetisation; walls and captures are not
modelled (the identify experiment stays clear of them).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sandbox.control.metrics import cell_float
from sandbox.errors import ConfigError, UnknownParameterError
from sandbox.magnetics.fields import MU0, dipole_field_and_gradient
from sandbox.magnetics.force import MarbleMaterial, marble_force
from sandbox.magnetics.model import magnet_layout
from sandbox.magnetics.sources import UniformCoil
from sandbox.params import Params, load_file, override, value_of

GRID_STEP_M = 1e-5  # spacing of the force tables along the channel, m
GRID_MARGIN_M = 0.01  # tables reach this far beyond the measured positions, m
CHI_GRID_N = 4001  # points of the Langevin susceptibility table over 0 .. the largest |B|

# scenarios with one ferrofluid marble whose setup is known
_SETUP_OF = {"setup1": 1, "setup2": 2, "setup3": 3, "mixing-a": 1, "mixing-b": 1}


def setup_of(scenario: str, params: Params) -> int:
    """The magnetic setup (1, 2, 3) of a run; ConfigError for a scenario the fit cannot use."""
    if scenario == "identify":
        return int(params.task.setup)
    if scenario in _SETUP_OF:
        return _SETUP_OF[scenario]
    ok = ", ".join(["identify", *_SETUP_OF])
    raise ConfigError(
        f"fit: scenario {scenario!r} is not supported (one ferrofluid marble in Setup 1-3: {ok})"
    )


def n_magnets(setup: int) -> int:
    """Permanent magnets of a setup."""
    return 2 if setup == 3 else 1


@dataclass
class RunData:
    """One run's log and parameters, as the fit needs them.

    Attributes
    ----------
    path : Path
        The run directory.
    scenario : str
    params : Params
        The run's resolved parameters (``params.json``), with any base config applied.
    setup : int
    t_s : numpy.ndarray, shape (n,)
        Tick times in s.
    x_meas_m : numpy.ndarray, shape (n,)
        Measured position of marble 0 in m (NaN where no frame).
    x_true_m : numpy.ndarray, shape (n,)
        True position where the log has it (simulation), else NaN.
    act : numpy.ndarray, shape (n, 1 + n_magnets)
        Applied coil current (A) and magnet angles (deg) at each tick's start.
    cmd : numpy.ndarray, shape (n, 1 + n_magnets)
        Commands sent at each tick.
    """

    path: Path
    scenario: str
    params: Params
    setup: int
    t_s: np.ndarray
    x_meas_m: np.ndarray
    x_true_m: np.ndarray
    act: np.ndarray
    cmd: np.ndarray
    #: ticks the log has no row for (a rig loop that fell a period or more behind skips to
    #: the newest due tick), filled in on the tick grid: no frame, the last command held
    skipped_ticks: int = 0
    #: the rig's timing counters from ``metrics.json`` (``hardware``: ticks, overruns...)
    rig_counters: dict[str, Any] | None = None

    @property
    def period_s(self) -> float:
        """Control period in s (one camera frame)."""
        return 1.0 / self.params.camera.fps

    @property
    def from_rig(self) -> bool:
        """True when the log has no true positions (a rig, or the emulator through the rig)."""
        return not bool(np.isfinite(self.x_true_m).any())

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0]) if len(self.t_s) > 1 else 0.0


def _col(rows: list[dict[str, str]], key: str) -> np.ndarray:
    return np.array([cell_float(r.get(key)) for r in rows], float)


def load_run(run_dir: str | Path, base: dict[str, Any] | None = None) -> RunData:
    """Read ``log.csv`` and ``params.json`` of a run; ConfigError (one line) on bad input.

    ``base`` (flat dotted keys) is applied over the run's parameters, e.g. a ``--config`` file.
    """
    from sandbox.tasks import get

    d = Path(run_dir)
    if not d.is_dir():
        raise ConfigError(f"fit: {d} is not a run directory")
    for f in ("log.csv", "params.json"):
        if not (d / f).is_file():
            raise ConfigError(f"fit: {d} has no {f} (a run directory of `sandbox run` or `hw run`)")
    from sandbox.errors import parse_tree, read_text_file

    pj = d / "params.json"  # a regular file of bounded size, depth and digits
    meta = parse_tree(read_text_file(pj, "fit:"), "json", f"fit: {pj}")
    scenario = meta.get("scenario") if isinstance(meta, dict) else None
    if not isinstance(scenario, str):
        raise ConfigError(f"fit: {d / 'params.json'} names no scenario")
    if scenario != "identify":
        setup_of(scenario, Params())  # a scenario the fit cannot replay: say so first
    module = get(scenario)
    flat = load_file(d / "params.json")
    try:
        params = override(
            module.default_params(), {k: v for k, v in flat.items() if not k.startswith("__")}
        )
    except UnknownParameterError as e:
        raise ConfigError(
            f"fit: {d / 'params.json'} says scenario {scenario!r} but has keys it does not "
            f"have ({e})"
        ) from None
    if base:
        params = override(params, {k: v for k, v in base.items() if not k.startswith("__")})
    setup = setup_of(scenario, params)
    try:  # a field over csv's limit (128 KB), bytes that are not UTF-8: one line
        with (d / "log.csv").open(newline="") as fh:
            rows = list(csv.DictReader(fh))
    except (csv.Error, UnicodeDecodeError) as e:
        raise ConfigError(f"fit: {d / 'log.csv'} is not a run's log ({e})") from None
    if not rows:
        raise ConfigError(f"fit: {d / 'log.csv'} has no rows")
    cols = set(rows[0])
    nm = n_magnets(setup)
    need = ["t_s", "x0_meas_m", "act_coil_current_a", "cmd_coil_current_a"]
    if setup != 1:  # Setup 1's fixed magnet may have no angle column (the rig has no servo)
        need += [f"act_magnet{k + 1}_angle_deg" for k in range(nm)]
    missing = [c for c in need if c not in cols]
    extra_mag = f"act_magnet{nm + 1}_angle_deg" in cols
    if missing or extra_mag or "x1_meas_m" in cols:
        what = f"missing {', '.join(missing)}" if missing else "columns of another setup"
        raise ConfigError(
            f"fit: {d / 'log.csv'} is not a log of {scenario} (Setup {setup}, one marble): {what}"
        )
    t = _col(rows, "t_s")
    period = 1.0 / params.camera.fps
    if len(t) > 2:
        dt = float(np.median(np.diff(t)))
        if not math.isclose(dt, period, rel_tol=1e-3):
            raise ConfigError(
                f"fit: {d / 'log.csv'} ticks every {dt:.6g} s, but its params say camera.fps = "
                f"{params.camera.fps:g} (1/{period:.6g} s): log and params.json do not belong "
                "together"
            )
    act = np.column_stack(
        [_col(rows, "act_coil_current_a")]
        + [
            _col(rows, f"act_magnet{k + 1}_angle_deg")
            if f"act_magnet{k + 1}_angle_deg" in cols
            else np.zeros(len(rows))  # the fixed magnet at its rest angle, 0 deg
            for k in range(nm)
        ]
    )
    # a command without angles (Setup 1's fixed magnet) keeps them where they are
    cmd = np.column_stack(
        [_col(rows, "cmd_coil_current_a")]
        + [
            _col(rows, f"cmd_magnet{k + 1}_angle_deg")
            if f"cmd_magnet{k + 1}_angle_deg" in cols
            else act[:, 1 + k]
            for k in range(nm)
        ]
    )
    x_meas = _col(rows, "x0_meas_m")
    if "frame_valid" in cols:
        x_meas[_col(rows, "frame_valid") == 0] = math.nan
    x_true = _col(rows, "x0_true_m") if "x0_true_m" in cols else np.full(len(rows), math.nan)
    if not np.all(np.isfinite(act)) or not np.all(np.isfinite(cmd)):
        raise ConfigError(f"fit: {d / 'log.csv'} has non-numeric actuator values")
    t, x_meas, x_true, act, cmd, skipped = _on_tick_grid(d, t, period, x_meas, x_true, act, cmd)
    counters = None
    try:
        hw = json.loads((d / "metrics.json").read_text()).get("hardware")
        if isinstance(hw, dict):
            counters = {k: hw.get(k) for k in ("ticks", "overruns", "max_late_s")}
    except (OSError, ValueError, AttributeError):
        pass
    return RunData(d, scenario, params, setup, t, x_meas, x_true, act, cmd, skipped, counters)


def _on_tick_grid(d: Path, t, period, x_meas, x_true, act, cmd):
    """The log's rows on the whole tick grid ``t_0 + k period``.

    The replay steps one control period per row, so a tick the loop skipped (no row) would
    shift everything after it by a period: the missing ticks are put back with no frame (NaN)
    and the last command held (actual value: that command, which the coil reaches within a
    tick at the default slew and L/R). Returns the arrays and the number of ticks put back.
    """
    k = np.rint((t - t[0]) / period).astype(int)
    if len(k) < 2 or k[-1] == len(k) - 1:
        return t, x_meas, x_true, act, cmd, 0
    if np.any(np.diff(k) < 1):
        raise ConfigError(f"fit: {d / 'log.csv'} has two rows on one tick (t_s not increasing)")
    n = int(k[-1]) + 1
    idx = np.zeros(n, int)  # the row each tick takes its commands from: the last one before
    idx[k] = np.arange(len(k))
    idx = np.maximum.accumulate(np.where(np.isin(np.arange(n), k), idx, 0))
    have = np.zeros(n, bool)
    have[k] = True
    xm = np.full(n, math.nan)
    xm[k] = x_meas
    xt = np.full(n, math.nan)
    xt[k] = x_true
    a = cmd[idx].copy()  # a skipped tick: the held command, reached
    a[k] = act
    return t[0] + period * np.arange(n), xm, xt, a, cmd[idx], n - len(k)


# ----------------------------------------------------------------------------- force tables


@dataclass(frozen=True)
class ForceTable:
    """``G_pq(x) = [J_p B_q]_x`` on the channel axis for unit sources, shape (n_grid, n_terms).

    Terms: first every magnet-magnet pair (p, q) of unit moment components (y, z of each
    magnet), then every magnet component with the coil's unit field ``(0, 0, 1)`` T.
    """

    x0_m: float
    step_m: float
    table: np.ndarray
    n_comp: int
    #: unit-source fields ``B_p(x)`` of the magnet components, shape (n_grid, n_comp, 3) in T
    #: per A m^2 (the coil's unit field is (0, 0, 1) T per T/A A everywhere)
    fields: np.ndarray

    @property
    def n_mm(self) -> int:
        return self.n_comp * self.n_comp


def force_table(params: Params, setup: int, x_lo_m: float, x_hi_m: float) -> ForceTable:
    """Tabulate the unit-source force terms of ``setup`` over ``[x_lo_m, x_hi_m]``."""
    mags = magnet_layout(params, setup)
    n = int(math.ceil((x_hi_m - x_lo_m) / GRID_STEP_M)) + 2
    x = x_lo_m + GRID_STEP_M * np.arange(n)
    pts = np.column_stack([x, np.zeros(n), np.zeros(n)])
    unit = MarbleMaterial(chi=1.0, demagnetisation=False)  # chi_eff = 1: F = (V / mu0) J B
    fields = []
    for mag in mags:
        for e in ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)):
            B, J = dipole_field_and_gradient(pts, mag.position_m[None], np.array([e]))
            fields.append((B, J))
    coil = UniformCoil(1.0, 1.0)
    b_coil = coil.field(pts)  # (0, 0, 1) T: its gradient is zero, so it never appears as J
    vol = np.full(n, MU0)
    cols = []
    for _, Jp in fields:
        for Bq, _ in fields:
            cols.append(marble_force(Bq, Jp, vol, unit)[:, 0])
    for _, Jp in fields:
        cols.append(marble_force(b_coil, Jp, vol, unit)[:, 0])
    bf = np.stack([B for B, _ in fields], axis=1)
    return ForceTable(float(x[0]), GRID_STEP_M, np.column_stack(cols), len(fields), bf)


def source_weights(params: Params, setup: int, current_a: np.ndarray, angles_deg: np.ndarray):
    """Per-sample weights of the table terms for actuator values, moment scale left out.

    ``current_a`` shape (...,), ``angles_deg`` shape (..., n_magnets). Returns ``w_mm`` (...,
    n_comp^2) and ``w_mc`` (..., n_comp) so that ``F_x = chi_eff V / mu0 (M^2 w_mm . G_mm +
    M k w_mc . G_mc)`` with ``M = magnets.moment_a_m2`` and ``k = coil.k_t_per_a``.
    """
    mags = magnet_layout(params, setup)
    rel = [m.moment_a_m2 / params.magnets.moment_a_m2 for m in mags]
    comps = []
    for j, r in enumerate(rel):
        th = np.radians(angles_deg[..., j])
        comps += [-r * np.sin(th), r * np.cos(th)]  # moment (0, -sin, cos) per unit M
    a = np.stack(comps, axis=-1)
    w_mm = (a[..., :, None] * a[..., None, :]).reshape(*a.shape[:-1], -1)
    w_mc = a * np.asarray(current_a)[..., None]
    return w_mm, w_mc, a


def actuator_substeps(params: Params, act: np.ndarray, cmd: np.ndarray, n_sub: int):
    """Actual actuator values at the start of each physics step of each tick.

    Re-anchored at every tick to the logged values ``act[k]``, moving towards ``cmd[k]`` with
    :class:`sandbox.world.actuators.Actuators` (the world's one definition). Returns current
    (n_ticks, n_sub) in A and angles (n_ticks, n_sub, n_magnets) in deg.
    """
    from sandbox.magnetics.plant_io import ActuatorCommand
    from sandbox.world.actuators import Actuators

    n, nm = act.shape[0], act.shape[1] - 1
    dt = params.sim.dt_s
    a = Actuators(params, nm)
    cur = np.empty((n, n_sub))
    ang = np.empty((n, n_sub, nm))
    for k in range(n):
        a.current_a = float(act[k, 0])
        a.angles_deg = [float(v) for v in act[k, 1:]]
        a.command(ActuatorCommand(float(cmd[k, 0]), tuple(float(v) for v in cmd[k, 1:])))
        for j in range(n_sub):
            cur[k, j] = a.current_a
            ang[k, j] = a.angles_deg
            a.advance(dt)
    return cur, ang


# ----------------------------------------------------------------------------- plant scalars

ACTUATOR_KEYS = (
    "coil.inductance_h",
    "coil.resistance_ohm",
    "coil.slew_a_per_s",
    "coil.max_current_a",
    "magnets.servo_rate_deg_s",
)
GEOMETRY_KEYS = ("magnets.distance_m",)
SCALAR_KEYS = (
    "marble.beta",
    "marble.viscosity_pa_s",
    "marble.volume_m3",
    "marble.density_kg_m3",
    "marble.chi",
    "magnets.moment_a_m2",
    "coil.k_t_per_a",
)
LATENCY_KEY = "camera.latency_frames"
PLANT_KEYS = SCALAR_KEYS + ACTUATOR_KEYS + GEOMETRY_KEYS


@dataclass(frozen=True)
class PlantScalars:
    """The numbers the replay needs from a parameter tree (SI)."""

    mass_kg: float
    drag_n_s_per_m: float
    mm_scale: float  # chi_eff V M^2 / mu0, N per table unit
    mc_scale: float  # chi_eff V M k / mu0

    @staticmethod
    def of(params: Params) -> PlantScalars:
        mk = params.marble
        cv = mk.chi_eff * mk.volume_m3 / MU0
        m = params.magnets.moment_a_m2
        return PlantScalars(
            mk.mass_kg, mk.drag_n_s_per_m, cv * m * m, cv * m * params.coil.k_t_per_a
        )


def check_supported(params: Params) -> None:
    """ConfigError if the plant model is one the replay does not cover."""
    bad = []
    if params.coil.model != "uniform":
        bad.append("coil.model = loops")
    if params.magnets.model != "dipole":
        bad.append("magnets.model = cylinder")
    if params.marble.magnetisation not in ("linear", "langevin"):
        bad.append(f"marble.magnetisation = {params.marble.magnetisation}")
    # rig-like plant effects the replay does not model (issue 17): refused, not ignored
    if params.drag.law != "stokes":
        bad.append(f"drag.law = {params.drag.law}")
    if params.walls.enabled:
        bad.append("walls.enabled")
    if params.flow.speed_std_m_s > 0:
        bad.append("flow.speed_std_m_s > 0")
    e = params.actuators
    for k in ("ripple_a", "noise_std_a", "servo_backlash_deg", "servo_deadband_deg"):
        if getattr(e, k) > 0:
            bad.append(f"actuators.{k} > 0")
    if e.thermal:
        bad.append("actuators.thermal")
    pl = params.placement
    for k in ("magnet_offset_x_m", "magnet_offset_y_m", "magnet_tilt_deg", "channel_angle_deg"):
        if getattr(pl, k) != 0.0:
            bad.append(f"placement.{k} != 0")
    if params.disturbance.force_std_n > 0:
        bad.append("disturbance.force_std_n > 0")
    if bad:
        raise ConfigError(
            "fit: the replay covers point-dipole magnets at their nominal places, the uniform "
            "coil, the linear or Langevin law, Stokes drag, no walls, flow, disturbance or "
            "actuator ripple, noise, heating, backlash or deadband; this run has "
            f"{', '.join(bad)}"
        )


@dataclass(frozen=True)
class SusceptibilityTable:
    """``chi(|B|) / chi_eff`` of a nonlinear law on ``|B| = 0 .. b_max_t`` (uniform grid)."""

    b_max_t: float
    ratio: np.ndarray  # (CHI_GRID_N,)

    @staticmethod
    def of(params: Params, setup: int, b_max_t: float) -> SusceptibilityTable | None:
        """The table of the world's magnetisation law, None for the linear law."""
        if params.marble.magnetisation == "linear":
            return None
        from sandbox.magnetics.model import build_field_model

        material = build_field_model(params, setup).material  # the world's own material
        # chi(|B|) through the world's force (Eq 3 with the law): F = chi V / mu0 J B, here
        # with J = 1, V = mu0 and B along z, so F_z = chi |B|
        b = np.linspace(0.0, b_max_t, CHI_GRID_N)
        b[0] = 1e-9 * b_max_t  # the low-field limit
        B = np.zeros((CHI_GRID_N, 3))
        B[:, 2] = b
        J = np.broadcast_to(np.eye(3), (CHI_GRID_N, 3, 3))
        chi = marble_force(B, J, np.full(CHI_GRID_N, MU0), material)[:, 2] / b
        return SusceptibilityTable(float(b_max_t), chi / params.marble.chi_eff)

    def __call__(self, b_t: np.ndarray) -> np.ndarray:
        u = np.asarray(b_t) * ((CHI_GRID_N - 1) / self.b_max_t)
        i = np.minimum(u.astype(int), CHI_GRID_N - 2)  # |B| >= 0: floor by truncation
        f = u - i
        r = self.ratio
        return r[i] + f * (r[i + 1] - r[i])


# ----------------------------------------------------------------------------- integration


@dataclass
class Variant:
    """One parameter tree being replayed (the nominal or a perturbed one)."""

    params: Params
    scalars: PlantScalars
    table: ForceTable
    w_mm: np.ndarray  # (n_ticks, n_sub, n_comp^2)
    w_mc: np.ndarray  # (n_ticks, n_sub, n_comp)
    a: np.ndarray  # (n_ticks, n_sub, n_comp): unit-moment magnet components
    current_a: np.ndarray  # (n_ticks, n_sub)
    chi: SusceptibilityTable | None  # None: the linear law


class Replayer:
    """Builds the tables of a run once and integrates segments for many parameter trees.

    Parameters
    ----------
    run : RunData
    """

    def __init__(self, run: RunData):
        self.run = run
        p = run.params
        check_supported(p)
        self.dt_s = float(p.sim.dt_s)
        self.n_sub = int(round(run.period_s / self.dt_s))
        if not math.isclose(self.n_sub * self.dt_s, run.period_s, rel_tol=1e-9):
            raise ConfigError(
                f"fit: the control period {run.period_s:.6g} s is not a whole number of "
                f"physics steps sim.dt_s = {self.dt_s:.6g} s"
            )
        xm = run.x_meas_m[np.isfinite(run.x_meas_m)]
        if xm.size == 0:
            raise ConfigError(f"fit: {run.path / 'log.csv'} has no measured positions")
        lim = p.channel.half_length_m
        self.x_lo = max(float(xm.min()) - GRID_MARGIN_M, -lim)
        self.x_hi = min(float(xm.max()) + GRID_MARGIN_M, lim)
        self._tables: dict[tuple, ForceTable] = {}
        self._acts: dict[tuple, tuple[np.ndarray, ...]] = {}
        self._chis: dict[tuple, SusceptibilityTable | None] = {}

    def variant(self, params: Params) -> Variant:
        """Tables and weights for ``params`` (cached by geometry and actuator keys)."""
        gkey = (params.magnets.distance_m,)
        if gkey not in self._tables:
            if len(self._tables) > 64:
                self._tables.clear()
            self._tables[gkey] = force_table(params, self.run.setup, self.x_lo, self.x_hi)
        akey = tuple(value_of(params, k) for k in ACTUATOR_KEYS) + gkey
        if akey not in self._acts:
            if len(self._acts) > 64:  # fitting an actuator key makes a new entry per trial
                self._acts.clear()
            cur, ang = actuator_substeps(params, self.run.act, self.run.cmd, self.n_sub)
            self._acts[akey] = (*source_weights(params, self.run.setup, cur, ang), cur)
        w_mm, w_mc, a, cur = self._acts[akey]
        table = self._tables[gkey]
        mk = params.marble
        ckey: tuple = (mk.magnetisation, mk.chi, mk.demagnetisation, mk.saturation_t)
        b_max = 0.0
        if mk.magnetisation != "linear":
            # the largest |B| the replay can meet (every source at its largest value), rounded
            # up to a power of two so that nearby trial parameters share one table
            bm = float(np.linalg.norm(table.fields, axis=2).max(axis=0).sum())
            i_max = max(float(np.abs(self.run.act[:, 0]).max()), params.coil.max_current_a)
            raw = params.magnets.moment_a_m2 * bm + params.coil.k_t_per_a * i_max
            b_max = 2.0 ** math.ceil(math.log2(max(raw, 1e-9)))
            ckey += (b_max,)
        if ckey not in self._chis:
            if len(self._chis) > 64:
                self._chis.clear()
            self._chis[ckey] = SusceptibilityTable.of(params, self.run.setup, b_max)
        return Variant(params, PlantScalars.of(params), table, w_mm, w_mc, a, cur, self._chis[ckey])

    def integrate(
        self,
        variants: list[Variant],
        starts: np.ndarray,
        n_ticks: int,
        x0: np.ndarray,
        v0: np.ndarray,
        substeps: bool = False,
    ):
        """Positions at the tick times of segments, for every variant at once.

        Parameters
        ----------
        variants : list of Variant, length V
        starts : numpy.ndarray of int, shape (S,)
            First tick of each segment.
        n_ticks : int
            Ticks per segment (all segments the same length).
        x0, v0 : numpy.ndarray, shape (V, S)
            State at each segment's first tick, m and m/s.

        substeps : bool
            Also return position and velocity at every physics step.

        Returns
        -------
        numpy.ndarray, shape (V, S, n_ticks)
            Position at ticks ``starts[s] + 0 .. n_ticks - 1`` in m (index 0 is ``x0``).
            With ``substeps``: ``(x, v)``, each (V, S, (n_ticks - 1) * n_sub + 1), at the
            start of every physics step (m, m/s).
        """
        V, S = x0.shape
        dt, half = self.dt_s, 0.5 * self.dt_s
        mass = np.array([v.scalars.mass_kg for v in variants])[:, None]
        c = np.array([v.scalars.drag_n_s_per_m for v in variants])[:, None]
        s_mm = np.array([v.scalars.mm_scale for v in variants])[:, None]
        s_mc = np.array([v.scalars.mc_scale for v in variants])[:, None]
        kdt = c / mass * dt
        decay = np.exp(-kdt)
        meanfac = -np.expm1(-kdt) / kdt
        tabs = {id(v.table): v.table for v in variants}
        same_table = len(tabs) == 1
        t0 = variants[0].table
        nmm = t0.n_mm
        same_w = all(v.w_mm is variants[0].w_mm for v in variants)
        if same_table:
            T = t0.table[None]
            tix = np.zeros((V, 1), int)
        else:
            T = np.stack([v.table.table for v in variants])
            tix = np.arange(V)[:, None]
        if same_w:
            Wmm = variants[0].w_mm[None]
            Wmc = variants[0].w_mc[None]
        else:
            Wmm = np.stack([v.w_mm for v in variants])
            Wmc = np.stack([v.w_mc for v in variants])
        # a nonlinear law: the unit-source fields ride along in the same interpolation
        lang = any(v.chi is not None for v in variants)
        if lang:
            if not all(v.chi is not None for v in variants):
                raise ValueError("integrate: variants of one call share the magnetisation law")
            fcols = [
                np.concatenate([v.table.table, v.table.fields.reshape(len(v.table.table), -1)], 1)
                for v in (variants[:1] if same_table else variants)
            ]
            T = np.stack(fcols)
            ncomp = t0.n_comp
            M = np.array([v.params.magnets.moment_a_m2 for v in variants])[:, None, None]
            kc = np.array([v.params.coil.k_t_per_a for v in variants])[:, None]
            same_a = all(v.a is variants[0].a for v in variants)
            A = variants[0].a[None] if same_a else np.stack([v.a for v in variants])
            Cur = (
                variants[0].current_a[None] if same_a else np.stack([v.current_a for v in variants])
            )
            tabs_chi = [v.chi for v in variants if v.chi is not None]
            if len({id(c) for c in tabs_chi}) == 1:
                R = tabs_chi[0].ratio[None]
                bmx = np.full((V, 1), tabs_chi[0].b_max_t)
                rix = np.zeros((V, 1), int)
            else:
                R = np.stack([c.ratio for c in tabs_chi])
                bmx = np.array([c.b_max_t for c in tabs_chi])[:, None]
                rix = np.arange(V)[:, None]
            nR = R.shape[1]
        ntab = t0.table.shape[1]  # force terms (the columns after them: unit fields)
        g0, h = t0.x0_m, t0.step_m
        gmax = T.shape[1] - 2
        x = x0.astype(float).copy()
        v = v0.astype(float).copy()
        out = np.empty((V, S, n_ticks))
        n_all = (n_ticks - 1) * self.n_sub + 1
        # (a 0-length buffer when not asked for: the loop writes only with ``substeps``)
        xs = np.empty((V, S, n_all if substeps else 0))
        vs = np.empty((V, S, n_all if substeps else 0))
        starts = np.asarray(starts, int)
        for k in range(n_ticks):
            out[:, :, k] = x
            if k == n_ticks - 1:
                if substeps:
                    xs[:, :, -1], vs[:, :, -1] = x, v
                break
            ticks = starts + k
            wmm_k = Wmm[:, ticks]  # (1|V, S, n_sub, nmm)
            wmc_k = Wmc[:, ticks]
            if lang:
                a_k = A[:, ticks]  # (1|V, S, n_sub, n_comp)
                i_k = Cur[:, ticks]  # (1|V, S, n_sub)
            for j in range(self.n_sub):
                if substeps:
                    xs[:, :, k * self.n_sub + j], vs[:, :, k * self.n_sub + j] = x, v
                u = (x + v * half - g0) / h
                i = np.clip(np.floor(u).astype(int), 0, gmax)
                f = (u - i)[..., None]
                a = T[tix, i]
                g = a + f * (T[tix, i + 1] - a)
                F = s_mm * np.einsum(
                    "vst,vst->vs", g[..., :nmm], np.broadcast_to(wmm_k[:, :, j], (V, S, nmm))
                ) + s_mc * np.einsum(
                    "vst,vst->vs",
                    g[..., nmm:ntab],
                    np.broadcast_to(wmc_k[:, :, j], (V, S, ntab - nmm)),
                )
                if lang:
                    bf = g[..., ntab:].reshape(V, S, ncomp, 3)
                    B = M * np.einsum(
                        "vsc,vscd->vsd", np.broadcast_to(a_k[:, :, j], (V, S, ncomp)), bf
                    )
                    B[..., 2] += kc * i_k[:, :, j]
                    ub = np.sqrt(np.einsum("vsd,vsd->vs", B, B)) * ((nR - 1) / bmx)
                    ib = np.minimum(ub.astype(int), nR - 2)
                    rb = R[rix, ib]
                    F = F * (rb + (ub - ib) * (R[rix, ib + 1] - rb))
                vinf = F / c
                d = v - vinf
                x = x + dt * (vinf + d * meanfac)
                v = vinf + d * decay
        if substeps:
            return xs, vs
        return out
