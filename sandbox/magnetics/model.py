"""The full vector field model of a setup: what the simulated plant uses.

:class:`FieldModel` sums the coil field and every permanent magnet (point dipoles, including
their own field, which the controllers' simplified maps neglect) and gives the force of Eq 3
on each ferrofluid marble. :func:`build_field_model` lays out the paper's three setups.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from sandbox.errors import ParameterError
from sandbox.magnetics.fields import dipole_field_and_gradient
from sandbox.magnetics.force import (
    MarbleMaterial,
    dipole_dipole_forces,
    induced_moments,
    marble_force,
)
from sandbox.magnetics.sources import (
    HelmholtzPair,
    PointDipole,
    UniformCoil,
    moment_vector,
)

SETUPS = (1, 2, 3)


class MagnetBackend(Protocol):
    """A finite-size magnet model in place of the point dipoles
    (:class:`sandbox.magnetics.cylinder.CylinderBackend`)."""

    def field_and_gradient(
        self, points_m: np.ndarray, positions_m: np.ndarray, moments_a_m2: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """B (n, 3) in T and Jacobian (n, 3, 3) in T/m of all magnets at ``points_m``."""
        ...


class FieldModel:
    """Coil plus permanent magnets, and the force they exert on ferrofluid marbles.

    Parameters
    ----------
    magnets : sequence of PointDipole
        The permanent magnets (their angles are actuator state, see :meth:`set_actuators`).
    coil : UniformCoil or HelmholtzPair
        The coil model.
    material : MarbleMaterial
        Magnetic law of the marbles' ferrofluid.
    tilt_deg : float
        Tilt of every magnet's moment out of its plane of rotation (a placement error,
        ``placement.magnet_tilt_deg``): ``m = |m| (sin tau, -cos tau sin theta,
        cos tau cos theta)``; 0 is the paper's layout.

    Examples
    --------
    >>> from sandbox.params import default_params
    >>> fm = build_field_model(default_params(), setup=1)
    >>> fm.set_actuators(1.0, [0.0])
    >>> f = fm.marble_forces(np.array([[0.0, 0, 0]]), np.array([1.4137e-8]))
    >>> bool(f[0, 0] > 0)   # B_H + B_PM > 0: repelled from the magnet at x = -0.1 m
    True
    """

    def __init__(
        self,
        magnets: Sequence[PointDipole],
        coil: UniformCoil | HelmholtzPair,
        material: MarbleMaterial,
        magnet_backend: MagnetBackend | None = None,
        tilt_deg: float = 0.0,
        table_spec=None,
    ):
        self.magnets = list(magnets)
        # a fieldtable.TableSpec: the world's fast path interpolates the finite cylinder /
        # loop fields from tables over it; None: they are evaluated directly (this class)
        self.table_spec = table_spec
        self.tilt_deg = float(tilt_deg)
        # None: the closed-form dipoles; else a finite-size model (cylinder.CylinderBackend)
        self.magnet_backend = magnet_backend
        self.coil = coil
        self.material = material
        self.magnet_positions_m = np.array([m.position_m for m in self.magnets]).reshape(-1, 3)
        self._moments = np.array([m.moment_vector for m in self.magnets]).reshape(-1, 3)
        if self.tilt_deg != 0.0:
            self._moments = self._tilted()

    def _tilted(self) -> np.ndarray:
        """The moments with the tilt (see the class docstring), (n, 3) in A m^2."""
        st, ct = np.sin(np.radians(self.tilt_deg)), np.cos(np.radians(self.tilt_deg))
        out = [
            (st * m.moment_a_m2, ct * v[1], ct * v[2])
            for m, v in ((m, moment_vector(m.moment_a_m2, m.angle_deg)) for m in self.magnets)
        ]
        return np.array(out, float).reshape(-1, 3)

    @property
    def n_magnets(self) -> int:
        """Number of permanent magnets."""
        return len(self.magnets)

    def set_actuators(self, coil_current_a: float, magnet_angles_deg: Sequence[float] = ()) -> None:
        """Set the actual coil current (A) and magnet angles (deg about x)."""
        self.coil.current_a = float(coil_current_a)
        for mag, a in zip(self.magnets, magnet_angles_deg, strict=False):
            mag.angle_deg = float(a)
        self._moments = np.array(
            [moment_vector(m.moment_a_m2, m.angle_deg) for m in self.magnets]
        ).reshape(-1, 3)
        if self.tilt_deg != 0.0:
            self._moments = self._tilted()

    def field_and_gradient(self, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Total field (n, 3) in T and Jacobian (n, 3, 3) in T/m at ``points_m`` (n, 3)."""
        pts = np.atleast_2d(np.asarray(points_m, float))
        if self.n_magnets and self.magnet_backend is not None:
            B, J = self.magnet_backend.field_and_gradient(
                pts, self.magnet_positions_m, self._moments
            )
        elif self.n_magnets:
            B, J = dipole_field_and_gradient(pts, self.magnet_positions_m, self._moments)
        else:
            B, J = np.zeros((len(pts), 3)), np.zeros((len(pts), 3, 3))
        B = B + self.coil.field(pts)
        if isinstance(self.coil, HelmholtzPair):
            J = J + self.coil.gradient(pts)
        return B, J

    def field(self, points_m: np.ndarray) -> np.ndarray:
        """Total flux density in T, shape (n, 3)."""
        return self.field_and_gradient(points_m)[0]

    def gradient(self, points_m: np.ndarray) -> np.ndarray:
        """Total Jacobian ``dB_a/dx_b`` in T/m, shape (n, 3, 3)."""
        return self.field_and_gradient(points_m)[1]

    def check_points(self, points_m: np.ndarray) -> None:
        """Raise ParameterError if a point coincides with a magnet (the singular point)."""
        pts = np.atleast_2d(np.asarray(points_m, float))
        if not np.all(np.isfinite(pts)):
            raise ParameterError("marble position", "non-finite", "", "finite coordinates in m")
        if self.n_magnets:
            d = np.linalg.norm(pts[:, None, :] - self.magnet_positions_m[None], axis=2)
            if np.any(d < 1e-6):
                raise ParameterError(
                    "marble position",
                    "at a magnet",
                    "",
                    "at least 1e-06 m from every magnet's centre",
                )

    def marble_forces(
        self,
        points_m: np.ndarray,
        volumes_m3: np.ndarray,
        interactions: bool = False,
        cutoff_m: float = np.inf,
    ) -> np.ndarray:
        """Force of Eq 3 on each marble, plus the induced marble-marble force if asked.

        Parameters
        ----------
        points_m : numpy.ndarray, shape (n, 3)
            Marble centres in m.
        volumes_m3 : numpy.ndarray, shape (n,)
            Ferrofluid volume of each marble in m^3.
        interactions : bool
            Add the induced dipole-dipole force between marbles.
        cutoff_m : float
            Leave out the induced force between marbles this far apart or more, m.

        Returns
        -------
        numpy.ndarray, shape (n, 3)
            Force in N.
        """
        return marble_forces_of(self, points_m, volumes_m3, interactions, cutoff_m)


