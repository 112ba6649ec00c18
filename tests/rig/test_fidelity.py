"""The ablation of docs/fidelity.md covers every key of the rig preset exactly once."""

from __future__ import annotations

from sandbox.fidelity import EFFECTS, configs, effect_keys
from sandbox.params import default_params, flatten, to_dict
from sandbox.presets import load


def test_every_preset_key_belongs_to_exactly_one_effect() -> None:
    preset = load("rig")
    owners = {k: [n for n, pre in EFFECTS if k in effect_keys(preset, pre)] for k in preset}
    assert all(len(v) == 1 for v in owners.values()), owners


def test_each_off_config_differs_from_all_on_only_in_its_effect() -> None:
    preset = load("rig")
    cs = configs(default_params(), preset)
    on = flatten(to_dict(cs[0][1]))
    assert [lab for lab, _ in cs][1:-1] == [f"without {n}" for n, _ in EFFECTS]
    for (_, pre), (_, p) in zip(EFFECTS, cs[1:-1], strict=True):
        diff = {k for k, v in flatten(to_dict(p)).items() if v != on[k]}
        assert diff and diff <= set(effect_keys(preset, pre))
    assert flatten(to_dict(cs[-1][1])) == flatten(to_dict(default_params()))
