"""Shared fixtures of the magnetics physics tests (seeded, so every run checks the same points)."""

from __future__ import annotations

import numpy as np
import pytest

from sandbox.params import default_params


@pytest.fixture
def params():
    """The default parameter tree."""
    return default_params()


@pytest.fixture
def rng():
    """A seeded generator: failures are reproducible."""
    return np.random.default_rng(20240611)
