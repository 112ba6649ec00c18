"""Field sources: permanent magnets as point dipoles, and the Helmholtz coils.

Geometry: x runs along the channel, y across it, z up out of the water; the water surface is
z = 0. A magnet turns about the channel axis x; its angle ``theta`` (Eq 9) is measured from +z,
so the moment is ``|m| (0, -sin theta, cos theta)`` (a right-handed rotation about +x).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sandbox.errors import ParameterError, check_finite, check_range
from sandbox.magnetics.fastfield import moments_of, uniform_coil_xz
from sandbox.magnetics.fields import loop_field, numerical_gradient
from sandbox.physics import MU0


def cylinder_volume_m3(diameter_m: float, length_m: float) -> float:
    """Volume ``pi (D/2)^2 L`` of a cylinder magnet in m^3 (sizes in m)."""
    return math.pi * (diameter_m / 2) ** 2 * length_m


def moment_from_cylinder(remanence_t: float, diameter_m: float, length_m: float) -> float:
    """Dipole moment ``m = Br V / mu0`` of a uniformly magnetised cylinder, in A m^2.

    Examples
    --------
    >>> round(moment_from_cylinder(1.32, 0.02, 0.01), 2)  # 20 x 10 mm N42
    3.3
    """
    check_range("remanence_t", remanence_t, "T", 0.0, 2.0, lo_open=True)
    check_range("diameter_m", diameter_m, "m", 0.0, None, lo_open=True)
    check_range("length_m", length_m, "m", 0.0, None, lo_open=True)
    return remanence_t * cylinder_volume_m3(diameter_m, length_m) / MU0


def moment_vector(moment_a_m2: float, angle_deg: float) -> np.ndarray:
    """Moment vector of a magnet at ``angle_deg`` about x (0 deg = +z), shape (3,): the
    untilted :func:`~sandbox.magnetics.fastfield.moments_of`."""
    return np.array(moments_of([moment_a_m2], [angle_deg], 0.0, 1.0, False)[0])


@dataclass
class PointDipole:
    """A permanent magnet modelled as a point dipole.

    Attributes
    ----------
    position_m : numpy.ndarray, shape (3,)
        Centre of the magnet in m.
    moment_a_m2 : float
        Magnitude of the moment in A m^2 (> 0).
    angle_deg : float
        Orientation about the channel axis x (Eq 9; 0 deg is the moment along +z).
    """

    position_m: np.ndarray
    moment_a_m2: float
    angle_deg: float = 0.0

    def __post_init__(self) -> None:
        self.position_m = np.asarray(self.position_m, float).reshape(3)
        for i, v in enumerate(self.position_m):
            check_finite(f"magnet.position_m[{i}]", v, "m")
        check_range("magnet.moment_a_m2", self.moment_a_m2, "A m^2", 0.0, None, lo_open=True)
        check_finite("magnet.angle_deg", self.angle_deg, "deg")

    @property
    def moment_vector(self) -> np.ndarray:
        """Moment vector in A m^2, shape (3,)."""
        return moment_vector(self.moment_a_m2, self.angle_deg)


@dataclass
class UniformCoil:
    """The coil pair as its calibration: a uniform ``B = k I`` along z (Eq 13)."""

    k_t_per_a: float = 1.817e-3
    current_a: float = 0.0
    #: the channel's tilt against the coil axis in the x-z plane, deg (a placement error,
    #: ``placement.channel_angle_deg``): ``B = k I (sin a, 0, cos a)`` in the channel's frame
    angle_deg: float = 0.0

    def field(self, points_m: np.ndarray) -> np.ndarray:
        """Field in T at ``points_m`` (n, 3): ``(0, 0, k I)`` everywhere (tilted by
        ``angle_deg``: :func:`uniform_coil_xz`)."""
        out = np.zeros((np.shape(points_m)[0], 3))
        if self.angle_deg == 0.0:  # B_x stays +0.0 (k I * sin 0 is -0.0 for I < 0)
            out[:, 2] = self.k_t_per_a * self.current_a
            return out
        a = math.radians(self.angle_deg)
        out[:, 0], out[:, 2] = uniform_coil_xz(self.k_t_per_a, self.current_a, math.sin(a),
                                               math.cos(a))
        return out

    def gradient(self, points_m: np.ndarray) -> np.ndarray:
        """Zero Jacobian, shape (n, 3, 3): the paper's assumption."""
        return np.zeros((np.shape(points_m)[0], 3, 3))


@dataclass
class HelmholtzPair:
    """A finite Helmholtz pair: two coaxial loops at z = +-spacing/2 around the workspace.

    Parameters
    ----------
    radius_m : float
        Radius of each coil in m.
    turns : int
        Turns per coil.
    spacing_m : float or None
        Distance between the coils in m (None: the Helmholtz condition, spacing = radius).
    current_a : float
        Current in A (positive: B along +z).

    Examples
    --------
    >>> h = HelmholtzPair(0.10, 202)
    >>> round(h.k_t_per_a * 1e3, 3)  # mT/A at the centre, cf. Eq 13
    1.816
    """

    radius_m: float
    turns: int
    spacing_m: float | None = None
    current_a: float = 0.0

    def __post_init__(self) -> None:
        check_range("coil.loop_radius_m", self.radius_m, "m", 0.0, None, lo_open=True)
        if int(self.turns) < 1:
            raise ParameterError("coil.turns", self.turns, "1", ">= 1")
        if self.spacing_m is None:
            self.spacing_m = self.radius_m

    @property
    def k_t_per_a(self) -> float:
        """Field per ampere at the centre, in T/A."""
        return float(self.field(np.zeros((1, 3)), current_a=1.0)[0, 2])

    def field(self, points_m: np.ndarray, current_a: float | None = None) -> np.ndarray:
        """Field in T at points (n, 3), summed over the two loops."""
        i = self.current_a if current_a is None else current_a
        ni = self.turns * i
        h = (self.radius_m if self.spacing_m is None else self.spacing_m) / 2
        return loop_field(points_m, self.radius_m, h, ni) + loop_field(
            points_m, self.radius_m, -h, ni
        )

    def gradient(self, points_m: np.ndarray) -> np.ndarray:
        """Jacobian in T/m (central differences of the exact field, step 1e-5 radius)."""
        return numerical_gradient(self.field, points_m, 1e-5 * self.radius_m)

    def uniformity(self, half_length_m: float, n: int = 201) -> dict[str, float]:
        """Field deviation and gradient along the channel axis over ``|x| <= half_length_m``.

        Returns the relative deviation of B_z from its centre value (max over the segment), and
        the largest |dB_z/dx| in T/m per ampere, both for a unit current.
        """
        x = np.linspace(-half_length_m, half_length_m, n)
        pts = np.stack([x, np.zeros(n), np.zeros(n)], axis=1)
        b = self.field(pts, current_a=1.0)[:, 2]
        b0 = self.k_t_per_a
        g = numerical_gradient(lambda q: self.field(q, current_a=1.0), pts, 1e-5 * self.radius_m)
        return {
            "half_length_m": half_length_m,
            "max_rel_deviation": float(np.max(np.abs(b / b0 - 1.0))),
            "max_gradient_t_per_m_per_a": float(np.max(np.abs(g[:, 2, 0]))),
        }
