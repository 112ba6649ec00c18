"""The force registry: one parity test over every entry, and a force added from outside.

For each entry of :func:`sandbox.world.forces.all_forces` (built-in effects and anything
registered), a small world that exercises it runs on the compiled kernel and on the Python
path: the entry's slot of ``World.forces()`` must be the same bits on both, and must agree
with the entry's independent reference at every step.
"""

from __future__ import annotations

import copy
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from sandbox.world import forces
from sandbox.world.forces import registry

HAVE_CC = shutil.which("cc") is not None
STEPS = 40

sys.path.insert(0, str(Path(__file__).with_name("toyforce_pkg")))
from toyforce import SpringToOrigin, toy_world  # noqa: E402  (a package outside sandbox)


def _entries():
    out = [pytest.param(f, id=f.name) for f in forces.BUILTIN]
    out.append(pytest.param(SpringToOrigin(), id="toy:spring_to_origin"))
    return out


def _kernels():
    return ("c", "python") if HAVE_CC else ("python",)


def _run(entry, kernel: str):
    """Per step: the slot as applied and the entry's reference for the same step."""
    if isinstance(entry, forces.BuiltinForce):
        w = entry.parity_world(kernel)
        slot = entry.slot
        ref = entry.reference
    else:
        w = toy_world(kernel)
        slot = entry.name

        def ref(world, ctx, before):
            return entry.forces_n(ctx)

    assert w.kernel == kernel
    got, want = [], []
    for _ in range(STEPS):
        ctx = registry.context(w, w.dt_s)
        before = {"forces": w.forces(), "rng_state": copy.deepcopy(w.rng.bit_generator.state)}
        w.step()
        got.append(w.forces()[slot].copy())
        want.append(np.asarray(ref(w, ctx, before), float))
    return np.array(got), np.array(want)


@pytest.mark.parametrize("entry", _entries())
def test_every_force_same_bits_on_both_paths_and_matches_its_reference(entry) -> None:
    runs = {}
    with registry.registered(entry) if not isinstance(entry, forces.BuiltinForce) else _null():
        for kernel in _kernels():
            runs[kernel] = _run(entry, kernel)
    got, want = runs["python"]
    assert np.any(got != 0.0), "the parity world does not exercise this force"
    rtol = getattr(entry, "rtol", 0.0)
    atol = getattr(entry, "atol_n", 0.0)
    np.testing.assert_allclose(got, want, rtol=rtol, atol=atol)
    if "c" in runs:
        assert np.array_equal(runs["c"][0], got), "compiled kernel and Python path differ"


class _null:
    def __enter__(self):
        return None

    def __exit__(self, *exc):
        return False


def test_every_builtin_declares_module_params_and_a_twin_or_none() -> None:
    names = [f.name for f in forces.BUILTIN]
    assert len(set(names)) == len(names)
    here = Path(forces.__file__).parent
    for f in forces.BUILTIN:
        assert f.module.startswith("sandbox.world.forces.")
        assert f.params
        if f.c_twin is None:
            continue
        # the twin lives beside the definition (drag's is part of the step, in kernel.c)
        twin = here / (f.module.rsplit(".", 1)[1] + ".c")
        src = twin if twin.exists() else here.parent / "kernel.c"
        assert f"{f.c_twin}(" in src.read_text(), f"{f.name}: no {f.c_twin} in {src.name}"
        if twin.exists():
            assert f'#include "forces/{twin.name}"' in (here.parent / "kernel.c").read_text()


def test_registration_rejects_taken_names_and_non_forces() -> None:
    class Bad:
        name = "magnetic"

        def forces_n(self, ctx):
            return np.zeros((len(ctx.ids), 2))

    with pytest.raises(ValueError, match="already registered"):
        registry.register(Bad())
    with pytest.raises(TypeError, match="forces_n"):
        registry.register(object())  # type: ignore[arg-type]
