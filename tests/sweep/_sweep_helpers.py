"""Shared helpers of the sweep tests (short setup1 runs)."""

from __future__ import annotations

import csv
from pathlib import Path

SHORT = ["--duration", "2"]


def read_table(path: Path) -> list[dict[str, str]]:
    """Rows of a results.csv as strings, keyed by column."""
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))
