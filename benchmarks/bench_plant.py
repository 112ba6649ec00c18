"""Issue 25: the physics plant's step in a Monte Carlo, and the Langevin solve inside it.

``python benchmarks/bench_plant.py [--setups setup1 setup2 setup3] [--members 250]
[--repeats 3] [--gc]``

For each setup, an ensemble of ``--members`` 50-s runs (own seeds, the default plant) on the
lean loop, built apart and run ``--repeats`` times (best of): CPU ms per run, of which the
plant (``fm_lockstep_plant``: the C step, pymunk's ``cpSpaceStep`` or its skip included),
the ticks (``_Lockstep._tick``: camera, controller, map) and the rest (both timed by wrapping
them), the plant's CPU per member-step, and the share of steps whose ``cpSpaceStep`` the
kernel skipped (``engine_skip.c``; ``FM_SANDBOX_ENGINE_SKIP=0`` measures without it).
``--gc`` adds the same with Python's garbage collector off during the run (what the
collector costs). Then the Langevin susceptibility alone (``fm_susceptibility``, the C twin,
and ``fastfield.langevin_chi``) over fields of 0.1-3 mT and 3-100 mT: ns per call.

Runs against whatever ``sandbox`` is importable (``PYTHONPATH=/path/to/checkout`` for
another one: the C solve is measured where its checkout exports it).
"""

from __future__ import annotations

import argparse
import gc
import json
import time
from typing import Any

import numpy as np


class _TimedLib:
    """The kernel library with ``fm_lockstep_plant`` timed (CPU s into ``spent[0]``)."""

    def __init__(self, lib: Any, spent: list[float]):
        self._lib, self._spent = lib, spent

    def fm_lockstep_plant(self, e: Any, k: int) -> None:
        t = time.process_time()
        self._lib.fm_lockstep_plant(e, k)
        self._spent[0] += time.process_time() - t

    def __getattr__(self, name: str) -> Any:
        return getattr(self._lib, name)


def ensemble(name: str, members: int, repeats: int, gc_off: bool) -> dict[str, float]:
    """CPU ms per run: total, the plant's C calls, the ticks, the rest; the plant's us per
    member-step (best of ``repeats`` by total)."""
    from sandbox import ensemble as ens_mod
    from sandbox.ensemble import Ensemble
    from sandbox.params import override
    from sandbox.tasks import get
    from sandbox.world import kernel

    skips: list[Any] = []  # each world's fm_skip (its counters)
    orig_skip = kernel.engine_skip

    def counted_skip(space: Any) -> Any:
        k = orig_skip(space)
        if k != kernel.ffi.NULL:
            skips.append(k)
        return k

    m = get(name)
    ps = [override(m.default_params(), {"sim.seed": s}) for s in range(members)]
    Ensemble(m, ps[:4]).run()  # warm: imports, the tick kernels
    plant_s, tick_s = [0.0], [0.0]
    orig_tick, orig_init = ens_mod._Lockstep._tick, ens_mod._Lockstep.__init__

    def timed_tick(self: Any, k: int) -> None:
        t = time.process_time()
        orig_tick(self, k)
        tick_s[0] += time.process_time() - t

    def timed_init(self: Any, *a: Any, **kw: Any) -> None:
        orig_init(self, *a, **kw)
        self.lib = _TimedLib(self.lib, plant_s)

    best: dict[str, float] = {}
    ens_mod._Lockstep._tick = timed_tick  # type: ignore[method-assign]
    ens_mod._Lockstep.__init__ = timed_init  # type: ignore[method-assign]
    kernel.engine_skip = counted_skip
    try:
        for _ in range(repeats):
            skips.clear()
            e = Ensemble(m, ps)
            plan = e._plan()
            steps = sum(plan) if plan else 0
            plant_s[0] = tick_s[0] = 0.0
            if gc_off:
                gc.disable()
            t = time.process_time()
            e.run()
            total = time.process_time() - t
            gc.enable()
            if not best or total < best["total_s"]:
                skipped = sum(k.skipped for k in skips)
                best = {"total_s": total, "plant_s": plant_s[0], "tick_s": tick_s[0],
                        "steps": steps,
                        "skip": skipped / max(skipped + sum(k.stepped for k in skips), 1)}
    finally:
        ens_mod._Lockstep._tick = orig_tick  # type: ignore[method-assign]
        ens_mod._Lockstep.__init__ = orig_init  # type: ignore[method-assign]
        kernel.engine_skip = orig_skip
    ms = 1e3 / members
    out = {"cpu_ms_per_run": best["total_s"] * ms, "plant_ms_per_run": best["plant_s"] * ms,
           "ticks_ms_per_run": best["tick_s"] * ms,
           "rest_ms_per_run": (best["total_s"] - best["plant_s"] - best["tick_s"]) * ms}
    if best["steps"]:
        out["plant_us_per_member_step"] = best["plant_s"] / (members * best["steps"]) * 1e6
    out["cpSpaceStep_skipped_fraction"] = best["skip"]
    return out


def langevin(n: int = 20000) -> dict[str, Any]:
    """ns per Langevin solve, C (when exported) and Python, over two field ranges."""
    from sandbox.magnetics.fastfield import langevin_chi
    from sandbox.world import kernel

    lib = kernel.load()
    rng = np.random.default_rng(0)
    out: dict[str, Any] = {}
    for label, lo, hi in (("0.1-3 mT", 1e-4, 3e-3), ("3-100 mT", 3e-3, 0.1)):
        b = rng.uniform(lo, hi, n).tolist()
        row: dict[str, float] = {}
        fn = getattr(lib, "fm_susceptibility", None) if lib is not None else None
        if fn is not None:
            t = time.process_time()
            for v in b:
                fn(v, 1.5, 0.011, 1.5)
            row["c_ns_with_call"] = (time.process_time() - t) / n * 1e9
        t = time.process_time()
        for v in b[: n // 10]:
            langevin_chi(v, 1.5, 0.011, 1.5)
        row["python_ns"] = (time.process_time() - t) / (n // 10) * 1e9
        out[label] = row
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--setups", nargs="+", default=["setup1", "setup2", "setup3"])
    ap.add_argument("--members", type=int, default=250)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--gc", action="store_true", help="also with the garbage collector off")
    a = ap.parse_args(argv)
    out: dict[str, Any] = {}
    for name in a.setups:
        out[name] = ensemble(name, a.members, a.repeats, False)
        if a.gc:
            out[name + " (gc off)"] = ensemble(name, a.members, a.repeats, True)
    out["langevin"] = langevin()
    with open("/proc/loadavg") as f:
        out["load"] = f.read().split()[0]
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
