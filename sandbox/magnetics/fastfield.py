"""The magnetic force on a ferrofluid marble in plain floats: its one Python definition.

``sandbox/world/forces/magnetic.c`` repeats it operation for operation in C (the parity test
checks the same bits); everything else in Python calls it, the array forms too
(:meth:`sandbox.magnetics.model.FieldModel.marble_forces`,
:func:`sandbox.magnetics.force.marble_force`, :func:`sandbox.magnetics.fields.
dipole_field_and_gradient`... loop over points through it). Plain floats and ``math``: the
same bits on every CPU, and without numpy's per-call cost for the world's one or few points.

``F = (chi V / mu0) J^T B``, ``B = B_coil + sum_k B_k``, with

- point-dipole magnets (closed form, :func:`dipoles_at`), the moments
  ``|m| (sin tau, -cos tau sin theta, cos tau cos theta)`` (:func:`moments_of`); or finite
  cylinder magnets interpolated from their tabulated exact field
  (:mod:`sandbox.magnetics.fieldtable`, ``magnets.model = cylinder``);
- the uniform coil ``B = k I (sin a, 0, cos a)``, or the finite loop pair from its Chebyshev
  table (``coil.model = loops``); an actuator array's small coils (:mod:`sandbox.magnetics.
  loops`);
- the linear law ``chi = chi_eff``, or the Langevin law with demagnetisation (the secant
  susceptibility ``mu0 |M| / |B|`` of :func:`langevin_chi`, Newton's method;
  ``marble.magnetisation = langevin``): :class:`ForceLaw`,

and the induced marble-marble force with each marble's own susceptibility
(:func:`add_pair_forces`). The direct finite fields (``field_table.mode = direct``) are
numpy field sources of :class:`~sandbox.magnetics.model.FieldModel`; its ``marble_forces``
applies this law to them, so they stay the tables' reference (tests/magnetics).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any, Protocol, runtime_checkable

from sandbox.errors import ParameterError
from sandbox.jit import scalar
from sandbox.magnetics.loops import loop_basis
from sandbox.physics import MU0

_THIRD = 1.0 / 3.0
_MU0_4PI = MU0 / (4.0 * math.pi)  # the dipoles' mu0 / (4 pi), as magnetic.c computes it


@scalar
def langevin(x: float) -> tuple[float, float]:
    """``L(x) = coth x - 1/x`` and ``L'(x)`` for ``x >= 0`` (series below 0.1, where the
    closed form cancels; both to about 1e-15 relative). ``magnetic.c`` ``fm_langevin``."""
    if x < 0.1:
        x2 = x * x
        lx = x * (_THIRD - x2 * (1.0 / 45.0 - x2 * (2.0 / 945.0 - x2 * (1.0 / 4725.0
                                                                       - x2 * (2.0 / 93555.0)))))
        dl = _THIRD - x2 * (3.0 / 45.0 - x2 * (10.0 / 945.0 - x2 * (7.0 / 4725.0
                                                                    - x2 * (18.0 / 93555.0))))
        return lx, dl
    ct = 1.0 / math.tanh(x)
    ix = 1.0 / x
    return ct - ix, ix * ix - (ct * ct - 1.0)


NEWTON_MAX = 60  # langevin_chi's Newton iterations at most (magnetic.c FM_NEWTON_MAX)


@scalar
def langevin_chi(b_t: float, chi0: float, sat_t: float, demag_c: float) -> float:
    """Secant susceptibility ``mu0 |M| / |B0|`` of a Langevin sphere in an external field.

    Solves ``M = Ms L(3 chi0 H_in / Ms)``, ``H_in = H0 - N M`` (N = 1/3 with
    demagnetisation, else 0) in the reduced variable ``x = 3 chi0 H_in / Ms``:
    ``x + c L(x) = h`` with ``h = 3 chi0 B0 / (mu0 Ms)`` and ``c = 3 chi0 N`` (``demag_c``).
    The left side is increasing and concave in x, so Newton's method from the linear solution
    ``x = h / (1 + c/3)`` (below the root) converges monotonically. Then
    ``mu0 M / B0 = 3 chi0 L(x) / h``; at ``B0 = 0`` the low-field limit ``chi0 / (1 + c/3)``
    (= ``chi_eff``). The package's only Langevin law (``langevin_susceptibility`` loops over
    it; tests/magnetics/test_force_law.py checks it against a bisection on M).

    The 1e-15 relative stop is often below what the rounding of ``L(x)`` allows: the iterates
    then wander over a few doubles until one repeats. The step ``x -> x - dx`` depends on x
    alone, so from a repeat (the next iterate equal to iterate j, no stop so far) the iterates
    and their dx cycle with period ``k + 1 - j`` and no later stop can come: the last of the
    :data:`NEWTON_MAX` iterates is read off the cycle (iterate ``j + (NEWTON_MAX - j) mod
    (k + 1 - j)``) instead of run to. Repeats are looked for once the step is down at the
    last bits (``|dx| <= 1e-12 x``; a repeat missed only costs iterations), and ``L`` of an
    iterate already evaluated is reused: the same bits as running all iterations, fewer
    ``tanh`` (issue 25). ``magnetic.c`` ``fm_langevin_chis``, operation for operation (there
    a world's marbles' solves go side by side, each with its own operations).

    >>> round(langevin_chi(1e-7, 1.5, 0.011, 1.5), 9)   # the linear limit, chi_eff = 1
    1.0
    >>> round(langevin_chi(1.0, 1.5, 0.011, 1.5) * 1.0 / 0.011, 3)   # saturated: M -> Ms
    0.998
    """
    h = 3.0 * chi0 * b_t / sat_t
    lin = 1.0 + demag_c / 3.0
    if h <= 0.0:
        return chi0 / lin
    x = h / lin
    # xs[k], ls[k]: iterate k and its L (fixed-size lists, so that numba compiles this source
    # inside the array allocator's tick kernel, sandbox.arrays.allocation)
    xs = [0.0] * NEWTON_MAX
    ls = [0.0] * NEWTON_MAX
    for k in range(NEWTON_MAX):
        lx, dl = langevin(x)
        xs[k] = x
        ls[k] = lx
        dx = (x + demag_c * lx - h) / (1.0 + demag_c * dl)
        xn = x - dx
        if not dx > 1e-15 * xn and not dx < -1e-15 * xn:
            lx = ls[k] if xn == x and x != 0.0 else langevin(xn)[0]
            return 3.0 * chi0 * lx / h
        if not dx > 1e-12 * xn and not dx < -1e-12 * xn and xn != 0.0:
            # the first earlier iterate equal to xn (0.0 never counts: +0.0 and -0.0 compare
            # equal but are other bits; a NaN step always stops first)
            for j in range(k + 1):
                if xs[j] == xn:
                    return 3.0 * chi0 * ls[j + (NEWTON_MAX - j) % (k + 1 - j)] / h
        x = xn
    return 3.0 * chi0 * langevin(x)[0] / h


def lagrange4(t: float) -> tuple[float, float, float, float]:
    """Cubic Lagrange weights of the nodes -1, 0, 1, 2 at ``t`` (``magnetic.c`` ``fm_lag4``)."""
    tm1 = t - 1.0
    tm2 = t - 2.0
    tp1 = t + 1.0
    return (
        -t * tm1 * tm2 / 6.0,
        tp1 * tm1 * tm2 / 2.0,
        -tp1 * t * tm2 / 2.0,
        tp1 * t * tm1 / 6.0,
    )


def _cell(f: float, n: int) -> tuple[int, float]:
    """Stencil start ``i`` (nodes i-1 .. i+2 inside 0 .. n-1) and the offset ``f - i``."""
    fi = float(math.floor(f))
    if fi < 1.0:
        fi = 1.0
    elif fi > n - 3.0:
        fi = n - 3.0
    return int(fi), f - fi


def clenshaw(c: Sequence[float], t: float) -> float:
    """``sum_k c[k] T_k(t)`` (``magnetic.c`` ``fm_cheb``)."""
    b1 = 0.0
    b2 = 0.0
    for k in range(len(c) - 1, 0, -1):
        b0 = 2.0 * t * b1 - b2 + c[k]
        b2 = b1
        b1 = b0
    return t * b1 - b2 + c[0]


class ForceLaw:
    """The marble's law: its secant susceptibility and Eq 3, ``F = (chi V / mu0) J B``, on
    the field ``B`` (T) and the symmetric Jacobian ``J`` (T/m) at its centre, plain floats
    (``magnetic.c`` ``fm_force``'s tail). The one definition: :class:`FastDipoleForce` and
    the array forms (:func:`sandbox.magnetics.force.marble_force`,
    :meth:`sandbox.magnetics.model.FieldModel.marble_forces`) all call it. ``material``: a
    :class:`~sandbox.magnetics.force.MarbleMaterial` (``linear``: ``chi_eff``; ``langevin``:
    :func:`langevin_chi` of ``chi``, ``saturation_t`` in T, ``demagnetisation``).
    """

    def __init__(self, material: Any):
        self.chi_eff = float(material.chi_eff)
        self.langevin = material.magnetisation == "langevin"
        self.chi0 = float(material.chi)
        self.sat_t = float(material.saturation_t)
        # c = 3 chi0 N of langevin_chi: N = 1/3 for the sphere, 0 without demagnetisation
        self.demag_c = self.chi0 if material.demagnetisation else 0.0

    def law(
        self, bj: Sequence[float], volume_m3: float
    ) -> tuple[tuple[float, float, float], tuple[float, float, float], float]:
        """Force (N), field (T) and susceptibility of a marble of ``volume_m3`` m^3 from
        ``bj = (bx, by, bz, j00, j01, j02, j11, j12, j22)`` (T, T/m) at its centre."""
        bx, by, bz, j00, j01, j02, j11, j12, j22 = bj
        if self.langevin:
            chi = langevin_chi(math.sqrt(bx * bx + by * by + bz * bz), self.chi0, self.sat_t,
                               self.demag_c)
        else:
            chi = self.chi_eff
        s = chi * volume_m3 / MU0
        return (
            (
                s * (bx * j00 + by * j01 + bz * j02),
                s * (bx * j01 + by * j11 + bz * j12),
                s * (bx * j02 + by * j12 + bz * j22),
            ),
            (bx, by, bz),
            chi,
        )


def add_pair_forces(
    points: Sequence[Sequence[float]],
    moments: Sequence[Sequence[float]],
    cutoff_m: float,
    out: list[list[float]],
) -> list[list[float]]:
    """Add the dipole-dipole force between the point dipoles ``moments`` (A m^2) at
    ``points`` (m) to ``out`` (N, one ``[fx, fy, fz]`` per point) and return it.

    Force on j from i, ``r`` the unit vector from i to j, ``d`` their distance:
    ``3 mu0 / (4 pi d^4) [(m_i.r) m_j + (m_j.r) m_i + (m_i.m_j - 5 (m_i.r)(m_j.r)) r]``
    (side by side in a common field: ``3 mu0 m1 m2 / (4 pi d^4)``, repulsive). Only pairs
    closer than ``cutoff_m`` and farther than 1e-12 m interact; they are found by
    :func:`near_pairs` (a sweep along x: near-linear cost for a short cut-off) and summed in
    the order of the plain double loop over ``i < j``.
    """
    c0 = 3.0 * MU0 / (4.0 * math.pi)
    for i, j in near_pairs([q[0] for q in points], cutoff_m):
        dx = points[j][0] - points[i][0]
        dy = points[j][1] - points[i][1]
        dz = points[j][2] - points[i][2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        if d <= 1e-12 or d >= cutoff_m:
            continue
        ux, uy, uz = dx / d, dy / d, dz / d
        mi, mj = moments[i], moments[j]
        a = mi[0] * ux + mi[1] * uy + mi[2] * uz
        b = mj[0] * ux + mj[1] * uy + mj[2] * uz
        mm = mi[0] * mj[0] + mi[1] * mj[1] + mi[2] * mj[2]
        c = c0 / d**4
        f = [
            c * (a * mj[q] + b * mi[q] + (mm - 5.0 * a * b) * u)
            for q, u in enumerate((ux, uy, uz))
        ]
        for q in range(3):
            out[j][q] += f[q]
            out[i][q] -= f[q]
    return out


def forces_of(
    law: ForceLaw,
    points: Sequence[Sequence[float]],
    volumes_m3: Sequence[float],
    bjs: Iterable[Sequence[float]],
    interactions: bool = False,
    cutoff_m: float = math.inf,
) -> list[list[float]]:
    """Every marble's force (N, ``[fx, fy, fz]``) from its field and Jacobian ``bjs`` (as
    :meth:`ForceLaw.law` takes them), the induced pair force added when ``interactions``."""
    fb = [law.law(bj, v) for bj, v in zip(bjs, volumes_m3, strict=True)]
    out = [list(f) for f, _, _ in fb]
    if not interactions or len(out) < 2:
        return out
    # each marble's induced moment chi V B / mu0, A m^2 (magnetic.c fm_pairs)
    mom = [(chi / MU0 * v * b[0], chi / MU0 * v * b[1], chi / MU0 * v * b[2])
           for v, (_, b, chi) in zip(volumes_m3, fb, strict=True)]
    return add_pair_forces(points, mom, cutoff_m, out)


def moments_of(
    magnitudes: Sequence[float], angles_deg: Sequence[float], tilt_s: float, tilt_c: float,
    placed: bool = True,
) -> list[tuple[float, float, float]]:
    """The magnets' moments ``|m| (sin tau, -cos tau sin theta, cos tau cos theta)``, A m^2,
    at ``angles_deg`` theta about x, tilted by tau (``tilt_s, tilt_c`` its sin and cos;
    ``placed`` False: no placement error, the untilted arithmetic; ``kernel.c`` ``fm_pre``)."""
    out = []
    for mag, a in zip(magnitudes, angles_deg, strict=True):
        t = math.radians(a)
        if placed:
            mc = mag * tilt_c
            out.append((mag * tilt_s, -mc * math.sin(t), mc * math.cos(t)))
        else:
            out.append((0.0, -mag * math.sin(t), mag * math.cos(t)))
    return out


def dipoles_at(
    x: float, y: float, z: float,
    positions: Sequence[Sequence[float]],
    moments: Sequence[Sequence[float]],
    bx: float = 0.0, by: float = 0.0, bz: float = 0.0,
    r_zero_m: float = -1.0,
) -> tuple[float, float, float, float, float, float, float, float, float]:
    """``(bx, by, bz, j00, j01, j02, j11, j12, j22)``: the field (T, added to the given
    ``bx, by, bz``) and symmetric Jacobian (T/m) of point dipoles ``moments`` (A m^2) at
    ``positions`` (m), at ``(x, y, z)`` m (Eq 6 and Eq 4; ``magnetic.c`` ``fm_field``):
    ``B = mu0/(4 pi r^3)(3 u (m.u) - m)``,
    ``J_ab = 3 mu0/(4 pi r^4)[m_a u_b + u_a m_b + (m.u)(delta_ab - 5 u_a u_b)]``.

    Closer than 1e-6 m to a dipole: :func:`at_magnet_error` (a marble on a magnet), or with
    ``r_zero_m >= 0`` that dipole contributes nothing within ``r_zero_m`` (the field's own
    cut-off, :data:`sandbox.magnetics.fields.DIPOLE_R_MIN_M`).
    """
    j00 = j01 = j02 = j11 = j12 = j22 = 0.0
    c0 = _MU0_4PI
    for (px, py, pz), (mx, my, mz) in zip(positions, moments, strict=True):
        dx, dy, dz = x - px, y - py, z - pz
        r = math.sqrt(dx * dx + dy * dy + dz * dz)
        if r < 1e-6:
            if r_zero_m < 0.0:
                raise at_magnet_error()
            if r <= r_zero_m:
                continue
        inv = 1.0 / r
        ux, uy, uz = dx * inv, dy * inv, dz * inv
        mu = mx * ux + my * uy + mz * uz
        c3 = c0 * inv * inv * inv
        bx += c3 * (3.0 * ux * mu - mx)
        by += c3 * (3.0 * uy * mu - my)
        bz += c3 * (3.0 * uz * mu - mz)
        c4 = 3.0 * c0 * inv * inv * inv * inv
        f5 = 5.0 * mu
        j00 += c4 * (2.0 * mx * ux + mu - f5 * ux * ux)
        j11 += c4 * (2.0 * my * uy + mu - f5 * uy * uy)
        j22 += c4 * (2.0 * mz * uz + mu - f5 * uz * uz)
        j01 += c4 * (mx * uy + ux * my - f5 * ux * uy)
        j02 += c4 * (mx * uz + ux * mz - f5 * ux * uz)
        j12 += c4 * (my * uz + uy * mz - f5 * uy * uz)
    return bx, by, bz, j00, j01, j02, j11, j12, j22


def uniform_coil_xz(k_t_per_a: float, current_a: float, sin_a: float, cos_a: float
                    ) -> tuple[float, float]:
    """``(B_x, B_z)`` in T of the uniform coil ``k I (sin a, cos a)``, ``a`` the channel's tilt
    (Eq 13): for ``UniformCoil`` and :class:`FastDipoleForce` (``magnetic.c`` ``fm_force``)."""
    b0 = k_t_per_a * current_a
    return b0 * sin_a, b0 * cos_a


class FastDipoleForce(ForceLaw):
    """The field model's force in plain floats (see the module docstring): the world's
    Python path and the reference of the compiled kernel's ``fm_force``.

    Parameters
    ----------
    field_model : FieldModel
        The model it mirrors (magnets, coil, law, placement).
    magnet_tables : sequence of (CylinderTable, polarisation_t) or None
        One per magnet: the tabulated cylinder field and the magnet's polarisation in T;
        None: point dipoles.
    loop_table : LoopTable or None
        The loop pair's tabulated field; None: the uniform coil ``k I``.
    """

    def __init__(self, field_model: Any, magnet_tables=None, loop_table=None):
        self.small: SmallCoils | None = None  # an array's small coils: with_small_coils
        self.coils: list[tuple[tuple[float, ...], float, float]] = []
        self.positions = [tuple(float(c) for c in m.position_m) for m in field_model.magnets]
        self.magnitudes = [float(m.moment_a_m2) for m in field_model.magnets]
        self.angles = [float(m.angle_deg) for m in field_model.magnets]
        self.loop = loop_table
        # the loops' field comes from the table; k I stays 0
        self.k_t_per_a = 0.0 if loop_table is not None else float(field_model.coil.k_t_per_a)
        if loop_table is not None:
            self.loop_f = [float(v) for v in loop_table.f]
            self.loop_fs = [float(v) for v in loop_table.fs]
            self.loop_k2 = 2.0 / float(loop_table.s_max_m2)
        ForceLaw.__init__(self, field_model.material)
        self.tables = None
        if magnet_tables is not None:
            self.tables = [
                (t.u0, t.du, t.w0, t.dw, t.shape[0], t.shape[1], _flat(t), float(pol))
                for t, pol in magnet_tables
            ]
            self.table_objs = [t for t, _ in magnet_tables]
            self.polarisations = [float(pol) for _, pol in magnet_tables]
        # placement errors (issue 17): magnet tilt, channel angle to the coil axis; the
        # default (both 0) keeps the original arithmetic (and the golden bits)
        tau = math.radians(float(field_model.tilt_deg))
        ca = math.radians(float(getattr(field_model.coil, "angle_deg", 0.0)))
        self.placed = tau != 0.0 or ca != 0.0
        self.tilt_s, self.tilt_c = math.sin(tau), math.cos(tau)
        self.coil_sx, self.coil_cz = math.sin(ca), math.cos(ca)
        self.bx = 0.0
        self._coil(float(field_model.coil.current_a))
        self._moments()

    def _coil(self, current_a: float) -> None:
        self.current_a = current_a
        if self.placed:
            self.bx, self.bz = uniform_coil_xz(self.k_t_per_a, current_a, self.coil_sx,
                                               self.coil_cz)
        else:
            self.bz = self.k_t_per_a * current_a

    def _moments(self) -> None:
        self.moments = moments_of(self.magnitudes, self.angles, self.tilt_s, self.tilt_c,
                                  self.placed)
        # kernel.c fm_pre: cos, sin of each cylinder's angle
        self.turns = [] if self.tables is None else [
            (math.cos(math.radians(a)), math.sin(math.radians(a))) for a in self.angles]

    def set_actuators(self, coil_current_a: float, magnet_angles_deg: Sequence[float]) -> None:
        """Same meaning as ``FieldModel.set_actuators``."""
        self._coil(float(coil_current_a))
        for k, a in enumerate(magnet_angles_deg):
            if k < len(self.angles):
                self.angles[k] = float(a)
        self._moments()

    def with_small_coils(self, model: SmallCoils) -> FastDipoleForce:
        """This field plus ``model``'s small coils (finite loops, axis along z), their
        currents read from it at every evaluation. The world's kernel does not mirror them
        (``coils`` not empty: the magnetic force stays in Python, on these plain floats)."""
        self.small = model
        self.coils = [(tuple(float(v) for v in c.position_m), float(c.radius_m), float(c.turns))
                      for c in model.coils]
        return self

    def force(self, x: float, y: float, z: float, volume_m3: float) -> tuple[float, float, float]:
        """Force in N on a marble of ferrofluid volume ``volume_m3`` at ``(x, y, z)`` m."""
        return self.law(self.field_and_jacobian(x, y, z), volume_m3)[0]

    def forces(
        self,
        points: Sequence[tuple[float, float, float]],
        volumes_m3: Sequence[float],
        interactions: bool = False,
        cutoff_m: float = math.inf,
    ) -> list[list[float]]:
        """Like ``FieldModel.marble_forces`` (lists of floats): :func:`forces_of` on this
        field, the induced pair force (:func:`add_pair_forces`) when ``interactions``."""
        bjs = [self.field_and_jacobian(x, y, z) for x, y, z in points]
        return forces_of(self, points, volumes_m3, bjs, interactions, cutoff_m)

    def field_and_jacobian(self, x: float, y: float, z: float) -> tuple[float, ...]:
        """``(bx, by, bz, j00, j01, j02, j11, j12, j22)``: total field (T) and its symmetric
        Jacobian (T/m) at ``(x, y, z)`` m (``magnetic.c`` ``fm_field``)."""
        if self.tables is None:
            bx, by, bz, j00, j01, j02, j11, j12, j22 = dipoles_at(
                x, y, z, self.positions, self.moments, self.bx, 0.0, self.bz)
        else:
            bx, by, bz = self.bx, 0.0, self.bz
            j00 = j01 = j02 = j11 = j12 = j22 = 0.0
            for (px, py, pz), (c, s), tab in zip(self.positions, self.turns, self.tables,
                                                 strict=True):
                dx, dy, dz = x - px, y - py, z - pz
                b, jj = _cylinder(tab, c, s, self.tilt_c, self.tilt_s, dx, dy, dz)
                bx += b[0]
                by += b[1]
                bz += b[2]
                j00 += jj[0]
                j01 += jj[1]
                j02 += jj[2]
                j11 += jj[3]
                j12 += jj[4]
                j22 += jj[5]
        if self.loop is not None:
            # the loop pair in the water plane: B_z(s), dB_z/dx = dB_x/dz = 2 x dB_z/ds
            t = (x * x + y * y) * self.loop_k2 - 1.0
            i = self.current_a
            bz += i * clenshaw(self.loop_f, t)
            gs = 2.0 * i * clenshaw(self.loop_fs, t)
            j02 += gs * x
            j12 += gs * y
        if self.coils:
            assert self.small is not None
            for ((cx, cy, cz), a, turns), i in zip(self.coils, self.small.coil_currents(),
                                                   strict=True):
                if i == 0.0:
                    continue
                # field per ampere and its x, y derivatives; the Jacobian of a curl- and
                # divergence-free field is symmetric with a zero trace
                b, dx_, dy_ = loop_basis(x, y, z, cx, cy, cz, a, turns)
                bx += i * b[0]
                by += i * b[1]
                bz += i * b[2]
                j00 += i * dx_[0]
                j01 += i * dx_[1]
                j02 += i * dx_[2]
                j11 += i * dy_[1]
                j12 += i * dy_[2]
                j22 -= i * (dx_[0] + dy_[1])
        return bx, by, bz, j00, j01, j02, j11, j12, j22


_FLAT: dict[int, tuple[Any, list[float]]] = {}


def _flat(tab: Any) -> list[float]:
    """A table's values as a list of floats (made once per table: the worlds share it)."""
    hit = _FLAT.get(id(tab))
    if hit is None or hit[0] is not tab:
        while len(_FLAT) >= 32:  # bounded like fieldtable's memo
            _FLAT.pop(next(iter(_FLAT)))
        hit = _FLAT[id(tab)] = (tab, [float(v) for v in tab.values.ravel()])
    return hit[1]


