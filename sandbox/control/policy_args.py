"""The command-line options of a policy as the controller (``sandbox run`` and ``sandbox hw
run``), apart from :mod:`sandbox.control.policy` so that building the parser imports nothing
heavy."""

from __future__ import annotations

from typing import Any

ACTION_MODES = ("force", "actuators")
"""What a policy's action means: desired forces, or coil current and magnet angles."""


def add_policy_arguments(ap: Any) -> None:
    """``--policy module:attr`` and ``--policy-action`` on an argparse parser."""
    ap.add_argument("--policy", default=None, metavar="MODULE:ATTR",
                    help="a callable obs -> action (module:attr or file.py:attr) as the "
                    "controller; the observation and action of sandbox.gym's state mode")
    ap.add_argument("--policy-action", choices=ACTION_MODES, default="force",
                    help="what the policy's action means (default: force)")
