"""The package's build: everything is in pyproject.toml except the prebuilt step kernel.

``sandbox/world/kernel.c`` (with the forces' C twins and ``lockstep.c`` it #includes) is
compiled into ``sandbox/world/_fmkernel*.so`` here, with the flags the first-use build of
``sandbox/world/kernel.py`` uses, so an installed wheel steps the world in C on a machine
without a C compiler (issue 25). It is a plain shared library, loaded with cffi in ABI mode
(no Python headers, no init function); the hash of its sources is compiled in
(``fm_source_hash``), and ``kernel.py`` takes it only when that hash is its own sources'.
Without a compiler at build time the extension is skipped (``optional``): the kernel is then
built at first use, as before, or the Python path runs.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from setuptools import Extension, setup

WORLD = Path(__file__).resolve().parent / "sandbox" / "world"
SOURCES = [WORLD / "kernel.c", *(WORLD / "forces" / f"{n}.c" for n in
                                ("magnetic", "pair_induced", "capillary")), WORLD / "lockstep.c",
           WORLD / "engine_skip.c", WORLD / "needle.c", WORLD / "batch.c"]


def source_hash() -> str:
    """sha256 of the kernel's sources (kernel.py's ``source_hash``), 16 hex digits."""
    return hashlib.sha256(b"".join(p.read_bytes() for p in SOURCES)).hexdigest()[:16]


setup(
    ext_modules=[
        Extension(
            "sandbox.world._fmkernel",
            sources=["sandbox/world/kernel.c"],
            define_macros=[("FM_SOURCE_HASH", f'"{source_hash()}"')],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math"],
            libraries=["m"],
            optional=True,
        )
    ]
)