def _cylinder(tab, c: float, s: float, tc: float, ts: float, dx: float, dy: float, dz: float):
    """Field and Jacobian ``(j00, j01, j02, j11, j12, j22)`` of one tabulated cylinder magnet
    turned by ``(c, s)`` = (cos, sin) of its angle theta about x and tilted by ``(tc, ts)`` =
    (cos, sin) of ``placement.magnet_tilt_deg`` tau, at the offset ``(dx, dy, dz)`` from its
    centre (``magnetic.c`` ``fm_cylinder``).

    The magnet's frame is ``R = R_x(theta) R_y(tau)``: its axis ``R e_z = (sin tau,
    -cos tau sin theta, cos tau cos theta)`` is the direction of the dipole's moment
    (``FieldModel``), as in the direct ``CylinderBackend``. Untilted (``ts == 0``) the tilt's
    operations are skipped, so the arithmetic is the turn about x alone, bit for bit.
    """
    u0, du, w0, dw, nu, nw, v, pol = tab
    # into the magnet's frame: d' = R_y^T R_x^T d
    xl = dx
    yl = c * dy + s * dz
    zl = -s * dy + c * dz
    tilted = ts != 0.0
    if tilted:
        xt = tc * xl - ts * zl
        zl = ts * xl + tc * zl
        xl = xt
    rho = math.sqrt(xl * xl + yl * yl)
    if rho < 1e-6:  # on the magnet's axis through its centre: inside the magnet
        raise at_magnet_error()
    i, t = _cell((math.log(rho) - u0) / du, nu)
    j, q = _cell((zl / rho - w0) / dw, nw)
    a = lagrange4(t)
    b = lagrange4(q)
    br = bzl = bzr = bzz = 0.0
    for m in range(4):
        row = ((i - 1 + m) * nw + (j - 1)) * 4
        am = a[m]
        for n in range(4):
            wt = am * b[n]
            k = row + 4 * n
            br += wt * v[k]
            bzl += wt * v[k + 1]
            bzr += wt * v[k + 2]
            bzz += wt * v[k + 3]
    br = br * pol
    bzl = bzl * pol
    bzr = bzr * pol
    bzz = bzz * pol
    ex = xl / rho
    ey = yl / rho
    bro = br / rho
    brr = -bro - bzz  # div B = dB_rho/drho + B_rho/rho + dB_z/dz = 0
    # the magnet's frame: B' and the symmetric J'
    bxl = br * ex
    byl = br * ey
    lxx = brr * ex * ex + bro * ey * ey
    lyy = brr * ey * ey + bro * ex * ex
    lxy = (brr - bro) * ex * ey
    lxz = bzr * ex
    lyz = bzr * ey
    lzz = bzz
    if tilted:  # back through the tilt: B'' = R_y B', J'' = R_y J' R_y^T
        bxt = tc * bxl + ts * bzl
        bzl = -ts * bxl + tc * bzl
        bxl = bxt
        tcs = tc * ts
        tcc = tc * tc
        tss = ts * ts
        kxx = tcc * lxx + 2.0 * tcs * lxz + tss * lzz
        kxz = -tcs * lxx + (tcc - tss) * lxz + tcs * lzz
        kzz = tss * lxx - 2.0 * tcs * lxz + tcc * lzz
        kxy = tc * lxy + ts * lyz
        lyz = -ts * lxy + tc * lyz
        lxx, lxy, lxz, lzz = kxx, kxy, kxz, kzz
    # back to the world: B = R_x B'', J = R_x J'' R_x^T
    cs = c * s
    cc = c * c
    ss = s * s
    return (
        (bxl, c * byl - s * bzl, s * byl + c * bzl),
        (
            lxx,
            c * lxy - s * lxz,
            s * lxy + c * lxz,
            cc * lyy - 2.0 * cs * lyz + ss * lzz,
            cs * lyy + (cc - ss) * lyz - cs * lzz,
            ss * lyy + 2.0 * cs * lyz + cc * lzz,
        ),
    )


