"""The controller interface, the registry of controllers, and the PI + feed-forward of Eq 14.

:class:`Controller` is the contract the loop runner (``sandbox.control.loop.run_loop``) relies
on: ``reset``, ``update(t_s, x_m, x_d_m, v_d_m_s, a_d_m_s2)`` returning the desired force(s)
in N (or a :class:`ForceRequest` with a note for the log, or an ``ActuationResult`` when the
controller commands the actuators itself), and ``saturation(desired, achieved, saturated)``,
the feedback of what the actuator could deliver. :func:`build_controller` makes the
controller named by ``control.kind`` (``pi_ff``, ``pid``, ``lqi``, ``smc``, ``mpc``, or a
user's class given as ``package.module:Class``), with the observer of ``observer.kind`` in
front of it; every task module builds its controller through it.

The PI + feed-forward of Eq 14, discrete, with anti-windup:

``F_des = kp (x - x_d) + ki int (x - x_d) dt + C xd' + m xd''``

Sign convention: the error is ``e = x - x_d`` (as printed in Eq 14), so stabilising gains are
**negative** (``kp < 0``, ``ki < 0``): a marble right of its set-point (e > 0) gets a force
towards -x. ``C`` is the drag coefficient ``6 pi beta R mu`` (N s/m) and ``m`` the mass (kg)
of the controller's nominal model.

Time is an argument of :meth:`PIFeedForward.update`: the controller never reads a clock, so
the same object runs in simulation and on the rig. It works on arrays, one entry per
controlled marble.

Examples
--------
>>> c = PIFeedForward(kp=-2.0, ki=-1.0, drag_n_s_per_m=1.0, mass_kg=0.0)
>>> float(c.update(0.0, [0.1], [0.0], [0.0], [0.0])[0])   # kp e on the first tick
-0.2
>>> float(c.update(1.0, [0.1], [0.0], [0.0], [0.0])[0])   # + ki * 0.1 * 1 s
-0.30000000000000004
"""

from __future__ import annotations

import importlib
import inspect
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from sandbox.errors import ConfigError, ParameterError, check_finite
from sandbox.jit import Kernel, as_vector, entries

if TYPE_CHECKING:
    from sandbox.magnetics.plant_io import ActuationResult


@dataclass(frozen=True)
class ForceRequest:
    """Desired forces with a note for the log (e.g. why an MPC fell back on this tick).

    Attributes
    ----------
    force_n : numpy.ndarray, shape (n,)
        Desired force on each controlled marble, in N.
    note : str
        Appended to the log row's ``reason`` (empty: nothing to say).
    """

    force_n: np.ndarray
    note: str = ""


@runtime_checkable
class Controller(Protocol):
    """What the loop runner needs from a controller (sim and rig alike; no clock inside).

    Time is an argument: ``t_s`` is the run time of the tick in s. Positions are arrays, one
    entry per controlled marble, in m (``x_m`` is the camera's measurement, with its latency
    and noise). The reference ``x_d_m, v_d_m_s, a_d_m_s2`` is the desired position, velocity
    and acceleration at ``t_s``.
    """

    def reset(self) -> None:
        """Forget all state (integrals, estimates, the last time)."""
        ...

    def update(
        self, t_s: float, x_m: ArrayLike, x_d_m: ArrayLike, v_d_m_s: ArrayLike, a_d_m_s2: ArrayLike
    ) -> np.ndarray | ForceRequest | ActuationResult:
        """Desired force(s) in N, shape (n,); or a ForceRequest; or an actuator command."""
        ...

    def saturation(
        self, desired_n: np.ndarray, achieved_n: np.ndarray, saturated: bool = True
    ) -> None:
        """What the actuator delivered on this tick: the force asked for and the force the
        (clipped) command gives by the map's model, in N, shape (n,)."""
        ...


_vec = as_vector  # the one float-vector helper (sandbox.jit)


