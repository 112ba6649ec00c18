"""Item 5: the renderer, ms per frame at 640x360 and 1280x720 (Setup 1, overlays on)."""

from __future__ import annotations

from typing import Any

from benchmarks import median_time_s
from sandbox.magnetics.plant_io import ActuatorCommand
from sandbox.tasks import setup1
from sandbox.world.render import render

SIZES = ((640, 360), (1280, 720))


def run(repeats: int = 5, frames: int = 200) -> dict[str, Any]:
    """Median ms per :func:`sandbox.world.render.render` call, marble moving between frames."""
    p = setup1.default_params()
    world = setup1.make_world(p)
    world.apply(ActuatorCommand(0.5, (0.0,)))
    overlays = {"x_d_m": {0: 0.01}, "forces": True, "text": True}
    out: dict[str, Any] = {}
    for w, h in SIZES:

        def go(w=w, h=h) -> None:
            for _ in range(frames):
                world.step()
                render(world, w, h, overlays=overlays)

        def steps_only() -> None:
            for _ in range(frames):
                world.step()

        t = median_time_s(go, repeats) - median_time_s(steps_only, repeats)
        out[f"{w}x{h}_ms"] = t / frames * 1e3
    return out


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k:14s} {v:.3f} ms/frame ({1e3 / v:.0f} frames/s)")
