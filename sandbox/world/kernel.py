"""The compiled step kernel: the world's per-step arithmetic in C (``kernel.c``), optional.

The world keeps its marbles' and actuators' hot state in cffi structs (declared once, in
``kernel.c``; ``CDEF`` is that block) whether or not the kernel is compiled; the Python path of
:class:`sandbox.world.world.World` works on the same structs. When a C compiler is there, the
first use compiles ``kernel.c`` into a shared library in the cache directory (about 0.3 s,
once per source and compiler) and loads it with cffi in ABI mode, so no Python headers are
needed. The C code does the same floating-point operations in the same order as the Python
path (built with ``-ffp-contract=off``, no fast-math), so a run gives the same bits with and
without it; ``tests/world/test_world_kernel.py`` checks that on every scenario. The structs'
declarations (``DECLARATIONS``) come as cffi's out-of-line module kept in the cache
(:func:`sandbox.cbuild.cached_ffi`: made once, no C parser at run time; ``FFI_DETAIL``).

Choosing
--------
``World(..., kernel="auto" | "c" | "python")``; the default ``"auto"`` is the environment
variable ``FM_SANDBOX_KERNEL`` if set (same three values), else C when it builds, else Python.
``"c"`` raises :class:`sandbox.errors.ConfigError` when it cannot build. :func:`status` says
what is in use and why. Environment: ``CC`` (compiler, default ``cc``), ``FM_SANDBOX_CACHE``
(cache directory, default ``$XDG_CACHE_HOME/fm-sandbox`` or ``~/.cache/fm-sandbox``).

``sandbox kernel`` builds it and prints the status.
"""

from __future__ import annotations

import hashlib
import os
import platform
import sys
from pathlib import Path
from typing import Any

from sandbox.cbuild import cache_dir as cache_dir  # the one cache directory (re-exported)
from sandbox.cbuild import cached_ffi
from sandbox.errors import ConfigError
from sandbox.world import engine_adapter

SOURCE = Path(__file__).with_name("kernel.c")
# the forces' C twins, beside their Python definitions; kernel.c #includes them
FORCE_SOURCES = tuple(
    SOURCE.parent / "forces" / f"{n}.c" for n in ("magnetic", "pair_induced", "capillary")
)
LOCKSTEP_SOURCE = SOURCE.with_name("lockstep.c")  # the plant part of the ensemble's lean loop
FORCE_SOURCES += (LOCKSTEP_SOURCE,)  # hashed with kernel.c, which #includes it too
SKIP_SOURCE = SOURCE.with_name("engine_skip.c")  # the engine step's skip (issue 25)
FORCE_SOURCES += (SKIP_SOURCE,)
NEEDLE_SOURCE = SOURCE.with_name("needle.c")  # the needle's step (issue 25)
FORCE_SOURCES += (NEEDLE_SOURCE,)
BATCH_SOURCE = SOURCE.with_name("batch.c")  # many worlds' structs in one call (issue 25)
FORCE_SOURCES += (BATCH_SOURCE,)


def _cdef_block(src: str) -> str:
    """The struct declarations of ``kernel.c`` (between its ``cdef`` markers)."""
    begin, end = "/* cdef: begin */", "/* cdef: end */"
    return src[src.index(begin) + len(begin) : src.index(end)]


# the structs the world shares with the kernel, declared once, in kernel.c
CDEF = _cdef_block(SOURCE.read_text())

FUNCS = """
int fm_pre(fm_world *w, double dt);
int fm_post(fm_world *w, double dt, int actuators);
int fm_step(fm_world *w, double dt);
int fm_run(fm_world *w, double dt, int n);
void fm_run_many(fm_world **ws, int m, double dt, const int *n, int *out);
void fm_lockstep_plant(fm_lockstep *e, int kk);
void fm_lockstep_steps(fm_lockstep *e, int kk, int done, int count);
void fm_lockstep_member(fm_lockstep *e, int i, int kk, int done, int count);
void fm_lockstep_state(fm_lockstep *e, double *out);
void fm_lockstep_external(fm_lockstep *e, const double *fe);
void fm_lockstep_command(fm_lockstep *e, const double *current_a, const double *angles_deg,
                         int n_ang);
const char *fm_source_hash(void);
typedef void (*fm_normal_fill_fn)(void *bitgen, intptr_t cnt, double *out);
void fm_normal_rows(fm_normal_fill_fn fill, const uintptr_t *bitgens, const int *rows, int m,
                    intptr_t cnt, double *out);
void fm_susceptibilities(const double *b, int n, double chi0, double sat_t, double demag_c,
                         double *out);
int fm_batch_marbles(fm_world *const *ws, int m, int nm, double *out);
int fm_batch_energies(fm_world *const *ws, int m, int n_mag, double *out);
void fm_batch_command(fm_world *const *ws, int m, const double *current_a);
void fm_skip_integrate(const fm_skip *k, void *body, void *circle, fm_cp_vect g, double damping,
                       double dt);
"""