class PIFeedForward:
    """Discrete PI + feed-forward of Eq 14, array-first.

    One entry per controlled marble; an ensemble stacks its members' controllers into one
    (:meth:`stack`: shape ``(N * n,)``, each parameter per entry), so a single run and an
    ensemble of ten thousand run the same arithmetic, elementwise IEEE operations that give
    the same bits for any N.

    Parameters
    ----------
    kp : float or array_like
        Proportional gain in N/m (negative, see the sign convention).
    ki : float or array_like
        Integral gain in N/(m s) (negative).
    drag_n_s_per_m : float or array_like
        ``C`` of the feed-forward, N s/m.
    mass_kg : float or array_like
        ``m`` of the feed-forward, kg.
    feedforward : bool or array_like of bool
        Include ``C xd' + m xd''``.
    anti_windup : bool or array_like of bool
        Conditional integration: while the actuator saturates, the integral is not allowed
        to grow in the direction that deepens the saturation.
    integral_limit_n : float or array_like
        Clamp on ``|ki * integral|`` in N (``inf`` for none).
    anti_windup_rounding : bool or array_like of bool
        The anti-windup of runs written before 85776bb: every difference between the desired
        and the achieved force counts as saturation, rounding-level ones on unsaturated ticks
        too. Only for replaying such a ``params.json``.
    """

    def __init__(
        self,
        kp: float | np.ndarray,
        ki: float | np.ndarray,
        drag_n_s_per_m: float | np.ndarray,
        mass_kg: float | np.ndarray,
        *,
        feedforward: bool | np.ndarray = True,
        anti_windup: bool | np.ndarray = True,
        integral_limit_n: float | np.ndarray = np.inf,
        anti_windup_rounding: bool | np.ndarray = False,
    ):
        kp_a, ki_a = np.atleast_1d(np.asarray(kp, float)), np.atleast_1d(np.asarray(ki, float))
        if np.any(kp_a > 0) or not np.all(np.isfinite(kp_a)):
            raise ParameterError("control.kp", kp, "N/m", "<= 0 (error is x - x_d)")
        if np.any(ki_a > 0) or not np.all(np.isfinite(ki_a)):
            raise ParameterError("control.ki", ki, "N/(m s)", "<= 0 (error is x - x_d)")
        self.kp, self.ki = kp_a, ki_a
        self.c = _finite("drag_n_s_per_m", drag_n_s_per_m, "N s/m")
        self.m = _finite("mass_kg", mass_kg, "kg")
        self.feedforward = _flag(feedforward)
        self.anti_windup = _flag(anti_windup)
        lim = np.asarray(integral_limit_n, float)
        if np.any(np.isnan(lim)) or np.any(lim < 0):
            raise ParameterError("control.integral_limit_n", integral_limit_n, "N", ">= 0")
        self.integral_limit_n = float(lim) if lim.ndim == 0 else lim
        # |integral| <= limit / |ki| (inf where ki = 0 or no limit: min/max with inf is exact)
        with np.errstate(divide="ignore", invalid="ignore"):
            self._bound = np.where(self.ki != 0, lim / np.abs(self.ki), np.inf)
        self.anti_windup_rounding = _flag(anti_windup_rounding)
        self.reset()

    @classmethod
    def stack(cls, ctls: Sequence[PIFeedForward]) -> PIFeedForward:
        """One controller for the members ``ctls`` (each with its own gains, model, flags and
        clamp), entries in member order: what each would do alone, entry by entry."""
        if not ctls:
            raise ConfigError("PIFeedForward.stack: no controllers")
        sizes = [c.kp.size for c in ctls]

        def per(attr: str) -> np.ndarray:
            return np.concatenate(
                [np.broadcast_to(np.asarray(getattr(c, attr)), (s,)) for c, s in
                 zip(ctls, sizes, strict=True)]
            )

        return cls(
            per("kp"), per("ki"), per("c"), per("m"),
            feedforward=per("feedforward"), anti_windup=per("anti_windup"),
            integral_limit_n=per("integral_limit_n"),
            anti_windup_rounding=per("anti_windup_rounding"),
        )

    def reset(self) -> None:
        """Forget the integral and the last time."""
        self.integral = np.zeros(0)
        self._t_prev = np.zeros(0)  # per entry: NaN before its first tick
        self._t_last: float | None = None
        self._excess = np.zeros(0)  # desired - achieved force of the last tick (anti-windup)

    def _shape(self, n: int) -> None:
        if self.integral.shape != (n,):
            self.integral = np.zeros(n)
            self._excess = np.zeros(n)
            self._t_prev = np.full(n, np.nan)
            # every parameter as an (n,) array, for the kernels
            self._p = tuple(
                entries(v, n, dtype)
                for v, dtype in ((self.kp, float), (self.ki, float), (self.c, float),
                                 (self.m, float), (self.feedforward, bool),
                                 (self.anti_windup, bool), (self._bound, float),
                                 (self.anti_windup_rounding, bool))
            )

    def saturation(
        self, desired_n, achieved_n, saturated: bool | np.ndarray = True, active=None
    ) -> None:
        """Tell the controller what the actuator could deliver on the last tick.

        Parameters
        ----------
        desired_n, achieved_n : array_like, shape (n,)
            The force asked for and the force the (clipped) command gives, in N.
        saturated : bool or array_like of bool, shape (n,)
            Whether the actuation map clipped. When it did not, the two forces differ only by
            rounding, and that difference must not steer the integral: it is ignored.
        active : array_like of bool, shape (n,), optional
            Entries that ticked (an ensemble's members without a frame keep their state).
        """
        d = _vec(desired_n)
        n = d.shape[0]
        self._shape(n)
        _PI_SATURATION(n, d, _vec(achieved_n), _mask(saturated, n), _mask(active, n),
                       self._p[7], self._excess)

    def update(self, t_s: float, x_m, x_d_m, v_d_m_s, a_d_m_s2, active=None) -> np.ndarray:
        """Desired force(s) in N, shape (n,), at time ``t_s`` (s) from the measured and desired
        states (arrays, shape (n,) or broadcastable); entries outside ``active`` (a bool
        array, default all) keep their integral and last time."""
        x = _vec(x_m)
        n = x.shape[0]
        self._shape(n)
        if self._t_last is not None and t_s < self._t_last:
            raise ParameterError("t_s", t_s, "s", f">= previous tick {self._t_last:g}")
        self._t_last = t_s
        f = np.empty(n)
        _PI_TICK(n, float(t_s), x, _per(x_d_m, n), _per(v_d_m_s, n), _per(a_d_m_s2, n),
                 _mask(active, n), *self._p[:7], self.integral, self._t_prev, self._excess, f)
        return f


