"""Item 2: the world's cost per physics step against a bare ``pymunk.Space.step``.

The bare space has the world's static shapes (four walls, the magnet housing) and one dynamic
circle of the same engine size and mass (mm and mg, see :mod:`sandbox.world.world`), with the
same collision slop; it only steps. A second bare figure also sets the body's velocity and
reads its position and velocity back each step, the least Python a driver of pymunk does.
The world steps Setup 1 (one ferrofluid marble, the full field model) with a held command,
with the compiled kernel (:mod:`sandbox.world.kernel`) and on the Python path.
"""

from __future__ import annotations

from typing import Any

import pymunk

from benchmarks import median_time_s
from sandbox.magnetics.model import build_field_model
from sandbox.magnetics.plant_io import ActuatorCommand
from sandbox.tasks import setup1
from sandbox.world.kernel import status as kernel_status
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
    """Median us per step: the world (compiled kernel and Python path), the bare space.

    ``world_step_us`` is :meth:`World.step` called once per step with the kernel (camera
    frames at 30 fps included, as in a run); ``world_advance_us`` the same steps through
    ``advance_to`` one control tick (10 steps) at a time, as the control loop does;
    ``world_step_python_us`` :meth:`World.step` on the Python path (``kernel="python"``, what a
    machine without a C compiler gets).
    """
    p = setup1.default_params()
    out: dict[str, Any] = {"kernel": kernel_status()}
    worlds = {}
    for k in ("c", "python") if out["kernel"]["kernel"] == "c" else ("python",):
        # setup1.make_world, with the kernel chosen
        w = World(p, build_field_model(p, 1), rotating_magnets=(False,), kernel=k)
        w.add_ferrofluid_marble(p.task.x0_m)
        w.apply(ActuatorCommand(0.5, (0.0,)))
        worlds[k] = w
    world = worlds.get("c", worlds["python"])
    space, body = bare_space(world)
    dt = world.dt_s
    per_tick = 10

    def steps_of(w: World) -> Any:
        def f() -> None:
            for _ in range(steps):
                w.step()

        return f

    def advance_steps() -> None:
        t0 = world.t_s
        for i in range(1, steps // per_tick + 1):
            world.advance_to(t0 + i * per_tick * dt)

    def bare_steps() -> None:
        for _ in range(steps):
            space.step(dt)

    def bare_io_steps() -> None:
        for _ in range(steps):
            body.velocity = (1.0, 0.0)
            space.step(dt)
            _ = body.position, body.velocity

    us = 1e6 / steps
    t_bare = median_time_s(bare_steps, repeats) * us
    t_io = median_time_s(bare_io_steps, repeats) * us
    t_py = median_time_s(steps_of(worlds["python"]), repeats) * us
    out.update(
        bare_step_us=t_bare,
        bare_step_with_io_us=t_io,
        world_step_python_us=t_py,
        ratio_python=t_py / t_bare,
    )
    t_world = t_py
    if "c" in worlds:
        t_world = median_time_s(steps_of(world), repeats) * us
        t_adv = median_time_s(advance_steps, repeats) * 1e6 / (steps // per_tick * per_tick)
        out.update(world_advance_us=t_adv, ratio_advance=t_adv / t_bare)
    out.update(world_step_us=t_world, ratio=t_world / t_bare, ratio_to_bare_with_io=t_world / t_io)
    return out


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k:28s} {v:.3f}" if isinstance(v, float) else f"{k:28s} {v}")
