"""Protocols: multi-marble experiments written as data (issue 28; ``docs/protocols.md``).

A protocol declares a setup, its marbles and fixtures and an ordered list of steps (move,
hold, fetch, carry/push, dispense, mix, extract, wait, parallel). :class:`Protocol` builds one
from a TOML file or in Python; :func:`check` plans it against the physics before it runs;
:func:`run` runs it in simulation on the ordinary closed loop and writes a run folder.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sandbox.protocol.schema import Parsed, Protocol, ProtocolError, Step

__all__ = ["Parsed", "Protocol", "ProtocolError", "Step", "check", "load", "run"]


def load(path: str | Path) -> Protocol:
    """The protocol of a TOML file (checked: one-line :class:`ProtocolError`)."""
    return Protocol.load(path)


def check(protocol: Protocol, sets: dict[str, Any] | None = None) -> dict[str, Any]:
    """The physical check's plan (see :mod:`sandbox.protocol.physcheck`)."""
    from sandbox.protocol.physcheck import build_plan
    from sandbox.protocol.runtime import protocol_params

    parsed = protocol.check(sets)
    return build_plan(parsed, protocol_params(parsed, sets))


def run(protocol: Protocol, out_dir: str | Path, *, seed: int | None = None,
        sets: dict[str, Any] | None = None, preset: str | None = None,
        plots: bool = True) -> Any:
    """Run ``protocol`` in simulation into ``out_dir``; returns the run's result (its
    ``metrics`` has ``protocol``: every step's outcome)."""
    from sandbox.protocol.runtime import protocol_params, run_protocol

    if preset is not None:
        protocol.doc["preset"] = preset
    parsed = protocol.check(sets)
    params = protocol_params(parsed, sets, seed)
    return run_protocol(parsed, params, out_dir, plots=plots, source=protocol.source)
