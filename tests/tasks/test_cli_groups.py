"""The ``sandbox`` parser built for one command (``build_parser(command=...)``): that command's
parser is the whole parser's, and a run leaves the other commands' modules unimported."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from sandbox import cli


def _commands(ap: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (sub,) = (a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


FULL = _commands(cli.build_parser("setup1"))  # run --help lists its task.* keys


def test_the_groups_name_every_command_they_add_in_help_order():
    names = list(cli._CORE)
    for group, add in cli._GROUPS:
        ap = argparse.ArgumentParser()
        add(ap.add_subparsers())
        assert tuple(_commands(ap)) == group
        names += group
    assert list(FULL) == names


@pytest.mark.parametrize("command", sorted(FULL))
def test_a_command_alone_parses_as_in_the_whole_parser(command):
    alone = _commands(cli.build_parser("setup1", command))
    assert command in alone and len(alone) < len(FULL)
    assert alone[command].format_help() == FULL[command].format_help()


def test_an_unknown_first_word_builds_every_command():
    assert list(_commands(cli.build_parser(None, "nosuch"))) == list(FULL)
    assert list(_commands(cli.build_parser(None, "--help"))) == list(FULL)


def test_a_run_imports_no_other_commands_module():
    others = ["hardware.cli", "sandbox.cli.sweep", "sandbox.cli.bench", "sandbox.cli.reproduce",
              "sandbox.cli.fit", "sandbox.cli.protocol", "sandbox.cli.array"]
    code = ("import sys; from sandbox.cli import build_parser; build_parser('setup1', 'run');"
            f"print([m for m in {others!r} if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout.strip()
    assert out == "[]"
