"""The actuation maps' inversion models: which model of the force a map inverts.

A map is a setup's geometry (:mod:`sandbox.magnetics.actuation`: where the magnets are, what
turns, the closed forms of its on-axis model) times one of these inverses, combined by one
rule (:meth:`~sandbox.magnetics.actuation.GeometryTimesInverse.command`:
``inverse.command(geometry, f, x)``, and the same for ``force``):

* :data:`PAPER`: the paper's simplified model (``B = B_H`` at the marble), where the geometry
  has one of its own (Setups 2, 3 and two marbles), else its on-axis model (Setup 1's Eq 8
  already keeps the magnet's own field);
* :data:`AXIS`: the full on-axis model, the magnets' own fields included
  (:func:`sandbox.magnetics.onaxis.axis_force`);
* :class:`VectorInverse`: the full vector model of the nominal parameters (``control.map =
  vector``): the on-axis inverse with the nominal Langevin law where it has an answer (it
  *is* the vector model when :func:`~sandbox.magnetics.onaxis.axis_is_exact`), else refined
  by a fixed point on the vector model (:func:`refine_vector`).

A geometry offers its closed forms under the names these inverses call: ``solve_paper``
(None when its paper model is its on-axis one), ``solve_axis``, ``solve_langevin(law, ...)``
(None where it has no answer), ``force_paper``, ``force_axis`` and ``n_marbles``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from sandbox.jit import as_vector
from sandbox.magnetics.onaxis import LangevinLaw
from sandbox.magnetics.plant_io import ActuationResult, ActuatorCommand

MAP_MODELS = ("paper", "axis", "vector")


class Geometry(Protocol):
    """What an inverse needs of a setup's geometry (see the module's docstring)."""

    n_marbles: int
    solve_paper: Callable[[Any, Any], ActuationResult] | None

    def solve_axis(self, f_des_n: Any, x_m: Any) -> ActuationResult: ...

    def solve_langevin(self, law: LangevinLaw, f_des_n: Any,
                       x_m: Any) -> ActuationResult | None: ...

    def force_paper(self, command: ActuatorCommand, x_m: Any) -> np.ndarray: ...

    def force_axis(self, command: ActuatorCommand, x_m: Any) -> np.ndarray: ...


class LinearGeometry(Geometry, Protocol):
    """A geometry whose force is linear in its actuators' cosines (the two-marble map's):
    what a planner (MPC) linearises with :meth:`PaperInverse.force_matrix` and the others."""

    def matrix(self, x_m: Any) -> np.ndarray: ...

    def axis_force_matrix(self, x_m: Any,
                          cosines: Any = None) -> tuple[np.ndarray, np.ndarray]: ...


class PaperInverse:
    """The paper's model: the geometry's own simplified inverse, else its on-axis one."""

    name = "paper"

    def force_matrix(self, geom: LinearGeometry, x_m: Any,
                     cosines: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """``F ~ f0 + R C``: the paper's model is linear, ``f0 = 0`` (Eq 17)."""
        return np.zeros(geom.n_marbles), geom.matrix(x_m)

    def command(self, geom: Geometry, f_des_n: Any, x_m: Any) -> ActuationResult:
        solve = geom.solve_paper
        return geom.solve_axis(f_des_n, x_m) if solve is None else solve(f_des_n, x_m)

    def force(self, geom: Geometry, command: ActuatorCommand, x_m: Any) -> np.ndarray:
        return geom.force_paper(command, x_m)


