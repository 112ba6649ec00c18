"""An ensemble's added forces: one call a step for all its members (issue 26 item 2).

The members of an ensemble (:mod:`sandbox.ensemble`) are worlds of one marble stepping in
lockstep. Their added forces (registered or configured: :func:`sandbox.world.forces.registry.
configured`) are the same for every member (:func:`refusal`), so each is called once a step on
one :class:`~sandbox.world.forces.registry.ForceContext` of all the running members (a leading
members axis, :func:`~sandbox.world.forces.registry.batch_context`), and what it gives is
written beside each marble's external force as a world's own step writes it
(``World._sum_beside_external``: zeros, each force in order, then ``ext + total``). A member
whose own call fails (the call is then repeated member by member for that step) ends with the
error its run alone ends with; the others go on.

* :class:`LockstepForces`: the lean loop's (``sandbox/world/lockstep.c``: ``fm_lockstep_state``
  reads the marbles' state and the actuators into one array, ``fm_lockstep_external`` writes
  the summed force);
* :func:`per_tick_forces` and :func:`finish_flagged_step`: the per-tick path's (the members'
  structs read and written from Python, one kernel step each in ``fm_run_many``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from sandbox.world.forces.registry import (
    ForceError,
    batch_context,
    batch_key,
    evaluate,
    is_per_member,
    summed,
)


def refusal(worlds: Sequence[Any]) -> str:
    """Why the members' added forces cannot be called once for all of them on a step, or
    ``""``: a force declared per member (``per_member = True``), or members whose forces
    differ (names, implementations, parameters)."""
    first = worlds[0].added_forces
    for f in first:
        if is_per_member(f):
            return (f"the force {f.name!r} is per member (per_member = True): the members' "
                    "steps run member by member")
    keys = [batch_key(f) for f in first]
    for w in worlds[1:]:
        if [batch_key(f) for f in w.added_forces] != keys:
            return "the members' added forces differ (names, implementations or parameters)"
    return ""


def only_for_added_forces(w: Any) -> bool:
    """Whether world ``w``'s next step needs Python only for its added forces (else it would
    go to the kernel whole: :meth:`sandbox.world.backend.Backend.refresh`'s predicate
    without them): one marble, no needle, no Python built-in effect or actuator error."""
    b = w.backend
    return bool(
        w.added_forces and b.lib is not None and not b.dirty and not b.py_builtin
        and not w.stepper.act_py and len(w.bodies.marbles) == 1 and not w.needle.present
    )


def _evaluate_all(
    forces: Sequence[Any], ctx_of: Callable[[Any], Any], rows: int
) -> tuple[list[np.ndarray], dict[int, ForceError]]:
    """Each force on all ``rows`` members at once (``ctx_of(slice(None))``); if one fails,
    member by member (``ctx_of(slice(r, r + 1))``): the failing members' errors by row."""
    try:
        ctx = ctx_of(slice(None))
        return [evaluate(f, ctx, True) for f in forces], {}
    except ForceError:
        vals = [np.zeros((rows, 1, 2)) for _ in forces]
        failed: dict[int, ForceError] = {}
        for r in range(rows):
            one = ctx_of(slice(r, r + 1))
            try:
                for v, f in zip(vals, forces, strict=True):
                    v[r] = evaluate(f, one, True)[0]
            except ForceError as e:
                failed[r] = e
        return vals, failed


