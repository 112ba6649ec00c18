"""The package's on-disk cache: where compiled kernels and tabulated fields are kept.

A low-layer helper (no imports from the package) so that both the world's C kernel
(:mod:`sandbox.world.kernel`) and the field model's tables (:mod:`sandbox.magnetics.fieldtable`)
use one directory without the field model importing the world. :func:`cached_ffi` keeps the
kernel's cffi declarations there too, parsed once, so a run does not import a C parser.

Environment: ``FM_SANDBOX_CACHE`` (the directory), else ``$XDG_CACHE_HOME/fm-sandbox``, else
``~/.cache/fm-sandbox``.
"""

from __future__ import annotations

import hashlib
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def cache_dir() -> Path:
    """Where the compiled kernel and the field tables are kept."""
    env = os.environ.get("FM_SANDBOX_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "fm-sandbox"


# -- cffi declarations without pycparser at run time ------------------------------------------
#
# cffi's in-line ``FFI().cdef(...)`` parses C with pycparser at every import (importing cffi's
# parser and pycparser: about 45 ms), and every new type string given to ``ffi.new``/``ffi.cast``
# is parsed again after a prelude of one ``typedef int NAME;`` per declared typedef: with the
# kernel's 34 typedefs about 2 ms a string. A Setup 1 run paid about 35 ms for the cdefs and
# 60 ms for its 30 type strings (at 66803c8, 28 typedefs: 24 and 47 ms). cffi's out-of-line
# ABI mode (``set_source(name, None)``) writes the parsed declarations as a Python module that
# builds the same FFI in C (``_cffi_backend.FFI``, with its own fast type parser): generated
# once per declarations and cffi version into the cache, like the compiled kernel.

_FFI_FORMAT = "1"  # bump when what the cached module holds changes


def _declared(ffi: Any) -> list[str]:
    """Every declared type name in the order :func:`realize_types` realizes them: the named
    structs and unions first, then the typedefs (each list sorted, as ``list_types`` gives)."""
    typedefs, structs, unions = ffi.list_types()
    return [f"struct {s}" for s in structs] + [f"union {u}" for u in unions] + list(typedefs)


def realize_types(ffi: Any) -> list[tuple[str, Any]]:
    """Build every declared type of ``ffi`` now, in one fixed order; ``(name, ctype)`` pairs.

    An out-of-line ABI-mode FFI builds its types on first use, a struct with its fields at
    once (its size is not known in advance). A function-pointer type whose arguments point to
    a struct holding it, built before that struct (``ffi.typeof("fm_cp_position_fn")`` first),
    is then built twice and cffi fails an assertion and aborts the process (cffi 2.1.1), so the
    order of first use would decide. Realizing every type at load, in the order a checking
    subprocess ran (:func:`cached_ffi`), makes every later use a cache hit.
    """
    return [(n, ffi.typeof(n)) for n in _declared(ffi)]


def _cname(ct: Any) -> str:
    # the out-of-line FFI spells a `typedef struct X X;` type "struct X", the in-line one "X"
    return re.sub(r"\b(struct|union) ", "", ct.cname)


def ffi_layout(ffi: Any) -> list[list[Any]]:
    """Every declared type's C name (without ``struct``/``union``), size, alignment and
    fields' types and offsets (JSON-able): the check that a cached FFI declares what the
    parsed one does."""
    rows: list[list[Any]] = []
    for name, ct in realize_types(ffi):
        row: list[Any] = [name, ct.kind, _cname(ct)]
        if ct.kind in ("struct", "union"):
            row += [ffi.sizeof(ct), ffi.alignof(ct),
                    [[f, _cname(c.type), c.offset, c.bitshift, c.bitsize] for f, c in ct.fields]]
        elif ct.kind != "function":  # a function type has no size (its pointer is "function")
            row.append(ffi.sizeof(ct))
        rows.append(row)
    return rows


def _parsed_ffi(cdefs: Sequence[str]) -> Any:
    """The in-line FFI: ``cdefs`` parsed by cffi (pycparser), one ``cdef`` call each."""
    import cffi

    ffi = cffi.FFI()
    for c in cdefs:
        ffi.cdef(c)
    return ffi


def _load_ffi_source(src: str, path: Path) -> tuple[Any, str]:
    """The ``ffi`` (None for a check-failed stub) and ``reason`` the module's text defines."""
    ns: dict[str, Any] = {}
    exec(compile(src, str(path), "exec"), ns)  # the module cffi wrote (or our check-failed stub)
    return ns.get("ffi"), ns.get("reason", "")


_CHECK = (
    "import json, sys\n"
    "sys.path.insert(0, sys.argv[1])\n"
    "from sandbox.cbuild import _load_ffi_source, ffi_layout\n"
    "from pathlib import Path\n"
    "p = Path(sys.argv[2])\n"
    "ffi, _ = _load_ffi_source(p.read_text(), p)\n"
    "print(json.dumps(ffi_layout(ffi)))\n"
)


def _generate_ffi(name: str, cdefs: Sequence[str], path: Path) -> str:
    """Write the out-of-line module of ``cdefs`` to ``path`` (atomically) and return its text.

    A subprocess loads it and realizes every type (an abort there cannot take this process
    with it); only when it ran and its layout equals the parsed FFI's is the module kept as is,
    else the file records why and holds no FFI (the in-line one is used; not tried again for
    these declarations). OSError when the check could not be run (nothing is written)."""
    import contextlib
    import io
    import json
    import subprocess
    import sys
    import tempfile

    inline = _parsed_ffi(cdefs)
    gen = _parsed_ffi(cdefs)
    gen.set_source(f"_{name}_ffi", None)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".py", dir=path.parent)
    os.close(fd)
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # cffi prints "generating ..."
            gen.emit_python_code(tmp)
        root = str(Path(__file__).resolve().parent.parent)
        try:
            r = subprocess.run([sys.executable, "-c", _CHECK, root, tmp], capture_output=True,
                               text=True, timeout=120)
        except (OSError, subprocess.SubprocessError) as e:  # not run through: again next time
            raise OSError(f"the check did not run: {e}") from None
        try:
            ok = r.returncode == 0 and json.loads(r.stdout) == json.loads(
                json.dumps(ffi_layout(inline)))
        except ValueError:  # it printed no layout
            ok = False
        why = "" if ok else (f"the check exited {r.returncode}" if r.returncode
                             else "the check's layout differs from the parsed one")
        if not ok:
            Path(tmp).write_text(f"# {name}: out-of-line FFI not used\nffi = None\n"
                                 f"reason = {why!r}\n")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path.read_text()


