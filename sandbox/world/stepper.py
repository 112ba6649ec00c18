"""The stepper part of the world: time keeping, one step (forces, exact drag, pymunk,
read-back, guard, capture), the batched kernel runs, camera frames. Two backends give the
same bits: the Python path here and the compiled kernel (:class:`sandbox.world.backend.Backend`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from sandbox.errors import ParameterError, check_finite
from sandbox.magnetics.fastfield import at_magnet_error
from sandbox.world import engine_adapter
from sandbox.world import kernel as _kernel
from sandbox.world.bodies import _Marble, check_dt
from sandbox.world.forces.drag import step_factors as drag_step_factors
from sandbox.world.needle import KERNEL_FLAGS as _NEEDLE_FLAGS
from sandbox.world.units import (
    _FROM_E,
    _TO_E,
    COLLISION_SLOP_M,
)

if TYPE_CHECKING:
    from sandbox.params import Params
    from sandbox.world.backend import Backend
    from sandbox.world.forces.registry import Apply
    from sandbox.world.parts import (
        ActuatorsLike,
        BodiesView,
        BondsView,
        CameraLike,
        EventSink,
        NeedleView,
    )

_AFTER = (  # Python after the step
    _kernel.FM_CAPTURED | _kernel.FM_CONTACT | _kernel.FM_BOND | _NEEDLE_FLAGS
)
_BODY_IO = engine_adapter.body_io()
_FAST_BODY_IO = _BODY_IO is not None
if _BODY_IO is not None:
    _cp_set_pos, _cp_set_vel, _cp_get_pos, _cp_get_vel = _BODY_IO


def steps_in_run(
    dt: float, a: float, n0: int, nf: float, ftol: float, t_end: float
) -> int:
    """How many whole steps of ``dt`` (s) a kernel run takes from time ``a + n0 dt`` (s):
    up to ``t_end`` or the step after which the frame due at ``nf`` (s, tolerance ``ftol``)
    is taken, whichever comes first; the predicates of the step-by-step loop, with the same
    float expressions (:meth:`Stepper.advance_to`; the ensemble's lockstep uses it too)."""

    def fits(k: int) -> bool:  # advance_to would take step k
        return a + (n0 + k - 1) * dt + dt <= t_end

    def due(j: int) -> bool:  # a frame is due after step j
        return nf <= a + (n0 + j) * dt + ftol

    k = max(int((t_end - a) / dt) - n0, 1)
    while fits(k + 1):
        k += 1
    while k > 1 and not fits(k):
        k -= 1
    j = max(int((nf - a) / dt) - n0, 1)
    while j > 1 and due(j - 1):
        j -= 1
    while not due(j):
        j += 1
    return min(k, j)


class Stepper:
    """Time and the step loop of a world.

    Parameters
    ----------
    dt_s : float
        The physics step, s.
    params : Params
    bodies, bonds, needle, actuators, camera, events
        The parts a step moves and reads (as :mod:`sandbox.world.parts` declares them).
    backend : Backend
        Who does the step's arithmetic (the compiled kernel, or none: Python).
    forces : callable
        ``forces(dt, effects)``: the force registry's effects on the Python side (the world's).
    fx_all : tuple
        Every built-in effect in order (the Python path applies all of them).
    half_width_m, half_length_m : float
        The channel's half extents, m (the hard-wall guard).
    magnet_xy : sequence of (float, float)
        The magnets' positions in the plane, m (the capture test).
    housing_half_x_m : float
        A housing's half extent along x at the water plane, m.
    """

    def __init__(
        self,
        dt_s: float,
        params: Params,
        bodies: BodiesView,
        bonds: BondsView,
        needle: NeedleView,
        actuators: ActuatorsLike,
        camera: CameraLike,
        events: EventSink,
        backend: Backend,
        forces: Callable[[float, tuple[Apply, ...]], None],
        fx_all: tuple[Apply, ...],
        half_width_m: float,
        half_length_m: float,
        magnet_xy: Sequence[tuple[float, float]],
        housing_half_x_m: float,
    ) -> None:
        self.dt_s = dt_s
        self.params = params
        self.bodies = bodies
        self.bonds = bonds
        self.needle = needle
        self.actuators = actuators
        self.camera = camera
        self.events = events
        self.backend = backend
        self.forces = forces
        self.fx_all = fx_all
        self.half_width_m = half_width_m
        self.half_length_m = half_length_m
        self.magnet_xy = list(magnet_xy)
        self.housing_half_x_m = housing_half_x_m
        self.act_py = actuators.per_step  # ripple, noise, heating: Python every step
        # time: t = t_anchor + n_since * dt_s keeps the step grid exact
        self.t_anchor = 0.0
        self.n_since = 0
        self.t = 0.0
        self.n_steps = 0
        self.n_steps_py = 0  # steps that took Python (not the kernel's whole step)
        self.cur_dt = dt_s  # the step under way, s (the needle's contact callback)
        self.frame_t = camera.next_frame_time_s  # when the next camera frame is due, s
        self.frame_tol = 1e-6 * dt_s
        self.captures: list[int] = []  # captured this step, not yet reported


    @property
    def t_s(self) -> float:
        """Simulated time in s."""
        return self.t

    def step(self, dt_s: float | None = None) -> None:
        """One physics step of ``dt_s`` (default ``sim.dt_s``)."""
        if dt_s is None:
            dt = self.dt_s
            b = self.backend
            if b.fast:
                r = b.kstep(b.kw, dt)
                if r:
                    self.kernel_flags(r, dt, True)
            else:
                self._step(dt)
            self.n_since += 1
            self.t = self.t_anchor + self.n_since * dt
        else:
            dt = check_dt(dt_s, self.bodies.dt_max_s())
            self._step(dt)
            self.t_anchor = self.t + dt
            self.n_since = 0
            self.t = self.t_anchor
        self.n_steps += 1
        if self.frame_t <= self.t + self.frame_tol:  # _capture_due's test, cached
            self.capture_due()

    def advance_to(self, t_s: float) -> None:
        """Step until plant time ``t_s`` (:meth:`sandbox.world.world.World.advance_to`)."""
        t_s = check_finite("t_s", t_s, "s")
        dt = self.dt_s
        tol = 1e-6 * dt
        if t_s < self.t - tol:
            raise ParameterError("t_s", t_s, "s", f">= current time {self.t:.9g}")
        while self.t + dt <= t_s + tol:
            if self.backend.fast or self.backend.needle_run:
                self.kernel_run(t_s + tol)
            else:
                self.step()
        rest = t_s - self.t
        if rest > tol:
            self.step(rest)

    def kernel_run(self, t_end: float) -> None:
        """Whole steps in one kernel call, up to ``t_end`` or the next camera frame.

        The same steps as calling :meth:`step` in a loop (time on the same grid, the frame
        taken after the same step).
        """
        b = self.backend
        self.after_kernel_run(b.krun(b.kw, self.dt_s, self.steps_in_run(t_end)))

    def after_kernel_run(self, r: int) -> None:
        """Time, step count, captures and the at-magnet error from a kernel call's result
        ``r`` (steps taken << 8 | flags); the ensemble's ``fm_run_many`` members use it too."""
        dt, a, n0 = self.dt_s, self.t_anchor, self.n_since
        taken, flags = r >> 8, r & 0xFF
        self.n_since = n0 + taken
        self.n_steps += taken
        if flags & _AFTER:
            # reported at the end of the step that raised it, as the Python path does
            self.t = a + (self.n_since - 1) * dt
            self.kernel_flags(flags & _AFTER, dt, True)
        self.t = a + self.n_since * dt
        if flags & _kernel.FM_AT_MAGNET:
            raise at_magnet_error()
        self.capture_due()

    def steps_in_run(self, t_end: float) -> int:
        """How many whole steps :meth:`kernel_run` gives the kernel: up to ``t_end`` or the
        step after which the next camera frame is due, whichever comes first."""
        return steps_in_run(
            self.dt_s, self.t_anchor, self.n_since, self.frame_t, self.frame_tol, t_end
        )

    def kernel_flags(self, r: int, dt: float, whole: bool = False) -> None:
        """The flags ``r`` of a kernel step of ``dt`` (s) from time ``self.t`` (s): at a
        magnet raises, a capture is recorded. ``whole``: the kernel's whole step, nothing of
        :meth:`_after` done for it (the bonds, when a contact began or one broke:
        ``FM_CONTACT``, ``FM_BOND``; the captures reported; the needle's events, its step being
        the kernel's, ``FM_NEEDLE``, or its step, ``FM_NEEDLE_PY``), so it is done here, as
        :meth:`_after` would."""
        if r & _kernel.FM_AT_MAGNET:
            raise at_magnet_error()
        if r & _kernel.FM_CAPTURED:
            for m in self.bodies.marbles:
                if m.s.captured == _kernel.CAPTURED_NEW:
                    m.s.captured = 1
                    self.captures.append(m.id)
        if whole:
            t_end = self.t + dt
            if r & (_kernel.FM_CONTACT | _kernel.FM_BOND):
                self.bonds.after_step(dt, t_end, self.filtered())
            if self.captures:
                self.report_captures(t_end)
            if r & _NEEDLE_FLAGS:  # the needle's events, or its step in Python (needle.c)
                self.n_steps_py += self.needle.after_kernel(r, dt, t_end)

    def report_captures(self, t_end: float) -> None:
        for i in self.captures:
            self.events.emit(t_end, "captured", {"id": i})
        self.captures.clear()

    def _step(self, dt: float) -> None:
        self.n_steps_py += 1
        b = self.backend
        lib = b.lib
        if lib is None:
            self._step_py(dt)
            return
        self.cur_dt = dt
        if b.py_forces:
            self.forces(dt, b.fx_around_c)
        if b.dirty or self.act_py:
            r = lib.fm_pre(b.kw, dt)
            if r:
                self.kernel_flags(r, dt)
            self.bodies.space.step(dt)
            r = lib.fm_post(b.kw, dt, 0 if self.act_py else 1)
            if self.act_py:  # actuator non-idealities step in Python (actuators.py)
                self.actuators.advance(dt)
            b.dirty = False
            b.refresh()
            filtered = False
        else:
            r = b.kstep(b.kw, dt)
            filtered = self.filtered()
        if r:
            self.kernel_flags(r, dt)
        self._after(dt, self.t + dt, filtered)

    def filtered(self) -> bool:
        """The kernel's last whole step filtered the bonds' tensions (``fm_bond_filter``)."""
        c = self.bonds.c
        return bool(c.on and c.done)

    def _step_py(self, dt: float) -> None:
        self.cur_dt = dt
        self.forces(dt, self.fx_all)
        self._kinematics_py(dt)
        self._after(dt, self.t + dt)
        self.actuators.advance(dt)

    def _kinematics_py(self, dt: float) -> None:
        marbles = self.bodies.marbles
        # ---- exact drag + inertia for the constant force; pymunk gets the mean velocity
        fast_io = _FAST_BODY_IO
        for m in marbles:
            s = m.s
            if s.dt_cache != dt:
                s.decay, s.meanfac = drag_step_factors(s.c, s.mass, dt)
                s.dt_cache = dt
            c = s.c
            vix = (s.fmx + s.fcx + s.fdx + s.fex) / c
            viy = (s.fmy + s.fcy + s.fdy + s.fey) / c
            dx, dy = s.vx - vix, s.vy - viy
            vex = vix + dx * s.decay
            vey = viy + dy * s.decay
            s.vmx = vmx = vix + dx * s.meanfac
            s.vmy = vmy = viy + dy * s.meanfac
            # pymunk moves the body by v dt with the velocity it is given; give it v_end (what
            # contacts and joints must act on) and pre-shift the position so that the step's
            # displacement is the exact v_mean dt.
            pos = (s.px + (vmx - vex) * dt * _TO_E, s.py + (vmy - vey) * dt * _TO_E)
            vel = (vex * _TO_E, vey * _TO_E)
            if fast_io:
                cpb = m.cpb
                _cp_set_pos(cpb, pos)
                _cp_set_vel(cpb, vel)
            else:
                m.body.position = pos
                m.body.velocity = vel
        self.bodies.space.step(dt)
        hw, hl = self.half_width_m, self.half_length_m
        tol = 2.0 * COLLISION_SLOP_M
        needle = self.needle.present
        tip = self.needle.tip_x_m
        housings = bool(self.magnet_xy)
        for m in marbles:
            s = m.s
            old_x = s.x
            if fast_io:
                cpb = m.cpb
                v = _cp_get_vel(cpb)
                vx, vy = v.x, v.y
                q = _cp_get_pos(cpb)
                s.px, s.py = q.x, q.y
            else:
                vx, vy = m.body.velocity
                s.px, s.py = m.body.position
            s.vx, s.vy = vx * _FROM_E, vy * _FROM_E
            s.x, s.y = s.px * _FROM_E, s.py * _FROM_E
            # hard-wall guard: a marble so fast that it crossed a wall (or the needle tip) in
            # one step, where pymunk cannot see the contact, is put back against it.
            r = s.radius
            x, y = s.x, s.y
            if (
                abs(x) > hl - r + tol
                or abs(y) > hw - r + tol
                or (
                    needle
                    and old_x < tip
                    and abs(y) < r
                    and x > tip - math.sqrt(r * r - y * y) + tol
                )
            ):
                self._guard(m, old_x, tip if needle else None)
            if housings and not s.captured:
                self._check_capture(m)

    def _after(self, dt: float, t_end: float, filtered: bool = False) -> None:
        """Bookkeeping after the engine's step: bonds (``filtered``: their tensions by the
        kernel's step), captures, the needle."""
        self.bonds.after_step(dt, t_end, filtered)
        if self.captures:
            self.report_captures(t_end)
        if self.needle.present:
            self.needle.update(dt, t_end)

    def _guard(self, m: _Marble, old_x: float, tip: float | None) -> None:
        hw, hl, r = self.half_width_m, self.half_length_m, m.radius
        x, y, vx, vy = m.x, m.y, m.vx, m.vy
        if x > hl - r:
            x, vx = hl - r, min(vx, 0.0)
        elif x < -(hl - r):
            x, vx = -(hl - r), max(vx, 0.0)
        if y > hw - r:
            y, vy = hw - r, min(vy, 0.0)
        elif y < -(hw - r):
            y, vy = -(hw - r), max(vy, 0.0)
        if tip is not None and old_x < tip and abs(y) < r:
            lim = tip - math.sqrt(r * r - y * y)
            if x > lim:
                x, vx = lim, min(vx, 0.0)
        m.x, m.y, m.vx, m.vy = x, y, vx, vy
        m.body.position = (x * _TO_E, y * _TO_E)
        m.body.velocity = (vx * _TO_E, vy * _TO_E)
        m.px, m.py = m.body.position

    def _check_capture(self, m: _Marble) -> None:
        h = self.params.magnets.housing_half_m
        hx = self.housing_half_x_m
        s = m.s
        reach = s.radius + 2.0 * COLLISION_SLOP_M
        x, y = s.x, s.y
        for px, py in self.magnet_xy:
            dx = max(abs(x - px) - hx, 0.0)
            dy = max(abs(y - py) - h, 0.0)
            if dx * dx + dy * dy <= reach * reach:
                m.captured = True
                self.captures.append(m.id)
                return

    def capture_due(self) -> None:
        cam = self.camera
        tol = self.frame_tol
        if cam.next_frame_time_s > self.t + tol:
            self.frame_t = cam.next_frame_time_s
            return
        # frames are taken on the step grid: a frame time inside a step gets the state at the
        # end of that step; with a whole number of steps per frame this is exact.
        ms = self.bodies.marbles
        ids = [m.id for m in ms]
        xs = [m.s.x for m in ms]
        ys = [m.s.y for m in ms]
        while cam.next_frame_time_s <= self.t + tol:
            cam.capture(ids, xs, ys)
        self.frame_t = cam.next_frame_time_s