class AxisInverse:
    """The full on-axis model (the magnets' own fields included)."""

    name = "axis"

    def command(self, geom: Geometry, f_des_n: Any, x_m: Any) -> ActuationResult:
        return geom.solve_axis(f_des_n, x_m)

    def force(self, geom: Geometry, command: ActuatorCommand, x_m: Any) -> np.ndarray:
        return geom.force_axis(command, x_m)

    def force_matrix(self, geom: LinearGeometry, x_m: Any,
                     cosines: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """``F ~ f0 + R C``: the on-axis model linearised at ``cosines``."""
        return geom.axis_force_matrix(x_m, cosines)


PAPER = PaperInverse()
AXIS = AxisInverse()


@dataclass(frozen=True)
class VectorInverse:
    """The nominal vector model: its force on the axis, its magnetisation law, and whether
    the on-axis closed form is exactly it (:func:`~sandbox.magnetics.onaxis.axis_is_exact`).

    Parameters
    ----------
    force_fn : callable
        ``(command, x_m) -> F_x`` (N) of the nominal vector model (:func:`vector_force_fn`).
    law : LangevinLaw or None
        The nominal marble's Langevin law (None: linear).
    exact : bool
        The on-axis inverse with ``law`` is the vector model: nothing to refine.
    """

    force_fn: Callable[[ActuatorCommand, Any], np.ndarray]
    law: LangevinLaw | None = None
    exact: bool = False
    name = "vector"

    def command(self, geom: Geometry, f_des_n: Any, x_m: Any) -> ActuationResult:
        """The on-axis inverse with the nominal law, refined on the vector model unless that
        is exact; where it has no answer, the reference :func:`refine_vector_ref`."""
        law = self.law
        first = geom.solve_langevin(law, f_des_n, x_m) if law is not None else None
        if first is None or first.reason == "singular":
            return refine_vector_ref(geom, self.force_fn, f_des_n, x_m)
        if self.exact:  # the closed form is the vector model here: nothing to refine
            return first
        n = geom.n_marbles
        return refine_vector(self.force_fn, as_vector(f_des_n)[:n], as_vector(x_m)[:n], first,
                             lambda f, x: start(geom, law, f, x))

    def force(self, geom: Geometry, command: ActuatorCommand, x_m: Any) -> np.ndarray:
        return self.force_fn(command, x_m)

    def force_matrix(self, geom: LinearGeometry, x_m: Any,
                     cosines: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """``F ~ f0 + R C``: the on-axis model linearised at ``cosines`` (a planner's model;
        the vector model's own force is :meth:`force`)."""
        return geom.axis_force_matrix(x_m, cosines)


def inverse_of(model: str, vector: VectorInverse | None) -> PaperInverse | AxisInverse | \
        VectorInverse:
    """The inverse of ``control.map = model``: ``vector`` without a nominal vector model is
    the on-axis one."""
    if model == "paper":
        return PAPER
    if model == "vector" and vector is not None:
        return vector
    return AXIS


def check_model(model: str) -> None:
    """A typed error naming ``control.map`` unless ``model`` is one of :data:`MAP_MODELS`."""
    if model not in MAP_MODELS:
        from sandbox.errors import ParameterError

        raise ParameterError("control.map", model, "", "one of " + ", ".join(MAP_MODELS))


def start(geom: Geometry, law: LangevinLaw | None, f_des_n: Any, x_m: Any) -> ActuationResult:
    """The vector inverse for one refinement step: the Langevin-aware on-axis inverse when
    the nominal law is Langevin and it has an answer, else the on-axis one."""
    res = geom.solve_langevin(law, f_des_n, x_m) if law is not None else None
    return geom.solve_axis(f_des_n, x_m) if res is None else res


def refine_vector(
    fx: Callable[[ActuatorCommand, Any], np.ndarray],
    f_des: np.ndarray,
    x: np.ndarray,
    first: ActuationResult,
    solve: Callable[[Any, Any], ActuationResult],
    iters: int = 4,
    tol: float = 1e-4,
) -> ActuationResult:
    """Fixed-point correction of the requested force so the vector model ``fx`` gives
    ``f_des``.

    Stops when every force is within ``tol`` (relative) of ``f_des`` or the command
    saturates. ``solve`` is the inverse each step re-solves with. It runs only for nominal
    models the on-axis closed form does not match exactly, usually one evaluation from the
    Langevin-aware start; :func:`refine_vector_ref`, the linear on-axis start, is the
    reference (``tests/control/test_vector_map.py``).
    """
    res = first
    req = f_des.copy()
    got = None
    for _ in range(iters):
        try:
            got = fx(res.command, x)
        except Exception:  # at a magnet: keep the on-axis answer
            return res
        err = f_des - got
        if res.saturated or all(
            abs(e) <= tol * max(abs(fd), 1e-9)
            for e, fd in zip(err.tolist(), f_des.tolist(), strict=True)
        ):
            break
        req = req + err
        res = solve(req, x)
        got = None
    # the force of the final command (already evaluated when the loop stopped on it)
    force = fx(res.command, x) if got is None else got
    return ActuationResult(res.command, res.saturated, force, res.reason)


def refine_vector_ref(geom: Geometry, fx: Callable[[ActuatorCommand, Any], np.ndarray],
                      f_des_n: Any, x_m: Any, iters: int = 4,
                      tol: float = 1e-4) -> ActuationResult:
    """The vector map the first way: the fixed point on the vector model from the linear
    on-axis inverse; the reference of the Langevin-aware start, and the map's answer where
    the start has none."""
    n = geom.n_marbles
    f, x = as_vector(f_des_n)[:n], as_vector(x_m)[:n]
    return refine_vector(fx, f, x, geom.solve_axis(f, x), geom.solve_axis, iters, tol)


def vector_force_fn(field_model: Any, volume_m3: float
                    ) -> Callable[[ActuatorCommand, Any], np.ndarray]:
    """``(command, x) -> F_x`` on the axis from the full vector model (nominal parameters).

    When the field model has a plain-float twin of ``FieldModel.marble_forces``
    (:func:`sandbox.magnetics.fastfield.fast_kernel_for`, parity-tested against it) it
    evaluates the same formulas at a fraction of the cost: the map runs it up to five times
    a tick. Any other model goes through ``marble_forces`` itself.
    """
    from sandbox.magnetics.fastfield import fast_kernel_for

    fast = fast_kernel_for(field_model)
    n_mag = field_model.n_magnets

    def angles_of(command: ActuatorCommand) -> list[float]:
        angles = list(command.magnet_angles_deg) + [0.0] * (n_mag - len(command.magnet_angles_deg))
        return angles[:n_mag]

    if fast is not None:

        def fx_fast(command: ActuatorCommand, x_m) -> np.ndarray:
            fast.set_actuators(command.coil_current_a, angles_of(command))
            return np.array([fast.force(v, 0.0, 0.0, volume_m3)[0]
                             for v in as_vector(x_m).tolist()])

        return fx_fast

    def fx(command: ActuatorCommand, x_m) -> np.ndarray:
        x = as_vector(x_m)
        field_model.set_actuators(command.coil_current_a, angles_of(command))
        pts = np.zeros((len(x), 3))
        pts[:, 0] = x
        return field_model.marble_forces(pts, np.full(len(x), volume_m3))[:, 0]

    return fx

