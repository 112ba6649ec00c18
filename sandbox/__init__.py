"""fm-sandbox: closed-loop control of ferrofluid marbles, simulated and on the rig.

Layers (each imports only from those above it in this list):
``sandbox.magnetics`` (fields, forces, actuation maps) -> ``sandbox.world`` (the pymunk plant)
-> ``sandbox.control`` (controllers, trajectories, loop runner, metrics) -> ``sandbox.tasks``
(scenarios) -> ``sandbox.cli``. ``hardware`` binds the same controllers to the real rig.
All public quantities are SI; the unit is in the name or the docstring.
"""

from sandbox import params as _params
from sandbox._version import __version__ as __version__


def _register_parameter_blocks() -> None:
    """Import every module that owns a parameter block, so each registers it (sandbox.params
    runs this the first time a block is needed: it cannot import its owners, above it)."""
    import sandbox.blocks  # noqa: F401


_params.add_block_loader(_register_parameter_blocks)


def run(what, **kw):
    """Run a scenario or a protocol from Python; its result in memory (see
    :func:`sandbox.notebook.run`: ``seed``, ``set``, ``out``, ``preset``)."""
    from sandbox.notebook import run as _run

    return _run(what, **kw)
