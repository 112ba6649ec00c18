"""Issue 26 item 2: an ensemble with a vectorised added force, batched against member by member.

setup1 ensembles of N members (own seeds, ``--duration`` simulated) with a registered force
(``Spring``: ``-k (x, y)``, vectorised over members and marbles), CPU time per member
(``time.process_time``, the ensemble's construction excluded, best of ``--repeats``) on:

* ``no_force``: the same ensemble without the force (the lean loop, the whole plant in C);
* ``force_batched``: with the force, called once a step for every member (the lean loop a
  step at a time: this branch);
* ``force_per_tick``: with the force on the per-tick path (``Ensemble(..., lean=False)``, the
  path of maps and controllers that do not stack): the forces batched there too;
* ``force_member_by_member``: the same force declared ``per_member = True``, so each member's
  world steps alone (what every ensemble with an added force did before this branch).

Run on another checkout's code (main, say) with ``PYTHONPATH=CHECKOUT python
benchmarks/bench_ensemble_forces.py``: there the force's context has no members axis, and
``Spring`` works on both (``np.stack(..., axis=-1)``), so the same command measures before.

``python benchmarks/bench_ensemble_forces.py [--members 50 250] [--duration 5] [--repeats 2]``
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Spring:
    """``F = -k (x, y)`` on every marble, N; vectorised over members and marbles."""

    k_n_per_m: float = 2e-6
    name: str = "bench_spring"

    def forces_n(self, ctx: Any) -> np.ndarray:
        return -self.k_n_per_m * np.stack([ctx.x_m, ctx.y_m], axis=-1)


@dataclass(frozen=True)
class PerMemberSpring(Spring):
    """The same force, declared per member (an ensemble then steps its members one by one)."""

    name: str = "bench_spring_per_member"
    per_member: bool = True


def _cpu(make: Any, repeats: int) -> tuple[float, str]:
    best, kernel = float("inf"), ""
    for _ in range(max(1, repeats)):
        ens = make()
        t0 = time.process_time()
        res = ens.run()
        best = min(best, time.process_time() - t0)
        assert not any(r.error for r in res), [r.error for r in res if r.error][:1]
        kernel = str(res[0].metrics["kernel"])
    return best, kernel


def measure(members: int, duration_s: float, repeats: int) -> dict[str, Any]:
    from sandbox.ensemble import Ensemble
    from sandbox.params import override
    from sandbox.tasks import get
    from sandbox.world.forces import registered

    module = get("setup1")
    base = override(module.default_params(), {"task.duration_s": duration_s})
    ps = [override(base, {"sim.seed": s}) for s in range(members)]

    def with_force(lean: bool, force: Any = None) -> Any:
        with registered(force or Spring()):
            return Ensemble(module, ps, lean=lean)

    out: dict[str, Any] = {"members": members, "duration_s": duration_s,
                           "load_1min_before": os.getloadavg()[0]}
    for key, make in (
        ("no_force", lambda: Ensemble(module, ps)),
        ("force_batched", lambda: with_force(True)),
        ("force_per_tick", lambda: with_force(False)),
        ("force_member_by_member", lambda: with_force(True, PerMemberSpring())),
    ):
        cpu, kernel = _cpu(make, repeats)
        out[key] = {"cpu_s": round(cpu, 3), "cpu_ms_per_member": round(1e3 * cpu / members, 3),
                    "kernel": kernel}
    out["load_1min_after"] = os.getloadavg()[0]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, nargs="+", default=[50, 250])
    ap.add_argument("--duration", type=float, default=5.0, help="simulated s per member")
    ap.add_argument("--repeats", type=int, default=2)
    a = ap.parse_args()
    for n in a.members:
        print(json.dumps(measure(n, a.duration, a.repeats)), flush=True)


if __name__ == "__main__":
    main()
