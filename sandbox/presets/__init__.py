"""Shipped parameter presets: ``sandbox run NAME --preset rig`` (TOML files beside this module).

A preset is applied after the scenario's own defaults and before ``--config`` and ``--set``.
``rig`` turns on every effect of issue 17 at its sourced (or, where the source is an estimate,
its stated) magnitude; ``docs/fidelity.md`` lists them and the ablation.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sandbox.errors import ConfigError

_DIR = Path(__file__).resolve().parent


def names() -> list[str]:
    """The shipped presets' names."""
    return sorted(p.stem for p in _DIR.glob("*.toml"))


def preset_path(name: str) -> Path:
    """The TOML file of preset ``name``; ConfigError (one line) for an unknown name."""
    known = names()
    if name not in known:  # a name from the list, never a path (a 300-character one: no OSError)
        shown = name if len(name) <= 60 else name[:57] + "..."
        raise ConfigError(f"--preset {shown!r}: unknown preset (one of {', '.join(known)})")
    return _DIR / f"{name}.toml"


def load(name: str) -> dict[str, Any]:
    """Flat dotted keys of preset ``name`` (as :func:`sandbox.params.load_file` gives)."""
    from sandbox.params import load_file

    return load_file(preset_path(name))
