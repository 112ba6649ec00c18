"""The parameter blocks live beside their owners; one registry assembles the tree (issue 26, 3)."""

from __future__ import annotations

import dataclasses
import pickle
import re
import subprocess
import sys
from pathlib import Path

import pytest

import sandbox.blocks
import sandbox.params as P
from sandbox.errors import ConfigError, ParameterError
from sandbox.params import Block, Params, block_class, block_classes, p, register_block

ROOT = Path(__file__).resolve().parent.parent


def test_every_block_of_the_tree_is_registered_by_the_owner_the_index_names():
    table = dict(re.findall(r"^``(\w+)``\s+:mod:`([\w.]+)`", sandbox.blocks.__doc__ or "", re.M))
    owners = {name: cls.__module__ for name, cls in block_classes().items()}
    assert list(owners) == list(P.BLOCK_NAMES) == [
        f.name for f in dataclasses.fields(Params) if f.name not in ("task", "forces")
    ]
    assert owners == table
    imported = set(re.findall(r"^import ([\w.]+)", Path(sandbox.blocks.__file__).read_text(), re.M))
    assert imported == set(owners.values())
    # no owner left its block behind in sandbox/params.py
    assert not re.search(r"^class \w+\(Block\)", (ROOT / "sandbox/params.py").read_text(), re.M)


def test_importing_params_imports_no_owner_and_without_a_loader_params_fails_in_one_line():
    code = (
        "import sys\n"
        "import sandbox.params as P\n"
        "up = sorted(m for m in sys.modules if m.split('.')[:2] in "
        "(['sandbox', 'world'], ['sandbox', 'magnetics'], ['sandbox', 'control']))\n"
        "print('up', up)\n"
        "P._LOADERS.clear()\n"
        "try:\n"
        "    P.Params()\n"
        "except P.ConfigError as e:\n"
        "    print('err', e)\n"
        "import sandbox.blocks\n"
        "print('ok', P.Params().walls.cutoff_m)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120).stdout.splitlines()
    assert out[0] == "up []"  # sandbox.params pulls in none of the layers above it
    assert out[1].startswith("err parameter block 'marble' is not registered")
    assert "import sandbox.blocks" in out[1]
    assert out[2] == "ok 0.046"


def test_threads_building_the_first_params_at_once_all_get_every_block():
    code = (
        "import threading\n"
        "from sandbox.params import Params\n"
        "out = []\n"
        "def build():\n"
        "    try:\n"
        "        out.append(Params().walls.cutoff_m)\n"
        "    except Exception as e:\n"
        "        out.append(repr(e))\n"
        "ts = [threading.Thread(target=build) for _ in range(4)]\n"
        "[t.start() for t in ts]\n"
        "[t.join() for t in ts]\n"
        "print(out)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120).stdout.strip()
    assert out == "[0.046, 0.046, 0.046, 0.046]"


def test_a_bare_params_has_every_block_with_its_owners_class():
    from sandbox.control.observer import ObserverBlock
    from sandbox.world.forces.walls import Walls

    t = Params()
    assert type(t.walls) is Walls and t.walls.cutoff_m == 0.046
    assert type(t.observer) is ObserverBlock
    assert pickle.loads(pickle.dumps(t)) == t


def test_validation_names_the_dotted_key_the_registry_gave_the_block():
    with pytest.raises(ParameterError, match=r"walls\.cutoff_m"):
        block_class("walls")(cutoff_m=-1.0)
    with pytest.raises(ParameterError, match=r"control\.kind"):
        block_class("control")(kind="no_such_controller")


def test_old_names_still_resolve():
    from sandbox.control.observer import ObserverBlock
    from sandbox.magnetics.model import Coil

    assert P.Coil is Coil and P.Observer is ObserverBlock
    assert list(P.BLOCKS) == list(P.BLOCK_NAMES)
    with pytest.raises(AttributeError):
        P.NoSuchBlock  # noqa: B018


@dataclasses.dataclass(frozen=True)
class _Other(Block):
    x_m: float = p(1.0, "m", "a length", "test", 0.0, 2.0)


def test_register_refuses_an_unknown_name_a_second_class_and_a_non_block():
    before = dict(P._REGISTRY)
    with pytest.raises(ConfigError, match=r"'wind'.*not a block of sandbox.params.Params"):
        register_block("wind")(_Other)
    with pytest.raises(ConfigError, match=r"'walls': registered twice \(sandbox.world"):
        register_block("walls")(_Other)
    with pytest.raises(ConfigError, match="not a frozen dataclass"):
        register_block("walls")(dataclasses.dataclass(type("Loose", (Block,), {})))
    assert P._REGISTRY == before


def test_registering_the_same_class_again_replaces_it():
    walls = block_class("walls")
    again = dataclasses.dataclass(frozen=True)(type("Walls", (Block,), {}))
    again.__module__, again.__qualname__ = walls.__module__, walls.__qualname__
    try:
        assert register_block("walls")(again) is again
        assert block_class("walls") is again
    finally:
        P._REGISTRY["walls"] = walls


def test_an_integer_parameter_keeps_every_digit():
    """sim.seed above 2**53, as an int or a --set string, is the integer given (a float's
    53 bits made seeds s and s + 1 one world); an integral float or '1e3' still passes."""
    from sandbox.params import override
    from sandbox.tasks import setup1

    p = setup1.default_params()
    big = 4720721261117928063
    assert override(p, {"sim.seed": big}).sim.seed == big
    assert override(p, {"sim.seed": str(big)}).sim.seed == big
    assert override(p, {"sim.seed": 2**53 + 1}).sim.seed - 2**53 == 1
    assert override(p, {"sim.seed": 12.0}).sim.seed == 12
    assert override(p, {"sim.seed": "1e3"}).sim.seed == 1000
    w0, w1 = (setup1.make_world(override(p, {"sim.seed": s})) for s in (big - 1, big))
    assert w0.camera.rng.standard_normal(4).tobytes() != w1.camera.rng.standard_normal(4).tobytes()
