"""``python -m sandbox.tasks.NAME`` entry point, the same options as ``sandbox run NAME``."""

from __future__ import annotations

import sys

from sandbox.cli import main as sandbox_main


def task_main(name: str, argv=None) -> int:
    """Run scenario ``name`` with command-line options ``argv`` (default ``sys.argv[1:]``)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    return sandbox_main(["run", name, *argv])
