"""Item 2: the world's cost per physics step against a bare ``pymunk.Space.step``.

The bare space has the world's static shapes (four walls, the magnet housing) and one dynamic
circle of the same engine size and mass (mm and mg, see :mod:`sandbox.world.world`), with the
same collision slop; it only steps. A second bare figure also sets the body's velocity and
reads its position and velocity back each step, the least Python a driver of pymunk does.
The world steps Setup 1 (one ferrofluid marble, the full field model) with a held command.
"""

from __future__ import annotations

from typing import Any

import pymunk

from benchmarks import median_time_s
from sandbox.magnetics.commands import ActuatorCommand
from sandbox.tasks import setup1
from sandbox.world.world import COLLISION_SLOP_M, L_UNIT_M, M_UNIT_KG, World


def bare_space(world: World) -> tuple[pymunk.Space, pymunk.Body]:
    """A plain space with the world's static shapes and one circle body, engine units."""
    g = world.geometry()
    s = pymunk.Space()
    s.gravity = (0.0, 0.0)
    s.collision_slop = COLLISION_SLOP_M / L_UNIT_M
    hw, hl = g["half_width_m"] / L_UNIT_M, g["half_length_m"] / L_UNIT_M
    sb = s.static_body
    for a, b in (
        ((-hl, -hw), (hl, -hw)),
        ((-hl, hw), (hl, hw)),
        ((-hl, -hw), (-hl, hw)),
        ((hl, -hw), (hl, hw)),
    ):
        s.add(pymunk.Segment(sb, a, b, 0.0))
    h = g["housing_half_m"] / L_UNIT_M
    for p in g["magnet_positions_m"]:
        cx, cy = p[0] / L_UNIT_M, p[1] / L_UNIT_M
        s.add(
            pymunk.Poly(
                sb, [(cx - h, cy - h), (cx + h, cy - h), (cx + h, cy + h), (cx - h, cy + h)]
            )
        )
    st = world.state()
    body = pymunk.Body(float(st["mass_kg"][0]) / M_UNIT_KG, float("inf"))
    body.position = (float(st["x_m"][0]) / L_UNIT_M, 0.0)
    body.velocity = (1.0, 0.0)
    s.add(body, pymunk.Circle(body, float(st["radius_m"][0]) / L_UNIT_M))
    return s, body


def run(repeats: int = 5, steps: int = 3000) -> dict[str, Any]:
    """Median us per step of the world, the bare space and the bare space with Python I/O."""
    p = setup1.default_params()
    world = setup1.make_world(p)
    world.apply(ActuatorCommand(0.5, (0.0,)))
    space, body = bare_space(world)
    dt = world.dt_s

    def world_steps() -> None:
        for _ in range(steps):
            world.step()

    def bare_steps() -> None:
        for _ in range(steps):
            space.step(dt)

    def bare_io_steps() -> None:
        for _ in range(steps):
            body.velocity = (1.0, 0.0)
            space.step(dt)
            _ = body.position, body.velocity

    us = 1e6 / steps
    t_world = median_time_s(world_steps, repeats) * us
    t_bare = median_time_s(bare_steps, repeats) * us
    t_io = median_time_s(bare_io_steps, repeats) * us
    return {
        "world_step_us": t_world,
        "bare_step_us": t_bare,
        "bare_step_with_io_us": t_io,
        "ratio": t_world / t_bare,
        "ratio_to_bare_with_io": t_world / t_io,
    }


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k:28s} {v:.3f}")
