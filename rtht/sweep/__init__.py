"""Parameter sweeps: ``rtht sweep SWEEP.yaml`` runs one scenario (or several: the cases) many
times over a grid or a Monte Carlo of its fields, in parallel, and writes one row per run.

A sweep file (docs/sweep.md) names its random variables and grid axes (``parameters``),
optional named expressions of them (``derived``), and which scenario fields they set (``set``:
dotted paths, list indices as numbers, each an expression of the parameters and of ``base``,
the field's own value in the scenario). Expressions are evaluated by a small evaluator of
Python's ``ast`` (numbers, names, + - * / **, unary -, sqrt exp log abs min max), never by
``eval``. Every run's scenario is validated as a scenario file is.

Runs are reproducible by seed: draw ``d`` of case ``i`` takes its numbers from
``SeedSequence(seed, spawn_key=(i, d))`` (numpy's spawning tree), so a run's inputs depend on
neither the worker count nor the order the runs finish in. At a grid point the draws are the
same as at every other point of the same case (common random numbers: grid points compare on
the same plants).

A run is :func:`run_task`: the scenario through :func:`rtht.runner.run_fast` to a log (kept
under ``keep_logs`` or deleted), the replay's metrics flattened to dotted names, the peak
actuator force, and whether it ran to the end without a trip (``stable``). It never raises: an
error is the row's ``error`` text. The runs go to a local process pool, or to a Dask
distributed scheduler (``scheduler=ADDRESS``), the same function pickled.

The package, one module per seam: :mod:`~rtht.sweep.expr` (the expression evaluator),
:mod:`~rtht.sweep.spec` (the sweep file, field paths, :func:`~rtht.sweep.spec.plan`),
:mod:`~rtht.sweep.task` (one run), :mod:`~rtht.sweep.pool` (the worker pool and Dask),
:mod:`~rtht.sweep.rows` (CSV, Parquet, the summary) and :mod:`~rtht.sweep.run`
(:func:`~rtht.sweep.run.run_sweep` and ``rtht sweep``'s :func:`~rtht.sweep.run.cli`).
"""
