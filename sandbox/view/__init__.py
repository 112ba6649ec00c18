"""The browser viewer: replay a run directory, watch a run live, stop it from the page.

* :mod:`sandbox.view.rundir` reads a run directory (``params.json``, ``log.csv``,
  ``metrics.json``) into plot series, events and pool frames re-rendered from the log with
  :func:`sandbox.world.render.render`. No optional dependency.
* :mod:`sandbox.view.live` is the run's side of ``--live``: a feed the loop pushes rows and
  frames into without ever waiting (frames are dropped for the viewer, never for the
  controller), pacing for ``--pace``, and the Stop request (the same SIGINT as Ctrl-C).
  No optional dependency.
* :mod:`sandbox.view.server` serves the page (aiohttp, the ``[view]`` extra) from a thread.
* :mod:`sandbox.cli.view` is ``sandbox view`` and the ``--live``/``--pace`` options.

See ``docs/viewer.md``.
"""

from __future__ import annotations

from sandbox.errors import ConfigError

EXTRA_HINT = "pip install 'fm-sandbox[view]'"


def require_server() -> None:
    """Raise :class:`ConfigError` (one line, exit 2) when the ``[view]`` extra is missing."""
    try:
        import aiohttp  # noqa: F401
    except ImportError:
        raise ConfigError(f"the viewer needs the [view] extra (aiohttp): {EXTRA_HINT}") from None
