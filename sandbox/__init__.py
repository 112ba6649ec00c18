"""fm-sandbox: closed-loop control of ferrofluid marbles, simulated and on the rig.

Layers (each imports only from those above it in this list):
``sandbox.magnetics`` (fields, forces, actuation maps) -> ``sandbox.world`` (the pymunk plant)
-> ``sandbox.control`` (controllers, trajectories, loop runner, metrics) -> ``sandbox.tasks``
(scenarios) -> ``sandbox.cli``. ``hardware`` binds the same controllers to the real rig.
All public quantities are SI; the unit is in the name or the docstring.
"""

__version__ = "0.1.0"


def run(what, **kw):
    """Run a scenario or a protocol from Python; its result in memory (see
    :func:`sandbox.notebook.run`: ``seed``, ``set``, ``out``, ``preset``)."""
    from sandbox.notebook import run as _run

    return _run(what, **kw)
