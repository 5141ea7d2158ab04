"""Batch evaluation: the planner applied to many scenarios, results streamed to disk, a report at the end.

An application of :mod:`planner`, not part of it: imports point one way (``evaluation`` -> ``planner`` ->
{``primitives``, ``scenarios``}). :func:`evaluate` runs a batch on a local process pool or on Dask
(:mod:`evaluation.backends`); each scenario is one row of ``results.jsonl`` (:mod:`evaluation.store`), built
by :mod:`evaluation.work`; :mod:`evaluation.report` writes ``summary.md`` and ``results.csv`` (the plots are
:func:`pictures.write_batch_plots`).
"""

from primitives import FailsafeError

from .batch import (
    BatchConfig,
    BatchConfigError,
    BatchInputError,
    BatchResults,
    BatchRow,
    discover_paths,
    evaluate,
    load_rows,
    make_items,
)

__all__ = [
    "BatchConfig",
    "BatchConfigError",
    "BatchInputError",
    "BatchResults",
    "BatchRow",
    "FailsafeError",
    "discover_paths",
    "evaluate",
    "load_rows",
    "make_items",
]
