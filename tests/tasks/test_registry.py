"""Scenarios register themselves: built-in ones, a user's package (entry point or env var)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from sandbox.errors import ConfigError
from sandbox.tasks import SCENARIOS, get, registry

USER = Path(__file__).with_name("user_pkg")
BUILTIN = [
    "setup1", "setup2", "setup3", "two-marbles", "mixing-a", "mixing-b", "carry", "extract",
    "identify", "three-marbles",
]


def _sandbox(args: list[str], **env: str) -> subprocess.CompletedProcess[str]:
    e = {**os.environ, **env}
    return subprocess.run(
        [sys.executable, "-m", "sandbox", *args], capture_output=True, text=True, env=e,
        timeout=120,
    )


def test_builtin_scenarios_in_figure_order() -> None:
    assert list(SCENARIOS)[: len(BUILTIN)] == BUILTIN
    assert get("carry").NAME == "carry"
    with pytest.raises(ConfigError, match="unknown scenario 'nope': choose from setup1"):
        get("nope")


def test_a_users_package_shows_in_sandbox_list_through_its_entry_point() -> None:
    # a distribution on the path with an fm_sandbox.scenarios entry point (dist-info)
    r = _sandbox(["list"], PYTHONPATH=str(USER))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert [ln.split()[0] for ln in lines] == [*BUILTIN, "user-hold"]
    assert "a user's scenario" in lines[-1]


def test_a_users_module_by_environment_variable_runs(tmp_path: Path) -> None:
    plain = tmp_path / "plain"
    plain.mkdir()
    (plain / "my_scenarios").symlink_to(USER / "my_scenarios")  # no dist-info: not installed
    env = {"PYTHONPATH": str(plain), registry.ENV_VAR: "my_scenarios.drift"}
    assert "user-hold" in _sandbox(["list"], **env).stdout
    r = _sandbox(["run", "user-hold", "--no-plots", "--quiet", "--out", str(tmp_path / "o")], **env)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "o" / "log.csv").exists()


def test_a_broken_scenario_module_is_a_one_line_error() -> None:
    r = _sandbox(["list"], **{registry.ENV_VAR: "no_such_module_here"})
    assert r.returncode == 2
    assert "no_such_module_here" in r.stderr and "Traceback" not in r.stderr


def test_python_m_on_a_scenario_module_runs_it(tmp_path: Path) -> None:
    out = tmp_path / "s3"
    r = subprocess.run(
        [sys.executable, "-m", "sandbox.tasks.setup3", "--out", str(out), "--duration", "1",
         "--no-plots"],
        capture_output=True, text=True, timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert "setup3: MAE" in r.stdout
    assert (out / "metrics.json").exists()


def test_entry_points_are_read_only_where_a_distribution_may_declare_some(tmp_path, monkeypatch):
    import importlib.machinery
    import importlib.metadata

    # every group of this environment's entry points is seen
    groups = {ep.group for d in importlib.metadata.distributions() for ep in d.entry_points}
    assert groups and all(registry._may_declare(g) for g in groups)
    # (a package imported by an earlier test may have added a finder that lists distributions:
    # importlib_metadata's; the rest is on a path and finders of its own)
    monkeypatch.setattr(sys, "meta_path", [f for f in sys.meta_path
                                           if not hasattr(f, "find_distributions")
                                           or f is importlib.machinery.PathFinder])
    info = tmp_path / "Some_Pkg-1.0.dist-info"
    info.mkdir()
    (info / "entry_points.txt").write_text("[console_scripts]\nx = y:z\n")
    monkeypatch.setattr(sys, "path", [str(tmp_path), str(tmp_path / "missing")])
    assert not registry._may_declare(registry.ENTRY_POINT_GROUP)
    (info / "entry_points.txt").write_text(f"[{registry.ENTRY_POINT_GROUP}]\nx = y\n")
    assert registry._may_declare(registry.ENTRY_POINT_GROUP)
    (info / "entry_points.txt").unlink()
    (tmp_path / "a.zip").write_bytes(b"")  # a zip on the path: importlib.metadata decides
    monkeypatch.setattr(sys, "path", [str(tmp_path), str(tmp_path / "a.zip")])
    assert registry._may_declare(registry.ENTRY_POINT_GROUP)
    monkeypatch.setattr(sys, "path", [str(tmp_path)])
    assert not registry._may_declare(registry.ENTRY_POINT_GROUP)

    class Lister:  # another finder that lists distributions
        def find_distributions(self, context=None):
            return iter(())

    monkeypatch.setattr(sys, "meta_path", [*sys.meta_path, Lister()])
    assert registry._may_declare(registry.ENTRY_POINT_GROUP)