def marble_forces_of(model: Any, points_m, volumes_m3, interactions: bool = False,
                     cutoff_m: float = np.inf) -> np.ndarray:
    """:meth:`FieldModel.marble_forces` of any model with ``check_points``,
    ``field_and_gradient`` and ``material`` (an actuator array's model too), N, (n, 3)."""
    pts = np.atleast_2d(np.asarray(points_m, float))
    model.check_points(pts)
    vol = np.asarray(volumes_m3, float).reshape(-1)
    B, J = model.field_and_gradient(pts)
    f = marble_force(B, J, vol, model.material)
    if interactions and len(pts) > 1:
        f = f + dipole_dipole_forces(pts, induced_moments(B, vol, model.material), cutoff_m)
    return f


def _placed(params, magnets: list[PointDipole]) -> list[PointDipole]:
    """The plant's magnets moved by ``placement.magnet_offset_*`` (the controller's maps keep
    the nominal layout of :func:`magnet_layout`: the rig's placement error)."""
    pl = getattr(params, "placement", None)
    if pl is None or (pl.magnet_offset_x_m == 0.0 and pl.magnet_offset_y_m == 0.0):
        return magnets
    off = np.array([pl.magnet_offset_x_m, pl.magnet_offset_y_m, 0.0])
    return [PointDipole(m.position_m + off, m.moment_a_m2, m.angle_deg) for m in magnets]


def magnet_layout(params, setup: int) -> list[PointDipole]:
    """The permanent magnets of a setup, at rest angle 0 deg.

    Setups 1 and 2: one magnet of ``magnets.moment_a_m2`` at ``x = -distance``. Setup 3 (and
    the two-marble task): two magnets of half that moment at ``x = -distance`` (magnet 1, left)
    and ``x = +distance`` (magnet 2, right), as in the paper's "half size for a fair comparison".
    """
    if setup not in SETUPS:
        raise ParameterError("setup", setup, "", "one of 1, 2, 3")
    d = params.magnets.distance_m
    m = params.magnets.moment_a_m2
    if setup in (1, 2):
        return [PointDipole(np.array([-d, 0.0, 0.0]), m)]
    return [
        PointDipole(np.array([-d, 0.0, 0.0]), m / 2),
        PointDipole(np.array([d, 0.0, 0.0]), m / 2),
    ]


def build_field_model(params, setup: int) -> FieldModel:
    """Full vector model of Setup 1, 2 or 3 from a :class:`sandbox.params.Params` tree."""
    c = params.coil
    pl = getattr(params, "placement", None)
    tilt = pl.magnet_tilt_deg if pl is not None else 0.0
    chan = pl.channel_angle_deg if pl is not None else 0.0
    if c.model == "uniform":
        coil: UniformCoil | HelmholtzPair = UniformCoil(c.k_t_per_a, angle_deg=chan)
    else:
        if chan != 0.0:
            raise ParameterError(
                "placement.channel_angle_deg", chan, "deg", "0 with coil.model = loops"
            )
        coil = HelmholtzPair(c.loop_radius_m, c.turns)
    mk = params.marble
    material = MarbleMaterial(mk.chi, mk.demagnetisation, mk.magnetisation, mk.saturation_t)
    magnets = _placed(params, magnet_layout(params, setup))
    backend = None
    if params.magnets.model == "cylinder":
        from sandbox.magnetics.cylinder import CylinderBackend

        full = params.magnets.moment_a_m2
        # a half-moment magnet (Setup 3) is half as long, at the same polarisation
        lengths = [params.magnets.length_m * m.moment_a_m2 / full for m in magnets]
        backend = CylinderBackend([params.magnets.diameter_m] * len(magnets), lengths)
    return FieldModel(magnets, coil, material, backend, tilt_deg=tilt, table_spec=_table_spec(
        params, backend is not None or c.model == "loops"))


def _table_spec(params, finite: bool):
    """The :class:`~sandbox.magnetics.fieldtable.TableSpec` of ``field_table.*`` when a finite
    model is tabulated (checked to cover the channel), else None."""
    ft = getattr(params, "field_table", None)
    if not finite or ft is None or ft.mode != "tabulated":
        return None
    from sandbox.magnetics.fieldtable import TableSpec, check_cover

    spec = TableSpec(ft.half_length_m, ft.half_width_m, ft.step_rel)
    check_cover(spec, params.channel.half_length_m, params.channel.width_m / 2)
    return spec
