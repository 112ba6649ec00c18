"""Opt-in real-rig tests: ``pytest --rig-port /dev/ttyACM0`` (skipped without it)."""

import os
import sys
from pathlib import Path

import pytest

# Bytecode is written and read: the suite starts about a hundred Python processes (the CLI,
# the emulated rig, workers), and with PYTHONDONTWRITEBYTECODE set (as some containers do)
# each of them, and each xdist worker, compiled the whole package from source again (about
# 0.3 s of CPU a process in a fresh clone). The children inherit the environment.
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
sys.dont_write_bytecode = False

# shared test helpers (tests/emulated_rig.py) import by name from every test folder
sys.path.insert(0, str(Path(__file__).resolve().parent))


def pytest_addoption(parser):
    parser.addoption("--rig-port", default=None, metavar="PORT",
                     help="serial port of a real rig; runs tests/hardware/test_real_rig.py")


def pytest_collection_modifyitems(config, items):
    """The tests marked ``slow`` (several seconds each) first, the rest in their order.
    pytest-xdist hands the tests out in this order as the workers ask (after the xdist
    groups, largest first): a long test handed out last kept one worker busy after the other
    had run out of tests. Every worker sorts the same collection alike."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


@pytest.fixture
def rig_port(request):
    """The real rig's port, or skip (hardware tests are opt-in)."""
    port = request.config.getoption("--rig-port")
    if not port:
        pytest.skip("needs a real rig: pass --rig-port /dev/ttyACM0 (or COM3)")
    return port
