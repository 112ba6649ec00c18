"""The paper's experiments as scenarios: ``sandbox run NAME`` or ``python -m sandbox.tasks.X``.

``SCENARIOS`` maps each name to its module. Copy ``setup1.py`` to write your own.
"""

from __future__ import annotations

import importlib
from types import ModuleType

_MODULES = {
    "setup1": "setup1",
    "setup2": "setup2",
    "setup3": "setup3",
    "two-marbles": "two_marbles",
    "mixing-a": "mixing_a",
    "mixing-b": "mixing_b",
    "carry": "carry",
    "extract": "extract",
    "identify": "identify",
}


class _Registry(dict):
    """Name -> module, imported on first use."""

    def __getitem__(self, name: str) -> ModuleType:
        return importlib.import_module(f"sandbox.tasks.{_MODULES[name]}")

    def items(self):  # type: ignore[override]
        return [(n, self[n]) for n in _MODULES]

    def __iter__(self):
        return iter(_MODULES)

    def __contains__(self, name: object) -> bool:
        return name in _MODULES

    def __len__(self) -> int:
        return len(_MODULES)


SCENARIOS = _Registry()


def get(name: str) -> ModuleType:
    """The task module of ``name``; SandboxError listing the names if unknown."""
    from sandbox.errors import ConfigError

    if name not in _MODULES:
        raise ConfigError(f"unknown scenario {name!r}: choose from {', '.join(_MODULES)}")
    return SCENARIOS[name]
