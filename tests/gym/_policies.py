"""Policies for the tests: plain numpy callables ``obs -> action`` on the state observation."""

from __future__ import annotations

import numpy as np


def track(obs: np.ndarray) -> np.ndarray:
    """Force mode, one marble: push against the scaled error (entry 1), feed the velocity."""
    return np.clip(np.array([-0.6 * obs[1] + 0.5 * obs[3]], np.float32), -1.0, 1.0)


def predict_like_sb3(obs: np.ndarray):
    """``(action, state)``, as Stable-Baselines3's ``model.predict``."""
    return track(obs)[None, :], None


def nan_action(obs: np.ndarray) -> np.ndarray:
    return np.array([np.nan], np.float32)


not_callable = 3


def actuators3(obs: np.ndarray) -> np.ndarray:
    """Actuators mode on Setup 3: a fixed current, magnet 1 at 0 deg, magnet 2 at 45 deg."""
    return np.array([0.5, -1.0, -0.5], np.float32)
