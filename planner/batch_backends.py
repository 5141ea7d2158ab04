"""Where batch work runs: a local process pool (default) or Dask distributed.

Both backends call the same work function (:func:`planner.batch_work.run_item` unless a caller passes its own
module-level function) on the same :class:`~planner.batch_work.WorkItem` objects and hand each row to
``on_row`` in the parent process as soon as it completes, in completion order.

Worker crashes (segfault, ``os._exit``, the OOM killer: the process dies and no row comes back):

- local: the pool breaks (``BrokenProcessPool``); rows that did complete are kept, and the items that were in
  flight are *suspects*.  Each suspect runs again alone in a one-worker pool, so a second crash is its own: it
  becomes an error row (``WorkerCrashed``, ``attempts = 2``); a suspect that succeeds keeps its row.  Then a new
  pool finishes the rest.
- dask: the scheduler reschedules a task whose worker died; with ``allowed-failures = 1`` (set for a
  LocalCluster started here; an existing cluster keeps its own setting) the second death raises
  ``KilledWorker``, which becomes an error row.  Dask counts every task that was on the dying worker, so an
  innocent task queued behind a crasher twice could be reported too (rare; it is marked ``WorkerCrashed``).
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from .batch_work import ERROR_STATUS, WorkItem, base_row, error_dict, run_item

Work = Callable[[WorkItem, Any], dict[str, Any]]
OnRow = Callable[[dict[str, Any]], None]

_PRELOAD = ["planner", "scenarios", "primitives"]  # imported once in the forkserver, inherited by every worker


class WorkerCrashed(RuntimeError):
    """The worker process died while running a scenario (twice)."""


def crash_row(item: WorkItem, detail: str, attempts: int = 2) -> dict[str, Any]:
    """The error row of a scenario whose worker died."""
    row = base_row(item)
    row["status"] = ERROR_STATUS
    row["attempts"] = attempts
    error = WorkerCrashed(f"the worker process died while running this scenario ({detail})")
    row["error"] = {"type": "WorkerCrashed", "message": str(error), "stage": "worker", "traceback": ""}
    return row


def _exception_row(item: WorkItem, error: BaseException) -> dict[str, Any]:
    row = base_row(item)
    row["status"] = ERROR_STATUS
    row["error"] = error_dict(error, "dispatch")
    return row


def pool_context(start_method: str | None = None):
    """A multiprocessing context for worker pools: forkserver (with the planner preloaded) where available,
    else spawn.  Never plain fork: the parent may hold threads (Dask, rich) and locks."""
    if start_method is None:
        start_method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
    if start_method not in ("forkserver", "spawn"):
        raise ValueError(f"start_method must be 'forkserver' or 'spawn', got {start_method!r}")
    context = multiprocessing.get_context(start_method)
    if start_method == "forkserver":
        context.set_forkserver_preload(_PRELOAD)
    return context


def _init_worker() -> None:
    # Ctrl-C goes to the whole process group; the parent decides, workers finish their scenario quietly.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def run_local(items: Sequence[WorkItem], options: Any, *, workers: int, on_row: OnRow, work: Work = run_item,
              start_method: str | None = None) -> None:
    """Run ``work(item, options)`` for every item on a pool of ``workers`` processes; see the module doc."""
    context = pool_context(start_method)
    pending = deque(items)
    while pending:
        suspects = _run_pool(pending, options, workers=workers, on_row=on_row, work=work, context=context)
        if suspects:
            _run_isolated(suspects, options, on_row=on_row, work=work, context=context)


def _run_pool(pending: deque, options, *, workers, on_row, work, context) -> list[WorkItem]:
    """Run items from ``pending`` until it is empty (return []) or the pool breaks (return the suspects)."""
    window = 2 * workers  # in flight: enough to keep every worker busy, few suspects when one dies
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_worker)
    in_flight: dict[Future, WorkItem] = {}
    try:
        while pending or in_flight:
            while pending and len(in_flight) < window:
                item = pending.popleft()
                try:
                    in_flight[pool.submit(work, item, options)] = item
                except BrokenProcessPool:
                    pending.appendleft(item)
                    break
            if not in_flight:
                return []  # pragma: no cover - submit failed on a fresh pool; the caller retries
            done, _ = wait(in_flight, return_when=FIRST_COMPLETED)
            broken = any(isinstance(f.exception(), BrokenProcessPool) for f in done)
            if broken:
                wait(in_flight)  # a broken pool fails every outstanding future at once
                done = set(in_flight)
            suspects = []
            for future in sorted(done, key=lambda f: in_flight[f].index):
                item = in_flight.pop(future)
                error = future.exception()
                if isinstance(error, BrokenProcessPool):
                    suspects.append(item)
                elif error is not None:  # e.g. an item or row that cannot be pickled
                    on_row(_exception_row(item, error))
                else:
                    on_row(future.result())
            if suspects:
                return suspects
        return []
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _run_isolated(suspects: list[WorkItem], options, *, on_row, work, context) -> None:
    """Run each suspect alone, so that a crash is attributable; a second crash makes its error row."""
    pool = None
    try:
        for item in suspects:
            if pool is None:
                pool = ProcessPoolExecutor(max_workers=1, mp_context=context, initializer=_init_worker)
            future = pool.submit(work, item, options)
            error = future.exception()
            if isinstance(error, BrokenProcessPool):
                on_row(crash_row(item, "crashed twice: once in the pool, once running alone"))
                pool.shutdown(wait=True)
                pool = None
            elif error is not None:
                on_row(_exception_row(item, error))
            else:
                row = future.result()
                row["attempts"] = 2
                on_row(row)
    finally:
        if pool is not None:
            pool.shutdown(wait=True)


def run_dask(items: Sequence[WorkItem], options: Any, *, workers: int, scheduler: str | None, on_row: OnRow,
             work: Work = run_item) -> int:
    """Run ``work(item, options)`` for every item on Dask; return the number of worker threads used.

    ``scheduler`` None starts a LocalCluster of ``workers`` processes with one thread each for the run; an
    address (``tcp://HOST:PORT``) connects to an existing cluster, whose workers must be able to import this
    project and read the scenario paths (same file system).
    """
    import dask
    from dask.distributed import Client, LocalCluster, as_completed
    from distributed import KilledWorker

    cluster = None
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        if scheduler is None:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=logging.ERROR)
            client = Client(cluster)
        else:
            client = Client(scheduler, timeout="20s")
    try:
        threads = sum(client.nthreads().values())
        if threads == 0:
            client.wait_for_workers(1, timeout=60)
            threads = sum(client.nthreads().values())
        window = max(16, 8 * threads)
        queue = deque(items)
        by_key: dict[str, WorkItem] = {}
        token = os.urandom(4).hex()
        completed = as_completed()

        def submit_one() -> None:
            item = queue.popleft()
            future = client.submit(work, item, options, key=f"failsafe-batch-{token}-{item.index}", pure=False)
            by_key[future.key] = item
            completed.add(future)

        for _ in range(min(window, len(queue))):
            submit_one()
        for future in completed:
            item = by_key.pop(future.key)
            try:
                row = future.result()
            except KilledWorker:
                row = crash_row(item, "dask: KilledWorker, the task's worker died twice")
            except Exception as error:  # noqa: BLE001 - e.g. an unpicklable item; the batch goes on
                row = _exception_row(item, error)
            future.release()
            on_row(row)
            if queue:
                submit_one()
        return threads
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
