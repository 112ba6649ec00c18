"""The compiled backend: binding the world's structs to ``kernel.c`` (:mod:`sandbox.world.kernel`)
and deciding when whole runs of steps can go to C without Python in between.
"""

from __future__ import annotations

from typing import Any

from sandbox.errors import ConfigError
from sandbox.physics import (
    MU0,
)
from sandbox.world import engine_adapter
from sandbox.world import kernel as _kernel
from sandbox.world.forces import BUILTIN
from sandbox.world.kernel import ffi as _kffi
from sandbox.world.state import WorldState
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
}



class CompiledBackendMixin(WorldState):
    """The compiled backend of :class:`sandbox.world.world.World`."""

    def _kernel_bind(self) -> None:
        """(Re)build the compiled kernel's view of the world after a change of structure."""
        self._kfast = False
        lib = self._klib
        if lib is None:
            return
        kw = self._kw
        ms = self._marbles
        self._karr = _kffi.new("fm_marble *[]", max(len(ms), 1))
        for i, m in enumerate(ms):
            m.s.body = _kffi.cast("void *", self._kaddr(m.body))
            self._karr[i] = m.s
        kw.n = len(ms)
        kw.marbles = self._karr
        if len(ms) > 1 and not self._k1_done:
            self._kernel_k1()
        fms = self._fms
        self._mag_in_c = self._fast is not None
        kw.mag_in_c = 1 if self._mag_in_c else 0
        kw.needle = 1 if self._needle_shape is not None else 0
        kw.tip = self.params.needle.tip_x_m - self.params.needle.tip_radius_m
        self._py_forces = (
            (self.field_model is not None and bool(fms) and not self._mag_in_c)
            or (len(ms) > 1 and not self._cap_in_c)
            or self._dist_std > 0.0
            or bool(self._plugins)
            # the registry's Python-only effects (drag law, walls, flow) when on
            or any(f.apply is not None and f.c_twin is None and f.wanted(self) for f in BUILTIN)  # type: ignore[arg-type]
        )
        # the registry's effects the kernel does not do for this world run in Python around it
        in_c = {"fm_force": self._mag_in_c, "fm_capillary": self._cap_in_c}
        self._fx_around_c = tuple(
            f.apply
            for f in BUILTIN
            if f.apply is not None and f.wanted(self) and not in_c.get(f.c_twin or "", False)  # type: ignore[arg-type]
        )
        self._kernel_bonds()
        self._kdirty = True  # new bodies: pymunk's own step checks them once

    def _kernel_bonds(self) -> None:
        """Tell the kernel which pairs are held by a bond (no capillary force between them)."""
        if self._klib is None:
            return
        ms = self._marbles
        n = len(ms)
        flags = bytearray(max(n * n, 1))
        if self._joints:
            pos = {m.id: k for k, m in enumerate(ms)}
            for a, b in self._joints:
                i, j = sorted((pos[a], pos[b]))
                flags[i * n + j] = 1
        self._kbonded = _kffi.new("unsigned char[]", bytes(flags))
        self._kw.bonded = self._kbonded

    def _kernel_refresh(self) -> None:
        """Whether the next steps can go to the kernel without any Python around them."""
        self._kfast = (
            self._klib is not None
            and not self._kdirty
            and not self._py_forces
            and not self._act_py
            and len(self._marbles) <= 1
            and self._needle_shape is None
        )

    def _kernel_setup(self, kernel: str | None) -> None:
        lib = _kernel.resolve(kernel)
        ptr = _kernel.pymunk_pointers() if lib is not None else None
        if lib is not None and (ptr is None or not _FAST_BODY_IO):
            if kernel == "c":  # pragma: no cover - another pymunk layout
                raise ConfigError("kernel = 'c': this pymunk's layout is not supported")
            lib = None
        self._klib = lib
        self._kfast = self._kdirty = self._mag_in_c = self._cap_in_c = False
        self._py_forces = True
        if lib is None:
            return
        self._kstep, self._krun = lib.fm_step, lib.fm_run
        kw = self._kw = _kffi.new("fm_world *")
        assert ptr is not None  # lib is None without pymunk's pointers (above)
        for name, addr in ptr.items():
            setattr(kw, name, _kffi.cast(_KERNEL_FN_TYPES[name], addr))
        kw.space = _kffi.cast("void *", self._kaddr(self._space))
        kw.act = self.actuators.struct
        n_mag = len(self.magnet_positions_m)
        kw.n_mag = n_mag
        pos = [float(c) for c in self.magnet_positions_m.ravel()]
        self._kmag = _kffi.new("double[]", pos or [0.0])
        kw.mag_pos = self._kmag
        self._kmom = _kffi.new("double[]", max(3 * n_mag, 1))
        kw.moments = self._kmom
        fast = self._fast
        strength = fast.magnitudes if fast is not None else [0.0] * n_mag
        self._kstr = _kffi.new("double[]", list(strength) or [0.0])
        kw.mag_strength = self._kstr
        if fast is not None:
            kw.k_t_per_a = fast.k_t_per_a
            kw.chi_eff = fast.chi_eff
            kw.placed = 1 if fast.placed else 0
            kw.tilt_s, kw.tilt_c = fast.tilt_s, fast.tilt_c
            kw.coil_sx, kw.coil_cz = fast.coil_sx, fast.coil_cz
            self._kernel_field_paths(kw, fast)
        kw.mu0 = MU0
        kw.interact = 1 if self._interact else 0
        kw.icut = self._icut
        # scipy's K1 is looked up when a second marble comes (_kernel_k1): a one-marble run
        # does not load scipy.special (start-up, issue 15). Off, fm_capillary writes zeros
        # without calling it, as the Python path does.
        self._k1_done = not self._cap_on
        self._cap_in_c = True  # unless the lookup fails
        kw.cap_in_c = 1 if not self._cap_on else 0
        kw.cap_on = 1 if self._cap_on else 0
        kw.cap_k, kw.cap_cut, kw.lc = self._cap_k, self._cutoff, self._lc
        kw.hw, kw.hl = self.half_width_m, self.half_length_m
        kw.tol = 2.0 * COLLISION_SLOP_M
        kw.housing_half = self.params.magnets.housing_half_m
        kw.housing_half_x = self._housing_half_x
        kw.slop2 = 2.0 * COLLISION_SLOP_M
        kw.to_e, kw.from_e = _TO_E, _FROM_E
        self._kernel_bind()

    def _kernel_k1(self) -> None:
        """Hand the kernel scipy's K1 for the capillary force (None: it stays in Python)."""
        self._k1_done = True
        k1_addr = _kernel.scipy_k1_pointer()
        self._cap_in_c = k1_addr is not None
        if self._cap_in_c:
            self._kw.k1 = _kffi.cast("fm_k1_fn", k1_addr)
        self._kw.cap_in_c = 1 if self._cap_in_c else 0

    def _kernel_field_paths(self, kw: Any, fast: Any) -> None:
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
        self._kfield = keep

    @staticmethod
    def _kaddr(obj: Any) -> int:
        """Address of a pymunk object's C struct (see :mod:`sandbox.world.engine_adapter`)."""
        return engine_adapter.c_address(obj)

    @property
    def kernel(self) -> str:
        """The path the steps so far took: ``"c"`` (the compiled kernel's whole step; at most
        1 % of them through Python: a fresh world's first step, a short last one),
        ``"c+python"`` (more: Python forces, actuator errors, several marbles on the Python
        side), ``"python"`` (no compiled kernel)."""
        if self._klib is None:
            return "python"
        return "c" if self.n_steps_py <= 0.01 * max(self.n_steps, 1) else "c+python"
