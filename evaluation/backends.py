"""Where batch work runs: a local process pool (default) or Dask distributed.

Both backends call the same work function (:func:`evaluation.work.run_item` unless a caller passes its own
module-level function) on the same :class:`~evaluation.work.WorkItem` objects and hand each row to
``on_row`` in the parent process as soon as it completes, in completion order.

Worker crashes (segfault, ``os._exit``, the OOM killer: the process dies and no row comes back):

- local: the workers are :mod:`planner.processes` workers, each given one scenario at a time, so the
  scenario whose worker died is known.  It runs again on a fresh worker (the other workers go on); a second
  crash makes it an error row (``WorkerCrashed``, ``attempts = 2``); a scenario that succeeds the second time
  keeps its row (``attempts = 2``).  Scenarios have no guard here (a plan keeps to its budget; the first plans
  of a fresh worker load the compiled kernels, which may take long).  Workers that cannot start (twice in a
  row), or that cannot load the work function (defined in a script's ``__main__`` that starts the batch
  without an ``if __name__ == "__main__":`` guard), raise :class:`WorkerStartupError`.
- dask: the scheduler reschedules a task whose worker died; with ``allowed-failures = 1`` the second death
  raises ``KilledWorker``, which becomes an error row.  For a LocalCluster started here, ``worker-saturation
  = 1.0`` keeps queued tasks on the scheduler so that only the running task is blamed for a death.  An
  existing cluster (``--scheduler``) keeps its own settings (Dask's default allows 3 failures).
"""

from __future__ import annotations

import logging
import os
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

from planner.processes import (
    TaskLoadError,
    Worker,
    WorkerCrashed,
    WorkerSpec,
    WorkerStartError,
    task_message,
    wait_any,
)
from primitives import import_extra

from .work import ERROR_STATUS, WorkItem, base_row, error_dict, run_item

Work = Callable[[WorkItem, Any], dict[str, Any]]
OnRow = Callable[[dict[str, Any]], None]

SPEC = WorkerSpec(preload=("evaluation", "planner", "scenarios", "primitives"))
MAX_ATTEMPTS = 2  # runs of a scenario whose worker dies before it becomes an error row


class SchedulerError(ConnectionError):
    """The Dask scheduler given by address cannot be reached."""


class WorkerStartupError(WorkerStartError):
    """Worker processes cannot start or cannot load the work: the batch cannot run at all."""


def crash_row(item: WorkItem, detail: str, attempts: int = MAX_ATTEMPTS) -> dict[str, Any]:
    """Return the error row of a scenario whose worker died."""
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


def run_local(
    items: Sequence[WorkItem],
    options: Any,
    *,
    workers: int,
    on_row: OnRow,
    work: Work = run_item,
) -> None:
    """Run ``work(item, options)`` for every item on ``workers`` processes, one item per worker at a time.

    Raises
    ------
    WorkerStartupError
        When workers cannot start or cannot load ``work`` (see the module docstring).
    """
    pool = _LocalPool(min(workers, len(items)))
    try:
        pool.run(deque(items), options, on_row=on_row, work=work)
    finally:
        pool.close()


class _LocalPool:
    """Workers that start, become idle, take one item, answer or die, and are replaced when they die."""

    def __init__(self, size: int) -> None:
        self.starting: dict[Worker, float] = {}  # worker -> time.monotonic() by which it must be ready
        self.idle: list[Worker] = []
        self.busy: dict[Worker, WorkItem] = {}
        self.start_failures = 0  # in a row
        for _ in range(size):
            self._add()

    def _add(self) -> None:
        self.starting[Worker(SPEC)] = time.monotonic() + SPEC.start_timeout_s

    def run(self, pending: deque, options: Any, *, on_row: OnRow, work: Work) -> None:
        crashes: dict[int, int] = {}  # item.index -> times its worker died
        while pending or self.busy:
            while self.idle and pending:
                item = pending.popleft()
                try:
                    message = task_message(work, (item, options))
                except Exception as error:  # noqa: BLE001 - e.g. an item that cannot be pickled; the batch goes on
                    on_row(_exception_row(item, error))
                    continue
                worker = self.idle.pop()
                try:
                    worker.send(message)
                except WorkerCrashed:  # died while idle: nobody's fault, the item waits for another worker
                    pending.appendleft(item)
                    self._replace(worker)
                    continue
                self.busy[worker] = item
            if not self.busy and not self.starting:
                break  # nothing in flight and nothing pending (or an item could not be sent)
            timeout = max(0.0, min(self.starting.values()) - time.monotonic()) if self.starting else None
            for worker in wait_any([*self.starting, *self.busy], timeout):
                if worker in self.starting:
                    self._accept(worker)
                    continue
                item = self.busy.pop(worker)
                try:
                    row = worker.receive()
                except WorkerCrashed as crash:
                    self._replace(worker)
                    crashes[item.index] = crashes.get(item.index, 0) + 1
                    if crashes[item.index] >= MAX_ATTEMPTS:
                        on_row(crash_row(item, f"it died on each of {MAX_ATTEMPTS} runs; last: {crash}"))
                    else:
                        pending.appendleft(item)  # once more, on the next free worker
                    continue
                except TaskLoadError as error:
                    raise WorkerStartupError(
                        f"the worker processes cannot load the work: {error} (check that a script using the batch "
                        "API has an `if __name__ == '__main__':` guard)"
                    ) from None
                except Exception as error:  # noqa: BLE001 - e.g. a row that cannot be pickled
                    row = _exception_row(item, error)
                if item.index in crashes:
                    row["attempts"] = crashes[item.index] + 1
                self.idle.append(worker)
                on_row(row)
            now = time.monotonic()
            for worker in [w for w, deadline in self.starting.items() if deadline <= now]:
                worker.kill()
                self._start_failed(worker, f"it did not start within {SPEC.start_timeout_s:.0f} s")

    def _accept(self, worker: Worker) -> None:
        del self.starting[worker]
        try:
            worker.accept_ready()
        except WorkerStartError as error:
            self._start_failed(worker, str(error))
            return
        self.start_failures = 0
        self.idle.append(worker)

    def _start_failed(self, worker: Worker, why: str) -> None:
        self.starting.pop(worker, None)
        worker.kill(reap_s=5.0)
        self.start_failures += 1
        if self.start_failures >= 2:
            raise WorkerStartupError(f"the worker processes cannot start: {why}")
        self._add()

    def _replace(self, worker: Worker) -> None:
        worker.kill(reap_s=5.0)
        self._add()

    def close(self) -> None:
        workers = [*self.starting, *self.idle, *self.busy]
        for worker in workers:  # ask all, then wait: they stop in parallel
            worker.stop()
        for worker in workers:
            worker.close(grace_s=5.0 if worker not in self.busy else 0.0)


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
    dask = import_extra("dask", "dask", "the Dask backend")
    import_extra("distributed", "dask", "the Dask backend")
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
