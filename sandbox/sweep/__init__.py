"""Sweeps, Monte Carlo robustness and gain tuning, on local processes or a Dask cluster.

* :mod:`sandbox.sweep.spec`: ``--grid`` / ``--sample`` parsing and the run list;
* :mod:`sandbox.sweep.sweep`: one run per task, the ``results.csv`` table, plots;
* :mod:`sandbox.sweep.executors`: in-process, local process pool, Dask (lazily imported);
* :mod:`sandbox.sweep.robust`: plant perturbed, controller nominal (``sandbox robust``);
* :mod:`sandbox.sweep.tune`: controller gains by optimisation (``sandbox tune``);
* :mod:`sandbox.cli.sweep`: the ``sweep``, ``sweep-plot``, ``robust`` and ``tune`` commands.

Nothing here imports Dask, pyarrow or matplotlib at import time.
"""