FM_CAPTURED = 1  # a marble reached a magnet housing in this step
FM_AT_MAGNET = 2  # a ferrofluid marble sits on a magnet's centre (the dipole field diverges)
FM_CONTACT = 4  # two marbles began to touch in this step (Bonds.on_begin set fm_world.contact)
FM_BOND = 8  # a bond's filtered tension is above its pull-off (or its filter is Python's)
CAPTURED_NEW = 2  # fm_marble.captured of a marble the kernel captured and Python not yet reported
CFLAGS = ("-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math")
CHOICES = ("auto", "c", "python")

DECLARATIONS = (
    _cdef_block(SKIP_SOURCE.read_text()),  # Chipmunk's layout and fm_skip (fm_world's)
    _cdef_block(NEEDLE_SOURCE.read_text()),  # fm_needle (fm_world's), needle.c's test entry
    CDEF,
    _cdef_block(LOCKSTEP_SOURCE.read_text()),  # lockstep.c's struct (issue 15)
    FUNCS,
)
# the declarations' FFI from the cache (no pycparser at run time), else parsed now
ffi, FFI_DETAIL = cached_ffi("fmkernel", DECLARATIONS)

_lib: Any = None
_status: dict[str, str] = {}


def cache_key(compiler: str) -> str:
    """Name of the compiled library: what must differ between builds that cannot be shared.

    The machine (OS and architecture: two machines sharing a home folder, the Dask case), the
    Python ABI (cffi's ABI mode does not need it, but it keeps builds of different
    interpreters apart), the pymunk version (the kernel calls its Chipmunk by address and
    relies on its struct layout), and a hash of the source, the compiler and the flags.
    """
    import sysconfig

    abi = sysconfig.get_config_var("SOABI") or sys.implementation.cache_tag or "py"
    machine = f"{sys.platform}-{platform.machine() or 'unknown'}"
    src = b"".join(p.read_bytes() for p in (SOURCE, *FORCE_SOURCES))
    h = hashlib.sha256(src + " ".join((compiler, *CFLAGS)).encode()).hexdigest()[:16]
    # (source_hash() is the sources alone: the prebuilt library's check)
    return f"{h}-{machine}-{abi}-pymunk{engine_adapter.PYMUNK}".replace("/", "_")


