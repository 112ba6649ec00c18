"""An added force that fails chosen members mid-run, shared by the ensemble and sweep tests
(tests/ensemble/test_ensemble_forces.py, tests/sweep/test_member_folders_failed_interrupted.py).

Its impl path is ``failing_forces:FailsForSeed`` (tests/ is on ``sys.path``: tests/conftest.py).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sandbox.world.forces import ForceContext


@dataclasses.dataclass(frozen=True)
class FailsForSeed:
    """Non-finite on the members whose seed is ``seed`` from ``t_s`` on (a physics error
    mid-run: the world refuses the step)."""

    seed: int = 1
    t_s: float = 0.2
    name: str = "fails"

    def forces_n(self, ctx: ForceContext) -> np.ndarray:
        out = np.zeros((ctx.members, ctx.n, 2))
        if ctx.t_s >= self.t_s - 1e-9:
            seeds = np.array([p.sim.seed for p in ctx.member_params])
            out[seeds == self.seed] = np.inf
        return out


def fails_for_seed(seed: int = 1) -> dict[str, object]:
    """The parameter entries that add :class:`FailsForSeed` as force ``fails``, failing the
    members whose ``sim.seed`` is ``seed`` at 0.2 s."""
    kv: dict[str, object] = {"forces.fails.impl": f"{__name__}:FailsForSeed"}
    if seed != FailsForSeed.seed:
        kv["forces.fails.seed"] = seed
    return kv
