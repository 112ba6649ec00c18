"""System identification: fit the twin's plant parameters to recorded runs (``sandbox fit``).

:mod:`sandbox.sysid.replay` replays a log through the plant model, :mod:`sandbox.sysid.fit`
estimates parameters by segment-wise (multiple) shooting, :mod:`sandbox.cli.fit` is the
command line. The experiment that excites the plant is the scenario ``identify``
(:mod:`sandbox.tasks.identify`). Workflow: ``docs/calibration.md``.
"""
