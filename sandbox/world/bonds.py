"""Bonds: two marbles that touch are joined by a pull-only SlideJoint; the bond's
filtered tension breaks it above ``capillary.pull_off_n`` (see :mod:`sandbox.world.world`).
"""

from __future__ import annotations

import math
from typing import Any

import pymunk

from sandbox.world.bodies import Event
from sandbox.world.state import WorldState
from sandbox.world.units import (
    _TO_E,
    FORCE_FILTER_TAU_S,
    IMPULSE_UNIT_N_S,
)


class BondsMixin(WorldState):
    """Bonds of :class:`sandbox.world.world.World`."""

    def _on_marble_begin(self, arb: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        a, b = arb.shapes
        ma, mb = self._by_shape.get(a), self._by_shape.get(b)
        if ma is not None and mb is not None:
            self._touch.append((min(ma.id, mb.id), max(ma.id, mb.id)))

    def _attach(self, t: float) -> None:
        if self.params.capillary.attach:
            for key in self._touch:
                if key in self._joints:
                    continue
                a, b = self._by_id[key[0]], self._by_id[key[1]]
                d = a.radius + b.radius
                j = pymunk.SlideJoint(a.body, b.body, (0.0, 0.0), (0.0, 0.0), 0.0, d * _TO_E)
                j.collide_bodies = True
                self._space.add(j)
                self._joints[key] = j
                self._tension[key] = 0.0
                self.events.append(Event(t, "attach", {"ids": key}))
                self._kernel_bonds()
        self._touch.clear()

    def _check_detach(self, dt: float, t: float) -> None:
        alpha = -math.expm1(-dt / FORCE_FILTER_TAU_S)
        for key, j in list(self._joints.items()):
            f = self._tension[key]
            f += (j.impulse * IMPULSE_UNIT_N_S / dt - f) * alpha
            self._tension[key] = f
            if f > self._pull_off:
                self._space.remove(j)
                del self._joints[key]
                del self._tension[key]
                self.events.append(Event(t, "detach", {"ids": key, "force_n": f}))
                self._kernel_bonds()
