"""The force registry: one parity test over every entry, and forces added from outside.

For each entry of :func:`sandbox.world.forces.all_forces` (built-in effects, registered forces,
installed ones) and the toy force of ``toyforce_pkg``, a small world that exercises it runs on
the compiled kernel and on the Python path: the entry's slot of ``World.forces()`` must be the
same bits on both (a force's ``compiled`` twin included), and must agree with the entry's
independent reference (or, without one, be exactly ``forces_n(ctx)``) at every step.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from sandbox.errors import ConfigError, ParameterError, UnknownParameterError
from sandbox.params import default_params, load_file, override, params_document
from sandbox.world import World, forces
from sandbox.world.forces import registry
from sandbox.world.forces._worlds import setup3_world

HAVE_CC = shutil.which("cc") is not None
STEPS = 40

sys.path.insert(0, str(Path(__file__).with_name("toyforce_pkg")))
from toyforce import SpringToOrigin, toy_world  # noqa: E402  (a package outside sandbox)

TOY = "toyforce:SpringToOrigin"


def test_the_toy_is_offered_through_the_entry_point_group() -> None:
    # toyforce_pkg/toyforce-0.1.dist-info declares it, as an installed package would
    assert forces.installed()["spring_to_origin"] == TOY
    assert "spring_to_origin" in [f.name for f in forces.all_forces()]


def _entries():
    out = [pytest.param(f, id=f.name) for f in forces.all_forces()]
    if not any(getattr(f, "name", None) == "spring_to_origin" for f in forces.all_forces()):
        out.append(pytest.param(SpringToOrigin(), id="toy:spring_to_origin"))
    return out


def _kernels():
    return ("c", "python") if HAVE_CC else ("python",)


def _world(entry, kernel: str):
    make = getattr(entry, "parity_world", None)
    return make(kernel) if make is not None else setup3_world(kernel, (0.006, 0.012))


def _run(entry, kernel: str):
    """Per step: the slot as applied and the entry's reference for the same step (one code
    path for every entry: the built-ins and the forces from outside share the interface)."""
    w = _world(entry, kernel)
    slot = getattr(entry, "slot", entry.name)
    ref = getattr(entry, "reference", None) or entry.forces_n  # independent, if it has one
    assert w.kernel == kernel
    got, want = [], []
    for _ in range(STEPS):
        ctx = registry.context(w, w.dt_s)
        w.step()
        got.append(w.forces()[slot].copy())
        out = np.asarray(ref(ctx.with_applied(w.forces())), float)
        assert out.shape == (1, ctx.n, 2)
        want.append(out[0])
    return np.array(got), np.array(want)


def _batched_rows(entry):
    """A vectorised force called once on three members in different states: each row must
    be the bits of that member's own call."""
    w = _world(entry, "python")
    ctxs = []
    for k in range(3):
        for _ in range(5 * k + 1):
            w.step()
        ctxs.append(registry.context(w, w.dt_s))
    for c in ctxs:
        c.t_s = ctxs[0].t_s  # the members of a batch step in lockstep
    batch = registry.stack_contexts(ctxs)
    assert batch.members == 3 and batch.x_m.shape == (3, ctxs[0].n)
    rows = registry.evaluate(entry, batch)
    alone = [registry.evaluate(entry, c) for c in ctxs]
    return rows, np.concatenate(alone)


@pytest.mark.parametrize("entry", _entries())
def test_every_force_same_bits_on_both_paths_and_matches_its_reference(entry) -> None:
    runs = {}
    plugin = not isinstance(entry, forces.BuiltinForce)
    with registry.registered(entry) if plugin and entry.name not in dict(
        (f.name, f) for f in registry.plugins()
    ) else _null():
        for kernel in _kernels():
            runs[kernel] = _run(entry, kernel)
        if not registry.is_per_member(entry):
            rows, alone = _batched_rows(entry)
            assert np.array_equal(rows, alone), "a batched call is not each member's own"
    got, want = runs["python"]
    assert np.any(got != 0.0), "the parity world does not exercise this force"
    rtol = getattr(entry, "rtol", 0.0)
    atol = getattr(entry, "atol_n", 0.0)
    np.testing.assert_allclose(got, want, rtol=rtol, atol=atol)
    if "c" in runs:
        assert np.array_equal(runs["c"][0], got), "compiled kernel and Python path differ"


