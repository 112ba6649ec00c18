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