def at_magnet_error() -> ParameterError:
    """The error for a marble on a magnet's centre, where the dipole field diverges."""
    return ParameterError(
        "marble position", "at a magnet", "", "at least 1e-06 m from every magnet's centre"
    )


def near_pairs(xs: Sequence[float], cutoff: float) -> list[tuple[int, int]]:
    """Index pairs ``(i, j)``, ``i < j``, with ``|xs[j] - xs[i]| < cutoff``, in ``(i, j)`` order.

    A sweep over the sorted coordinates: O(n log n + pairs) instead of all n (n - 1) / 2 pairs.
    The caller still applies its exact distance test (the pairs are a superset).

    >>> near_pairs([0.0, 5.0, 1.0], 2.0)
    [(0, 2)]
    """
    n = len(xs)
    if n < 2:
        return []
    if not cutoff < math.inf:
        return [(i, j) for i in range(n) for j in range(i + 1, n)]
    order = sorted(range(n), key=xs.__getitem__)
    pairs = []
    for a in range(n):
        i = order[a]
        lim = xs[i] + cutoff * (1.0 + 1e-9)  # a superset: rounding never drops a pair
        for b in range(a + 1, n):
            j = order[b]
            if xs[j] >= lim:
                break
            pairs.append((i, j) if i < j else (j, i))
    pairs.sort()
    return pairs


