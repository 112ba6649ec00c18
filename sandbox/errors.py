"""Typed errors with one-line messages.

Every check of user input raises a subclass of :class:`SandboxError`. The message is a single
line that names the parameter, its unit and the allowed range, so the CLI can print it and
exit with status 2 instead of showing a traceback.
"""

from __future__ import annotations

import math
from typing import Any


class SandboxError(Exception):
    """Base class of every error the sandbox raises on purpose (CLI exit code 2)."""


class ParameterError(SandboxError, ValueError):
    """A parameter is missing, of the wrong type, or outside its allowed range.

    Parameters
    ----------
    name : str
        Dotted parameter name, e.g. ``"marble.volume_m3"``.
    value : Any
        The offending value.
    unit : str
        Unit of the parameter ("m", "A", "deg", "1" for dimensionless, "" for none).
    allowed : str
        Human-readable allowed range, e.g. ``"> 0"`` or ``"[-5, 5]"``.
    """

    def __init__(self, name: str, value: Any, unit: str = "", allowed: str = "", hint: str = ""):
        self.name, self.value, self.unit, self.allowed = name, value, unit, allowed
        unit_txt = f" {unit}" if unit and unit != "1" else ""
        msg = f"{name} = {value!r}{unit_txt} is invalid"
        if allowed:
            msg += f": allowed {allowed}{unit_txt}"
        if hint:
            msg += f" ({hint})"
        super().__init__(msg)


class UnknownParameterError(ParameterError):
    """A parameter key that does not exist; the message lists the nearest valid keys."""

    def __init__(self, name: str, near: list[str]):
        self.name, self.value, self.unit, self.allowed = name, None, "", ""
        hint = ("did you mean " + ", ".join(near)) if near else "see `sandbox params`"
        Exception.__init__(self, f"unknown parameter {name!r} ({hint})")


class ConfigError(SandboxError):
    """A configuration file or a ``--set`` expression cannot be read."""


class HardwareError(SandboxError):
    """The rig, its port or its camera failed (lost port, no banner, wrong firmware...)."""


def check_finite(name: str, value: float, unit: str = "") -> float:
    """Return ``float(value)`` or raise :class:`ParameterError` if it is NaN or infinite."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(name, value, unit, "a finite number") from None
    if not math.isfinite(v):
        raise ParameterError(name, value, unit, "a finite number")
    return v


def check_range(
    name: str,
    value: float,
    unit: str = "",
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
) -> float:
    """Check that ``value`` is finite and inside ``[lo, hi]`` (open ends when asked).

    Returns the value as float. Raises :class:`ParameterError` with a one-line message.
    """
    v = check_finite(name, value, unit)
    bad = (lo is not None and (v < lo or (lo_open and v == lo))) or (
        hi is not None and (v > hi or (hi_open and v == hi))
    )
    if bad:
        raise ParameterError(name, value, unit, describe_range(lo, hi, lo_open, hi_open))
    return v


def describe_range(
    lo: float | None, hi: float | None, lo_open: bool = False, hi_open: bool = False
) -> str:
    """Format an interval the way error messages show it: ``"> 0"``, ``"[0, 180]"``."""
    if lo is None and hi is None:
        return "any finite number"
    if hi is None:
        return f"{'>' if lo_open else '>='} {lo:g}"
    if lo is None:
        return f"{'<' if hi_open else '<='} {hi:g}"
    return f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"


def read_text_file(path, what: str, encoding: str = "utf-8") -> str:
    """The text of a user-supplied file, or a one-line :class:`ConfigError` naming it.

    ``what`` names the file's role in the message (``"coil file"``, ``"calibration file"``).
    """
    from pathlib import Path

    p = Path(path)
    try:
        return p.read_text(encoding=encoding)
    except FileNotFoundError:
        raise ConfigError(f"{what} {str(p)!r}: not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{what} {str(p)!r}: cannot be read ({exc})") from None

