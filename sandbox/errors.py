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
        shown = repr(value)
        if len(shown) > 80:  # a 5000-digit number: its start and its length
            shown = f"{shown[:40]}... ({len(shown)} characters)"
        msg = f"{name} = {shown}{unit_txt} is invalid"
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


class RunError(SandboxError):
    """A run that failed part way, not bad input: its folder records it (``metrics.json``'s
    ``status`` ``failed`` with the error's line, the log up to the failure). The CLI prints
    the one line and exits with :attr:`exit_code` 1 (a failed run), not 2."""

    exit_code = 1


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


#: Largest config, calibration or data file read, in bytes (a params.json is about 20 KB).
MAX_FILE_BYTES = 8 * 2**20
#: Deepest nesting of tables and arrays accepted in a JSON or TOML file (a config has 3).
MAX_NESTING = 32
#: Most digits of an integer in a JSON or TOML file (a seed, the largest, has 19).
MAX_INT_DIGITS = 30


def read_text_file(path, what: str, encoding: str = "utf-8",
                   max_bytes: int = MAX_FILE_BYTES) -> str:
    """The text of a user-supplied file, or a one-line :class:`ConfigError` naming it.

    ``what`` names the file's role in the message (``"coil file"``, ``"calibration file"``).
    Only a regular file of at most ``max_bytes`` bytes is read: a FIFO, a device
    (``/dev/zero``) or a folder is refused after ``os.stat``, before it is opened, and the
    file is opened non-blocking (a FIFO swapped in between cannot block the open either).
    """
    import os
    import stat
    from pathlib import Path

    p = Path(path)
    label = f"{what} {str(p)!r}"
    try:
        st = os.stat(p)
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"{label}: not a regular file (a folder, FIFO or device)")
        if st.st_size > max_bytes:
            raise ConfigError(f"{label}: {st.st_size} bytes; allowed at most {max_bytes} bytes")
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                raise ConfigError(f"{label}: not a regular file (a folder, FIFO or device)")
            chunks, n = [], 0
            while n <= max_bytes:
                b = os.read(fd, min(1 << 20, max_bytes + 1 - n))
                if not b:
                    break
                chunks.append(b)
                n += len(b)
        finally:
            os.close(fd)
    except FileNotFoundError:
        raise ConfigError(f"{label}: cannot read (not found)") from None
    except OSError as exc:
        raise ConfigError(f"{label}: cannot be read ({exc.strerror or exc})") from None
    if n > max_bytes:
        raise ConfigError(f"{label}: more than {max_bytes} bytes; allowed at most {max_bytes}")
    try:
        return b"".join(chunks).decode(encoding)
    except UnicodeDecodeError:
        why = f"not a text file in {encoding.upper()}"
        raise ConfigError(f"{label}: cannot be read ({why})") from None


def parse_tree(text: str, fmt: str, label: str) -> Any:
    """``text`` parsed as ``fmt`` (``"json"`` or ``"toml"``), bounded: a one-line
    :class:`ConfigError` starting with ``label`` for a syntax error, nesting deeper than
    :data:`MAX_NESTING`, or an integer of more than :data:`MAX_INT_DIGITS` digits (Python
    itself refuses more than 4300 with a ValueError, and a deep nesting ends in a
    RecursionError: neither may escape as a traceback)."""
    import json
    import tomllib

    try:
        data = json.loads(text) if fmt == "json" else tomllib.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{label}: not valid JSON at line {exc.lineno} column {exc.colno} "
                          f"({exc.msg})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{label}: does not parse: {str(exc).splitlines()[0]}") from None
    except RecursionError:
        raise ConfigError(f"{label}: nested deeper than {MAX_NESTING} levels") from None
    except ValueError:  # int() refused a number of more than sys.get_int_max_str_digits()
        raise ConfigError(f"{label}: a number has more than {MAX_INT_DIGITS} digits") from None
    check_tree(data, label)
    return data


def check_tree(data: Any, label: str) -> None:
    """ConfigError if ``data`` (parsed JSON/TOML) nests deeper than :data:`MAX_NESTING` or
    holds an integer of more than :data:`MAX_INT_DIGITS` digits (walked without recursion)."""
    limit = 10**MAX_INT_DIGITS
    stack: list[tuple[Any, int, str]] = [(data, 0, "")]
    while stack:
        x, depth, where = stack.pop()
        if isinstance(x, dict):
            items = [(v, f"{where}.{k}" if where else str(k)) for k, v in x.items()]
        elif isinstance(x, list):
            items = [(v, f"{where}[{i}]") for i, v in enumerate(x)]
        else:
            if isinstance(x, int) and not isinstance(x, bool) and abs(x) >= limit:
                raise ConfigError(f"{label}: {where or 'value'} has more than {MAX_INT_DIGITS} "
                                  "digits; allowed at most that many")
            continue
        if depth >= MAX_NESTING:
            raise ConfigError(f"{label}: nested deeper than {MAX_NESTING} levels (at "
                              f"{where[:80]})")
        stack.extend((v, depth + 1, w) for v, w in items)
