"""The package's on-disk cache: where compiled kernels and tabulated fields are kept.

A low-layer helper (no imports from the package) so that both the world's C kernel
(:mod:`sandbox.world.kernel`) and the field model's tables (:mod:`sandbox.magnetics.fieldtable`)
use one directory without the field model importing the world.

Environment: ``FM_SANDBOX_CACHE`` (the directory), else ``$XDG_CACHE_HOME/fm-sandbox``, else
``~/.cache/fm-sandbox``.
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    """Where the compiled kernel and the field tables are kept."""
    env = os.environ.get("FM_SANDBOX_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "fm-sandbox"