def test_every_entry_implements_the_one_interface() -> None:
    for f in forces.all_forces():
        assert isinstance(f, forces.Force), f
    assert all(f.per_member for f in forces.BUILTIN)
    assert not registry.is_per_member(SpringToOrigin())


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


def test_registration_rejects_taken_names_and_non_forces_but_not_a_reload() -> None:
    class Bad:
        name = "magnetic"

        def forces_n(self, ctx):
            return np.zeros((ctx.members, ctx.n, 2))

    with pytest.raises(ValueError, match="already registered"):
        registry.register(Bad())
    with pytest.raises(TypeError, match="forces_n"):
        registry.register(object())  # type: ignore[arg-type]

    class Other:
        name = "spring_to_origin"

        def forces_n(self, ctx):
            return np.zeros((ctx.members, ctx.n, 2))

    with registry.registered(SpringToOrigin()):
        registry.register(SpringToOrigin(k_n_per_m=1e-6))  # the module reloaded: replaced
        assert registry.plugins()[-1].k_n_per_m == 1e-6
        with pytest.raises(ValueError, match="already registered .*toyforce:SpringToOrigin"):
            registry.register(Other())


# ------------------------------------------------------------------ forces in the config


def _toy_params(**kv) -> object:
    return override(default_params(), {"forces.toy.impl": TOY, **kv})


def test_a_configured_force_is_checked_filled_and_replays_from_params_json(tmp_path) -> None:
    p = forces.resolve_config(_toy_params(**{"forces.toy.k_n_per_m": "3e-6"}))
    assert p.forces == {"toy": {"impl": TOY, "k_n_per_m": 3e-6}}
    f = tmp_path / "params.json"
    f.write_text(json.dumps(params_document(p, "setup1")))
    flat = {k: v for k, v in load_file(f).items() if not k.startswith("__")}
    again = override(default_params(), flat)
    assert again.forces == p.forces  # --config brings the force back, parameters and all

    w = World.for_setup(again, 3, kernel="python")  # the world picks its forces from params
    w.add_ferrofluid_marble(0.01, 0.0)
    ctx = registry.context(w, w.dt_s)
    w.step()
    want = SpringToOrigin(k_n_per_m=3e-6).forces_n(ctx)
    assert np.any(want != 0.0)
    np.testing.assert_array_equal(w.forces()["toy"], want[0])


def test_an_old_params_json_has_no_forces_and_a_run_without_forces_writes_none() -> None:
    assert default_params().forces == {}
    assert "forces" not in params_document(default_params(), "setup1")["params"]


@pytest.mark.parametrize(
    ("kv", "err", "match"),
    [
        ({"forces.toy.k_n_per_m": "soft"}, ParameterError, r"forces\.toy\.k_n_per_m = 'soft'"),
        ({"forces.toy.k": 1.0}, UnknownParameterError, r"forces\.toy\.k_n_per_m"),
        ({"forces.toy.impl": "toyforce:Nope"}, ConfigError, "toyforce has no Nope"),
        ({"forces.toy.impl": "no_such_module_x:F"}, ConfigError, "cannot import no_such_module_x"),
        ({"forces.toy.impl": "toyforce"}, ConfigError, "package.module:Class"),
        ({"forces.magnetic.impl": TOY}, ConfigError, "forces.magnetic: .*built-in"),
        ({"forces.wind.x": 1}, ConfigError, "forces.wind: no impl given"),
    ],
)
def test_a_bad_force_table_is_one_line_naming_the_force(kv, err, match) -> None:
    p = override(default_params(), {"forces.toy.impl": TOY, **kv} if "toy" in str(kv) else kv)
    with pytest.raises(err, match=match) as e:
        forces.resolve_config(p)
    assert "\n" not in str(e.value)


def test_a_block_force_is_range_checked_under_its_table_name() -> None:
    with pytest.raises(ParameterError, match=r"forces\.w\.force_n = 1\.0 N is invalid: allowed"):
        forces.resolve_config(
            override(default_params(), {"forces.w.impl": "toyforce:Wind", "forces.w.force_n": 1.0})
        )