def _pi_tick(t, x, xd, vd, ad, active, kp, ki, c, m, ff, aw, bound, integral, t_prev,
             excess, f):
    """:meth:`PIFeedForward.update`'s tick for every entry (the one definition; see
    :mod:`sandbox.jit`): the integral and the last time of the active entries move on, every
    entry's force goes to ``f``."""
    for i in range(x.shape[0]):
        e = x[i] - xd[i]
        if active[i]:
            if not math.isnan(t_prev[i]):
                step = e * (t - t_prev[i])
                # integrating would push the request further past what the actuator delivers
                if aw[i] and (ki[i] * step) * excess[i] > 0.0:
                    step = 0.0
                g = integral[i] + step
                b = bound[i]  # |integral| <= limit / |ki|; NaN stays NaN, as in np.maximum
                g = -b if -b > g else g
                g = b if b < g else g
                integral[i] = g
            t_prev[i] = t
        v = kp[i] * e + ki[i] * integral[i]
        if ff[i]:
            v = (v + c[i] * vd[i]) + m[i] * ad[i]
        f[i] = v


def _pi_saturation(d, a, saturated, active, rounding, excess):
    """:meth:`PIFeedForward.saturation` for every active entry: the excess the anti-windup
    reads on the next tick."""
    for i in range(d.shape[0]):
        if active[i]:
            ex = d[i] - a[i]
            if rounding[i]:  # runs before 85776bb: every difference counted
                excess[i] = ex
            elif saturated[i] and abs(ex) > 1e-9 * abs(d[i]):
                excess[i] = ex
            else:  # not saturated, or a rounding-level difference: not saturation either
                excess[i] = 0.0


_PI_TICK = Kernel(_pi_tick)
_PI_SATURATION = Kernel(_pi_saturation)


def _per(v, n: int) -> np.ndarray:
    """``v`` (a number or an (n,) array) as an (n,) float array."""
    return entries(v, n)


