"""``sandbox hw emulate --set``: the emulated rig's world carries the planted plant values."""

from __future__ import annotations

import pytest

from sandbox.cli import main


def test_emulate_set_reaches_the_emulated_world(monkeypatch):
    import hardware.emulator as emu

    seen = {}

    def fake_run(module, params, options):
        seen["world"] = module.make_world(params)
        seen["module"] = module.NAME
        return 0

    monkeypatch.setattr(emu, "run_emulator", fake_run)
    rc = main(
        [
            "hw",
            "emulate",
            "--scenario",
            "identify",
            "--set",
            "marble.beta=1.7",
            "--set",
            "coil.k_t_per_a=0.0019",
            "--set",
            "magnets.moment_a_m2=3.0",
            "--set",
            "task.setup=2",
        ]
    )
    assert rc == 0 and seen["module"] == "identify"
    w = seen["world"]
    assert w.params.marble.beta == 1.7
    # the world's own force model has the planted moment and coil constant
    fm = w.field_model
    assert fm.magnets[0].moment_a_m2 == pytest.approx(3.0)
    assert fm.coil.k_t_per_a == pytest.approx(1.9e-3)
    assert len(fm.magnets) == 1 and w.actuators.rotating == (True,)  # Setup 2: a servo


def test_emulate_set_rejects_a_bad_value(capsys):
    rc = main(["hw", "emulate", "--scenario", "identify", "--set", "marble.beta=-1"])
    assert rc == 2 and "marble.beta" in capsys.readouterr().err


@pytest.mark.parametrize("latency", [0, 2])
def test_emulator_delivers_the_exposure_latency_frames_old(latency):
    """The frame sent at each frame time is the exposure of ``camera.latency_frames`` frames
    earlier (the first exposure before that many exist), as the simulated camera does."""
    import io

    import numpy as np

    from hardware.emulator import Emulator, EmulatorOptions
    from sandbox.params import override
    from sandbox.tasks import identify

    params = override(identify.default_params(), {"camera.latency_frames": latency})
    now = [0.0]
    emu = Emulator(identify, params, EmulatorOptions(), out=io.StringIO(), clock=lambda: now[0])
    exposed, sent, order = [], [], []

    def expose(t_s):
        exposed.append(len(exposed))
        order.append("expose")
        return np.full((2, 2), len(exposed) - 1, np.uint8)

    def send(frame):
        sent.append(int(frame.image[0, 0]))
        order.append("send")
        return 1

    emu.camera.make_image = expose
    emu.camera_server.send = send
    try:
        period = 1.0 / params.camera.fps
        for k in range(8):
            now[0] = k * period + 1e-6
            emu.step()
    finally:
        emu.close()
    assert exposed == list(range(8))
    assert sent == [max(k - latency, 0) for k in range(8)]
    # every slot renders its exposure, then sends (the loop is free for the host's answer)
    assert order == ["expose", "send"] * 8
