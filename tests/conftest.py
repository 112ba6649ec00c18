"""Opt-in real-rig tests: ``pytest --rig-port /dev/ttyACM0`` (skipped without it)."""

import sys
from pathlib import Path

import pytest

# shared test helpers (tests/emulated_rig.py) import by name from every test folder
sys.path.insert(0, str(Path(__file__).resolve().parent))


def pytest_addoption(parser):
    parser.addoption("--rig-port", default=None, metavar="PORT",
                     help="serial port of a real rig; runs tests/hardware/test_real_rig.py")


@pytest.fixture
def rig_port(request):
    """The real rig's port, or skip (hardware tests are opt-in)."""
    port = request.config.getoption("--rig-port")
    if not port:
        pytest.skip("needs a real rig: pass --rig-port /dev/ttyACM0 (or COM3)")
    return port
