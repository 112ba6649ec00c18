"""Controllers, trajectories, the plant interface, the loop runner and metrics."""
