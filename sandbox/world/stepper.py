"""The step loop: time keeping, one step (forces, exact drag, pymunk, read-back, guard,
capture), the batched kernel runs, camera frames. Two backends give the same bits: the
Python path here and the compiled kernel (:mod:`sandbox.world.backend`).
"""

from __future__ import annotations

import math

import numpy as np

from sandbox.errors import ParameterError, check_finite
from sandbox.magnetics.fastfield import at_magnet_error
from sandbox.world import engine_adapter
from sandbox.world import kernel as _kernel
from sandbox.world.bodies import Event, _Marble
from sandbox.world.flow import FlowField
from sandbox.world.forces import BUILTIN
from sandbox.world.forces.drag import step_factors as drag_step_factors
from sandbox.world.forces.registry import Apply, ForceContext, evaluate
from sandbox.world.state import WorldState
from sandbox.world.units import (
    _FROM_E,
    _TO_E,
    COLLISION_SLOP_M,
)

_BODY_IO = engine_adapter.body_io()
_FAST_BODY_IO = _BODY_IO is not None
if _BODY_IO is not None:
    _cp_set_pos, _cp_set_vel, _cp_get_pos, _cp_get_vel = _BODY_IO



# each built-in effect's slot, by its step function (the world writes what it returns there)
_SLOT = {f.apply: f.slot for f in BUILTIN if f.apply is not None}


class _EffectState:
    """The built-in effects' state the world keeps (and snapshots): what the forces' context
    (:class:`~sandbox.world.forces.ForceContext`) hands them as ``state``."""

    __slots__ = ("_w",)

    def __init__(self, world: WorldState):
        self._w = world

    @property
    def last_act(self) -> tuple[float, tuple[float, ...]] | None:
        return self._w._last_act

    @last_act.setter
    def last_act(self, v: tuple[float, tuple[float, ...]] | None) -> None:
        self._w._last_act = v

    @property
    def flow(self) -> FlowField | None:
        return self._w._flow

    @flow.setter
    def flow(self, v: FlowField | None) -> None:
        self._w._flow = v