@runtime_checkable
class SmallCoils(Protocol):
    """A field model with an actuator array's small coils around a plain ``FieldModel``
    (``sandbox.arrays.layout.ArrayFieldModel``): what :func:`fast_kernel_for` mirrors."""

    base: Any
    coils: Sequence[Any]  # each with position_m (3,) in m, radius_m in m, turns

    def coil_currents(self) -> Sequence[float]:
        """The coils' currents now, A, one per coil."""
        ...


def fast_kernel_for(field_model: Any) -> FastDipoleForce | None:
    """A :class:`FastDipoleForce` if ``field_model`` is a plain ``FieldModel`` it can mirror,
    or one with small coils (:class:`SmallCoils`) around such a model.

    Point dipoles and the uniform coil always; finite cylinders and loops when the model
    carries a ``table_spec`` (``field_table.mode = tabulated``, the default): their tables are
    built (or taken from the cache) here. ``field_table.mode = direct`` leaves them to the
    field model's own direct sources (``marble_forces``, the tables' reference).
    """
    try:
        from sandbox.magnetics.cylinder import CylinderBackend
        from sandbox.magnetics.model import FieldModel
        from sandbox.magnetics.sources import HelmholtzPair, UniformCoil
    except ImportError:  # pragma: no cover - magnetics always ships with the sandbox
        return None
    if isinstance(field_model, SmallCoils) and type(field_model.base) is FieldModel:
        inner = fast_kernel_for(field_model.base)
        return None if inner is None else inner.with_small_coils(field_model)
    if type(field_model) is not FieldModel:
        return None
    spec = getattr(field_model, "table_spec", None)
    coil = field_model.coil
    loop = None
    if type(coil) is HelmholtzPair:
        if spec is None:
            return None
        from sandbox.magnetics.fieldtable import loop_table

        loop = loop_table(spec, coil)
    elif type(coil) is not UniformCoil:
        return None
    backend = getattr(field_model, "magnet_backend", None)
    tables = None
    if backend is not None:
        if spec is None or type(backend) is not CylinderBackend:
            return None
        tables = backend.tables(spec, field_model.magnet_positions_m, field_model.magnets,
                                field_model.tilt_deg)
    return FastDipoleForce(field_model, tables, loop)
