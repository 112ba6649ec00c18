"""Every effect acting on the marbles: one module each, summed through one registry.

=================  =========================  ==============  ===============================
entry              module                     C twin          parameters
=================  =========================  ==============  ===============================
``magnetic``       :mod:`.magnetic`           ``fm_force``    ``marble.chi`` ..., field model
``pair_induced``   :mod:`.pair_induced`       ``fm_pairs``    ``sim.marble_interaction`` ...
``capillary``      :mod:`.capillary`          ``fm_capillary``  ``capillary.*``
``disturbance``    :mod:`.disturbance`        (Python)        ``disturbance.*``
``drag``           :mod:`.drag`               ``fm_pre``      ``marble.beta`` ...
=================  =========================  ==============  ===============================

A new effect from any package: an object with ``name`` and ``forces_n(ctx)`` passed to
:func:`register` (see ``docs/architecture.md``, "Add a force").
"""

from __future__ import annotations

from sandbox.world.forces import capillary, disturbance, drag, magnetic, pair_induced
from sandbox.world.forces.registry import (
    BuiltinForce,
    Force,
    ForceContext,
    all_forces,
    apply_plugins,
    context,
    plugins,
    register,
    registered,
    unregister,
)

# evaluation order of the built-in effects (the disturbance draws last: same generator
# sequence as before the registry)
BUILTIN: tuple[BuiltinForce, ...] = (
    magnetic.FORCE,
    pair_induced.FORCE,
    capillary.FORCE,
    disturbance.FORCE,
    drag.FORCE,
)

__all__ = [
    "BUILTIN",
    "BuiltinForce",
    "Force",
    "ForceContext",
    "all_forces",
    "apply_plugins",
    "context",
    "plugins",
    "register",
    "registered",
    "unregister",
]
