"""The pool of worker processes that does all planning and sampling (never the event loop).

A :class:`WorkerPool` runs ``size`` processes (forkserver context where available, else spawn; never fork: the
server process runs threads), each with its own duplex pipe to the event loop.  The loop sends a task (pickled
``(fn, args, kwargs)``) to an idle worker itself and is woken by the pipe's file descriptor when the answer is
there (``loop.add_reader``): no helper threads, so a request costs the server process two small pipe writes and
reads and no thread hand-offs (``concurrent.futures.ProcessPoolExecutor`` passed each task through two threads
of its own, which cost ~0.8 ms of server CPU and GIL contention per request on 2 cores).  Tasks wait for an idle
worker in arrival order.

:meth:`WorkerPool.run` awaits a task with a hard wall-clock guard: when it does not answer in time the request
fails with :class:`WorkerTimeout` (504); a task still queued is dropped, one that runs has its worker
terminated and replaced (the other workers go on).  A crashed worker gives :class:`WorkerUnavailable` (503)
and is replaced.  :attr:`WorkerPool.replaced` counts the replacements.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import multiprocessing
import os
import pickle
import time
from multiprocessing.connection import Connection
from typing import Any

from . import tasks

log = logging.getLogger("failsafe.server")

PRELOAD = ["numpy", "shapely", "scipy", "planner", "primitives", "scenarios", "server.tasks"]
START_TIMEOUT_S = 120.0  # [s] a new worker must have warmed up by then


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


def _worker_main(connection: Connection) -> None:
    """A worker process: warm up, then answer ``(fn, args, kwargs)`` messages with ``(ok, value)`` until None."""
    tasks.init_worker()
    connection.send_bytes(pickle.dumps((True, os.getpid()), protocol=pickle.HIGHEST_PROTOCOL))
    while True:
        try:
            message = connection.recv_bytes()
        except (EOFError, OSError):
            return
        work = pickle.loads(message)
        if work is None:
            return
        fn, args, kwargs = work
        try:
            answer = (True, fn(*args, **kwargs))
        except BaseException as error:  # noqa: BLE001 - handed to the awaiting request (a bug: logged there)
            answer = (False, error)
        try:
            data = pickle.dumps(answer, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as error:  # noqa: BLE001 - an unpicklable result or exception
            data = pickle.dumps((False, RuntimeError(f"unpicklable task result: {error!r}")))
        try:
            connection.send_bytes(data)
        except (BrokenPipeError, OSError):
            return


class _Worker:
    """One process, its end of the pipe and the future of the task it runs (None when idle)."""

    def __init__(self, process: multiprocessing.process.BaseProcess, connection: Connection) -> None:
        self.process = process
        self.connection = connection
        self.future: asyncio.Future | None = None
        self.ready = False


class WorkerPool:
    """``size`` worker processes; create with :meth:`start`, stop with :meth:`close`."""

    def __init__(self, size: int, *, retire_grace_s: float = 60.0) -> None:
        self.size = size
        self.retire_grace_s = retire_grace_s  # kept for the callers; a stuck worker is terminated at once
        self.replaced = 0  # workers replaced after a timeout or a crash
        self._context = _context()
        self._workers: list[_Worker] = []
        self._idle: collections.deque[_Worker] = collections.deque()
        self._waiting: collections.deque[tuple[asyncio.Future, bytes]] = collections.deque()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._running = False
        self._spawning: set[asyncio.Task] = set()

    # ------------------------------------------------------------------------------------------- lifecycle

    async def start(self) -> WorkerPool:
        """Start the processes and wait until every one has warmed up."""
        self._loop = asyncio.get_running_loop()
        self._running = True
        starting = [self._spawn() for _ in range(self.size)]
        await asyncio.gather(*starting)
        return self

    async def _spawn(self) -> None:
        assert self._loop is not None
        parent, child = self._context.Pipe(duplex=True)
        # not a daemon (a task may start processes: the OMPL backend does); a worker whose pipe closes exits
        process = self._context.Process(target=_worker_main, args=(child,), name="failsafe-worker")
        await self._loop.run_in_executor(None, process.start)  # forkserver start: off the loop (~10-50 ms)
        child.close()
        worker = _Worker(process, parent)
        self._workers.append(worker)
        ready: asyncio.Future = self._loop.create_future()
        worker.future = ready
        self._loop.add_reader(parent.fileno(), self._on_readable, worker)
        try:
            await asyncio.wait_for(ready, timeout=START_TIMEOUT_S)
        except (TimeoutError, WorkerUnavailable):
            self._discard(worker)
            raise WorkerUnavailable("a worker process did not start") from None
        worker.ready = True
        self._release(worker)

    @property
    def alive(self) -> bool:
        return self._running

    async def close(self, grace_s: float = 5.0) -> None:
        """Stop the pool: fail queued tasks, give running ones ``grace_s`` [s], then terminate."""
        if not self._running:
            return
        self._running = False
        while self._waiting:
            future, _ = self._waiting.popleft()
            if not future.done():
                future.set_exception(WorkerUnavailable("the worker pool was shut down"))
        workers, self._workers = self._workers, []
        self._idle.clear()
        for worker in workers:
            self._stop_reading(worker)
            try:
                worker.connection.send_bytes(pickle.dumps(None))
            except OSError:
                pass

        def join() -> None:
            deadline = time.monotonic() + grace_s
            for worker in workers:
                worker.process.join(timeout=max(0.0, deadline - time.monotonic()))
            for worker in workers:
                if worker.process.is_alive():
                    worker.process.terminate()
                    worker.process.join(timeout=2.0)
                if worker.process.is_alive():
                    worker.process.kill()
                    worker.process.join(timeout=2.0)
                worker.connection.close()

        await asyncio.get_running_loop().run_in_executor(None, join)
        for worker in workers:
            if worker.future is not None and not worker.future.done():
                worker.future.set_exception(WorkerUnavailable("the worker pool was shut down"))

    # ------------------------------------------------------------------------------------------------ tasks

    async def run(self, fn: Any, *args: Any, timeout_s: float, **kwargs: Any) -> Any:
        """Run ``fn(*args, **kwargs)`` in a worker; raise WorkerTimeout after ``timeout_s`` [s]."""
        if not self._running or self._loop is None:
            raise WorkerUnavailable("the worker pool is not running")
        message = pickle.dumps((fn, args, kwargs), protocol=pickle.HIGHEST_PROTOCOL)
        future: asyncio.Future = self._loop.create_future()
        entry = (future, message)
        self._waiting.append(entry)
        self._dispatch()
        try:
            ok, value = await asyncio.wait_for(future, timeout=max(0.0, timeout_s))
        except TimeoutError:
            try:
                self._waiting.remove(entry)  # still queued: nothing runs it
            except ValueError:
                self._kill_running(future, f"a task ran past its hard guard of {timeout_s:.3f} s")
            raise WorkerTimeout(f"no answer within {timeout_s * 1000:.0f} ms") from None
        except asyncio.CancelledError:
            try:
                self._waiting.remove(entry)
            except ValueError:
                pass  # it runs: its answer is dropped, the worker freed as usual
            raise
        if not ok:
            raise value
        return value

    def _dispatch(self) -> None:
        while self._idle and self._waiting:
            future, message = self._waiting.popleft()
            if future.done():
                continue
            worker = self._idle.popleft()
            worker.future = future
            try:
                os.set_blocking(worker.connection.fileno(), True)  # see _on_readable
                worker.connection.send_bytes(message)
            except OSError as error:
                worker.future = None
                future.set_exception(WorkerUnavailable(f"a worker process died ({error}); it was restarted"))
                self._replace(worker, f"send failed: {error}")

    def _release(self, worker: _Worker) -> None:
        worker.future = None
        if self._running and worker in self._workers:
            self._idle.append(worker)
            self._dispatch()

    def _on_readable(self, worker: _Worker) -> None:
        try:
            # uvloop makes a watched descriptor non-blocking; a large answer arrives in several chunks, so the
            # read must block until the whole message is there (the worker writes it in one go)
            os.set_blocking(worker.connection.fileno(), True)
            answer = pickle.loads(worker.connection.recv_bytes())
        except (EOFError, OSError, pickle.UnpicklingError) as error:
            future = worker.future
            if future is not None and not future.done():
                future.set_exception(
                    WorkerUnavailable(f"a worker process died ({type(error).__name__}); it was restarted")
                )
            if worker.ready:
                self._replace(worker, f"a worker died (exit code {worker.process.exitcode})")
            else:  # died while warming up: _spawn reports it (no endless restarts of a worker that cannot start)
                self._discard(worker)
            return
        future = worker.future
        if future is not None and not future.done():
            future.set_result(answer)  # before the worker is ready: its "warmed up" message
        if worker.ready:
            self._release(worker)

    # ------------------------------------------------------------------------------------------ replacing

    def _stop_reading(self, worker: _Worker) -> None:
        if self._loop is not None:
            try:
                self._loop.remove_reader(worker.connection.fileno())
            except (OSError, ValueError):
                pass

    def _discard(self, worker: _Worker) -> None:
        self._stop_reading(worker)
        if worker in self._workers:
            self._workers.remove(worker)
        if worker in self._idle:
            self._idle.remove(worker)
        if worker.process.is_alive():
            worker.process.kill()
        worker.process.join(timeout=5.0)
        worker.connection.close()

    def _kill_running(self, future: asyncio.Future, why: str) -> None:
        worker = next((w for w in self._workers if w.future is future), None)
        if worker is not None:
            worker.future = None
            self._replace(worker, why)

    def _replace(self, worker: _Worker, why: str) -> None:
        """Terminate ``worker`` and start another in its place (in the background)."""
        if worker not in self._workers:
            return
        self._discard(worker)
        self.replaced += 1
        log.warning("replacing a worker process: %s", why)
        if self._running and self._loop is not None:
            task = self._loop.create_task(self._spawn_quietly())
            self._spawning.add(task)
            task.add_done_callback(self._spawning.discard)

    async def _spawn_quietly(self) -> None:
        try:
            await self._spawn()
        except Exception as error:  # noqa: BLE001 - the pool goes on with fewer workers; logged
            log.error("a replacement worker did not start: %s", error)
