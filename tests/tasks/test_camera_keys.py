"""A rendered-camera key given to the ideal camera is refused (one line, exit 2), never a run
that silently lacks the effect; an old ``params.json`` holding every key still replays."""

from __future__ import annotations

import pytest

from sandbox.cli import main
from sandbox.tasks import get
from sandbox.tasks.runner import RENDERED_ONLY, resolve_params


@pytest.mark.parametrize("argv", [
    ["run", "setup1", "--set", "camera.drop_prob=0.1"],
    ["sweep", "setup1", "--set", "camera.exposure_s=0.01", "--seeds", "2"],
    ["sweep", "setup1", "--grid", "camera.jitter_std_s=0.001,0.002"],
    ["robust", "setup1", "--uncertain", "camera.drop_prob=uniform(0,0.2)", "--runs", "2"],
])
def test_ideal_camera_refuses_rendered_keys(argv, tmp_path, capsys):
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "only the rendered camera uses it" in err[0], err
    assert not (tmp_path / "o").exists()  # refused before any run


def test_rendered_camera_takes_them_and_old_files_replay(tmp_path):
    mod = get("setup1")
    for k in RENDERED_ONLY:  # every one is a real camera key
        assert hasattr(mod.default_params().camera, k)
    p = resolve_params(mod, sets=["camera.model=rendered", "camera.drop_prob=0.1"])
    assert p.camera.drop_prob == 0.1
    # a params.json-like config holding the keys at non-default values is not refused
    cfg = tmp_path / "c.json"
    cfg.write_text('{"camera": {"drop_prob": 0.2}}')
    assert resolve_params(mod, config=str(cfg)).camera.drop_prob == 0.2
