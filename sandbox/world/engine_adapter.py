"""Every touch of another library's internals, in one place, version-checked.

The world reaches below two libraries' public APIs, for speed only:

* pymunk: the C handles of bodies and spaces (``Body._body``, ``Space._space``) and the
  Chipmunk functions in ``pymunk._chipmunk_cffi.lib`` (``cpBodySetPosition`` ..., exactly what
  the public ``Body.position`` / ``velocity`` properties call, and ``cpSpaceStep`` for the
  compiled kernel);
* scipy: the compiled ``k1`` of ``scipy.special.cython_special`` through its
  ``__pyx_capi__`` capsule (the same function as ``scipy.special.k1``), for the kernel's
  capillary force.

Each access has a fallback: the public pymunk properties (slower, same bits), the Python path
instead of the compiled kernel, the capillary force in Python. :func:`status` says which
fallbacks are active and why; ``sandbox kernel`` prints it.

Tested range: pymunk ``PYMUNK_TESTED`` (``>=7,<8`` in ``pyproject.toml``; CI checks the lower
bound). pymunk 6 lacks ``Space.on_collision`` (the world's contact callbacks), so it is
refused with a message that says what to install; a pymunk newer than the tested range runs
on the public API only.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable
from typing import Any

import pymunk

from sandbox.errors import ConfigError

PYMUNK_TESTED = ((7, 0), (8, 0))  # [lower, upper) of the versions the internals are tested on
K1_SIGNATURE = b"double (double, int __pyx_skip_dispatch)"


def _version(s: str) -> tuple[int, int]:
    parts = (s.split(".") + ["0", "0"])[:2]
    try:
        return int(parts[0]), int("".join(c for c in parts[1] if c.isdigit()) or 0)
    except ValueError:  # pragma: no cover - an unparsable version string
        return (0, 0)


def _installed_pymunk() -> str:
    # the distribution's version: pymunk 7.0.0's own ``pymunk.version`` says "2.0.0"
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("pymunk")
    except PackageNotFoundError:  # pragma: no cover - pymunk not installed as a distribution
        return str(pymunk.version)


PYMUNK = _installed_pymunk()
PYMUNK_VERSION = _version(PYMUNK)
_reasons: dict[str, str] = {}


def check_pymunk(version: tuple[int, int] = PYMUNK_VERSION) -> None:
    """Raise ConfigError when pymunk is older than the world can run on (below 7.0).

    Parameters
    ----------
    version : (major, minor)
        The pymunk version to check (default: the installed one).
    """
    lo, _ = PYMUNK_TESTED
    if version < lo:
        have = ".".join(map(str, version))
        raise ConfigError(
            f"pymunk {have} is installed; fm-sandbox needs pymunk>=7,<8 "
            f"(Space.on_collision): pip install 'pymunk>=7,<8'"
        )


def internals_supported(version: tuple[int, int] = PYMUNK_VERSION) -> bool:
    """True when this pymunk is in the range whose internals are tested."""
    lo, hi = PYMUNK_TESTED
    return lo <= version < hi


def _load_cp() -> tuple[Any, Any] | None:
    if not internals_supported():
        _reasons["pymunk"] = (
            f"pymunk {PYMUNK} is outside the tested range >=7,<8: "
            "public API only (Python path, body properties)"
        )
        return None
    try:
        from pymunk._chipmunk_cffi import ffi as pffi
        from pymunk._chipmunk_cffi import lib as plib

        body = pymunk.Body(1.0, 1.0)
        space = pymunk.Space()
        pffi.cast("uintptr_t", body._body)
        pffi.cast("uintptr_t", space._space)
        return pffi, plib
    except (ImportError, AttributeError, TypeError) as e:  # pragma: no cover - another layout
        _reasons["pymunk"] = f"pymunk {PYMUNK}: internals not as expected ({e})"
        return None


_CP = _load_cp()
FAST_BODY_IO = _CP is not None  # the world may use the C accessors below

BodyIO = Callable[..., Any]


def body_io() -> tuple[BodyIO, BodyIO, BodyIO, BodyIO] | None:
    """Chipmunk's ``(set_pos, set_vel, get_pos, get_vel)`` on a :func:`body_handle`, or None."""
    if _CP is None:
        return None
    lib = _CP[1]
    return (lib.cpBodySetPosition, lib.cpBodySetVelocity, lib.cpBodyGetPosition,
            lib.cpBodyGetVelocity)


def body_handle(body: pymunk.Body) -> Any:
    """The body's Chipmunk handle for :func:`body_io`, or None without the fast path."""
    return body._body if _CP is not None else None


def c_address(obj: pymunk.Body | pymunk.Space) -> int:
    """Address of a pymunk body's or space's C struct (for the compiled kernel)."""
    if _CP is None:
        raise ConfigError(f"kernel = 'c': {_reasons.get('pymunk', 'pymunk internals missing')}")
    raw = obj._body if isinstance(obj, pymunk.Body) else obj._space
    return int(_CP[0].cast("uintptr_t", raw))


def pymunk_pointers() -> dict[str, int] | None:
    """pymunk's C functions the kernel calls, as addresses, or None (see :func:`status`)."""
    if _CP is None:
        return None
    pffi, plib = _CP
    names = {
        "space_step": "cpSpaceStep",
        "set_pos": "cpBodySetPosition",
        "set_vel": "cpBodySetVelocity",
        "get_pos": "cpBodyGetPosition",
        "get_vel": "cpBodyGetVelocity",
    }
    try:
        return {k: int(pffi.cast("uintptr_t", pffi.addressof(plib, n))) for k, n in names.items()}
    except (AttributeError, TypeError) as e:  # pragma: no cover - another pymunk
        _reasons["pymunk"] = f"pymunk {PYMUNK}: Chipmunk functions not found ({e})"
        return None


def scipy_k1_pointer() -> int | None:
    """Address of ``scipy.special.cython_special.k1`` (``double (double, int)``), or None.

    It is the same compiled function as ``scipy.special.k1`` (the tests check that bit for
    bit), so the kernel's capillary force equals the Python path's. None when this scipy does
    not export it with that signature: the capillary force then stays on the Python path.
    """
    try:
        from scipy.special import cython_special

        cap = cython_special.__pyx_capi__["k1"]
        api = ctypes.pythonapi
        api.PyCapsule_GetName.restype = ctypes.c_char_p
        api.PyCapsule_GetName.argtypes = [ctypes.py_object]
        name = api.PyCapsule_GetName(cap)
        if name != K1_SIGNATURE:
            _reasons["scipy"] = f"scipy k1 capsule is {name!r}: capillary force in Python"
            return None
        api.PyCapsule_GetPointer.restype = ctypes.c_void_p
        api.PyCapsule_GetPointer.argtypes = [ctypes.py_object, ctypes.c_char_p]
        ptr: int | None = api.PyCapsule_GetPointer(cap, name) or None
        return ptr
    except (ImportError, AttributeError, KeyError, TypeError, ValueError) as e:
        _reasons["scipy"] = f"scipy k1 not reachable ({type(e).__name__}): capillary in Python"
        return None


def status() -> dict[str, str]:
    """Versions and the active fallbacks, each with its reason (empty reason: none)."""
    import scipy

    return {
        "pymunk": PYMUNK,
        "scipy": scipy.__version__,
        "fast_body_io": "yes" if FAST_BODY_IO else "no",
        "fallbacks": "; ".join(_reasons.values()),
    }