def _build() -> Path:
    # (imported here: a run on the prebuilt or cached library never builds)
    import shutil
    import subprocess
    import tempfile

    cc = os.environ.get("CC", "cc")
    exe = shutil.which(cc)
    if exe is None:
        raise OSError(f"no C compiler {cc!r} on PATH (set CC)")
    out = cache_dir() / f"fmkernel-{cache_key(exe)}.so"
    if out.exists():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    # build beside the target and rename: parallel workers never load a half-written file
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=out.parent)
    os.close(fd)
    try:
        r = subprocess.run(
            [exe, *CFLAGS, str(SOURCE), "-o", tmp, "-lm"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        if r.returncode != 0:
            msg = (r.stderr or r.stdout).strip().splitlines()
            raise OSError(f"{cc} failed: {msg[0] if msg else r.returncode}")
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


def source_hash() -> str:
    """sha256 of the kernel's sources, 16 hex digits (the package build's, ``setup.py``)."""
    src = b"".join(p.read_bytes() for p in (SOURCE, *FORCE_SOURCES))
    return hashlib.sha256(src).hexdigest()[:16]


def prebuilt() -> Any:
    """The library the package's build compiled (``sandbox/world/_fmkernel*.so``, issue 25:
    no compiler needed at run time), or None when there is none or it was built from other
    sources (an edited checkout: then the first-use build makes the current one)."""
    want = source_hash()
    for path in sorted(SOURCE.parent.glob("_fmkernel*.so")):
        try:
            lib = ffi.dlopen(str(path))
        except OSError:
            continue
        if ffi.string(lib.fm_source_hash()).decode() == want:
            _status.update(kernel="c", detail=f"prebuilt {path}")
            return lib
        ffi.dlclose(lib)
    return None


def load() -> Any:
    """The compiled kernel's cffi library, or None (then :func:`status` says why): the
    package's prebuilt one, else one built at first use with the machine's C compiler."""
    global _lib
    if _lib is not None or _status:
        return _lib
    _lib = prebuilt()
    if _lib is not None:
        return _lib
    import subprocess

    try:
        path = _build()
        _lib = ffi.dlopen(str(path))
        _status.update(kernel="c", detail=str(path))
    except (OSError, subprocess.SubprocessError) as e:
        _status.update(kernel="python", detail=f"C kernel unavailable: {e}")
    return _lib


def resolve(choice: str | None = "auto") -> Any:
    """The library for a world's ``kernel`` choice, or None for the Python path."""
    choice = "auto" if choice is None else choice
    if choice not in CHOICES:
        raise ConfigError(f"kernel = {choice!r}: allowed {', '.join(CHOICES)}")
    if choice == "auto":
        env = os.environ.get("FM_SANDBOX_KERNEL", "auto")
        if env not in CHOICES:
            raise ConfigError(f"FM_SANDBOX_KERNEL = {env!r}: allowed {', '.join(CHOICES)}")
        choice = env
    if choice == "python":
        return None
    lib = load()
    if lib is None and choice == "c":
        raise ConfigError(f"kernel = 'c': {_status['detail']}")
    return lib


def status() -> dict[str, str]:
    """``{"kernel": "c" | "python", "detail": path or reason}`` after trying to load it."""
    load()
    return dict(_status)


def pymunk_pointers() -> dict[str, int] | None:
    """pymunk's C functions the kernel calls (see :mod:`sandbox.world.engine_adapter`)."""
    return engine_adapter.pymunk_pointers()


def scipy_k1_pointer() -> int | None:
    """scipy's compiled K1 (see :mod:`sandbox.world.engine_adapter`)."""
    return engine_adapter.scipy_k1_pointer()


SKIP_ENV = "FM_SANDBOX_ENGINE_SKIP"  # "0": every step through cpSpaceStep (debugging)


def skip_wanted() -> bool:
    """The engine step skip's switch: ``FM_SANDBOX_ENGINE_SKIP`` = ``1`` (default) or ``0``."""
    v = os.environ.get(SKIP_ENV, "1")
    if v not in ("0", "1"):
        raise ConfigError(f"{SKIP_ENV} = {v!r}: allowed 0 (off), 1 (on)")
    return v == "1"


def engine_skip(space: Any) -> Any:
    """A world's ``fm_skip`` (``engine_skip.c``: the kernel's step skips pymunk's
    ``cpSpaceStep`` when it provably would only integrate; the same bits), or ``ffi.NULL``
    when this pymunk's layout is not the one it was written for or ``space`` indexes its
    shapes otherwise. ``.on`` is the switch (``FM_SANDBOX_ENGINE_SKIP``); ``.skipped`` and
    ``.stepped`` count the steps of each kind."""
    ptr = engine_adapter.skip_pointers(ffi)
    if ptr is None or not engine_adapter.skip_applies(ffi, space, ptr["tree_klass"]):
        return ffi.NULL
    k = ffi.new("fm_skip *")
    k.on = 1 if skip_wanted() else 0
    k.boxes = 1
    k.tree_klass = ffi.cast("void *", ptr["tree_klass"])
    k.update_position = ffi.cast("fm_cp_position_fn", ptr["update_position"])
    k.update_velocity = ffi.cast("fm_cp_velocity_fn", ptr["update_velocity"])
    k.cache_bb = ffi.cast("fm_cp_cache_bb_fn", ptr["cache_bb"])
    k.circle_klass = ffi.cast("void *", ptr["circle_klass"])
    return k


def main() -> int:
    """Build the kernel and print what the world will use (``sandbox kernel``)."""
    s = status()
    print(f"kernel: {s['kernel']} ({s['detail']})")
    print(f"declarations: {FFI_DETAIL}")
    e = engine_adapter.status()
    print(f"engine: pymunk {e['pymunk']}, scipy {e['scipy']}, fast body I/O {e['fast_body_io']}"
          + (f"; fallbacks: {e['fallbacks']}" if e["fallbacks"] else ""))
    on = engine_adapter.skip_pointers(ffi) is not None and skip_wanted()
    print(f"engine step skip: {'on' if on else 'off'} (cpSpaceStep skipped on steps where it "
          f"would only integrate; {SKIP_ENV}=0 turns it off)")
    from sandbox import jit

    print(f"ticks: {jit.status()} (ensembles of >= {jit.THRESHOLD} members; fewer: Python)")
    return 0

