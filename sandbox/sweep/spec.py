"""Parsing of sweep specifications and the deterministic list of runs.

A sweep is the Cartesian product of

* grid axes, ``--grid key=v1,v2,...`` (a list) or ``--grid key=start:stop:n`` (``n`` evenly
  spaced values, ends included; ``start:stop:n:log`` spaces them geometrically);
* ``--samples N`` random draws of the sampled keys, ``--sample key=uniform(a,b)``,
  ``normal(mu,sigma)`` or ``loguniform(a,b)``, all drawn from ONE
  :class:`numpy.random.Generator` seeded with ``--sample-seed`` (so the run list is
  reproducible; the same draws are used at every grid point);
* seeds ``seed_base .. seed_base + n_seeds - 1`` (the run's ``sim.seed``).

Keys are the dotted keys of ``sandbox params`` (anything ``--set`` accepts) or one of the short
names of :data:`ALIASES`. Every parsing problem raises :class:`~sandbox.errors.ConfigError` or
:class:`~sandbox.errors.ParameterError` with a one-line message.

Each run gets a ``run_id`` that depends only on its position in the run list, its swept values
and its seed (``00012-3fa9c2d1``), so ``--resume`` recognises the runs already done.

Examples
--------
>>> parse_grid("marble.beta=1,2,4")
('marble.beta', (1.0, 2.0, 4.0))
>>> parse_grid("beta=0.5:1.5:3")
('marble.beta', (0.5, 1.0, 1.5))
>>> s = parse_sample("chi=uniform(1, 2)")
>>> (s.key, s.dist, s.args)
('marble.chi', 'uniform', (1.0, 2.0))
>>> runs = build_runs([parse_grid("beta=1,2")], n_seeds=2)
>>> [(r.values["marble.beta"], r.seed) for r in runs]
[(1.0, 0), (1.0, 1), (2.0, 0), (2.0, 1)]
"""

from __future__ import annotations

import difflib
import hashlib
import itertools
import json
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sandbox.errors import ConfigError, ParameterError, UnknownParameterError

#: Short names accepted wherever a sweep, robust or tune key is expected.
ALIASES: dict[str, str] = {
    "beta": "marble.beta",
    "chi": "marble.chi",
    "volume": "marble.volume_m3",
    "density": "marble.density_kg_m3",
    "moment": "magnets.moment_a_m2",
    "distance": "magnets.distance_m",
    "k": "coil.k_t_per_a",
    "kp": "control.kp_per_c",
    "ki": "control.ki_per_c",
    "noise": "camera.noise_std_m",
    "latency": "camera.latency_frames",
    "disturbance": "disturbance.force_std_n",
    "duration": "task.duration_s",
}

DISTRIBUTIONS = ("uniform", "normal", "loguniform")

#: Most values of one ``--grid`` axis (a range's ``n`` or a list's length).
MAX_GRID_POINTS = 10_000
#: Most runs of one sweep (grid points x draws x seeds), checked before the list is built: a
#: 1e9-point grid took 4.7 GB before any run started. At 0.2 s a run, 100,000 runs are hours.
MAX_RUNS = 100_000


def resolve_key(key: str) -> str:
    """The dotted key of a short name (``beta`` -> ``marble.beta``); others unchanged."""
    key = key.strip()
    return ALIASES.get(key, key)


def check_keys(keys: Iterable[str], valid: Sequence[str], what: str = "sweep") -> None:
    """Raise :class:`UnknownParameterError` for the first key not in ``valid``."""
    valid_set = set(valid)
    for key in keys:
        if key == "sim.seed":
            raise ConfigError(f"{what}: sweep the seed with --seeds N / --seed-base, not sim.seed")
        if key not in valid_set:
            near = difflib.get_close_matches(key, list(valid) + list(ALIASES), n=4, cutoff=0.5)
            raise UnknownParameterError(key, near)


def with_base(params: Any, base: dict[str, Any] | None, keys: Iterable[str] = (),
              what: str = "sweep") -> Any:
    """``params`` with the fixed overrides ``base`` (``--force``, ``--set``), after checking
    ``keys`` and ``base``'s own keys against its parameters and those of the forces it adds
    (whose parameters are then filled and checked: ``resolve_config``)."""
    from sandbox.params import flatten, override, valid_keys

    out = override(params, base) if base else params
    forces_keys: list[str] = []
    if out.forces:
        from sandbox.world.forces import resolve_config

        out = resolve_config(out)
        forces_keys = [f"forces.{k}" for k in flatten(out.forces)]
    check_keys(list(keys) + list(base or {}), list(valid_keys(params)) + forces_keys, what)
    if "camera.model" not in keys:  # (a swept camera.model: each run's own camera decides)
        from sandbox.tasks.runner import check_camera_keys

        check_camera_keys(out, list(keys) + list(base or {}), what)
    return out


