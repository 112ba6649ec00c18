"""The adapter for pymunk's and scipy's internals: version checks, fallbacks, cache key."""

from __future__ import annotations

import platform
import sys

import pymunk
import pytest
import scipy.special

from sandbox.errors import ConfigError
from sandbox.world import engine_adapter as ea
from sandbox.world import kernel


def test_pymunk_6_is_refused_with_what_to_install() -> None:
    with pytest.raises(ConfigError, match=r"pymunk 6\.6 is installed.*pymunk>=7,<8"):
        ea.check_pymunk((6, 6))
    ea.check_pymunk((7, 0))  # the lower bound itself is accepted


def test_pymunks_version_is_its_distributions(tmp_path, monkeypatch) -> None:
    import importlib.metadata

    want = importlib.metadata.version("pymunk")
    assert ea.PYMUNK == ea._installed_pymunk() == want  # read beside the package
    for n in ("pymunk-7.0.0.dist-info", "pymunk-7.1.0.dist-info"):  # two: not guessed
        (tmp_path / n).mkdir()
        (tmp_path / n / "METADATA").write_text(f"Name: pymunk\nVersion: {n[7:12]}\n\n")
    monkeypatch.setattr(pymunk, "__file__", str(tmp_path / "pymunk" / "__init__.py"))
    assert ea._installed_pymunk() == want  # importlib.metadata's
    (tmp_path / "pymunk-7.1.0.dist-info" / "METADATA").unlink()
    (tmp_path / "pymunk-7.1.0.dist-info").rmdir()
    assert ea._installed_pymunk() == "7.0.0"


def test_internals_only_in_the_tested_range() -> None:
    assert ea.internals_supported((7, 0))
    assert ea.internals_supported((7, 99))
    assert not ea.internals_supported((8, 0))
    assert not ea.internals_supported((6, 6))


def test_installed_pymunk_is_in_range_and_its_accessors_match_the_properties() -> None:
    assert ea.internals_supported(), f"pymunk {ea.PYMUNK} outside the tested range"
    io = ea.body_io()
    assert io is not None
    set_pos, set_vel, get_pos, get_vel = io
    b = pymunk.Body(1.0, 1.0)
    h = ea.body_handle(b)
    set_pos(h, (1.25, -2.5))
    set_vel(h, (0.5, 3.0))
    assert tuple(b.position) == (1.25, -2.5)
    assert tuple(b.velocity) == (0.5, 3.0)
    b.position = (4.0, 5.0)
    q = get_pos(h)
    assert (q.x, q.y) == (4.0, 5.0)
    assert ea.c_address(b) != ea.c_address(pymunk.Space())


def test_scipy_k1_capsule_is_scipy_k1_bit_for_bit() -> None:
    import ctypes

    addr = ea.scipy_k1_pointer()
    if addr is None:
        pytest.skip(f"this scipy does not export k1: {ea.status()['fallbacks']}")
    f = ctypes.CFUNCTYPE(ctypes.c_double, ctypes.c_double, ctypes.c_int)(addr)
    for x in (1e-3, 0.37, 1.0, 2.5, 17.0):
        assert f(x, 0) == float(scipy.special.k1(x))


def test_kernel_cache_key_separates_machine_abi_pymunk_and_source() -> None:
    key = kernel.cache_key("/usr/bin/cc")
    assert platform.machine() in key
    assert sys.platform in key
    assert f"pymunk{ea.PYMUNK}" in key
    assert key != kernel.cache_key("/usr/bin/clang")
