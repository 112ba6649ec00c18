"""The backend part of the world: the compiled kernel, or none (the Python path).

Binding the world's structs to ``kernel.c`` (:mod:`sandbox.world.kernel`) and deciding when
whole runs of steps can go to C without Python in between.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import TYPE_CHECKING, Any

from sandbox.errors import ConfigError
from sandbox.physics import (
    MU0,
)
from sandbox.world import engine_adapter
from sandbox.world import kernel as _kernel
from sandbox.world.forces import BUILTIN
from sandbox.world.kernel import ffi as _kffi
from sandbox.world.stepper import _FAST_BODY_IO
from sandbox.world.units import (
    _FROM_E,
    _TO_E,
    COLLISION_SLOP_M,
)

_KERNEL_FN_TYPES = {  # the kernel's pointer types (kernel.c) for pymunk's functions
    "space_step": "fm_space_step_fn",
    "set_pos": "fm_set_vect_fn",
    "set_vel": "fm_set_vect_fn",
    "get_pos": "fm_get_vect_fn",
    "get_vel": "fm_get_vect_fn",
    "get_impulse": "fm_get_impulse_fn",  # the bonds' (fm_bonds), not fm_world's
}

if TYPE_CHECKING:
    from sandbox.params import Params
    from sandbox.world.forces.registry import Apply
    from sandbox.world.parts import ActuatorsLike, BodiesView, BondsView, NeedleView


@dataclass(frozen=True)
class KernelForces:
    """The force settings the kernel's C twins need, resolved once by the world."""

    fast: Any  # the field model's plain-float twin (FastDipoleForce) or None
    interact: bool  # sim.marble_interaction
    icut: float  # sim.interaction_cutoff_m, m
    cap_on: bool  # capillarity on
    cap_k: float  # the Cheerios law's prefactor
    cutoff: float  # capillary.cutoff_m, m
    lc: float  # capillary length, m
    dist_std: float  # disturbance.force_std_n, N
    plugins: tuple[Any, ...]  # forces registered from outside (Python only)
    has_field: bool  # a field model is there


