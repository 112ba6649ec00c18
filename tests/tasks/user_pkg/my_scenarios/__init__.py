"""A user's own scenario package, outside the sandbox (for tests/tasks/test_registry.py)."""
