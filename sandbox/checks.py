"""Checks of what a command is asked to do, made before any work starts.

Each check raises :class:`~sandbox.errors.ConfigError` or
:class:`~sandbox.errors.ParameterError` with a one-line message, so the command line prints it
and exits with status 2 instead of failing half-way with a traceback:

* output folders and files: creatable and writable (:func:`output_dir` creates the folder,
  :func:`writable_dir` only checks, :func:`output_file`);
* run folders: never shared by two runs (:func:`unique_run_dir` for the default
  ``runs/NAME-<time>/``, :func:`fresh_run_dir` for an explicit ``--out``);
* screenshot times: finite, >= 0 and within the run (:func:`screenshot_times`);
* the layout: no magnet or magnet housing inside the channel (:func:`check_layout`); the
  channel's ends at the housings' faces that placement errors move (:func:`channel_half_length_m`).
"""

from __future__ import annotations

import math
import os
import shutil
import stat
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sandbox.errors import ConfigError, ParameterError

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: run folders are not locked
    fcntl = None  # type: ignore[assignment]

#: Files that mark a folder as a run folder (written by ``sandbox run``, ``hw run``).
RUN_FILES = ("params.json", "metrics.json", "log.csv")

#: The lock file of a run folder: a live run holds ``flock`` on it (the OS drops the lock
#: when the process ends, however it ends); its text is the holder's pid.
LOCK_FILE = ".lock"


def _why(e: OSError) -> str:
    return e.strerror or type(e).__name__


def path_stat(p: Path, option: str) -> os.stat_result | None:
    """``os.stat(p)``, None if nothing is there, a one-line ConfigError for any other failure
    (a name too long, a loop of links, no permission): ``Path.exists`` would raise those."""
    try:
        return os.stat(p)
    except (FileNotFoundError, NotADirectoryError):
        return None
    except OSError as e:
        raise ConfigError(f"{option} {_shown(p)}: cannot use this path ({_why(e)})") from None
    except ValueError:  # a NUL byte in the name
        raise ConfigError(f"{option} {_shown(p)}: not a valid path") from None


def _shown(p: Path | str) -> str:
    """The path for a message: quoted, a very long one cut to its first 80 characters."""
    t = str(p)
    return repr(t) if len(t) <= 80 else f"{t[:80]!r}... ({len(t)} characters)"


def _probe(folder: Path, p: Path, option: str, what: str) -> None:
    """Write and remove a probe file in ``folder``; on failure ``option p: what (why)``."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".write-test-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise ConfigError(f"{option} {_shown(p)}: {what} ({_why(e)})") from None


def output_dir(path: str | Path, option: str = "--out") -> Path:
    """Create the folder ``path`` (with its parents) and check that files can be written in it.

    Returns the path. Raises :class:`ConfigError` naming ``option`` if ``path`` is an existing
    file, cannot be created, or is read-only (checked by writing a probe file, which also works
    where permission bits do not apply, e.g. for root on a read-only file system).
    """
    p = Path(path)
    st = path_stat(p, option)
    if st is not None and not stat.S_ISDIR(st.st_mode):
        raise ConfigError(f"{option} {_shown(p)}: is an existing file, not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"{option} {_shown(p)}: cannot create the folder ({_why(e)})") from None
    _probe(p, p, option, "cannot write in the folder")
    return p


def writable_dir(path: str | Path, option: str = "--out") -> Path:
    """Check, without creating anything, that the folder ``path`` exists and is writable or
    can be created (its nearest existing ancestor is a writable folder).

    For commands whose library code creates the folder itself later (sweep, robust, tune,
    compare): a refused input leaves no empty folder behind.
    """
    p = Path(path)
    if path_stat(p, option) is not None:
        return output_dir(p, option)
    anc = p.parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise ConfigError(f"{option} {_shown(p)}: cannot create the folder (Not a directory: "
            f"{str(anc)!r} is a file)")
    _probe(anc, p, option, "cannot create the folder")
    return p


def output_file(path: str | Path, option: str = "--out") -> Path:
    """Check that the file ``path`` can be written (its folder is created if needed).

    An existing file is overwritten later by the command; an existing folder of that name, or
    a read-only existing file, is refused.
    """
    p = Path(path)
    st = path_stat(p, option)
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise ConfigError(f"{option} {_shown(p)}: is a folder; give a file name")
    if len(p.name.encode()) > 255:  # the usual file-name limit (the folder check misses it)
        raise ConfigError(f"{option} {_shown(p)}: file name longer than 255 bytes")
    try:
        output_dir(p.parent, option)
    except ConfigError as e:
        raise ConfigError(f"{option} {_shown(p)}: cannot write the file there ({e})") from None
    if p.exists() and not os.access(p, os.W_OK):
        raise ConfigError(f"{option} {_shown(p)}: the file is read-only")
    return p


def image_file(path: str | Path, option: str = "--png") -> Path:
    """Check that matplotlib can write an image of that suffix there (before the work)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    kinds = FigureCanvasAgg.get_supported_filetypes()
    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix not in kinds:
        raise ConfigError(
            f"{option} {str(path)!r}: unknown image type {suffix or '(none)'!r}; "
            f"use one of {', '.join('.' + k for k in sorted(kinds))}"
        )
    return output_file(path, option)


