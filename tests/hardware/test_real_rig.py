"""A real rig on ``--rig-port``: hello, status, a tiny current step and zero (opt-in).

Run with ``pytest tests/hardware/test_real_rig.py --rig-port /dev/ttyACM0``; without the
option every test here is skipped. The coil current stays at 0.1 A for 0.2 s.
"""

import time

import pytest

from hardware.driver import RigDriver
from hardware.line_protocol import PROTOCOL_VERSION

pytestmark = pytest.mark.rig


@pytest.fixture
def rig(rig_port):
    with RigDriver.open(rig_port) as drv:  # leaving the block sends ZERO and DISABLE
        drv.wait_banner()
        yield drv


def test_hello_and_status(rig):
    info = rig.hello()
    assert info.protocol == PROTOCOL_VERSION
    st = rig.status()
    assert st["current_a"] == 0.0
    assert not st["enabled"]


def test_tiny_current_step_and_zero(rig):
    rig.hello()
    rig.enable()
    try:
        rig.set_current(0.1)
        time.sleep(0.2)  # real hardware: let the slew limiter reach the set-point
        st = rig.status()
        assert st["target_current_a"] == pytest.approx(0.1)
        assert 0.0 < st["current_a"] <= 0.1 + 1e-9
    finally:
        ack = rig.zero()
    assert ack.current_a == 0.0
    assert rig.last_sent.split()[1].startswith("ZERO*")
    assert rig.status()["current_a"] == 0.0
