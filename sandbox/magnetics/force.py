"""Force on a ferrofluid marble, magnetisation laws, and the marble-marble dipole force.

The force on a small linearly magnetised body is Eq 3,
``F = (chi_eff V / mu0) (B . grad) B``; with the Jacobian ``J[a, b] = dB_a/dx_b`` (symmetric
for a curl-free field) this is ``F = (chi_eff V / mu0) J B``. For a sphere the demagnetising
factor 1/3 gives ``chi_eff = 3 chi / (3 + chi)``.

Near a magnet the ferrofluid saturates; the Langevin option solves
``M = Ms L(3 chi0 H_in / Ms)`` with ``H_in = H0 - M/3`` self-consistently and uses
``F = V |M| (B_hat . grad) B``, which reduces to Eq 3 at low field.

The array functions here are the plain-float definition the world steps with
(:mod:`sandbox.magnetics.fastfield`: :class:`~sandbox.magnetics.fastfield.ForceLaw`,
:func:`~sandbox.magnetics.fastfield.langevin_chi`, :func:`~sandbox.magnetics.fastfield.
add_pair_forces`) applied point by point: one definition of each formula.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sandbox.errors import check_range
from sandbox.magnetics.fastfield import ForceLaw, add_pair_forces, langevin_chi
from sandbox.magnetics.fields import bj_rows
from sandbox.physics import MU0, effective_susceptibility


@dataclass(frozen=True)
class MarbleMaterial:
    """Magnetic properties of the ferrofluid core.

    Attributes
    ----------
    chi : float
        Intrinsic SI volume susceptibility chi0 (dimensionless, >= 0).
    demagnetisation : bool
        Apply the sphere's demagnetising factor (``chi_eff = 3 chi/(3 + chi)``).
    magnetisation : str
        ``"linear"`` or ``"langevin"``.
    saturation_t : float
        ``mu0 Ms`` in T (Langevin only).
    """

    chi: float = 1.5
    demagnetisation: bool = True
    magnetisation: str = "linear"
    saturation_t: float = 0.011

    def __post_init__(self) -> None:
        check_range("marble.chi", self.chi, "1", 0.0, 100.0)
        check_range("marble.saturation_t", self.saturation_t, "T", 0.0, 2.0, lo_open=True)

    @property
    def chi_eff(self) -> float:
        """Low-field effective susceptibility (dimensionless)."""
        return effective_susceptibility(self.chi, self.demagnetisation)

    def susceptibility_at(self, b_t: np.ndarray) -> np.ndarray:
        """Secant susceptibility ``mu0 |M| / |B|`` at external fields ``|B|`` (T), shape (n,)."""
        b_t = np.asarray(b_t, float)
        if self.magnetisation == "linear":
            return np.full(b_t.shape, self.chi_eff)
        return langevin_susceptibility(b_t, self.chi, self.saturation_t, self.demagnetisation)


def langevin_susceptibility(
    b_t: np.ndarray, chi0: float, saturation_t: float, demagnetisation: bool = True
) -> np.ndarray:
    """Secant susceptibility ``mu0 M / B0`` of a Langevin sphere in external fields ``B0``
    (T, any shape; the same shape back): :func:`sandbox.magnetics.fastfield.langevin_chi`
    at each (``M = Ms L(3 chi0 (H0 - N M) / Ms)``, N = 1/3, or 0 without demagnetisation)."""
    b = np.asarray(b_t, float)
    c = chi0 if demagnetisation else 0.0
    return np.array([langevin_chi(abs(v), chi0, saturation_t, c) for v in b.ravel().tolist()],
                    float).reshape(b.shape)


def marble_force(
    B_t: np.ndarray, J_t_per_m: np.ndarray, volumes_m3: np.ndarray, material: MarbleMaterial
) -> np.ndarray:
    """Eq 3: force on each marble from the field and Jacobian at its centre.

    Parameters
    ----------
    B_t : numpy.ndarray, shape (n, 3)
        Total flux density at the marble centres in T.
    J_t_per_m : numpy.ndarray, shape (n, 3, 3)
        Jacobian ``dB_a/dx_b`` there, in T/m.
    volumes_m3 : numpy.ndarray, shape (n,)
        Magnetic (ferrofluid) volume of each marble in m^3.
    material : MarbleMaterial
        Susceptibility law.

    Returns
    -------
    numpy.ndarray, shape (n, 3)
        Force in N.
    """
    law = ForceLaw(material)
    vol = np.asarray(volumes_m3, float).reshape(-1).tolist()
    rows = bj_rows(B_t, J_t_per_m)
    return np.array([law.law(bj, v)[0] for bj, v in zip(rows, vol, strict=True)],
                    float).reshape(-1, 3)


def induced_moments(
    B_t: np.ndarray, volumes_m3: np.ndarray, material: MarbleMaterial
) -> np.ndarray:
    """Induced dipole moment of each marble, ``chi V B / mu0``, in A m^2, shape (n, 3)."""
    chi = material.susceptibility_at(np.linalg.norm(B_t, axis=1))
    return (chi * np.asarray(volumes_m3, float) / MU0)[:, None] * B_t


def dipole_dipole_forces(
    points_m: np.ndarray, moments_a_m2: np.ndarray, cutoff_m: float = np.inf
) -> np.ndarray:
    """Pairwise force between point dipoles (the induced marble-marble force), N, (n, 3):
    :func:`sandbox.magnetics.fastfield.add_pair_forces` (its formula) on the dipoles at
    ``points_m`` (m) of ``moments_a_m2`` (A m^2); pairs ``cutoff_m`` (m) or more apart, or
    coincident, are left out."""
    p = np.asarray(points_m, float).reshape(-1, 3).tolist()
    m = np.asarray(moments_a_m2, float).reshape(-1, 3).tolist()
    out = add_pair_forces(p, m, float(cutoff_m), [[0.0, 0.0, 0.0] for _ in p])
    return np.array(out, float).reshape(-1, 3)