class StepperMixin(WorldState):
    """The step loop of :class:`sandbox.world.world.World`."""

    @property
    def t_s(self) -> float:
        """Simulated time in s."""
        return self._t

    def step(self, dt_s: float | None = None) -> None:
        """One physics step of ``dt_s`` (default ``sim.dt_s``)."""
        if dt_s is None:
            dt = self.dt_s
            if self._kfast:
                r = self._kstep(self._kw, dt)
                if r:
                    self._kernel_flags(r, dt)
            else:
                self._step(dt)
            self._n_since += 1
            self._t = self._t_anchor + self._n_since * dt
        else:
            dt = self._check_dt(dt_s, self.dt_max_s())
            self._step(dt)
            self._t_anchor = self._t + dt
            self._n_since = 0
            self._t = self._t_anchor
        self.n_steps += 1
        if self._frame_t <= self._t + self._frame_tol:  # _capture_due's test, cached
            self._capture_due()

    def advance_to(self, t_s: float) -> None:
        """Step until plant time ``t_s``.

        Full steps of ``sim.dt_s`` are taken while they fit; a shorter last step lands on
        ``t_s`` exactly. A control period that is a whole number of steps (the default 1/30 s
        is 10 steps of 1/300 s) never needs one, so time stays on the step grid.
        """
        t_s = check_finite("t_s", t_s, "s")
        dt = self.dt_s
        tol = 1e-6 * dt
        if t_s < self._t - tol:
            raise ParameterError("t_s", t_s, "s", f">= current time {self._t:.9g}")
        while self._t + dt <= t_s + tol:
            if self._kfast:
                self._kernel_run(t_s + tol)
            else:
                self.step()
        rest = t_s - self._t
        if rest > tol:
            self.step(rest)

    def _kernel_run(self, t_end: float) -> None:
        """Whole steps in one kernel call, up to ``t_end`` or the next camera frame.

        The same steps as calling :meth:`step` in a loop (time on the same grid, the frame
        taken after the same step).
        """
        self._after_kernel_run(self._krun(self._kw, self.dt_s, self._steps_in_run(t_end)))

    def _after_kernel_run(self, r: int) -> None:
        """Time, step count, captures and the at-magnet error from a kernel call's result
        ``r`` (steps taken << 8 | flags); the ensemble's ``fm_run_many`` members use it too."""
        dt, a, n0 = self.dt_s, self._t_anchor, self._n_since
        taken, flags = r >> 8, r & 0xFF
        self._n_since = n0 + taken
        self.n_steps += taken
        if flags & _kernel.FM_CAPTURED:
            # reported at the end of the step that raised it, as the Python path does
            self._t = a + (self._n_since - 1) * dt
            self._kernel_flags(flags & _kernel.FM_CAPTURED, dt)
        self._t = a + self._n_since * dt
        if flags & _kernel.FM_AT_MAGNET:
            raise at_magnet_error()
        self._capture_due()

    def _steps_in_run(self, t_end: float) -> int:
        """How many whole steps :meth:`_kernel_run` gives the kernel: up to ``t_end`` or the
        step after which the next camera frame is due, whichever comes first."""
        dt, a, n0 = self.dt_s, self._t_anchor, self._n_since

        # the predicates of the step-by-step loop, with the same float expressions
        def fits(k: int) -> bool:  # advance_to would take step k
            return a + (n0 + k - 1) * dt + dt <= t_end

        nf, ftol = self._frame_t, self._frame_tol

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

    def _kernel_flags(self, r: int, dt: float) -> None:
        if r & _kernel.FM_AT_MAGNET:
            raise at_magnet_error()
        if r & _kernel.FM_CAPTURED:
            for m in self._marbles:
                if m.s.captured == _kernel.CAPTURED_NEW:
                    m.s.captured = 1
                    self._captures.append(m.id)
            if self._kfast:  # otherwise _after reports them
                self._report_captures(self._t + dt)

    def _report_captures(self, t_end: float) -> None:
        for i in self._captures:
            self.events.append(Event(t_end, "captured", {"id": i}))
        self._captures.clear()

    def _step(self, dt: float) -> None:
        self.n_steps_py += 1
        lib = self._klib
        if lib is None:
            self._step_py(dt)
            return
        self._cur_dt = dt
        if self._py_forces:
            self._forces_py(dt, self._fx_around_c)
        if self._kdirty or self._act_py:
            r = lib.fm_pre(self._kw, dt)
            if r:
                self._kernel_flags(r, dt)
            self._space.step(dt)
            r = lib.fm_post(self._kw, dt, 0 if self._act_py else 1)
            if self._act_py:  # actuator non-idealities step in Python (actuators.py)
                self.actuators.advance(dt)
            self._kdirty = False
            self._kernel_refresh()
        else:
            r = self._kstep(self._kw, dt)
        if r:
            self._kernel_flags(r, dt)
        self._after(dt, self._t + dt)

    def _step_py(self, dt: float) -> None:
        self._cur_dt = dt
        self._forces_py(dt, self._fx_all)
        self._kinematics_py(dt)
        self._after(dt, self._t + dt)
        self.actuators.advance(dt)

    def _new_force_context(self) -> ForceContext:
        """This world's :class:`~sandbox.world.forces.ForceContext` (its per-world entries)."""
        return ForceContext(
            self.params, self.field_model, self._fast, self.actuators, self.half_length_m,
            self.half_width_m, self.rng, _EffectState(self),
        )

    def force_context(self, dt_s: float) -> ForceContext:
        """The context the forces see on this world's next step of ``dt_s``, its arrays made
        now (see :class:`~sandbox.world.forces.ForceContext`)."""
        ctx = self._new_force_context()
        ctx.cache = self._fctx.cache
        ctx.begin_step(self._t, dt_s, list(self._marbles), list(self._fms), dict(self._joints))
        return ctx.freeze()

    def _forces_py(self, dt: float, effects: tuple[Apply, ...]) -> None:
        """The registry's effects on the Python side (all, or those the kernel does not do):
        each a function of the step's context; the world writes what it returns."""
        ctx = self._fctx
        ctx.begin_step(self._t, dt, self._marbles, self._fms, self._joints)
        for apply in effects:
            out = apply(ctx)
            if out is None:
                continue
            slot = _SLOT[apply]
            if slot == "magnetic":
                for m, f in zip(self._fms, out, strict=True):
                    s = m.s
                    s.fmx, s.fmy = f[0], f[1]
            elif slot == "capillary":
                for m, f in zip(self._marbles, out, strict=True):
                    s = m.s
                    s.fcx, s.fcy = f[0], f[1]
            elif slot == "disturbance":
                for m, f in zip(self._marbles, out, strict=True):
                    s = m.s
                    s.fdx, s.fdy = f[0], f[1]
            elif slot == "drag":  # the drag law: this step's coefficients
                re = self._re
                for m, (c, r) in zip(self._marbles, out, strict=True):
                    re[m.id] = r
                    s = m.s
                    if c != s.c:
                        s.c = c
                        s.dt_cache = -1.0
            else:  # walls, flow: summed with the registered forces
                self._rig_forces[slot] = out
        if self._plugins or self._rig_sum:
            self._sum_beside_external(ctx)

    def _sum_beside_external(self, ctx: ForceContext) -> None:
        """Sum walls, flow and the registered forces (each checked: :func:`~sandbox.world.
        forces.evaluate`) into each marble's force, beside its external force."""
        n = len(self._marbles)
        total = np.zeros((n, 2))
        last: dict[str, np.ndarray] = {}
        for name, fi in self._rig_forces.items():
            last[name] = fi
            total += fi
        in_c = self._klib is not None
        for f in self._plugins:
            fi = evaluate(f, ctx, in_c)
            last[f.name] = fi
            total += fi
        self._plugin_forces = last
        for m, (fx, fy) in zip(self._marbles, total.tolist(), strict=True):
            m.fex = m.ext_x + fx
            m.fey = m.ext_y + fy

    def _kinematics_py(self, dt: float) -> None:
        marbles = self._marbles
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
        self._space.step(dt)
        hw, hl = self.half_width_m, self.half_length_m
        tol = 2.0 * COLLISION_SLOP_M
        needle = self._needle_shape is not None
        tip = self.params.needle.tip_x_m - self.params.needle.tip_radius_m
        housings = self._housings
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

    def _after(self, dt: float, t_end: float) -> None:
        """Bookkeeping after the engine's step: bonds, captures, the needle."""
        if self._joints:
            self._check_detach(dt, t_end)
        if self._touch:
            self._attach(t_end)
        if self._captures:
            self._report_captures(t_end)
        if self._needle_shape is not None:
            self._needle_update(dt, t_end)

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
        hx = self._housing_half_x
        s = m.s
        reach = s.radius + 2.0 * COLLISION_SLOP_M
        x, y = s.x, s.y
        for px, py in self._magnet_xy:
            dx = max(abs(x - px) - hx, 0.0)
            dy = max(abs(y - py) - h, 0.0)
            if dx * dx + dy * dy <= reach * reach:
                m.captured = True
                self._captures.append(m.id)
                return

    def _capture_due(self) -> None:
        cam = self.camera
        tol = self._frame_tol
        if cam.next_frame_time_s > self._t + tol:
            self._frame_t = cam.next_frame_time_s
            return
        # frames are taken on the step grid: a frame time inside a step gets the state at the
        # end of that step; with a whole number of steps per frame this is exact.
        ms = self._marbles
        ids = [m.id for m in ms]
        xs = [m.s.x for m in ms]
        ys = [m.s.y for m in ms]
        while cam.next_frame_time_s <= self._t + tol:
            cam.capture(ids, xs, ys)
        self._frame_t = cam.next_frame_time_s