def _number(text: str) -> float | str:
    """A float if ``text`` reads as one, else the stripped string (e.g. ``langevin``)."""
    s = text.strip()
    try:
        return float(s)
    except ValueError:
        return s


def _split_kv(expr: str, option: str, example: str) -> tuple[str, str]:
    key, sep, rhs = expr.partition("=")
    if not sep or not key.strip() or not rhs.strip():
        raise ConfigError(f"{option} {expr!r}: expected key=..., e.g. {example}")
    return resolve_key(key), rhs.strip()


def parse_grid(expr: str) -> tuple[str, tuple[Any, ...]]:
    """``key=v1,v2,...`` or ``key=start:stop:n[:log]`` -> ``(dotted key, values)``.

    Values that read as numbers become floats (the parameter tree coerces them to its own
    type later); others stay strings (``marble.magnetisation=linear,langevin``).
    """
    key, rhs = _split_kv(expr, "--grid", "marble.beta=1,2,4 or marble.beta=0.5:2:4")
    if ":" in rhs:
        parts = rhs.split(":")
        log = len(parts) == 4 and parts[3].strip().lower() == "log"
        if len(parts) != 3 and not log:
            raise ConfigError(
                f"--grid {expr!r}: a range is start:stop:n (or start:stop:n:log), "
                f"got {len(parts)} field(s)"
            )
        try:
            a, b = float(parts[0]), float(parts[1])
            n_f = float(parts[2])
        except ValueError:
            raise ConfigError(f"--grid {expr!r}: start, stop and n must be numbers") from None
        if not (math.isfinite(a) and math.isfinite(b)) or not n_f.is_integer() or n_f < 1:
            raise ConfigError(f"--grid {expr!r}: n must be a whole number >= 1, ends finite")
        if n_f > MAX_GRID_POINTS:
            raise ConfigError(f"--grid {expr!r}: n = {n_f:g} points; allowed 1 .. "
                              f"{MAX_GRID_POINTS} points per axis")
        n = int(n_f)
        if n == 1 and a != b:
            raise ConfigError(f"--grid {expr!r}: n = 1 needs start == stop")
        if log:
            if a <= 0 or b <= 0:
                raise ConfigError(f"--grid {expr!r}: a log range needs start, stop > 0")
            vals = np.geomspace(a, b, n)
        else:
            vals = np.linspace(a, b, n)
        return key, tuple(float(v) for v in vals)
    items = [s for s in rhs.split(",")]
    if len(items) > MAX_GRID_POINTS:
        raise ConfigError(f"--grid {expr[:40]!r}...: {len(items)} values; allowed 1 .. "
                          f"{MAX_GRID_POINTS} values per axis")
    if any(not s.strip() for s in items):
        raise ConfigError(f"--grid {expr!r}: empty value in the list")
    values = tuple(_number(s) for s in items)
    if len(set(map(repr, values))) != len(values):
        raise ConfigError(f"--grid {expr!r}: repeated value in the list")
    return key, values


