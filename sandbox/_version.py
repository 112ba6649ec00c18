"""The package's version, in a module of its own: every layer may read it (``params.json``
records it) without importing the package root, which sits above them all."""

__version__ = "0.1.0"
