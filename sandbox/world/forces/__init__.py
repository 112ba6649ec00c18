"""Every effect acting on the marbles: one module each, summed through one registry.

=================  =========================  ==============  ===============================
entry              module                     C twin          parameters
=================  =========================  ==============  ===============================
``magnetic``       :mod:`.magnetic`           ``fm_force``    ``marble.chi`` ..., field model
``pair_induced``   :mod:`.pair_induced`       ``fm_pairs``    ``sim.marble_interaction`` ...
``capillary``      :mod:`.capillary`          ``fm_capillary``  ``capillary.*``
``disturbance``    :mod:`.disturbance`        (Python)        ``disturbance.*``
``drag_law``       :mod:`.drag_law`           (Python)        ``drag.law``
``walls``          :mod:`.walls`              (Python)        ``walls.*``
``flow``           :mod:`.flow`               (Python)        ``flow.*``
``drag``           :mod:`.drag`               ``fm_pre``      ``marble.beta`` ...
=================  =========================  ==============  ===============================

Every entry implements one interface, :class:`Force`: ``name`` and ``forces_n(ctx)``, a
function of one declared context (:class:`ForceContext`, SI units, a leading members axis)
returning ``(members, n, 2)`` values, with an optional ``reference(ctx)``, ``compiled(ctx)``,
``parity_world(kernel)`` and ``per_member`` (the built-ins are per member). A new effect from
any package: an object with ``name`` and ``forces_n(ctx)``, chosen in the config
(``[forces.NAME] impl = "pkg.mod:Class"``), with ``--force NAME=pkg.mod:Class``, through the
entry-point group ``fm_sandbox.forces`` or :func:`register` (see ``docs/architecture.md``,
"Add a force").
"""

from __future__ import annotations

from sandbox.world.forces import (
    capillary,
    disturbance,
    drag,
    drag_law,
    flow,
    magnetic,
    pair_induced,
    walls,
)
from sandbox.world.forces.registry import (
    ENTRY_POINT_GROUP,
    BuiltinForce,
    EffectState,
    Force,
    ForceContext,
    ForceError,
    PerMemberError,
    all_forces,
    batch_context,
    configured,
    context,
    evaluate,
    installed,
    plugins,
    register,
    registered,
    resolve_config,
    set_builtin,
    unregister,
    with_cli_forces,
)

# evaluation order of the built-in effects (the disturbance draws last: same generator
# sequence as before the registry)
BUILTIN: tuple[BuiltinForce, ...] = (
    magnetic.FORCE,
    pair_induced.FORCE,
    capillary.FORCE,
    disturbance.FORCE,
    # rig-like effects (issue 17): Python only, off by default (after the disturbance: its
    # draws keep their place in the generator's sequence)
    drag_law.FORCE,
    walls.FORCE,
    flow.FORCE,
    drag.FORCE,
)
set_builtin(BUILTIN)

__all__ = [
    "BUILTIN",
    "ENTRY_POINT_GROUP",
    "BuiltinForce",
    "Force",
    "ForceContext",
    "EffectState",
    "ForceError",
    "PerMemberError",
    "all_forces",
    "batch_context",
    "configured",
    "context",
    "evaluate",
    "installed",
    "plugins",
    "register",
    "registered",
    "resolve_config",
    "unregister",
    "with_cli_forces",
]