@dataclass(frozen=True)
class SampleSpec:
    """One sampled key: ``dist`` in :data:`DISTRIBUTIONS` with its two arguments."""

    key: str
    dist: str
    args: tuple[float, float]

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` draws from ``rng`` (shape ``(n,)``)."""
        a, b = self.args
        if self.dist == "uniform":
            return rng.uniform(a, b, n)
        if self.dist == "normal":
            return rng.normal(a, b, n)
        return np.exp(rng.uniform(math.log(a), math.log(b), n))


_DIST_RE = re.compile(r"^\s*([A-Za-z_]\w*)\s*\((.*)\)\s*$")


def parse_distribution(text: str, option: str, expr: str) -> tuple[str, tuple[float, float]]:
    """``uniform(a,b)`` / ``normal(mu,sigma)`` / ``loguniform(a,b)`` -> (name, args)."""
    m = _DIST_RE.match(text)
    if not m:
        raise ConfigError(
            f"{option} {expr!r}: expected a distribution like uniform(a,b), normal(mu,sigma) "
            "or loguniform(a,b)"
        )
    name = m.group(1).lower()
    if name not in DISTRIBUTIONS:
        raise ConfigError(
            f"{option} {expr!r}: unknown distribution {m.group(1)!r} "
            f"(choose from {', '.join(DISTRIBUTIONS)})"
        )
    raw = [s for s in m.group(2).split(",")]
    try:
        args = tuple(float(s) for s in raw)
    except ValueError:
        raise ConfigError(f"{option} {expr!r}: the arguments of {name} must be numbers") from None
    if len(args) != 2 or not all(math.isfinite(x) for x in args):
        raise ConfigError(f"{option} {expr!r}: {name} takes two finite numbers, got {len(raw)}")
    a, b = args
    if name in ("uniform", "loguniform") and not a < b:
        raise ConfigError(f"{option} {expr!r}: {name}(a,b) needs a < b")
    if name == "loguniform" and a <= 0:
        raise ConfigError(f"{option} {expr!r}: loguniform(a,b) needs a > 0")
    if name == "normal" and b <= 0:
        raise ConfigError(f"{option} {expr!r}: normal(mu,sigma) needs sigma > 0")
    return name, (a, b)


def parse_sample(expr: str) -> SampleSpec:
    """``key=dist(a,b)`` -> :class:`SampleSpec`."""
    key, rhs = _split_kv(expr, "--sample", "marble.beta=uniform(0.5,2)")
    name, args = parse_distribution(rhs, "--sample", expr)
    return SampleSpec(key, name, args)


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: its index in the run list, id, swept values and seed."""

    index: int
    run_id: str
    values: dict[str, Any]
    seed: int


def make_run_id(index: int, values: dict[str, Any], seed: int, prefix: str = "") -> str:
    """``[prefix-]<index>-<8 hex>``: a deterministic function of index, values and seed."""
    blob = json.dumps([prefix, index, sorted((k, repr(v)) for k, v in values.items()), seed])
    h = hashlib.sha1(blob.encode()).hexdigest()[:8]
    return f"{prefix}-{index:05d}-{h}" if prefix else f"{index:05d}-{h}"


def build_runs(
    grids: Sequence[tuple[str, Sequence[Any]]] = (),
    samples: Sequence[SampleSpec] = (),
    n_samples: int | None = None,
    n_seeds: int = 1,
    seed_base: int = 0,
    sample_seed: int = 0,
) -> list[RunSpec]:
    """The run list: grid points x sample draws x seeds, in that nesting order.

    ``n_samples`` defaults to 10 when there is a ``--sample``; it is an error without one.
    """
    keys = [k for k, _ in grids] + [s.key for s in samples]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise ConfigError(f"sweep: key {dup[0]!r} is given more than once")
    if n_seeds < 1:
        raise ConfigError(f"--seeds {n_seeds}: need at least 1")
    if seed_base < 0:
        raise ParameterError("--seed-base", seed_base, "", ">= 0")
    if samples:
        n_samples = 10 if n_samples is None else n_samples
        if n_samples < 1:
            raise ConfigError(f"--samples {n_samples}: need at least 1")
        check_run_count(grids, n_samples, n_seeds)  # before drawing n_samples values
        rng = np.random.default_rng(sample_seed)
        cols = [s.draw(rng, n_samples) for s in samples]
        draws = [
            {s.key: float(c[i]) for s, c in zip(samples, cols, strict=True)}
            for i in range(n_samples)
        ]
    else:
        if n_samples is not None:
            raise ConfigError("--samples needs at least one --sample key=dist(a,b)")
        draws = [{}]
    return expand_runs(grids, draws, n_seeds, seed_base)


def expand_runs(
    grids: Sequence[tuple[str, Sequence[Any]]],
    draws: Sequence[dict[str, Any]],
    n_seeds: int,
    seed_base: int,
) -> list[RunSpec]:
    """Grid points x draws x seeds, in that nesting order, numbered from 0."""
    check_run_count(grids, len(draws), n_seeds)
    points = [
        dict(zip([k for k, _ in grids], combo, strict=True))
        for combo in itertools.product(*[v for _, v in grids])
    ]
    runs: list[RunSpec] = []
    for point in points:
        for draw in draws:
            for s in range(seed_base, seed_base + n_seeds):
                values = {**point, **draw}
                i = len(runs)
                runs.append(RunSpec(i, make_run_id(i, values, s), values, s))
    return runs


def check_run_count(grids: Sequence[tuple[str, Sequence[Any]]], n_draws: int,
                    n_seeds: int) -> int:
    """The number of runs (grid points x draws x seeds), or a one-line ConfigError when it
    exceeds :data:`MAX_RUNS` (computed, not built)."""
    n = max(n_draws, 1) * max(n_seeds, 1)
    for _, values in grids:
        n *= max(len(values), 1)
    if n > MAX_RUNS:
        pts = " x ".join(str(len(v)) for _, v in grids) or "1"
        raise ConfigError(f"sweep: {n} runs ({pts} grid points x {n_draws} draws x {n_seeds} "
                          f"seeds); allowed at most {MAX_RUNS} runs")
    return n