def test_cli_forces_and_installed_forces_by_name(monkeypatch) -> None:
    monkeypatch.setattr(registry, "installed", lambda: {"spring": TOY})
    p = forces.with_cli_forces(default_params(), ["spring", f"toy2={TOY}"])
    p = forces.resolve_config(p)
    assert p.forces == {
        "spring": {"impl": TOY, "k_n_per_m": 2e-6},
        "toy2": {"impl": TOY, "k_n_per_m": 2e-6},
    }
    assert any(getattr(f, "name", "") == "spring" for f in forces.all_forces())
    with pytest.raises(ConfigError, match="--force"):
        forces.with_cli_forces(default_params(), ["=x:y"])


@dataclasses.dataclass(frozen=True)
class _Broken:
    mode: str = "raise"
    t_s: float = 0.0  # fails from this time on, s
    name: str = "broken"

    def forces_n(self, ctx):
        if ctx.t_s < self.t_s - 1e-9:
            return np.zeros((ctx.members, ctx.n, 2))
        if self.mode == "raise":
            raise RuntimeError("boom\nsecond line")
        if self.mode == "shape":
            return np.zeros(2 * ctx.n)
        return np.full((ctx.members, ctx.n, 2), np.inf)


@pytest.mark.parametrize(
    ("mode", "match"),
    [
        ("raise", r"force 'broken' raised at t = 0 s: RuntimeError: boom$"),
        ("shape", r"force 'broken' returned shape \(2,\) at t = 0 s: expected \(1, 1, 2\)"),
        ("inf", r"force 'broken' returned a non-finite value at t = 0 s \(marble id 0\)"),
    ],
)
def test_a_failing_force_is_one_line_naming_it(mode, match) -> None:
    with registry.registered(_Broken(mode)):
        w = toy_world("python")
    with pytest.raises(forces.ForceError, match=match):
        w.step()


@pytest.mark.skipif(not HAVE_CC, reason="needs the compiled kernel")
def test_a_compiled_twin_that_differs_is_caught() -> None:
    @dataclasses.dataclass(frozen=True)
    class Off(SpringToOrigin):
        name: str = "off_by_an_ulp"

        def compiled(self, ctx):
            return np.nextafter(self.forces_n(ctx), np.inf)

    f = Off()
    with registry.registered(f):
        c, _ = _run(f, "c")
        py, _ = _run(f, "python")
    assert not np.array_equal(c, py)


def test_a_run_whose_force_fails_exits_2_naming_it_and_keeps_its_log(tmp_path, capsys) -> None:
    from sandbox.cli import main

    out = tmp_path / "run"
    rc = main([
        "run", "setup1", "--duration", "0.3", "--quiet", "--no-plots", "--out", str(out),
        "--force", f"broken={__name__}:_Broken", "--set", "forces.broken.mode=shape",
        "--set", "forces.broken.t_s=0.2",
    ])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert err == [
        "sandbox: error: force 'broken' returned shape (2,) at t = 0.2 s: expected (1, 1, 2), "
        "one (fx, fy) in N per member and marble"
    ]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "failed" and metrics["error"] == err[0].split(": ", 2)[2]
    rows = (out / "log.csv").read_text().splitlines()
    assert len(rows) > 2  # the ticks before the failure are on disk
    recorded = json.loads((out / "params.json").read_text())["params"]["forces"]
    assert recorded == {"broken": {"impl": f"{__name__}:_Broken", "mode": "shape", "t_s": 0.2}}


def test_config_replays_a_run_with_its_forces(tmp_path) -> None:
    from sandbox.cli import main

    base = ["run", "setup1", "--duration", "0.5", "--quiet", "--no-plots", "--seed", "3"]
    a, b, none = tmp_path / "a", tmp_path / "b", tmp_path / "none"
    force = ["--force", "wind=toyforce:Wind", "--set", "forces.wind.force_n=3e-7"]
    assert main([*base, "--out", str(a), *force]) == 0
    assert main([*base, "--out", str(b), "--config", str(a / "params.json")]) == 0
    assert main([*base, "--out", str(none)]) == 0
    assert (a / "log.csv").read_bytes() == (b / "log.csv").read_bytes()
    assert (a / "log.csv").read_bytes() != (none / "log.csv").read_bytes()  # the force acted
