"""The rig preset turns every rig-like effect on; bad presets are one line, exit 2."""

from __future__ import annotations

import pytest

from sandbox.cli import main
from sandbox.errors import ConfigError
from sandbox.params import default_params, load_file, override
from sandbox.presets import load, names, preset_path

# an effect is on when this key differs from its default (see docs/fidelity.md); the needle's
# capacity is a default since issue 17 item 9, so it is not among them
SWITCHES = (
    "magnets.model",
    "drag.law",
    "walls.enabled",
    "flow.speed_std_m_s",
    "actuators.servo_deadband_deg",
    "actuators.servo_backlash_deg",
    "actuators.dac_bits",
    "actuators.noise_std_a",
    "actuators.ripple_a",
    "actuators.thermal",
    "placement.magnet_offset_x_m",
    "placement.magnet_tilt_deg",
    "placement.channel_angle_deg",
    "camera.model",
    "camera.exposure_s",
    "camera.jitter_std_s",
    "camera.drop_prob",
)


def _get(p, key):
    b, f = key.split(".")
    return getattr(getattr(p, b), f)


def test_rig_preset_turns_every_effect_on() -> None:
    assert "rig" in names()
    d = default_params()
    p = override(d, load("rig"))
    for k in SWITCHES:
        assert _get(p, k) != _get(d, k), k


def test_unknown_or_broken_preset_is_one_line(tmp_path, capsys) -> None:
    assert main(["run", "setup1", "--preset", "nope", "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown preset" in err[0] and "rig" in err[0]
    # a name too long for the file system is still an unknown name (was an OSError, exit 1)
    long_name = "9" * 300 + ".toml"
    assert main(["run", "setup1", "--preset", long_name, "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown preset" in err[0] and len(err[0]) < 200
    bad = tmp_path / "bad.toml"
    bad.write_text("[drag\nlaw = 1\n")
    with pytest.raises(ConfigError, match="does not parse"):
        load_file(bad)
    assert preset_path("rig").suffix == ".toml"
