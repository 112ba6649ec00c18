"""The tick kernels' compiled path: numba's ``njit`` over the same Python source (issue 25).

A tick kernel is a plain Python function that loops over an ensemble's entries with scalar
float arithmetic (``sandbox.control.controller._pi_tick``, ``sandbox.control.statefb.
_sf_tick``, ``sandbox.control.observer._raw_tick`` / ``_kf_predict`` / ``_kf_correct``,
``sandbox.control.mpc._mpc_tick`` / ``_mpc2_tick``, ``sandbox.magnetics.actuation.
_setup1_command``, ``sandbox.world.camera._measured``, the array allocator's ``sandbox.arrays.
allocation._alloc_tick``). That source is the one definition:

* uncompiled, it is the reference and the fast path for a single run (N = 1: about 1 us a
  call, against about 16 us for the same tick as numpy array operations);
* compiled by numba (``pip install 'fm-sandbox[fast]'``; numba's wheels bring LLVM, no C
  compiler is needed), it is the path of an ensemble from :data:`THRESHOLD` entries on (N =
  250: about 1 us a call against 300 us uncompiled and 17 us as numpy).

numba compiles without ``fastmath`` (no reassociation, no FMA contraction), and the kernels
use only ``+ - * /``, comparisons, ``math.sqrt`` (exact) and libm's ``pow`` (``math.pow``,
which LLVM leaves a call without fast-math flags; the allocator's kernel also libm's ``cos``,
``sin``, ``acos`` and ``tanh``, called as CPython's ``math`` calls them): both paths give the
same bits, which ``tests/control/test_jit_parity.py`` and ``tests/arrays/
test_allocation_kernel.py`` check entry by entry.

A named scalar formula that kernels share with the rest of the code (the magnet's own field,
:func:`sandbox.magnetics.fields.equatorial_field_t`) is marked :func:`scalar`: the Python
source calls it as it is, the compiled kernel calls numba's compilation of it (one
definition, the same bits). A helper may call helpers of its own (MPC's kernel calls
:func:`sandbox.detlinalg.box_qp_core`, which calls its Cholesky steps): each is compiled, and
the kernel's disk cache is named after all their code.

``FM_SANDBOX_JIT=python`` in the environment keeps every kernel uncompiled (``auto``, the
default, compiles when numba is installed and N >= THRESHOLD).

Where the compiled kernels are kept (numba's disk cache, loaded at a process's first call of
each: about 3 ms a kernel once numba has started): next to their sources (the package's
``__pycache__``) when that is writable, as in a checkout or an editable install; on an
installed package whose directory is not, in ``$FM_SANDBOX_CACHE/numba`` when that is set,
else numba's user cache (``~/.cache/numba``); ``NUMBA_CACHE_DIR`` overrides all of them.
With no writable place at all the kernels are compiled in every process (about 0.2-0.9 s
each) and the first says so in one line, instead of numba's error.

Examples
--------
>>> def double(x, out):
...     for i in range(x.shape[0]):
...         out[i] = 2.0 * x[i]
>>> k = Kernel(double)
>>> import numpy as np
>>> out = np.zeros(3)
>>> k(3, np.arange(3.0), out)
>>> out.tolist()
[0.0, 2.0, 4.0]
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
import types
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

#: entries from which an ensemble's tick takes the compiled kernel (below it the Python
#: loop is as fast: numba's call costs about 1 us, the loop about 1.2 us an entry)
THRESHOLD = 8

_numba: Any = None
_why = ""


def _load() -> Any:
    """numba's module, or None (with the reason in :func:`status`)."""
    global _numba, _why
    if _numba is None and not _why:
        if os.environ.get("FM_SANDBOX_JIT", "auto") == "python":
            _why = "FM_SANDBOX_JIT=python"
        else:
            # Intel's SVML (when icc_rt is installed) would vectorise math.pow with its own
            # last bits: off, so the compiled loops call libm's pow as the Python source does
            os.environ.setdefault("NUMBA_DISABLE_INTEL_SVML", "1")
            place = _cache_place()
            try:
                import numba
            except ImportError:
                _why = "numba not installed (pip install 'fm-sandbox[fast]')"
            else:
                cfg: Any = numba.config
                if place and not cfg.CACHE_DIR:  # numba was imported before this
                    cfg.CACHE_DIR = place
                _numba = numba
    return _numba


