"""The layer contracts of ``.importlinter`` (docs/architecture.md, "Layers") hold, and they
catch what they claim to: a function-level import that crosses a layer upwards fails them, an
import under ``if TYPE_CHECKING:`` does not."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytest.importorskip("importlinter")

ROOT = Path(__file__).resolve().parent.parent
LINT = ("from importlinter.cli import lint_imports; "
        "raise SystemExit(lint_imports(config_filename={cfg!r}, no_cache=True))")


def _lint(cwd: Path, cfg: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", LINT.format(cfg=cfg)], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def test_the_tree_keeps_its_layers():
    r = _lint(ROOT, ".importlinter")
    assert r.returncode == 0, r.stdout[-4000:]
    assert "0 broken" in r.stdout


def _toy(tmp_path: Path, low_body: str) -> Path:
    pkg = tmp_path / "toy"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "high.py").write_text("from toy import low\n")
    (pkg / "low.py").write_text(textwrap.dedent(low_body))
    (tmp_path / "toy.ini").write_text(textwrap.dedent("""\
        [importlinter]
        root_package = toy
        exclude_type_checking_imports = True

        [importlinter:contract:layers]
        name = toy layers
        type = layers
        containers =
            toy
        layers =
            high
            low
        """))
    return tmp_path


def test_a_function_level_import_upwards_breaks_the_contract(tmp_path):
    d = _toy(tmp_path, """\
        def service():
            from toy import high  # lazy, but still an upward dependency
            return high
        """)
    r = _lint(d, "toy.ini")
    assert r.returncode == 1, r.stdout
    assert "toy.low -> toy.high" in r.stdout


def test_a_type_checking_import_does_not(tmp_path):
    d = _toy(tmp_path, """\
        from typing import TYPE_CHECKING

        if TYPE_CHECKING:
            from toy import high  # type hints only, never executed
        """)
    r = _lint(d, "toy.ini")
    assert r.returncode == 0, r.stdout
