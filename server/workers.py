"""The pool of worker processes that does all planning and sampling (never the event loop).

A :class:`WorkerPool` wraps a ``concurrent.futures.ProcessPoolExecutor`` (forkserver context where available,
else spawn; never fork: the server process runs threads).  :meth:`WorkerPool.run` awaits a task with a hard
wall-clock guard: when it does not answer in time the request fails with :class:`WorkerTimeout` (504) and the
pool is replaced, the old one retired in the background (its stuck process is terminated after a grace
period).  A crashed worker (:class:`BrokenProcessPool`) gives :class:`WorkerUnavailable` (503) and a new pool.
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from . import tasks

log = logging.getLogger("failsafe.server")

PRELOAD = ["numpy", "shapely", "scipy", "planner", "primitives", "scenarios", "server.tasks"]


class WorkerTimeout(Exception):
    """A task did not finish within its hard wall-clock guard."""


class WorkerUnavailable(Exception):
    """The pool is shut down or a worker died."""


def _context() -> multiprocessing.context.BaseContext:
    if "forkserver" in multiprocessing.get_all_start_methods():
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload(PRELOAD)
        return context
    return multiprocessing.get_context("spawn")


class WorkerPool:
    """``size`` worker processes; create with :meth:`start`, stop with :meth:`close`."""

    def __init__(self, size: int, *, retire_grace_s: float = 60.0) -> None:
        self.size = size
        self.retire_grace_s = retire_grace_s
        self._executor: ProcessPoolExecutor | None = None
        self._lock = threading.Lock()
        self.replaced = 0  # pools replaced after a timeout or a crash

    def _new_executor(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=self.size, mp_context=_context(), initializer=tasks.init_worker)

    async def start(self) -> WorkerPool:
        """Start the processes and wait until every one has warmed up."""
        self._executor = self._new_executor()
        loop = asyncio.get_running_loop()
        # One short task per worker so that all of them are started (and warm) before the first request.
        futures = [loop.run_in_executor(self._executor, tasks.warm_up, 0.2) for _ in range(self.size)]
        await asyncio.gather(*futures)
        return self

    @property
    def alive(self) -> bool:
        return self._executor is not None

    async def run(self, fn: Any, *args: Any, timeout_s: float, **kwargs: Any) -> Any:
        """Run ``fn(*args, **kwargs)`` in a worker; raise WorkerTimeout after ``timeout_s`` [s]."""
        executor = self._executor
        if executor is None:
            raise WorkerUnavailable("the worker pool is not running")
        try:
            future: Future = executor.submit(fn, *args, **kwargs)
        except (BrokenProcessPool, RuntimeError) as error:
            self._replace(executor, f"submit failed: {error}")
            raise WorkerUnavailable(f"the worker pool is unavailable ({error})") from None
        try:
            return await asyncio.wait_for(asyncio.wrap_future(future), timeout=max(0.0, timeout_s))
        except TimeoutError:
            if not future.cancel():  # it is running: that worker is stuck, retire its pool
                self._replace(executor, f"a task ran past its hard guard of {timeout_s:.3f} s")
            raise WorkerTimeout(f"no answer within {timeout_s * 1000:.0f} ms") from None
        except BrokenProcessPool as error:
            self._replace(executor, f"a worker died: {error}")
            raise WorkerUnavailable(f"a worker process died ({error}); the pool was restarted") from None

    def _replace(self, old: ProcessPoolExecutor, why: str) -> None:
        with self._lock:
            if self._executor is not old:
                return  # already replaced by a concurrent request
            self._executor = self._new_executor()
            self.replaced += 1
        log.warning("replacing the worker pool: %s", why)
        threading.Thread(target=self._retire, args=(old,), daemon=True, name="failsafe-retire-pool").start()

    def _retire(self, old: ProcessPoolExecutor) -> None:
        """Let the old pool's other tasks finish, then terminate whatever still runs."""
        processes = list(getattr(old, "_processes", {}).values())
        old.shutdown(wait=False, cancel_futures=True)
        deadline = time.monotonic() + self.retire_grace_s
        for process in processes:
            process.join(timeout=max(0.0, deadline - time.monotonic()))
        for process in processes:
            if process.is_alive():
                process.terminate()
        for process in processes:
            process.join(timeout=5.0)
            if process.is_alive():
                process.kill()

    async def close(self, grace_s: float = 5.0) -> None:
        """Stop the pool: cancel queued tasks, give running ones ``grace_s`` [s], then terminate."""
        executor, self._executor = self._executor, None
        if executor is None:
            return
        processes = list(getattr(executor, "_processes", {}).values())
        executor.shutdown(wait=False, cancel_futures=True)

        def join() -> None:
            deadline = time.monotonic() + grace_s
            for process in processes:
                process.join(timeout=max(0.0, deadline - time.monotonic()))
            for process in processes:
                if process.is_alive():
                    process.terminate()
                    process.join(timeout=2.0)

        await asyncio.get_running_loop().run_in_executor(None, join)