def _writable(d: str) -> bool:
    """Whether numba could keep its cache in ``d`` (created if missing), tested as numba
    tests it: a temporary file written there."""
    try:
        os.makedirs(d, exist_ok=True)
        tempfile.TemporaryFile(dir=d).close()
    except OSError:
        return False
    return True


def _cache_place() -> str:
    """Point numba's cache at ``$FM_SANDBOX_CACHE/numba`` when the package's ``__pycache__``
    is not writable (an installed package) and the user named the sandbox's cache (numba's
    own choice then is its user cache, whatever ``FM_SANDBOX_CACHE`` says). Before numba's
    import, which reads ``NUMBA_CACHE_DIR`` from the environment. The directory chosen, or
    ``""``."""
    mine = os.environ.get("FM_SANDBOX_CACHE")
    if not mine or os.environ.get("NUMBA_CACHE_DIR"):
        return ""
    if _writable(os.path.join(os.path.dirname(os.path.abspath(__file__)), "__pycache__")):
        return ""
    os.environ["NUMBA_CACHE_DIR"] = place = os.path.join(mine, "numba")
    return place


def status() -> str:
    """``numba X.Y`` when ensembles' ticks compile, else why not (one line)."""
    nb = _load()
    return f"numba {nb.__version__}" if nb is not None else _why


class Kernel:
    """A tick kernel: ``kernel(n, *args)`` runs the Python source for ``n < THRESHOLD``
    entries, numba's compilation of it from there on (when numba is there).

    Parameters
    ----------
    fn : callable
        The kernel's Python source: loops over arrays, scalar arithmetic, results written
        into output arrays given as arguments (no return value, no Python objects).
    """

    def __init__(self, fn: Callable[..., None]):
        self.py = fn
        self._compiled: Callable[..., None] | None = None
        self.__doc__ = fn.__doc__
        self.__name__ = fn.__name__

    def compiled(self) -> Callable[..., None] | None:
        """The numba-compiled kernel (compiled on first use, cached on disk), or None."""
        if self._compiled is None:
            nb = _load()
            if nb is None:
                return None
            self._compiled = _njit(nb, self.py, cache=True)
        return self._compiled

    def __call__(self, n: int, *args: Any) -> None:
        if n >= THRESHOLD:
            c = self.compiled()
            if c is not None:
                c(*args)
                return
        self.py(*args)


_F = TypeVar("_F", bound=Callable[..., Any])


def scalar(fn: _F) -> _F:
    """Mark ``fn`` (a plain function of floats: ``+ - * /``, comparisons, ``math.pow``;
    returning a float or a tuple of floats) as a named formula that kernels may call; a
    compiled kernel calls numba's compilation of it."""
    fn.__dict__["jit_scalar"] = True
    return fn


_helpers: dict[Callable[..., Any], Any] = {}


def _njit(nb: Any, fn: Callable[..., Any], cache: bool = False) -> Any:
    """numba's ``njit`` of ``fn`` (no fast-math), the :func:`scalar` functions it calls
    replaced by their own compilations (numba cannot call a plain Python function; one
    compilation of each helper, however many kernels and helpers call it)."""
    if not cache:
        if fn not in _helpers:
            _helpers[fn] = _njit_new(nb, fn, False)
        return _helpers[fn]
    return _njit_new(nb, fn, True)


