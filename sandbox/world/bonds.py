"""The bonds part of the world: two marbles that touch are joined by a pull-only
SlideJoint; the bond's filtered tension breaks it above the pair's pull-off (see
:mod:`sandbox.world.world`).

The pull-off (``capillary.pull_off_model``): ``contact`` is the pair's own Cheerios attraction
at contact, ``scale F(R1 + R2)`` (:func:`pull_off_n`), plus ``capillary.pull_off_n``; ``fixed``
is ``pull_off_n`` alone. While a bond holds, the pair's attraction is not applied (the bond
stands for it), so with ``contact`` a pair pulled apart harder than its attraction at contact
separates for good: the law only falls with distance.

The tension compared with the pull-off is the joint's impulse per step, low-pass filtered
with ``capillary.bond_filter_s`` (0.01 s: three steps, enough to reject the one-step jerk
of taking up the contact slack, and the bond breaks within about that time of its tension
crossing the pull-off; format 1 used 0.2 s, which let it break late and fast).
The detach event carries the pair's positions then
(``x_m``, ``y_m`` in m, ``vx_m_s`` in m/s: the two marbles in the order of ``ids``), where
and how fast the released marble starts.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import pymunk

from sandbox.world import engine_adapter
from sandbox.world.bodies import _Marble
from sandbox.world.capillary_law import cheerios_force_n
from sandbox.world.kernel import ffi as _kffi
from sandbox.world.units import (
    _FROM_E,
    _TO_E,
    IMPULSE_UNIT_N_S,
)

if TYPE_CHECKING:
    from sandbox.params import Params
    from sandbox.world.parts import BodiesView, EventSink


def pull_off_n(world: Any, a: _Marble, b: _Marble) -> float:
    """Tension in N above which the bond between marbles ``a`` and ``b`` of ``world`` (a
    :class:`~sandbox.world.world.World`) breaks: :meth:`Bonds.pull_off_n`."""
    return float(world.bonds.pull_off_n(a, b))


class Bonds:
    """The bonds between touching marbles.

    Parameters
    ----------
    params : Params
    capillary_length_m : float
        The water's capillary length (the Cheerios law of the pull-off), m.
    bodies : BodiesView
        The marbles (ids, shapes, bodies) and the space the joints live in.
    events : EventSink
        Where ``attach`` and ``detach`` go.
    on_change : callable
        Called after a bond was made or broken (the backend's view of the held pairs).
    """

    def __init__(
        self,
        params: Params,
        capillary_length_m: float,
        bodies: BodiesView,
        events: EventSink,
        on_change: Callable[[], None],
    ) -> None:
        self.params = params
        self.lc = capillary_length_m
        self.bodies = bodies
        self.events = events
        self.on_change = on_change
        self.joints: dict[tuple[int, int], pymunk.SlideJoint] = {}  # (id, id) ascending
        # each bond's filtered tension (N) in a cffi struct fm_bond (kernel.c), the one copy
        # the Python path and the kernel's step (fm_bond_filter) both filter
        self.slots: dict[tuple[int, int], Any] = {}
        self.pull_offs: dict[tuple[int, int], float] = {}  # each bond's pull-off, N
        # the held bonds as the kernel sees them (fm_bonds; the backend fills its array)
        self.c: Any = _kffi.new("fm_bonds *")
        self.c.unit = IMPULSE_UNIT_N_S
        self.touch: list[tuple[int, int]] = []  # contacts begun this step
        # told of each contact as it begins (the backend: its kernel run stops after the step)
        self.on_touch: Callable[[], None] | None = None

    def pull_off_n(self, a: _Marble, b: _Marble) -> float:
        """Tension in N above which the bond between marbles ``a`` and ``b`` breaks."""
        cp = self.params.capillary
        if cp.pull_off_model == "fixed":
            return cp.pull_off_n
        contact = cp.scale * cheerios_force_n(
            a.radius + b.radius,
            a.radius,
            b.radius,
            a.sigma,
            b.sigma,
            self.params.channel.surface_tension_n_m,
            self.lc,
        )
        return contact + cp.pull_off_n

    def on_begin(self, arb: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        """pymunk's callback when two marbles begin to touch."""
        a, b = arb.shapes
        by_shape = self.bodies.by_shape
        ma, mb = by_shape.get(a), by_shape.get(b)
        if ma is not None and mb is not None:
            self.touch.append((min(ma.id, mb.id), max(ma.id, mb.id)))
            if self.on_touch is not None:
                self.on_touch()

    @property
    def tension(self) -> dict[tuple[int, int], float]:
        """Each bond's filtered tension, N (read from its struct: a copy)."""
        return {k: c.tension for k, c in self.slots.items()}

    def after_step(self, dt: float, t_end: float, filtered: bool = False) -> None:
        """After the engine's step of ``dt`` (s) ending at ``t_end``: break, then make bonds.
        ``filtered``: the kernel's step filtered the tensions already (kernel.c,
        ``fm_bond_filter``): only the breaks are left."""
        if self.joints:
            self.check_detach(dt, t_end, filtered)
        if self.touch:
            self.attach(t_end)
            if self.joints:
                self._alpha(dt)  # the kernel's next step of dt can filter the new bond

    def _alpha(self, dt: float) -> float:
        """The filter's weight for a step of ``dt`` (s), also handed to the kernel with dt."""
        tau = self.params.capillary.bond_filter_s
        alpha = -math.expm1(-dt / tau) if tau > 0.0 else 1.0
        self.c.dt, self.c.alpha = dt, alpha
        return alpha

    def limit(self, key: tuple[int, int]) -> float:
        """The pull-off of bond ``key``, N (after a restore: the same formula, the same figure)."""
        limit = self.pull_offs.get(key)
        if limit is None:
            by_id = self.bodies.by_id
            limit = self.pull_offs[key] = self.pull_off_n(by_id[key[0]], by_id[key[1]])
        return limit

    def attach(self, t: float) -> None:
        """Join the pairs that began to touch (``capillary.attach``)."""
        if self.params.capillary.attach:
            by_id = self.bodies.by_id
            for key in self.touch:
                if key in self.joints:
                    continue
                a, b = by_id[key[0]], by_id[key[1]]
                d = a.radius + b.radius
                j = pymunk.SlideJoint(a.body, b.body, (0.0, 0.0), (0.0, 0.0), 0.0, d * _TO_E)
                j.collide_bodies = True
                self.bodies.space.add(j)
                self.joints[key] = j
                self.slots[key] = _kffi.new("fm_bond *")
                self.pull_offs[key] = self.pull_off_n(a, b)
                self.events.emit(t, "attach", {"ids": key})
                self.on_change()
        self.touch.clear()

    def check_detach(self, dt: float, t: float, filtered: bool = False) -> None:
        """Filter each bond's tension over the step ``dt`` (s); break those above pull-off.
        ``filtered``: the kernel did the filter (its C twin, ``fm_bond_filter``)."""
        alpha = self._alpha(dt)
        for key, j in list(self.joints.items()):
            c = self.slots[key]
            f = c.tension
            if not filtered:
                f += (j.impulse * IMPULSE_UNIT_N_S / dt - f) * alpha
                c.tension = f
            limit = self.limit(key)
            if f > limit:
                self.bodies.space.remove(j)
                del self.joints[key]
                del self.slots[key]
                self.pull_offs.pop(key, None)
                ba, bb = j.a, j.b  # the joint's bodies are those of ids[0], ids[1]
                data = {
                    "ids": key,
                    "force_n": f,
                    "pull_off_n": limit,
                    "x_m": [ba.position.x * _FROM_E, bb.position.x * _FROM_E],
                    "y_m": [ba.position.y * _FROM_E, bb.position.y * _FROM_E],
                    "vx_m_s": [ba.velocity.x * _FROM_E, bb.velocity.x * _FROM_E],
                }
                self.events.emit(t, "detach", data)
                self.on_change()

    def resize(self, m: _Marble) -> None:
        """Marble ``m`` changed size: its joints' length is the pair's new contact distance."""
        by_id = self.bodies.by_id
        for key, j in self.joints.items():
            if m.id in key:
                a, b = by_id[key[0]], by_id[key[1]]
                j.max = (a.radius + b.radius) * _TO_E

    def state(self) -> dict[str, Any]:
        """The held pairs (``attached``, sorted) and their tensions in N."""
        return {
            "attached": sorted(self.joints),
            "bond_tension_n": [self.slots[k].tension for k in sorted(self.joints)],
        }

    def snapshot(self) -> list[tuple[tuple[int, int], float, float, float | None]]:
        """Each bond as (pair, joint length in engine units, tension in N, the joint's
        accumulated impulse or None), in the order the space's solver takes the joints.

        The accumulated impulse (Chipmunk's ``jnAcc``, engine units) is the warm start the
        next step begins from: restored with it, a bonded pair goes on bit for bit. None
        where pymunk's internals cannot be read (``engine_adapter.slide_joint_acc``)."""
        if not self.joints:
            return []
        order = engine_adapter.constraint_order(self.bodies.space)
        if order is None:
            ks = sorted(self.joints)
        else:
            by_address = {engine_adapter.c_address(j): k for k, j in self.joints.items()}
            ks = [by_address[a] for a in order if a in by_address]
        return [(k, self.joints[k].max, self.slots[k].tension,
                 engine_adapter.slide_joint_acc(self.joints[k])) for k in ks]

    def restore(self, joints: list[tuple]) -> None:
        """Back to a :meth:`snapshot`: the bonds then, in the solver's order then, with
        their warm start, their pull-offs recomputed when next needed, no contact pending.
        (A snapshot's bond of 3 values, without the warm start, starts from none.)"""
        space, by_id = self.bodies.space, self.bodies.by_id
        for j in self.joints.values():
            space.remove(j)
        self.joints.clear()
        self.slots.clear()
        self.pull_offs.clear()
        for key, dmax, ten, *acc in joints:
            a, b = by_id[key[0]], by_id[key[1]]
            j = pymunk.SlideJoint(a.body, b.body, (0.0, 0.0), (0.0, 0.0), 0.0, dmax)
            space.add(j)
            if acc and acc[0] is not None:
                engine_adapter.set_slide_joint_acc(j, acc[0])
            self.joints[key] = j
            self.slots[key] = c = _kffi.new("fm_bond *")
            c.tension = ten
        self.touch.clear()


# -- parameter block capillary.* (see sandbox.blocks) ---------------------------------------------

from dataclasses import dataclass  # noqa: E402

from sandbox.params import Block, p, register_block  # noqa: E402


@register_block("capillary")
@dataclass(frozen=True)
class Capillary(Block):
    """Capillary attraction (Cheerios law) and attachment of touching marbles."""

    enabled: bool = p(True, "", "capillary attraction between floating marbles", "physics notes")
    scale: float = p(
        1.0,
        "1",
        "multiplier on the Cheerios law",
        "1: the law of Vella and Mahadevan (2005) with each marble's own radius, density and "
        "contact angle, unscaled (9.25 uN at contact for the default pair); no measured "
        "figure for powder-coated marbles is known that would scale it",
        0.0,
        10.0,
    )
    cutoff_m: float = p(
        0.04,
        "m",
        "range beyond which the attraction is dropped",
        "derived (issue 27 item 3): what the cut drops must move no floating marble 0.1 mm in a "
        "run. For the strongest default pair (two FMs) F(4 cm) = 2.9e-12 N (K1(14.7)), which "
        "moves the least-dragged marble (Stokes, beta 1, c = 2.8e-5 N s/m) at most "
        "F T / c = 0.06 mm in 600 s (0.01 mm in the carry's 110 s). Format <= 3: 0.016 (6 Lc), "
        "whose dropped 33 nN moved a marble 1.2 mm/s and set the carry's result "
        "(tests/world/test_world_capillary.py checks the bound for every scenario)",
        0.0,
        1.0,
        True,
    )
    attach: bool = p(True, "", "touching marbles stick until pulled apart", "issue 3")
    # issue 17 item 3: the bond stands for the attraction at contact, so the pull-off is it
    pull_off_model: str = p(
        "contact",
        "",
        "contact: a bond breaks when its tension exceeds the pair's own Cheerios attraction at "
        "contact (R1 + R2), plus pull_off_n; fixed: at pull_off_n alone",
        "contact: two touching floating marbles are held only by their menisci (Vella and "
        "Mahadevan 2005), so a pull above the attraction at contact separates them for good "
        "(the law falls with distance); fixed is the format-1 behaviour",
        choices=("contact", "fixed"),
    )
    pull_off_n: float = p(
        0.0,
        "N",
        "pull-apart force that breaks an attachment (fixed), or adhesion of the powder shells "
        "added to the attraction at contact (contact)",
        "0 in contact mode: no measured adhesion of PTFE-coated marbles beyond their menisci",
        0.0,
        1.0,
    )
    # issue 17 item 3: the bond breaks when its tension does, not 0.2 s later
    bond_filter_s: float = p(
        0.01,
        "s",
        "low-pass time constant of the bond tension compared with the pull-off (0: unfiltered)",
        "numerical: three 3.3 ms steps. It rejects the one-step jerk of taking up the contact "
        "slack (a step pull of 98 % of the pull-off does not break the bond; unfiltered, 90 % "
        "does and the pair snaps back), and the bond breaks within about 10 ms of its tension "
        "crossing the pull-off. Format 1 used the needle's 0.2 s, which broke the carry's "
        "bond 0.07 s late, at 4.8 times the pull-off (here 1.14) and 0.17 instead of 0.09 m/s",
        0.0,
        1.0,
    )
