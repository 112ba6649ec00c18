"""The scenario registry: scenarios register themselves, wherever they live.

A scenario is a module meeting :class:`ScenarioModule` that ends with ::

    register(__name__, order=5)

That one line registers it and, when the module is run as ``python -m package.module``,
runs it with the options of ``sandbox run`` (so it needs no ``main()`` of its own).

Where scenarios come from, on first use of the registry:

* the modules of the ``sandbox.tasks`` package (each registers itself on import);
* entry points of the group ``fm_sandbox.scenarios`` (``name = "package.module"``) of any
  installed distribution: a user's own package shows up in ``sandbox list``;
* ``FM_SANDBOX_SCENARIOS``: comma-separated module names (no install needed).

``sandbox list`` orders them by ``order`` (the paper's figure number for the built-in ones),
then by registration.
"""

from __future__ import annotations

import importlib
import math
import os
import pkgutil
import sys
import threading
from collections.abc import Iterator, Mapping
from types import ModuleType
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from sandbox.errors import ConfigError

if TYPE_CHECKING:
    from sandbox.params import Params
    from sandbox.tasks.base import Scenario

ENTRY_POINT_GROUP = "fm_sandbox.scenarios"
ENV_VAR = "FM_SANDBOX_SCENARIOS"


@runtime_checkable
class ScenarioModule(Protocol):
    """What a scenario module provides (see ``sandbox/tasks/setup1.py``, the template)."""

    NAME: str
    DESCRIPTION: str

    def default_params(self) -> Params: ...

    def make_world(self, params: Params) -> Any: ...

    def build(self, params: Params) -> Scenario: ...


_registered: dict[str, tuple[float, int, ModuleType]] = {}
_discovered = False
_discovering = False  # this thread is importing the scenarios (a module asked the registry)
_lock = threading.RLock()  # the first calls from several threads (the viewer's workers) wait


def register(module_name: str, order: float = math.inf) -> ModuleType:
    """Register the scenario module ``module_name`` (call it at the module's end).

    Parameters
    ----------
    module_name : str
        The module's ``__name__``.
    order : float
        Sort key for ``sandbox list`` (the built-in scenarios use their figure number).

    Returns
    -------
    module
        The module. When it is ``__main__`` (``python -m``), it runs ``sandbox run NAME``
        with the command-line options and exits.
    """
    mod = sys.modules[module_name]
    if not isinstance(mod, ScenarioModule):
        raise ConfigError(
            f"scenario module {module_name}: needs NAME, DESCRIPTION, default_params, "
            "make_world and build"
        )
    if module_name == "__main__":
        # the script entry: the CLI is the caller, found through its declared entry point
        # (the tasks layer does not import the CLI above it)
        raise SystemExit(_cli_main()(["run", mod.NAME, *sys.argv[1:]]))
    prev = _registered.get(mod.NAME)
    if prev is not None and prev[2].__name__ != module_name:
        raise ConfigError(
            f"scenario {mod.NAME!r} is registered twice ({prev[2].__name__}, {module_name})"
        )
    _registered[mod.NAME] = (float(order), prev[1] if prev else len(_registered), mod)
    return mod


def _cli_main() -> Any:
    """The ``sandbox`` command's ``main`` (the ``console_scripts`` entry point)."""
    from importlib.metadata import entry_points

    for ep in entry_points(group="console_scripts", name="sandbox"):
        return ep.load()
    raise ConfigError("python -m sandbox.tasks.NAME: the sandbox package is not installed "
                      "(pip install -e .); use `sandbox run NAME`")


def _import(name: str, where: str) -> None:
    try:
        importlib.import_module(name)
    except ImportError as e:
        raise ConfigError(f"scenario module {name!r} ({where}) cannot be imported: {e}") from None


def _may_declare(group: str) -> bool:
    """False only when no distribution :mod:`importlib.metadata` can find declares ``group``.

    Importing it and reading every distribution's entry points is about 40 ms of a run's
    start; this looks where its path finder looks (every ``sys.path`` folder's ``*.dist-info``
    and ``*.egg-info``, an ``.egg``'s ``EGG-INFO``) for an ``entry_points.txt`` that names the
    group at all. Anything else that could hold distributions (a zip on the path, another
    finder that lists them) answers True: then importlib.metadata decides, as before.
    """
    import importlib.machinery

    if any(hasattr(f, "find_distributions") and f is not importlib.machinery.PathFinder
           for f in sys.meta_path):
        return True
    needle = group.encode()
    for entry in sys.path:
        base = os.fsdecode(entry) if entry else "."
        try:
            names = os.listdir(base)
        except NotADirectoryError:  # a zip file
            return True
        except OSError:  # not there (or a path hook's name): nothing found there either
            continue
        egg = base.lower().endswith(".egg")
        for n in names:
            low = n.lower()
            if low.endswith((".dist-info", ".egg-info")) or (egg and low == "egg-info"):
                try:
                    with open(os.path.join(base, n, "entry_points.txt"), "rb") as f:
                        if needle in f.read():
                            return True
                except OSError:  # none (or a one-file .egg-info): no entry points
                    continue
    return False


def discover() -> None:
    """Import the built-in scenario modules, the entry points and ``FM_SANDBOX_SCENARIOS``.

    Thread-safe: a second thread's first call waits until the first one's imports are done
    (the flag is set after them), so no caller ever sees a partial registry. A scenario
    module that asks the registry while it is being imported (the same thread) sees what is
    registered so far, as before.
    """
    global _discovered, _discovering
    if _discovered:
        return
    with _lock:
        if _discovered or _discovering:
            return
        _discovering = True
        try:
            import sandbox.tasks as pkg

            for info in pkgutil.iter_modules(pkg.__path__):
                if not info.name.startswith("_"):
                    importlib.import_module(f"{pkg.__name__}.{info.name}")
            if _may_declare(ENTRY_POINT_GROUP):
                from importlib.metadata import entry_points

                for ep in entry_points(group=ENTRY_POINT_GROUP):
                    _import(ep.value.split(":")[0],
                            f"entry point {ep.name} of {ENTRY_POINT_GROUP}")
            for name in filter(None, (s.strip() for s in os.environ.get(ENV_VAR, "").split(","))):
                _import(name, ENV_VAR)
            _discovered = True
        finally:
            _discovering = False


def names() -> list[str]:
    """Registered scenario names in ``sandbox list`` order."""
    discover()
    return [k for k, _ in sorted(_registered.items(), key=lambda kv: kv[1][:2])]


def get(name: str) -> ModuleType:
    """The scenario module of ``name``; ConfigError listing the names if unknown."""
    known = names()
    if name not in _registered:
        raise ConfigError(f"unknown scenario {name!r}: choose from {', '.join(known)}")
    return _registered[name][2]


class _Scenarios(Mapping[str, ModuleType]):
    """Name -> scenario module, discovered on first use."""

    def __getitem__(self, name: str) -> ModuleType:
        return get(name)

    def __iter__(self) -> Iterator[str]:
        return iter(names())

    def __len__(self) -> int:
        return len(names())

    def __contains__(self, name: object) -> bool:
        return name in names()


SCENARIOS: Mapping[str, ModuleType] = _Scenarios()