def _mask(v, n: int) -> np.ndarray:
    """A bool mask (None: every entry) as an (n,) bool array."""
    if v is None or v is True:
        return _ALL[n] if n in _ALL else _ALL.setdefault(n, np.ones(n, bool))
    return entries(v, n, bool)


_ALL: dict[int, np.ndarray] = {}


def _finite(name: str, v, unit: str) -> float | np.ndarray:
    """``v`` as a float (or a float array), finite, else a one-line ParameterError."""
    a = np.asarray(v, float)
    if a.ndim == 0:
        return check_finite(name, float(a), unit)
    if not np.all(np.isfinite(a)):
        raise ParameterError(name, v, unit, "finite")
    return a


def _flag(v) -> bool | np.ndarray:
    a = np.asarray(v, bool)
    return bool(a) if a.ndim == 0 else a


def gains_from_params(params, n: int = 1) -> PIFeedForward:
    """The controller of a run: gains ``kp = kp_per_c * c``, ``ki = ki_per_c * c``.

    ``c`` and ``m`` are the nominal marble's drag coefficient and mass.
    """
    mk, ctl = params.marble, params.control
    c = mk.drag_n_s_per_m
    return PIFeedForward(
        np.full(n, ctl.kp_per_c * c),
        np.full(n, ctl.ki_per_c * c),
        c,
        mk.mass_kg,
        feedforward=ctl.feedforward,
        anti_windup=ctl.anti_windup,
        integral_limit_n=ctl.integral_limit_n,
        anti_windup_rounding=ctl.anti_windup_rounding,
    )


# --- the registry ---------------------------------------------------------------------------

ControllerFactory = Callable[..., Controller]


def _pi_ff(params, *, n: int, actuation_map=None, trajectories=()) -> Controller:
    return gains_from_params(params, n)


def _lazy(module: str, name: str) -> ControllerFactory:
    def factory(params, *, n: int, actuation_map=None, trajectories=()) -> Controller:
        fn = getattr(importlib.import_module(module), name)
        return fn(params, n=n, actuation_map=actuation_map, trajectories=trajectories)

    factory.__name__ = name
    return factory


#: ``control.kind`` -> factory ``(params, *, n, actuation_map, trajectories) -> Controller``.
#: Register your own with :func:`register`, or name a class as ``package.module:Class``.
CONTROLLERS: dict[str, ControllerFactory] = {
    "pi_ff": _pi_ff,
    "pid": _lazy("sandbox.control.statefb", "pid_from_params"),
    "lqi": _lazy("sandbox.control.statefb", "lqi_from_params"),
    "smc": _lazy("sandbox.control.statefb", "smc_from_params"),
    "mpc": _lazy("sandbox.control.mpc", "mpc_from_params"),
}


def register(kind: str, factory: ControllerFactory) -> None:
    """Add a controller kind (``factory(params, *, n, actuation_map, trajectories)``)."""
    if not kind or ":" in kind:
        raise ParameterError("control.kind", kind, "", "a name without ':'")
    CONTROLLERS[kind] = factory


def _allowed() -> str:
    return ", ".join(CONTROLLERS) + " or package.module:Class"


def check_kind(kind: str) -> None:
    """Raise ParameterError unless ``kind`` is registered or looks like ``module:Class``."""
    if kind in CONTROLLERS:
        return
    mod, sep, attr = str(kind).partition(":")
    if not sep or not mod.strip() or not attr.strip():
        raise ParameterError("control.kind", kind, "", _allowed())


_METHODS = ("reset", "update", "saturation")


def check_controller(obj: Any, what: str) -> Controller:
    """``obj`` if it meets the :class:`Controller` protocol, else a one-line ConfigError."""
    missing = [m for m in _METHODS if not callable(getattr(type(obj), m, None))]
    if missing or not isinstance(obj, Controller):
        raise ConfigError(
            f"control.kind = {what!r}: {type(obj).__name__} does not meet the Controller "
            f"protocol (missing {', '.join(missing) or 'methods'}; needs reset(), "
            "update(t_s, x_m, x_d_m, v_d_m_s, a_d_m_s2), saturation(desired_n, achieved_n, "
            "saturated); see docs/controllers.md)"
        )
    try:
        inspect.signature(type(obj).update).bind(obj, 0.0, [0.0], [0.0], [0.0], [0.0])
    except (TypeError, ValueError):
        raise ConfigError(
            f"control.kind = {what!r}: {type(obj).__name__}.update must take "
            "(t_s, x_m, x_d_m, v_d_m_s, a_d_m_s2)"
        ) from None
    return obj


