"""Where batch work runs: a local process pool (default) or Dask distributed.

Both backends call the same work function (:func:`evaluation.work.run_item` unless a caller passes its own
module-level function) on the same :class:`~evaluation.work.WorkItem` objects and hand each row to
``on_row`` in the parent process as soon as it completes, in completion order.

Worker crashes (segfault, ``os._exit``, the OOM killer: the process dies and no row comes back):

- local: the pool breaks (``BrokenProcessPool``); rows that did complete are kept.  Workers flag each item
  as started in a shared array, so the in-flight items split into *suspects* (started, unfinished: they were
  running when a worker died) and items that never started (queued again, no blame).  Each suspect runs again
  alone in a one-worker pool, so a second crash is its own: it becomes an error row (``WorkerCrashed``,
  ``attempts = 2``); a suspect that succeeds keeps its row (``attempts = 2``).  Then a new pool finishes the
  rest.  A pool that breaks twice in a row before any item started (workers die at start-up, e.g. a script
  without the ``if __name__ == "__main__":`` guard) raises :class:`WorkerStartupError` instead.
- dask: the scheduler reschedules a task whose worker died; with ``allowed-failures = 1`` the second death
  raises ``KilledWorker``, which becomes an error row.  For a LocalCluster started here, ``worker-saturation
  = 1.0`` keeps queued tasks on the scheduler so that only the running task is blamed for a death.  An
  existing cluster (``--scheduler``) keeps its own settings (Dask's default allows 3 failures).
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import threading
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from multiprocessing.connection import wait as wait_for_handles
from typing import Any

from .work import ERROR_STATUS, WorkItem, base_row, error_dict, run_item

Work = Callable[[WorkItem, Any], dict[str, Any]]
OnRow = Callable[[dict[str, Any]], None]

_PRELOAD = [
    "evaluation",
    "planner",
    "scenarios",
    "primitives",
]  # imported once in the forkserver, inherited by every worker


class WorkerCrashed(RuntimeError):
    """The worker process died while running a scenario (twice)."""


class SchedulerError(ConnectionError):
    """The Dask scheduler given by address cannot be reached."""


class WorkerStartupError(RuntimeError):
    """Worker processes die before running any scenario: the batch cannot run at all."""


_STARTED = None  # in a worker: the shared array of started flags, one per item index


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


def _init_worker(started=None) -> None:
    # Ctrl-C goes to the whole process group; the parent decides, workers finish their scenario quietly.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    global _STARTED
    _STARTED = started
    # A worker blocks on its task queue, whose pipe it holds both ends of: without this it would outlive a
    # parent killed with SIGKILL.  The parent's sentinel becomes ready when the parent dies.
    parent = multiprocessing.parent_process()
    if parent is not None:
        threading.Thread(
            target=_exit_with_parent, args=(parent.sentinel,), daemon=True, name="failsafe-parent-watch"
        ).start()


def _exit_with_parent(sentinel) -> None:
    wait_for_handles([sentinel])
    os._exit(1)


def _call(work: Work, item: WorkItem, options: Any) -> dict[str, Any]:
    """In the worker: flag ``item`` as started, then run it."""
    if _STARTED is not None:
        _STARTED[item.index] = 1
    return work(item, options)


def run_local(
    items: Sequence[WorkItem],
    options: Any,
    *,
    workers: int,
    on_row: OnRow,
    work: Work = run_item,
    start_method: str | None = None,
) -> None:
    """Run ``work(item, options)`` for every item on a pool of ``workers`` processes; see the module doc."""
    context = pool_context(start_method)
    started = context.Array("b", max(item.index for item in items) + 1, lock=False)
    pending = deque(items)
    idle_breaks = 0
    while pending:
        suspects = _run_pool(
            pending, options, workers=workers, on_row=on_row, work=work, context=context, started=started
        )
        if suspects is None:
            continue
        blamed = [item for item in suspects if started[item.index]]
        unstarted = [item for item in suspects if not started[item.index]]
        pending.extendleft(reversed(unstarted))
        idle_breaks = 0 if blamed else idle_breaks + 1
        if idle_breaks >= 2:
            raise WorkerStartupError(
                "the worker processes die before running any scenario (check that a script "
                "using the batch API has an `if __name__ == '__main__':` guard)"
            )
        if blamed:
            _run_isolated(blamed, options, on_row=on_row, work=work, context=context, started=started)


def _run_pool(pending: deque, options, *, workers, on_row, work, context, started) -> list[WorkItem] | None:
    """Run items from ``pending`` until it is empty (return None) or the pool breaks (return the in-flight)."""
    window = 2 * workers  # in flight: enough to keep every worker busy
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_worker, initargs=(started,))
    in_flight: dict[Future, WorkItem] = {}
    try:
        while pending or in_flight:
            while pending and len(in_flight) < window:
                item = pending.popleft()
                try:
                    in_flight[pool.submit(_call, work, item, options)] = item
                except BrokenProcessPool:
                    pending.appendleft(item)
                    break
            if not in_flight:
                return []  # the pool broke before taking any item
            done, _ = wait(in_flight, return_when=FIRST_COMPLETED)
            if any(isinstance(f.exception(), BrokenProcessPool) for f in done):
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
        return None
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _run_isolated(suspects: list[WorkItem], options, *, on_row, work, context, started) -> None:
    """Run each suspect alone, so that a crash is attributable; a second crash makes its error row."""
    pool = None
    try:
        for item in suspects:
            if pool is None:
                pool = ProcessPoolExecutor(
                    max_workers=1, mp_context=context, initializer=_init_worker, initargs=(started,)
                )
            future = pool.submit(_call, work, item, options)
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


def run_dask(
    items: Sequence[WorkItem],
    options: Any,
    *,
    workers: int,
    scheduler: str | None,
    on_row: OnRow,
    work: Work = run_item,
) -> int:
    """Run ``work(item, options)`` for every item on Dask; return the number of worker threads used.

    ``scheduler`` None starts a LocalCluster of ``workers`` processes with one thread each for the run; an
    address (``tcp://HOST:PORT``) connects to an existing cluster, whose workers must be able to import this
    project and read the scenario paths (same file system).
    """
    import dask
    from dask.distributed import Client, LocalCluster, as_completed
    from distributed import KilledWorker

    cluster = None
    settings = {"distributed.scheduler.allowed-failures": 1, "distributed.scheduler.worker-saturation": 1.0}
    with dask.config.set(settings):
        if scheduler is None:
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            client = Client(cluster)
        else:
            try:
                client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError) as error:
                raise SchedulerError(f"cannot reach the Dask scheduler at {scheduler}: {error}") from None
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
