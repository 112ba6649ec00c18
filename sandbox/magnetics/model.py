"""The full vector field model of a setup: what the simulated plant uses.

:class:`FieldModel` sums the coil field and every permanent magnet (point dipoles, including
their own field, which the controllers' simplified maps neglect) and gives the force of Eq 3
on each ferrofluid marble. :func:`build_field_model` lays out the paper's three setups.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from sandbox.errors import ParameterError
from sandbox.magnetics.fastfield import ForceLaw, at_magnet_error, forces_of, moments_of
from sandbox.magnetics.fields import bj_rows, dipole_field_and_gradient
from sandbox.magnetics.force import MarbleMaterial
from sandbox.magnetics.sources import (
    HelmholtzPair,
    PointDipole,
    UniformCoil,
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
        self._set_moments()

    def _set_moments(self) -> None:
        """The moments with the tilt (see the class docstring), (n, 3) in A m^2: the
        arithmetic of the world's step (:func:`sandbox.magnetics.fastfield.moments_of`)."""
        tau = math.radians(self.tilt_deg)
        self._moments = np.array(moments_of(
            [m.moment_a_m2 for m in self.magnets], [m.angle_deg for m in self.magnets],
            math.sin(tau), math.cos(tau), tau != 0.0), float).reshape(-1, 3)

    @property
    def n_magnets(self) -> int:
        """Number of permanent magnets."""
        return len(self.magnets)

    def set_actuators(self, coil_current_a: float, magnet_angles_deg: Sequence[float] = ()) -> None:
        """Set the actual coil current (A) and magnet angles (deg about x)."""
        self.coil.current_a = float(coil_current_a)
        for mag, a in zip(self.magnets, magnet_angles_deg, strict=False):
            mag.angle_deg = float(a)
        self._set_moments()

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
                raise at_magnet_error()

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
    ``field_and_gradient`` and ``material`` (an actuator array's model too), N, (n, 3).

    The field and Jacobian come from the model's own (direct) sources; the law and the pair
    force are the plain-float ones of the world's step (:func:`sandbox.magnetics.fastfield.
    forces_of`), point by point: one definition of the force, whatever the field model."""
    pts = np.atleast_2d(np.asarray(points_m, float))
    model.check_points(pts)
    vol = np.asarray(volumes_m3, float).reshape(-1)
    B, J = model.field_and_gradient(pts)
    f = forces_of(ForceLaw(model.material), pts.tolist(), vol.tolist(), bj_rows(B, J),
                  interactions, cutoff_m)
    return np.array(f, float).reshape(-1, 3)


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


# -- parameter blocks coil.*, magnets.* and placement.* (see sandbox.blocks) ----------------------

from dataclasses import dataclass  # noqa: E402

from sandbox.params import Block, p, register_block  # noqa: E402


@register_block("coil")
@dataclass(frozen=True)
class Coil(Block):
    """Helmholtz coils: calibration, limits, electrical model, optional finite-loop geometry."""

    k_t_per_a: float = p(
        1.817e-3,
        "T/A",
        "calibration B = k I along z in the workspace",
        "paper Eq 13 (1.817 mT/A, R^2 = 0.9771)",
        0.0,
        1.0,
        True,
    )
    max_current_a: float = p(
        2.0,
        "A",
        "current limit of the driver (+-)",
        "chosen: above the paper's -1 .. +1.2 A range",
        0.0,
        50.0,
        True,
    )
    fixed_current_a: float = p(
        1.5, "A", "constant current in Setups 2 and 3", "physics notes reference set", -50.0, 50.0
    )
    resistance_ohm: float = p(
        2.0,
        "ohm",
        "resistance of the coil pair (energy I^2 R)",
        "chosen: about 2 x 200 turns of 1 mm copper at R = 10 cm",
        0.0,
        1e3,
        True,
    )
    inductance_h: float = p(
        0.01,
        "H",
        "inductance; current lags its command with L/R",
        "chosen: L/R = 5 ms, fast against the 33 ms camera period",
        0.0,
        10.0,
    )
    slew_a_per_s: float = p(
        20.0,
        "A/s",
        "slew-rate limit of the current driver",
        "chosen: a typical linear driver; matches the firmware default",
        0.0,
        1e4,
        True,
    )
    model: str = p(
        "uniform",
        "",
        "plant coil model: uniform field k I, or finite loops",
        "uniform is the paper's assumption",
        choices=("uniform", "loops"),
    )
    loop_radius_m: float = p(
        0.50,
        "m",
        "radius of each coil of the pair (loops model; Helmholtz spacing = radius)",
        "chosen large against the workspace (issue 17 item 4): at 1.5 A the coil's own "
        "gradient pulls the marble 0.29 nN at x = 5 cm (0.3 % of the ~100 nN control forces; "
        "236 nN with R = 0.10 m) and B_z falls 0.05 % at the channel ends (43 % with 0.10 m)",
        0.0,
        10.0,
        True,
    )
    turns: int = p(
        1010,
        "1",
        "turns per coil (loops model)",
        "chosen so 0.7155 mu0 N / R = 1.8163 mT/A, coil.k_t_per_a to 0.04 % (physics notes)",
        1,
        100000,
    )


@register_block("magnets")
@dataclass(frozen=True)
class Magnets(Block):
    """The permanent magnet(s) in the water plane, beside the channel ends."""

    moment_a_m2: float = p(
        3.25,
        "A m^2",
        "moment of the Setup 1/2 magnet; Setup 3 uses two of half",
        "physics notes: about a 20 x 10 mm N42 cylinder",
        0.0,
        1e3,
        True,
    )
    distance_m: float = p(
        0.10,
        "m",
        "distance of each magnet from the workspace centre",
        "physics notes: 6 cm captured the marble, 10 cm works",
        0.0,
        10.0,
        True,
    )
    housing_half_m: float = p(
        0.01,
        "m",
        "half size of the magnet housing (an obstacle)",
        "chosen: a 20 mm magnet in its mount",
        0.0,
        1.0,
        True,
    )
    servo_rate_deg_s: float = p(
        300.0, "deg/s", "servo slew rate", "chosen: hobby servo 60 deg / 0.2 s", 0.0, 1e5, True
    )
    servo_hold_w: float = p(
        0.05,
        "W",
        "servo power while holding (energy model)",
        "chosen: about 10 mA at 5 V",
        0.0,
        100.0,
    )
    servo_move_j_per_deg: float = p(
        2e-4,
        "J/deg",
        "servo energy per degree turned",
        "chosen: 1 W at 300 deg/s under load, order of magnitude",
        0.0,
        1.0,
    )
    model: str = p(
        "dipole",
        "",
        "plant magnet model: point dipole or finite cylinder (both closed forms)",
        "the paper's Eq 4 and 6 are the dipole; the cylinder: Derby & Olbert, AJP 78 (2010) 229",
        choices=("dipole", "cylinder"),
    )
    diameter_m: float = p(
        0.02,
        "m",
        "cylinder diameter (cylinder model; the moment fixes the polarisation)",
        "physics notes: a 20 x 10 mm N42 cylinder gives about 3.25 A m^2",
        0.0,
        1.0,
        True,
    )
    length_m: float = p(
        0.01,
        "m",
        "cylinder length along the moment (Setup 3's half-moment magnets are half as long)",
        "physics notes",
        0.0,
        1.0,
        True,
    )


@register_block("placement")
@dataclass(frozen=True)
class Placement(Block):
    """Placement errors of the rig: where the magnets and the channel really are."""

    magnet_offset_x_m: float = p(
        0.0, "m", "every magnet's offset along x from its nominal place", "rig preset 1 mm "
        "(hand placement against a ruler)", -0.05, 0.05,
    )
    magnet_offset_y_m: float = p(
        0.0, "m", "every magnet's offset along y", "rig preset 1 mm", -0.05, 0.05
    )
    magnet_tilt_deg: float = p(
        0.0,
        "deg",
        "tilt of every magnet's moment out of the water plane",
        "rig preset 2 deg (a mount printed or cut by hand)",
        -45.0,
        45.0,
    )
    channel_angle_deg: float = p(
        0.0,
        "deg",
        "angle between the channel's normal and the coil axis (the coil field tilts in x-z)",
        "rig preset 1 deg (a dish levelled by eye)",
        -45.0,
        45.0,
    )