def _njit_new(nb: Any, fn: Callable[..., Any], cache: bool) -> Any:
    """:func:`_njit` without the helpers' memo."""
    names = _scalar_names(fn)
    if names:
        glb = dict(fn.__globals__)
        # numba's disk cache checks only the kernel's own file: the helpers' code (and their
        # helpers', as deep as they go) goes into the cached name, so that a changed helper
        # compiles anew instead of loading stale code
        tag = hashlib.sha256(b"".join(_code_bytes(glb[k]) for k in names))
        for k in names:
            glb[k] = _njit(nb, glb[k])
        new = types.FunctionType(fn.__code__, glb, fn.__name__, fn.__defaults__,
                                 fn.__closure__)
        new.__qualname__ = f"{fn.__qualname__}_{tag.hexdigest()[:12]}"
        new.__module__, new.__doc__ = fn.__module__, fn.__doc__
        fn = new
    opts = {"fastmath": False, "error_model": "numpy"}
    if cache:
        try:
            return nb.njit(cache=True, **opts)(fn)
        except RuntimeError as e:  # numba found no writable cache directory for fn's file
            if "no locator available" not in str(e):
                raise
            _uncached_note()
    return nb.njit(cache=False, **opts)(fn)


_noted = False


def _uncached_note() -> None:
    """Say once per process that compiled kernels are not kept (one line on stderr)."""
    global _noted
    if not _noted:
        _noted = True
        print("ticks: numba's compiled kernels cannot be cached (no writable __pycache__, "
              "NUMBA_CACHE_DIR, FM_SANDBOX_CACHE or ~/.cache): compiled in this process",
              file=sys.stderr)


def _scalar_names(fn: Callable[..., Any]) -> list[str]:
    """The globals ``fn`` calls that are marked :func:`scalar`."""
    return [k for k in fn.__code__.co_names
            if getattr(fn.__globals__.get(k), "jit_scalar", False)]


def _code_bytes(fn: Callable[..., Any]) -> bytes:
    """``fn``'s code and that of the :func:`scalar` helpers it calls, transitively."""
    return _code_key(fn.__code__) + b"".join(
        _code_bytes(fn.__globals__[k]) for k in _scalar_names(fn))


def _code_key(co: types.CodeType) -> bytes:
    """A code object's bytecode, names and constants, the same in every process (marshal's
    bytes are not: they differ between code compiled from source and code loaded from a
    .pyc, which made each kernel compile anew whenever the two alternated)."""
    parts = [co.co_code, repr((co.co_names, co.co_varnames)).encode()]
    for c in co.co_consts:
        if isinstance(c, types.CodeType):
            parts.append(_code_key(c))
        elif isinstance(c, frozenset):  # its order follows the strings' hash seed
            parts.append(repr(sorted(map(repr, c))).encode())
        else:
            parts.append(repr(c).encode())
    return b"".join(parts)


def path(n: int) -> str:
    """The tick path an ensemble of ``n`` members takes: ``numba`` or ``python``."""
    return "numba" if n >= THRESHOLD and _load() is not None else "python"


def as_vector(a: Any) -> Any:
    """``a`` (a number or array_like) as a 1-D float64 array: ``np.atleast_1d(np.asarray(a,
    float))``, without its cost when ``a`` already is one (the kernels' and maps' inputs)."""
    if type(a) is np.ndarray and a.ndim == 1 and a.dtype == np.float64:
        return a
    return np.atleast_1d(np.asarray(a, float))


def entries(v: Any, n: int, dtype: type = float) -> Any:
    """``v`` (a number, a (1,) or an (n,) array) as an (n,) array for a kernel: as it is when
    it already is one, else filled (``np.broadcast_to`` costs 15 us a call; this 1 us)."""
    if type(v) is np.ndarray and v.shape == (n,) and v.dtype == dtype:
        return v
    a: Any = np.asarray(v, dtype)
    if a.ndim == 0 or a.size == 1:
        return np.full(n, a.reshape(()), dtype)
    return np.ascontiguousarray(np.broadcast_to(a, (n,)))
