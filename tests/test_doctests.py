"""Every module's docstring examples run (issue 26, item 8).

The modules of ``sandbox`` and ``hardware`` are found by walking the packages, not listed, so a
new module's examples run without anyone adding it here. A module whose optional dependency
(an extra: gymnasium, selenium, dask, ...) is not installed is skipped, saying which.
"""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import hardware
import sandbox

PACKAGES = (sandbox, hardware)
# the optional dependencies of extras (pyproject.toml): a module needing one skips without it
OPTIONAL = {"gymnasium", "selenium", "dask", "distributed", "magpylib", "aiohttp",
            "stable_baselines3", "torch", "pandas"}


def _modules() -> list[str]:
    names = []
    for pkg in PACKAGES:
        names.append(pkg.__name__)
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            # _fmkernel: the prebuilt step kernel, a plain C library (cffi), not a module
            if info.name.rsplit(".", 1)[-1] not in ("__main__", "_fmkernel"):
                names.append(info.name)
    return sorted(names)


MODULES = _modules()


def _import(name: str):
    try:
        return importlib.import_module(name)
    except ImportError as e:  # a missing extra, or a module's own 'pip install .[extra]' error
        missing = (e.name or "").split(".")[0]
        if missing in OPTIONAL or (not e.name and "pip install" in str(e)):
            pytest.skip(f"{name} needs an optional extra: {e}")
        raise


@pytest.mark.parametrize("name", MODULES)
def test_module_doctests(name: str) -> None:
    mod = _import(name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for test in finder.find(mod, name):
        runner.run(test)
    res = runner.summarize(verbose=False)
    assert res.failed == 0, f"{name}: {res.failed} of {res.attempted} examples failed"


def test_the_walk_finds_the_modules_with_examples() -> None:
    # the walk itself can break (a package without __init__, a renamed package): it must still
    # find the modules known to carry examples
    with_examples = []
    for name in MODULES:
        try:
            mod = importlib.import_module(name)
        except ImportError:  # an extra not installed (test_module_doctests says which)
            continue
        if any(t.examples for t in doctest.DocTestFinder().find(mod, name)):
            with_examples.append(name)
    known_ones = ("sandbox.magnetics.actuation", "hardware.line_protocol", "hardware.emulator_core")
    for known in known_ones:
        assert known in with_examples
    assert len(with_examples) >= 20