def load_user_controller(kind: str, params, *, n: int, actuation_map, trajectories) -> Controller:
    """Import ``package.module:Class`` and build it.

    The class (or factory function) is called as ``Class(params, n=n,
    actuation_map=actuation_map, trajectories=trajectories)`` when its signature takes
    ``params``, else as ``Class()``; the object must meet :class:`Controller`.
    """
    mod_name, _, attr = kind.partition(":")
    try:
        mod = importlib.import_module(mod_name.strip())
    except ImportError as e:
        raise ConfigError(f"control.kind = {kind!r}: cannot import {mod_name!r} ({e})") from None
    obj: Any = mod
    for part in attr.strip().split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            raise ConfigError(f"control.kind = {kind!r}: {mod_name!r} has no {attr!r}")
    if not callable(obj):
        raise ConfigError(f"control.kind = {kind!r}: {attr!r} is not a class or function")
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        sig = None
    try:
        if sig is not None and "params" in sig.parameters:
            inst = obj(params, n=n, actuation_map=actuation_map, trajectories=trajectories)
        else:
            inst = obj()
    except TypeError as e:
        raise ConfigError(
            f"control.kind = {kind!r}: cannot build {attr} ({str(e).splitlines()[0]}); it is "
            "called as Class(params, n=..., actuation_map=..., trajectories=...) or Class()"
        ) from None
    return check_controller(inst, kind)


def build_controller(
    params,
    n: int = 1,
    *,
    actuation_map: Any = None,
    trajectories: Sequence[Any] = (),
) -> Controller:
    """The controller of a run: ``control.kind`` with ``observer.kind`` in front of it.

    Parameters
    ----------
    params : Params
        The nominal parameter tree (the controller believes in its marble and layout).
    n : int
        Number of controlled marbles.
    actuation_map : optional
        The run's map (model-based controllers use its force range and model).
    trajectories : sequence of Trajectory
        One per marble (controllers with preview, e.g. MPC, read the future reference).

    With the defaults (``pi_ff``, observer ``none``) this is exactly :func:`gains_from_params`.
    """
    kind = params.control.kind
    check_kind(kind)
    ctl: Controller
    if kind == "pi_ff":
        ctl = gains_from_params(params, n)
    elif kind in CONTROLLERS:
        # state feedback and registered kinds build their own observer from the same params
        return CONTROLLERS[kind](
            params, n=n, actuation_map=actuation_map, trajectories=trajectories
        )
    else:
        ctl = load_user_controller(
            kind, params, n=n, actuation_map=actuation_map, trajectories=trajectories
        )
    if params.observer.kind in ("none", "auto"):  # auto is none for pi_ff and user classes
        return ctl
    from sandbox.control.observer import Observed, observer_from_params

    return Observed(ctl, observer_from_params(params))


# -- parameter block (sandbox.params registry) -----------------------------------------------
# The ``control.*`` parameter block of the tree, declared beside the code that reads it;
# sandbox.params assembles the tree from its registry (docs/architecture.md, "Parameters: blocks
# beside their owners"). The imports are here so that the section stands alone.

from dataclasses import dataclass  # noqa: E402

from sandbox.params import Block, p, register_block  # noqa: E402