def is_run_dir(path: str | Path) -> bool:
    """True if ``path`` holds any of the files a run writes (:data:`RUN_FILES`) or a run's
    :data:`LOCK_FILE`."""
    p = Path(path)
    return any((p / f).is_file() for f in (*RUN_FILES, LOCK_FILE))


_held: dict[str, int] = {}  # run folder (resolved) -> the fd of its lock, held here


def _lock_key(p: Path) -> str:
    return str(p.resolve())


def lock_holder(path: str | Path) -> int | None:
    """The pid of the live process that holds run folder ``path``'s lock, else None (also
    when this process holds it, or there is no lock file). 0: held, pid not yet written."""
    p = Path(path)
    if fcntl is None or _lock_key(p) in _held:
        return None
    try:
        fd = os.open(p / LOCK_FILE, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError:  # held exclusively: by a live run
            text = os.read(fd, 32).decode("ascii", "replace").strip()
            return int(text) if text.isdigit() else 0
        return None
    finally:
        os.close(fd)  # drops the probe's shared lock


def lock_run_dir(path: str | Path, option: str = "--out") -> Path:
    """Hold the lock of run folder ``path`` (exclusive ``flock`` on ``path/.lock``) for this
    process's life or until :func:`release_run_dir`; the lock file says the holder's pid.

    Raises :class:`ConfigError` naming the holder's pid if another live process holds it.
    """
    p = Path(path)
    key = _lock_key(p)
    if fcntl is None or key in _held:
        return p
    try:
        fd = os.open(p / LOCK_FILE, os.O_RDWR | os.O_CREAT | getattr(os, "O_NONBLOCK", 0), 0o644)
    except OSError as e:
        raise ConfigError(f"{option} {_shown(p)}: cannot write in the folder ({_why(e)})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        text = os.read(fd, 32).decode("ascii", "replace").strip()
        os.close(fd)
        who = f"pid {text}" if text.isdigit() else "a process starting"
        raise ConfigError(
            f"{option} {_shown(p)}: a live run ({who}) is writing in this folder; it is "
            "not cleared (wait for that run to end, or give another --out)"
        ) from None
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    _held[key] = fd
    return p


def release_run_dir(path: str | Path) -> None:
    """Drop this process's lock of run folder ``path`` (nothing if it holds none)."""
    fd = _held.pop(_lock_key(Path(path)), None)
    if fd is not None:
        os.close(fd)


def fresh_run_dir(path: str | Path, overwrite: bool = False, option: str = "--out") -> Path:
    """An explicit run folder: new or empty; or, with ``overwrite``, an old run folder, cleared.

    A run folder never mixes two runs: an existing non-empty folder is refused unless
    ``overwrite``, which deletes its contents first (no stale screenshots from an earlier run).
    The folder is claimed by creating its ``params.json`` exclusively (the run then writes it).
    ``overwrite`` clears only a folder that holds a run's files (:func:`is_run_dir`), so a
    mistyped ``--out`` cannot wipe an unrelated folder, and never one whose lock a live run
    holds (:func:`lock_run_dir`: the message names its pid). The returned folder's lock is
    held by this process until :func:`release_run_dir` or its end.
    """
    p = Path(path)
    st = path_stat(p, option)
    try:
        used = st is not None and stat.S_ISDIR(st.st_mode) and any(p.iterdir())
    except OSError as e:
        raise ConfigError(f"{option} {_shown(p)}: cannot list the folder ({_why(e)})") from None
    if used:
        if not overwrite:
            raise ConfigError(
                f"{option} {_shown(p)}: folder exists and is not empty (a run folder holds one "
                "run): give a new --out, or --overwrite to clear it"
            )
        if not is_run_dir(p):
            raise ConfigError(
                f"{option} {_shown(p)}: --overwrite clears only a run folder (with params.json, "
                "metrics.json or log.csv) and this folder has none; give a new --out"
            )
    output_dir(p, option)
    lock_run_dir(p, option)  # from here no other run can take or clear the folder
    try:
        if used:
            try:
                for child in p.iterdir():
                    if child.name == LOCK_FILE:
                        continue
                    if child.is_dir() and not child.is_symlink():
                        shutil.rmtree(child)
                    else:
                        child.unlink()
            except OSError as e:
                raise ConfigError(
                    f"{option} {_shown(p)}: cannot clear the folder ({_why(e)})") from None
        # claim the folder: of two runs started at once with the same --out, one gets it
        try:
            os.close(os.open(p / RUN_FILES[0], os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
        except FileExistsError:
            raise ConfigError(f"{option} {_shown(p)}: another run has just started in it") from None
        except OSError as e:
            raise ConfigError(
                f"{option} {_shown(p)}: cannot write in the folder ({_why(e)})") from None
    except BaseException:
        release_run_dir(p)
        raise
    return p


def unique_run_dir(
    name: str,
    root: str | Path = "runs",
    clock: Callable[[], time.struct_time] = time.localtime,
) -> Path:
    """Create and return a new folder ``root/NAME-<YYYYmmdd-HHMMSS>[-k]/``.

    The folder is created here with an exclusive ``mkdir``: two runs started in the same
    second (or at the same moment from two processes) get ``...-HHMMSS`` and ``...-HHMMSS-2``.
    ``clock`` gives the local time (the wall clock: this is the command-line side).
    """
    r = Path(root)
    try:
        r.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"output folder {str(r)!r}: cannot create it ({_why(e)})") from None
    stamp = time.strftime("%Y%m%d-%H%M%S", clock())
    for k in range(1, 10_000):
        p = r / (f"{name}-{stamp}" if k == 1 else f"{name}-{stamp}-{k}")
        try:
            p.mkdir()
        except FileExistsError:
            continue
        except OSError as e:
            raise ConfigError(f"output folder {_shown(p)}: cannot create it ({_why(e)})") from None
        return lock_run_dir(output_dir(p, "output folder"), "output folder")
    raise ConfigError(f"output folder {str(r)!r}: no free name for {name}-{stamp}")


def screenshot_times(
    spec: str | None, duration_s: float, option: str = "--screenshots"
) -> tuple[float, ...] | None:
    """``"10,18,35"`` -> (10.0, 18.0, 35.0), each finite and in ``[0, duration_s]`` s.

    None stays None (the scenario's own times); ``""`` means no screenshots. An empty item
    (``1,,2``), a negative time, a time beyond the run or a non-number is a one-line error.
    """
    if spec is None:
        return None
    if not spec.strip():
        return ()
    out = []
    for item in spec.split(","):
        s = item.strip()
        if not s:
            raise ConfigError(f"{option} {spec!r}: empty item; expected times in s like 10,18,35")
        try:
            t = float(s)
        except ValueError:
            raise ConfigError(
                f"{option} {spec!r}: {s!r} is not a number; expected times in s like 10,18,35"
            ) from None
        if not math.isfinite(t) or t < 0.0 or t > duration_s + 1e-9:
            raise ParameterError(
                option, t, "s", f"[0, {duration_s:g}]", hint="within the run's duration"
            )
        out.append(t)
    return tuple(out)


def housing_half_x_m(params: Any) -> float:
    """Half extent along x of a magnet housing where it cuts the water plane, m.

    ``magnets.housing_half_m / cos(placement.magnet_tilt_deg)``: the mount tilted by the
    placement error about the y axis (the tilt of the moment) is cut by the water plane in a
    section that much longer.
    """
    pl = getattr(params, "placement", None)
    tilt = pl.magnet_tilt_deg if pl is not None else 0.0
    return params.magnets.housing_half_m / math.cos(math.radians(tilt))


def channel_half_length_m(params: Any) -> tuple[float, str]:
    """The channel's half length with the magnets where the placement errors put them, m, and
    one line saying what moved ("" when nothing did).

    A magnet offset along x (``placement.magnet_offset_x_m``, every magnet the same way) or a
    tilt (``placement.magnet_tilt_deg``, :func:`housing_half_x_m`) can bring a housing's face
    inside the channel; the dish cannot reach into the magnet, so the channel's ends move to
    the nearest face, ``magnets.distance_m - |offset| - housing_half_x_m``, and stay
    symmetric (issue 27 item 2). The nominal layout is :func:`check_layout`'s.
    """
    hl = params.channel.half_length_m
    pl = getattr(params, "placement", None)
    off = pl.magnet_offset_x_m if pl is not None else 0.0
    face = params.magnets.distance_m - abs(off) - housing_half_x_m(params)
    if face >= hl * (1 - 1e-12):
        return hl, ""
    tilt = pl.magnet_tilt_deg if pl is not None else 0.0
    return face, (
        f"layout: the channel ends move from +-{hl * 100:.3f} to +-{face * 100:.3f} cm, the "
        f"nearest magnet housing's face (placement.magnet_offset_x_m = {off * 1e3:g} mm, "
        f"magnet_tilt_deg = {tilt:g} deg)"
    )


def check_layout(params: Any) -> str:
    """Refuse a layout that puts a magnet or its housing inside the channel; return the line
    of :func:`channel_half_length_m` ("" if the placement errors moved nothing).

    The magnets sit on the channel axis at ``x = -/+ magnets.distance_m`` with a square
    housing of half size ``magnets.housing_half_m``; the channel runs over
    ``|x| <= channel.half_length_m``. The housing must stay outside it (touching the end wall
    is the default layout): ``distance_m - housing_half_m >= half_length_m``. Placement errors
    that bring a face inside move the channel's ends to it instead (the line says so).
    """
    mg, ch = params.magnets, params.channel
    need = ch.half_length_m + mg.housing_half_m
    if mg.distance_m < need * (1 - 1e-12):
        raise ParameterError(
            "magnets.distance_m",
            mg.distance_m,
            "m",
            f">= channel.half_length_m + magnets.housing_half_m = {need:g}",
            hint="a magnet or its housing would sit inside the channel; "
            "shorten channel.half_length_m to bring the magnets closer",
        )
    return channel_half_length_m(params)[1]