def cached_ffi(name: str, cdefs: Sequence[str]) -> tuple[Any, str]:
    """The FFI declaring ``cdefs`` (C declarations, as for ``cffi.FFI.cdef``) and how it came.

    The cached out-of-line module ``<cache>/<name>-ffi-<hash>.py`` when there is one or it can
    be made (first use: about 0.5 s), with every type realized (:func:`realize_types`); else
    (a cache that cannot be written, a check that failed) the in-line FFI, parsed now. Either
    declares the same types with the same layout (the check), so what runs on it is the same.
    """
    import _cffi_backend

    key = "\0".join((_FFI_FORMAT, _cffi_backend.__version__, *cdefs))
    path = cache_dir() / f"{name}-ffi-{hashlib.sha256(key.encode()).hexdigest()[:16]}.py"
    why = ""
    for attempt in range(2):
        try:
            src = path.read_text() if attempt == 0 else _generate_ffi(name, cdefs, path)
            ffi, why = _load_ffi_source(src, path)
        except FileNotFoundError:
            continue
        except Exception as e:  # noqa: BLE001 - a broken cache file is made again, once
            why = f"{type(e).__name__}: {e}"
            continue
        if ffi is not None:
            realize_types(ffi)
            return ffi, f"cached {path}"
        break
    return _parsed_ffi(cdefs), f"parsed at import ({why or 'no cache'})"