@register_block("control")
@dataclass(frozen=True)
class Control(Block):
    """PI + feed-forward controller of Eq 14 (gains in units of the drag coefficient c)."""

    kp_per_c: float = p(
        -2.0,
        "1/s",
        "kp = kp_per_c * c (N/m); negative: e = x - x_d",
        "physics notes reference set kp = -2c",
        -1e4,
        0.0,
    )
    ki_per_c: float = p(
        -1.0,
        "1/s^2",
        "ki = ki_per_c * c (N/(m s)); negative",
        "physics notes reference set ki = -c",
        -1e4,
        0.0,
    )
    feedforward: bool = p(True, "", "add C xd' + m xd'' (Eq 14)", "paper Eq 14")
    anti_windup: bool = p(True, "", "freeze the integral while the actuator saturates", "issue 4")
    anti_windup_rounding: bool = p(
        False,
        "",
        "let the anti-windup see every desired-achieved difference, rounding and unsaturated "
        "ticks too (runs written before 85776bb did; replays only)",
        "85776bb",
    )
    integral_limit_n: float = p(
        1e-6,
        "N",
        "clamp on |ki * integral|",
        "chosen: ~the largest force of the layout",
        0.0,
        1.0,
        True,
    )
    # --- controllers beyond PI + FF (issue 16; sandbox/control/, docs/controllers.md) ---
    kind: str = p(
        "pi_ff",
        "",
        "controller: pi_ff, pid, lqi, smc, mpc, or a user class as package.module:Class",
        "paper Eq 14 (pi_ff); issue 16",
    )
    map: str = p(
        "paper",
        "",
        "actuation map: the paper's simplified model, the full on-axis model (the magnet's own "
        "field included, closed form), or the full vector model solved numerically",
        "paper Eq 8-18; issue 16",
        choices=("paper", "axis", "vector"),
    )
    kd_per_c: float = p(
        -1.0,
        "1",
        "pid: kd = kd_per_c * c (N s/m) on the estimated velocity error; negative",
        "chosen: about critical damping with kp = -6c (tuned, docs/controllers.md)",
        -1e4,
        0.0,
    )
    lqi_x_max_m: float = p(
        1e-3,
        "m",
        "lqi: position error that costs as much as lqi_f_max_n of force (Bryson's rule)",
        "chosen: tuned on setup2, two-marbles and mixing-a (docs/controllers.md)",
        0.0,
        1.0,
        True,
    )
    lqi_v_max_m_s: float = p(
        5e-3,
        "m/s",
        "lqi: velocity error scale (Bryson's rule)",
        "chosen: about the peak speed of Eq 15",
        0.0,
        10.0,
        True,
    )
    lqi_int_max_m_s: float = p(
        2e-3,
        "m s",
        "lqi: scale of the integrated position error (Bryson's rule)",
        "chosen",
        0.0,
        10.0,
        True,
    )
    lqi_f_max_n: float = p(
        1e-7,
        "N",
        "lqi: feedback force scale (Bryson's rule)",
        "chosen: about the control forces of Eq 15",
        0.0,
        1.0,
        True,
    )
    smc_lambda_per_s: float = p(
        2.0,
        "1/s",
        "smc: slope of the sliding surface s = de/dt + lambda e",
        "chosen (tuned, docs/controllers.md)",
        0.0,
        1e3,
        True,
    )
    smc_gain_n: float = p(
        2e-7,
        "N",
        "smc: switching gain K of -K sat(s / phi)",
        "chosen: a few times the unmodelled force of Setup 2",
        0.0,
        1.0,
        True,
    )
    smc_boundary_m_s: float = p(
        1e-3,
        "m/s",
        "smc: boundary layer phi (linear inside, no chattering)",
        "chosen: a few times the velocity noise of the estimate",
        0.0,
        10.0,
        True,
    )
    mpc_horizon_steps: int = p(
        15,
        "1",
        "mpc: prediction horizon in control ticks (two marbles: at most 25, longer does not "
        "solve within a tick)",
        "chosen: 0.5 s at 30 fps, about the closed-loop time constant",
        1,
        60,
    )
    mpc_x_scale_m: float = p(
        5e-4,
        "m",
        "mpc: position error scale of the cost",
        "chosen (tuned, docs/controllers.md)",
        0.0,
        1.0,
        True,
    )
    mpc_f_scale_n: float = p(
        3e-7,
        "N",
        "mpc: scale of the force's departure from the feed-forward in the cost",
        "chosen",
        0.0,
        1.0,
        True,
    )
    mpc_df_scale_n: float = p(
        3e-8,
        "N",
        "mpc: scale of the force change per tick in the cost",
        "chosen",
        0.0,
        1.0,
        True,
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        check_kind(self.kind)