class LockstepForces:
    """The added forces of a lean loop's members (``sandbox.ensemble._Lockstep``).

    Parameters
    ----------
    worlds : sequence of World
        The members (one marble each, the same added forces: :func:`refusal`).
    lib, ffi
        The compiled kernel and its cffi.
    lockstep
        The loop's ``fm_lockstep`` struct (its ``status`` says who runs).
    n_cols : int
        The struct's magnets per member (``fm_lockstep.n_mag``).
    """

    def __init__(self, worlds: Sequence[Any], lib: Any, ffi: Any, lockstep: Any, n_cols: int):
        w0 = worlds[0]
        self.lib, self.e = lib, lockstep
        self.forces = tuple(w0.added_forces)
        self.n = len(worlds)
        ms = [w.bodies.marbles[0] for w in worlds]
        self.ids, self.kinds = tuple(w0.marble_ids), tuple(w0.kinds())
        # fixed for the run: the marble's radius, volume, mass and external force
        self.radius = np.array([[m.radius for m in ms]], float).T
        self.volume = np.array([[m.volume for m in ms]], float).T
        self.mass = np.array([[m.mass for m in ms]], float).T
        self.ext = np.array([(m.ext_x, m.ext_y) for m in ms], float)
        self.params = [w.params for w in worlds]
        self.n_mag = w0.actuators.n_magnets
        self.dt = w0.dt_s
        self.hl, self.hw = w0.half_length_m, w0.half_width_m
        self.state = np.zeros((self.n, 5 + n_cols))
        self._state_c = ffi.from_buffer("double[]", self.state)
        self.fe = np.zeros((self.n, 2))
        self._fe_c = ffi.from_buffer("double[]", self.fe)
        self.all = np.arange(self.n)
        #: each force's last values, (n, 1, 2) N (World.forces() of a member: record())
        self.last: dict[str, np.ndarray] = {f.name: np.zeros((self.n, 1, 2)) for f in self.forces}

    def at(self, t_s: float, status: np.ndarray, ended: int) -> dict[int, ForceError]:
        """The forces at step start ``t_s`` (s) for every running member (``status == 0``),
        written beside their external force; the members whose own call fails get status
        ``ended`` and are returned with their error."""
        every = not status.any()
        run = self.all if every else np.flatnonzero(status == 0)
        if run.size == 0:
            return {}
        self.lib.fm_lockstep_state(self.e, self._state_c)
        st = self.state if every else self.state[run]

        def ctx_of(k: slice) -> Any:
            rows = run[k]
            if rows.size == self.n:
                ps, r, v, m = self.params, self.radius, self.volume, self.mass
            else:
                ps = [self.params[i] for i in rows.tolist()]
                r, v, m = self.radius[rows], self.volume[rows], self.mass[rows]
            s = st[k]
            return batch_context(
                t_s, self.dt, self.hl, self.hw, self.ids, self.kinds, ps, s[:, 0:1],
                s[:, 1:2], s[:, 2:3], s[:, 3:4], r, v, m, s[:, 4], s[:, 5 : 5 + self.n_mag],
            )

        vals, failed = _evaluate_all(self.forces, ctx_of, run.size)
        out = {int(run[r]): e for r, e in failed.items()}
        for i in out:
            status[i] = ended
        if failed:
            keep = np.ones(run.size, bool)
            keep[list(failed)] = False
            run, vals, every = run[keep], [v[keep] for v in vals], False
        total = summed(vals, run.size, 1)[:, 0, :]
        if every:
            np.add(self.ext, total, out=self.fe)
            for f, v in zip(self.forces, vals, strict=True):
                self.last[f.name] = v
        else:
            self.fe[run] = self.ext[run] + total
            for f, v in zip(self.forces, vals, strict=True):
                self.last[f.name][run] = v
        self.lib.fm_lockstep_external(self.e, self._fe_c)
        return out

    def record(self, w: Any, i: int) -> None:
        """Member ``i``'s world reports the forces' last values (``World.forces()``)."""
        w.record_forces({name: v[i] for name, v in self.last.items()})


def per_tick_forces(ws: Sequence[Any]) -> tuple[list[int], dict[int, ForceError]]:
    """The added forces of worlds ``ws`` (one marble each, the same forces, their steps
    starting at the same time) called once for all and written beside each marble's external
    force; returns the rows ready for their kernel step and the failing rows' errors."""
    w0 = ws[0]
    ss = [w.bodies.marbles[0].s for w in ws]
    state = np.array([(s.x, s.y, s.vx, s.vy, s.radius, s.mass) for s in ss], float)
    vol = np.array([[w.bodies.marbles[0].volume] for w in ws], float)
    cur = np.array([w.actuators.current_a for w in ws], float)
    ang = np.array([w.actuators.angles_deg for w in ws], float).reshape(len(ws), -1)
    fs = w0.added_forces
    ids, kinds = tuple(w0.marble_ids), tuple(w0.kinds())

    def ctx_of(k: slice) -> Any:
        st = state[k]
        return batch_context(
            w0.stepper.t, w0.dt_s, w0.half_length_m, w0.half_width_m, ids, kinds,
            [w.params for w in ws[k]], st[:, 0:1], st[:, 1:2], st[:, 2:3], st[:, 3:4],
            st[:, 4:5], vol[k], st[:, 5:6], cur[k], ang[k],
        )

    vals, failed = _evaluate_all(fs, ctx_of, len(ws))
    total = summed(vals, len(ws), 1)[:, 0, :].tolist()
    ready = [r for r in range(len(ws)) if r not in failed]
    for r in ready:
        w = ws[r]
        m = w.bodies.marbles[0]
        fx, fy = total[r]
        m.fex = m.ext_x + fx
        m.fey = m.ext_y + fy
        w.record_forces({f.name: v[r] for f, v in zip(fs, vals, strict=True)})
        w.stepper.cur_dt = w0.dt_s
    return ready, failed


def finish_flagged_step(w: Any, flags: int) -> None:
    """The rest of world ``w``'s own step (``Stepper._step``, ``Stepper.step``) after its
    kernel step raised ``flags``: a capture reported at the step's end, or at a magnet
    (raises, as the step does)."""
    st = w.stepper
    dt = w.dt_s
    st.kernel_flags(flags, dt)
    if st.captures:  # Stepper._after: reported at the end of the step
        st.report_captures(st.t + dt)
    st.n_since += 1
    st.t = st.t_anchor + st.n_since * dt
    st.n_steps += 1
    if st.frame_t <= st.t + st.frame_tol:
        st.capture_due()
