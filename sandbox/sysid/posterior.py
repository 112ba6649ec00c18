"""The fitted estimate and its covariance as a distribution of plant parameters.

``sandbox fit`` writes, in ``fitted.toml``, the table ``[__fit]``: ``keys``, ``mean_log`` and
``cov_log`` (the estimate and covariance of the log parameters). :func:`load_fit` reads it;
:meth:`FitPosterior.draw` draws plant parameter sets from the multivariate normal in log
space (so every draw is positive and the correlations of the fit are kept), redrawing any
set with a value outside its parameter's allowed range. ``sandbox robust --from-fit`` and
``sandbox sweep --sample-from-fit`` use it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sandbox.errors import ConfigError


@dataclass(frozen=True)
class FitPosterior:
    """Estimate (``mean_log``, shape (P,)) and covariance (``cov_log``, (P, P)) of log keys."""

    keys: tuple[str, ...]
    mean_log: np.ndarray
    cov_log: np.ndarray
    fixed: dict[str, Any]  # every parameter value in the file (estimates, held keys, latency)

    @property
    def estimate(self) -> dict[str, float]:
        return {k: float(math.exp(m)) for k, m in zip(self.keys, self.mean_log, strict=True)}

    def draw(self, n: int, seed: int = 0, params: Any = None) -> list[dict[str, float]]:
        """``n`` plant parameter sets (dotted key -> value), one generator seeded ``seed``.

        With ``params`` (a Params tree), sets with a value outside its allowed range are
        redrawn (up to 1000 times per set).
        """
        if n < 1:
            raise ConfigError(f"--runs/--samples {n}: need at least 1")
        rng = np.random.default_rng(seed)
        out = []
        for _ in range(n):
            for _ in range(1000):
                z = rng.multivariate_normal(self.mean_log, self.cov_log, method="cholesky")
                d = {k: float(math.exp(v)) for k, v in zip(self.keys, z, strict=True)}
                if params is None or _inside(params, d):
                    break
            out.append(d)
        return out


def _inside(params: Any, values: dict[str, float]) -> bool:
    from sandbox.errors import ParameterError
    from sandbox.params import override

    try:
        override(params, values)
    except ParameterError:
        return False
    return True


def load_fit(path: str | Path) -> FitPosterior:
    """Read ``fitted.toml``'s estimate and covariance; ConfigError (one line) if it has none."""
    from sandbox.errors import parse_tree, read_text_file

    p = Path(path)
    data = parse_tree(read_text_file(p, "--from-fit"), "toml", f"--from-fit {p}")
    fit = data.get("__fit")
    if not isinstance(fit, dict) or not {"keys", "mean_log", "cov_log"} <= set(fit):
        raise ConfigError(f"--from-fit {p}: no [__fit] table (write it with `sandbox fit`)")
    keys = tuple(str(k) for k in fit["keys"])
    mean = np.asarray(fit["mean_log"], float).reshape(-1)
    cov = np.asarray(fit["cov_log"], float)
    if not keys or mean.shape != (len(keys),) or cov.shape != (len(keys), len(keys)):
        raise ConfigError(f"--from-fit {p}: [__fit] keys, mean_log and cov_log do not match")
    if not np.all(np.isfinite(cov)) or np.any(np.linalg.eigvalsh((cov + cov.T) / 2) < -1e-12):
        raise ConfigError(f"--from-fit {p}: cov_log is not a covariance matrix")
    from sandbox.params import flatten

    fixed = {k: v for k, v in flatten(data).items() if not k.startswith("__")}
    return FitPosterior(keys, mean, (cov + cov.T) / 2, fixed)


def sweep_runs(grids, draws: list[dict[str, float]], n_seeds: int, seed_base: int) -> list[Any]:
    """Sweep run specs: grid points x posterior draws x seeds (as ``build_runs`` nests them)."""
    from sandbox.sweep.spec import expand_runs

    if n_seeds < 1:
        raise ConfigError(f"--seeds {n_seeds}: need at least 1")
    return list(expand_runs(grids, draws, n_seeds, seed_base))
