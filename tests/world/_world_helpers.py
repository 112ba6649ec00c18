"""Shared helpers of the world tests."""

from __future__ import annotations

from sandbox.params import default_params, override


def params(**kv):
    """Default parameters with dotted overrides, e.g. ``params(**{"camera.fps": 60})``."""
    p = default_params()
    return override(p, kv) if kv else p


def quiet(**kv):
    """Parameters without capillarity, noise or quantisation unless asked."""
    base = {"capillary.enabled": False, "camera.noise_std_m": 0.0, "camera.pixel_size_m": 0.0}
    base.update(kv)
    return params(**base)
