"""The paper's experiments as scenarios: ``sandbox run NAME`` or ``python -m sandbox.tasks.X``.

``SCENARIOS`` maps each name to its module; scenarios register themselves
(:mod:`sandbox.tasks.registry`: a module of this package, an entry point of the group
``fm_sandbox.scenarios``, or ``FM_SANDBOX_SCENARIOS``). Copy ``setup1.py`` to write your own.
"""

from __future__ import annotations

from sandbox.tasks.registry import SCENARIOS, get, register

__all__ = ["SCENARIOS", "get", "register"]
