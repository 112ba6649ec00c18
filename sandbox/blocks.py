"""The owners of the parameter blocks: importing this module registers every block.

Each block of :class:`sandbox.params.Params` is declared at the end of the module that reads
it, in a section of its own (``# -- parameter block ...``, with its own imports so that it stands
alone), and registered there (:func:`sandbox.params.register_block`; docs/architecture.md,
"Parameters: blocks beside their owners"). ``sandbox.params`` sits below
those modules and never imports them; the package root gives it a loader that imports this
module the first time a block is needed, so ``Params()`` always has every block. This module
imports the control layer, so it sits above it (with the tasks); only the root imports it.

===============  ===========================================
block            owner (where it is declared)
===============  ===========================================
``marble``       :mod:`sandbox.world.bodies`
``liquid``       :mod:`sandbox.world.bodies`
``coil``         :mod:`sandbox.magnetics.model`
``magnets``      :mod:`sandbox.magnetics.model`
``field_table``  :mod:`sandbox.magnetics.fieldtable`
``channel``      :mod:`sandbox.world.world`
``capillary``    :mod:`sandbox.world.bonds`
``needle``       :mod:`sandbox.world.needle`
``camera``       :mod:`sandbox.world.camera`
``control``      :mod:`sandbox.control.controller`
``observer``     :mod:`sandbox.control.observer`
``disturbance``  :mod:`sandbox.world.forces.disturbance`
``sim``          :mod:`sandbox.world.world`
``drag``         :mod:`sandbox.world.forces.drag_law`
``walls``        :mod:`sandbox.world.forces.walls`
``flow``         :mod:`sandbox.world.forces.flow`
``actuators``    :mod:`sandbox.world.actuators`
``placement``    :mod:`sandbox.magnetics.model`
===============  ===========================================

(``tests/test_params_blocks.py`` checks this table against the registry.)
"""

import sandbox.control.controller
import sandbox.control.observer
import sandbox.magnetics.fieldtable
import sandbox.magnetics.model
import sandbox.world.actuators
import sandbox.world.bodies
import sandbox.world.bonds
import sandbox.world.camera
import sandbox.world.forces.disturbance
import sandbox.world.forces.drag_law
import sandbox.world.forces.flow
import sandbox.world.forces.walls
import sandbox.world.needle
import sandbox.world.world  # noqa: F401