class Backend:
    """Who does a step's arithmetic: the compiled kernel (``lib`` set) or Python (``lib`` None).

    Parameters
    ----------
    params : Params
    bodies, bonds, needle, actuators
        The parts whose structs the kernel binds (:mod:`sandbox.world.parts`).
    space : pymunk.Space
        The pool (the kernel steps it through pymunk's own functions).
    magnet_positions_m : numpy.ndarray
        ``(n_magnets, 3)``, m.
    half_width_m, half_length_m, housing_half_x_m : float
        The channel's and a housing's half extents, m.
    forces : KernelForces
        The force settings the kernel's C twins need, resolved once by the world.
    wanted : callable
        ``wanted(force)``: the registry entry is on for this world (the world asks the entry).
    """

    def __init__(
        self,
        params: Params,
        bodies: BodiesView,
        bonds: BondsView,
        needle: NeedleView,
        actuators: ActuatorsLike,
        magnet_positions_m: Any,
        half_width_m: float,
        half_length_m: float,
        housing_half_x_m: float,
        forces: KernelForces,
        wanted: Callable[[Any], bool],
    ) -> None:
        self.params = params
        self.bodies = bodies
        self.bonds = bonds
        self.needle = needle
        self.actuators = actuators
        self.magnet_positions_m = magnet_positions_m
        self.half_width_m = half_width_m
        self.half_length_m = half_length_m
        self.housing_half_x_m = housing_half_x_m
        self.cfg = forces
        self.wanted = wanted
        self.act_py = actuators.per_step
        self.lib: Any = None
        self.kw: Any = None  # the cffi fm_world
        self.kstep: Any = None
        self.krun: Any = None
        self.fast = False  # the next steps go to the kernel without Python around them
        self.needle_run = False  # ... with the needle's step too (needle.c; not fm_run_many's)
        self.dirty = False  # new bodies: pymunk's own step checks them once
        self.mag_in_c = False
        self.cap_in_c = False
        self.py_forces = True  # some force is evaluated in Python
        self.py_builtin = True  # ... a built-in one (py_forces without the added forces)
        self.fx_around_c: tuple[Apply, ...] = ()  # the registry's effects the kernel does not do
        self._k1_done = False  # scipy's K1 looked up for the kernel (with a second marble)
        self._keep: dict[str, Any] = {}  # cffi arrays the kernel points into, kept alive

    def bind(self) -> None:
        """(Re)build the compiled kernel's view of the world after a change of structure."""
        self.fast = self.needle_run = False
        lib = self.lib
        if lib is None:
            return
        kw = self.kw
        ms = self.bodies.marbles
        self._keep["marbles"] = _kffi.new("fm_marble *[]", max(len(ms), 1))
        for i, m in enumerate(ms):
            m.s.body = _kffi.cast("void *", engine_adapter.c_address(m.body))
            self._keep["marbles"][i] = m.s
        kw.n = len(ms)
        kw.marbles = self._keep["marbles"]
        kw.contact = 0
        if len(ms) > 1 and not self._k1_done:
            self._k1()
        fms = self.bodies.fms
        # the kernel mirrors magnets and the coil pair, not an array's small coils
        self.mag_in_c = self.cfg.fast is not None and not self.cfg.fast.coils
        kw.mag_in_c = 1 if self.mag_in_c else 0
        kw.needle = 1 if self.needle.present else 0
        kw.tip = self.params.needle.tip_x_m - self.params.needle.tip_radius_m
        self.py_builtin = (
            (self.cfg.has_field and bool(fms) and not self.mag_in_c)
            or (len(ms) > 1 and not self.cap_in_c)
            or self.cfg.dist_std > 0.0
            # the registry's Python-only effects (drag law, walls, flow) when on
            or any(f.evaluated and f.c_twin is None and self.wanted(f) for f in BUILTIN)
        )
        self.py_forces = self.py_builtin or bool(self.cfg.plugins)
        # the registry's effects the kernel does not do for this world run in Python around it
        in_c = {"fm_force": self.mag_in_c, "fm_capillary": self.cap_in_c}
        self.fx_around_c = tuple(
            f.forces_n
            for f in BUILTIN
            if f.evaluated and self.wanted(f) and not in_c.get(f.c_twin or "", False)
        )
        self.dirty = True  # new bodies: pymunk's own step checks them once
        self.bind_bonds()

    def bind_bonds(self) -> None:
        """Tell the kernel which pairs are held by a bond (no capillary force between them)
        and hand it the bonds (their joints, tensions and pull-offs) to filter in its step."""
        if self.lib is None:
            return
        ms = self.bodies.marbles
        n = len(ms)
        flags = bytearray(max(n * n, 1))
        bonds = self.bonds
        joints = bonds.joints
        if joints:
            pos = {m.id: k for k, m in enumerate(ms)}
            for a, b in joints:
                i, j = sorted((pos[a], pos[b]))
                flags[i * n + j] = 1
        self._keep["bonded"] = _kffi.new("unsigned char[]", bytes(flags))
        self.kw.bonded = self._keep["bonded"]
        c = bonds.c
        slots = []
        for key, joint in joints.items():  # in Bonds.check_detach's order
            s = bonds.slots[key]
            s.joint = _kffi.cast("void *", engine_adapter.c_address(joint))
            s.pull_off = bonds.limit(key)
            slots.append(s)
        self._keep["bonds"] = arr = _kffi.new("fm_bond *[]", slots or 1)
        c.b, c.n = arr, len(slots)
        c.on = 1 if slots else 0
        self.refresh()  # a bond made or broken: whole kernel runs go on (or resume)

    def refresh(self) -> None:
        """Whether the next steps can go to the kernel without any Python around them.

        Several marbles too, bonded or not: the kernel's step filters the held bonds'
        tensions (``fm_bond_filter``, the twin of :meth:`Bonds.check_detach
        <sandbox.world.bonds.Bonds.check_detach>`), so the bonds have nothing to do in Python
        but on a contact or a break, which stop the kernel after their step (``FM_CONTACT``,
        :meth:`_touched`; ``FM_BOND``) for Python to do that step's bonds.

        With the needle (modes pipette and constant), ``needle_run``: the world's own kernel
        runs (``advance_to``) do its step too (``needle.c``, :meth:`Microneedle.kernel_run
        <sandbox.world.needle.Microneedle.kernel_run>`) while no bond holds; the ensembles'
        ``fm_run_many`` batches (``fast``) do not take such a world."""
        whole = (
            self.lib is not None
            and not self.dirty
            and not self.py_forces
            and not self.act_py
        )
        self.fast = whole and not self.needle.present
        # issue 25: with the needle, this world's own kernel runs (Microneedle.kernel_run)
        # (kernel_ok first: it also turns pymunk's needle callback back on for a new marble;
        # needle.c resizes no joint: Bonds.resize stays Python's)
        self.needle_run = (
            self.needle.kernel_ok() and whole and not self.bonds.joints and self.needle.present
        )
        if self.lib is not None:
            self.krun = (
                partial(self.needle.kernel_run, self.lib) if self.needle_run else self.lib.fm_run
            )

    def _touched(self) -> None:
        """Bonds.on_begin: a contact began in the kernel's step (fm_step says FM_CONTACT)."""
        self.kw.contact = 1

    def setup(self, kernel: str | None) -> None:
        """Choose the kernel (``"auto"``, ``"c"``, ``"python"``; :func:`kernel.resolve`) and
        bind the world's structs to it."""
        lib = _kernel.resolve(kernel)
        ptr = _kernel.pymunk_pointers() if lib is not None else None
        if lib is not None and (ptr is None or not _FAST_BODY_IO):
            if kernel == "c":  # pragma: no cover - another pymunk layout
                raise ConfigError("kernel = 'c': this pymunk's layout is not supported")
            lib = None
        self.lib = lib
        self.bonds.on_touch = None
        self.fast = self.needle_run = self.dirty = self.mag_in_c = self.cap_in_c = False
        self.py_forces = self.py_builtin = True
        if lib is None:
            return
        self.kstep, self.krun = lib.fm_step, lib.fm_run
        kw = self.kw = _kffi.new("fm_world *")
        self.bonds.on_touch = self._touched
        assert ptr is not None  # lib is None without pymunk's pointers (above)
        for name, addr in ptr.items():
            fn = _kffi.cast(_KERNEL_FN_TYPES[name], addr)
            setattr(self.bonds.c if name == "get_impulse" else kw, name, fn)
        kw.bonds = self.bonds.c
        kw.space = _kffi.cast("void *", engine_adapter.c_address(self.bodies.space))
        kw.skip = self._keep["skip"] = _kernel.engine_skip(self.bodies.space)  # issue 25
        kw.act = self.actuators.struct
        n_mag = len(self.magnet_positions_m)
        kw.n_mag = n_mag
        pos = [float(c) for c in self.magnet_positions_m.ravel()]
        self._keep["mag"] = _kffi.new("double[]", pos or [0.0])
        kw.mag_pos = self._keep["mag"]
        self._keep["mom"] = _kffi.new("double[]", max(3 * n_mag, 1))
        kw.moments = self._keep["mom"]
        fast = self.cfg.fast
        strength = fast.magnitudes if fast is not None else [0.0] * n_mag
        self._keep["str"] = _kffi.new("double[]", list(strength) or [0.0])
        kw.mag_strength = self._keep["str"]
        if fast is not None:
            kw.k_t_per_a = fast.k_t_per_a
            kw.chi_eff = fast.chi_eff
            kw.placed = 1 if fast.placed else 0
            kw.tilt_s, kw.tilt_c = fast.tilt_s, fast.tilt_c
            kw.coil_sx, kw.coil_cz = fast.coil_sx, fast.coil_cz
            self._field_paths(kw, fast)
        kw.mu0 = MU0
        kw.interact = 1 if self.cfg.interact else 0
        kw.icut = self.cfg.icut
        # scipy's K1 is looked up when a second marble comes (_kernel_k1): a one-marble run
        # does not load scipy.special (start-up, issue 15). Off, fm_capillary writes zeros
        # without calling it, as the Python path does.
        self._k1_done = not self.cfg.cap_on
        self.cap_in_c = True  # unless the lookup fails
        kw.cap_in_c = 1 if not self.cfg.cap_on else 0
        kw.cap_on = 1 if self.cfg.cap_on else 0
        kw.cap_k, kw.cap_cut, kw.lc = self.cfg.cap_k, self.cfg.cutoff, self.cfg.lc
        kw.hw, kw.hl = self.half_width_m, self.half_length_m
        kw.tol = 2.0 * COLLISION_SLOP_M
        kw.housing_half = self.params.magnets.housing_half_m
        kw.housing_half_x = self.housing_half_x_m
        kw.slop2 = 2.0 * COLLISION_SLOP_M
        kw.to_e, kw.from_e = _TO_E, _FROM_E
        self.bind()

    def _k1(self) -> None:
        """Hand the kernel scipy's K1 for the capillary force (None: it stays in Python)."""
        self._k1_done = True
        k1_addr = _kernel.scipy_k1_pointer()
        self.cap_in_c = k1_addr is not None
        if self.cap_in_c:
            self.kw.k1 = _kffi.cast("fm_k1_fn", k1_addr)
        self.kw.cap_in_c = 1 if self.cap_in_c else 0

    def _field_paths(self, kw: Any, fast: Any) -> None:
        """The Langevin law and the tabulated cylinder / loop fields of ``fast`` for the kernel
        (issue 17 item 4; the arrays are kept alive on the world)."""
        kw.langevin = 1 if fast.langevin else 0
        kw.chi0, kw.sat_t, kw.demag_c = fast.chi0, fast.sat_t, fast.demag_c
        keep: list[Any] = []
        if fast.tables is not None:
            n = len(fast.tables)
            tabs = _kffi.new("fm_table[]", n)
            shared: dict[int, Any] = {}
            for k, (tab, pol) in enumerate(zip(fast.table_objs, fast.polarisations, strict=True)):
                v = shared.get(id(tab))
                if v is None:  # one buffer per table (the magnets of a geometry share it)
                    v = shared[id(tab)] = _kffi.from_buffer("double[]", tab.values)
                t = tabs[k]
                t.nu, t.nw = tab.shape
                t.u0, t.du, t.w0, t.dw, t.pol = tab.u0, tab.du, tab.w0, tab.dw, pol
                t.v = v
            turns = _kffi.new("double[]", 2 * n)
            kw.tabs, kw.turns, kw.mag_table = tabs, turns, 1
            keep += [tabs, turns, *shared.values(), *fast.table_objs]
        if fast.loop is not None:
            f = _kffi.new("double[]", fast.loop_f)
            fs = _kffi.new("double[]", fast.loop_fs or [0.0])
            kw.loop_f, kw.loop_fs = f, fs
            kw.loop_n, kw.loop_ns = len(fast.loop_f), len(fast.loop_fs)
            kw.loop_k2 = fast.loop_k2
            keep += [f, fs]
        self._keep["field"] = keep

    def path(self, n_steps: int, n_steps_py: int) -> str:
        """The path ``n_steps`` steps took, ``n_steps_py`` of them through Python
        (:attr:`sandbox.world.world.World.kernel` says which is which)."""
        if self.lib is None:
            return "python"
        return "c" if n_steps_py <= 0.01 * max(n_steps, 1) else "c+python"
