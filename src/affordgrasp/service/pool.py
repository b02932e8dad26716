"""The bounded worker pool: models loaded once per worker, requests admitted up to a cap.

:class:`WorkerPool` runs :func:`~affordgrasp.service.worker.run` in worker processes (or
threads) that load the models at start-up. :class:`Admission` bounds the work: at most
``workers`` jobs compute at once, at most ``queue`` more wait, and anything beyond is refused
at once (503 with ``Retry-After``), so the service's memory and latency stay bounded under any
load. A job whose client left or whose deadline passed keeps its worker until it ends (a
computation cannot be interrupted) and is counted until then.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import multiprocessing
import os
from collections.abc import Callable
from typing import Any

from affordgrasp.service.errors import ServiceError
from affordgrasp.service.inputs import Job
from affordgrasp.service.settings import ServiceSettings

__all__ = ["Admission", "Ticket", "WorkerPool"]

logger = logging.getLogger(__name__)

# One BLAS and OpenMP thread per worker process: the pool is the parallelism. Set before the
# workers start (they inherit it); a value the operator set is kept.
_ONE_THREAD = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


class WorkerPool:
    """``settings.workers`` workers, each with its own models (see :mod:`~affordgrasp.service.worker`)."""

    def __init__(self, settings: ServiceSettings) -> None:
        self.settings = settings
        self.ready = False
        self.failure: str | None = None
        self._executor: concurrent.futures.Executor | None = None
        self._warming: asyncio.Future[None] | None = None  # a restart's loading

    def start(self) -> None:
        """Start the workers (they load their models in the background; see :meth:`warm`)."""
        from affordgrasp.service import worker

        s = self.settings
        args = (s.model, s.reasoner, s.hand, s.pool == "process")
        if s.pool == "process":
            for name in _ONE_THREAD:
                os.environ.setdefault(name, "1")
            # spawn, not fork: the server has threads (the event loop's), which fork does not copy.
            self._executor = concurrent.futures.ProcessPoolExecutor(
                s.workers, mp_context=multiprocessing.get_context("spawn"), initializer=worker.load_models,
                initargs=args)
        else:
            self._executor = concurrent.futures.ThreadPoolExecutor(
                s.workers, thread_name_prefix="affordgrasp-worker", initializer=worker.load_models, initargs=args)

    async def warm(self) -> None:
        """Wait until every worker has its models (then :attr:`ready`), or record why not."""
        from affordgrasp.service import worker

        seen: set[str] = set()
        try:
            for _ in range(64 * self.settings.workers):  # pings land on idle workers; enough tries to reach all
                batch = [self.submit(worker.ping) for _ in range(self.settings.workers)]
                seen.update(await asyncio.gather(*batch))
                if len(seen) >= self.settings.workers:
                    break
        except Exception as exc:  # noqa: BLE001  a worker that cannot load: the service is not ready
            self.failure = f"the models failed to load: {type(exc).__name__}: {exc}"
            logger.error("%s", self.failure)
            return
        self.ready = True
        logger.info("%d %s workers ready", len(seen), self.settings.pool)

    def submit(self, function: Callable[..., Any], *args: Any) -> asyncio.Future[Any]:
        """``function(*args)`` on a worker, as an asyncio future."""
        if self._executor is None:
            raise ServiceError(503, "not_ready", "the worker pool is not running")
        try:
            return asyncio.wrap_future(self._executor.submit(function, *args))
        except concurrent.futures.BrokenExecutor:
            self.restart()
            raise ServiceError(503, "not_ready", "a worker died; the workers are starting again",
                               headers={"Retry-After": str(self.settings.retry_after_s)}) from None
        except RuntimeError:  # submitted after shutdown
            raise ServiceError(503, "shutting_down", "the service is shutting down") from None

    def restart(self) -> None:
        """Replace a broken pool (a worker died, e.g. killed for memory) by a new one, loading in
        the background; not ready until then."""
        if not self.ready or self._executor is None:
            return  # already starting again, or stopped
        logger.error("a worker died: starting the workers again")
        self.ready = False
        old = self._executor
        self.start()
        old.shutdown(wait=False, cancel_futures=True)
        self._warming = asyncio.ensure_future(self.warm())

    def shutdown(self) -> None:
        """Let running jobs finish, drop queued ones, stop the workers."""
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None
        self.ready = False


class Admission:
    """Admits at most ``workers + queue`` requests at once and runs their jobs ``workers`` at a time.

    ``on_change`` is called with (waiting, running) whenever either changes (for the metrics).
    """

    def __init__(self, pool: WorkerPool, *, on_change: Callable[[int, int], None] = lambda waiting, running: None):
        self.pool = pool
        self.capacity = pool.settings.capacity
        self.admitted = 0
        self.waiting = 0
        self.running = 0
        self._slots: asyncio.Semaphore | None = None
        self._on_change = on_change

    def admit(self) -> Ticket:
        """A ticket for one request, or a 503 with ``Retry-After`` when the service is full."""
        if self.admitted >= self.capacity:
            raise ServiceError(503, "overloaded",
                               f"the service is at capacity ({self.pool.settings.workers} computing, "
                               f"{self.pool.settings.queue} waiting); retry later",
                               headers={"Retry-After": str(self.pool.settings.retry_after_s)})
        self.admitted += 1
        return Ticket(self)

    def _changed(self) -> None:
        self._on_change(self.waiting, self.running)

    def slots(self) -> asyncio.Semaphore:
        if self._slots is None:  # made in the event loop that uses it
            self._slots = asyncio.Semaphore(self.pool.settings.workers)
        return self._slots


class Ticket:
    """One admitted request: held until the request ends and its job (if any) is done."""

    def __init__(self, admission: Admission) -> None:
        self._admission = admission
        self._holders = 1

    def _release(self) -> None:
        self._holders -= 1
        if self._holders == 0:
            self._admission.admitted -= 1

    def close(self) -> None:
        """The request has ended (its job may still run)."""
        self._release()

    async def run(self, job: Job, *, deadline: float, gone: asyncio.Future[Any]) -> bytes:
        """Wait for a worker, run ``job`` on it, and return its answer; a 504 once ``deadline``
        (event-loop time) passes; :class:`ClientGone` when ``gone`` completes first."""
        from affordgrasp.service import worker

        admission = self._admission
        slots = admission.slots()
        admission.waiting += 1
        admission._changed()
        acquire = asyncio.ensure_future(slots.acquire())
        try:
            await _first(acquire, gone, deadline, "waiting for a worker")
        except BaseException:
            if acquire.done() and not acquire.cancelled() and acquire.exception() is None:
                slots.release()
            acquire.cancel()
            raise
        finally:
            admission.waiting -= 1
            admission._changed()
        admission.running += 1
        self._holders += 1
        admission._changed()
        try:
            future = admission.pool.submit(worker.run, job)
        except BaseException:
            self._done()
            raise
        future.add_done_callback(lambda _: self._done())
        try:
            return await _first(asyncio.shield(future), gone, deadline, "computing")
        except concurrent.futures.BrokenExecutor:
            admission.pool.restart()
            raise ServiceError(500, "worker_died", "the worker computing this request died; the workers are "
                                                   "starting again") from None

    def _done(self) -> None:
        admission = self._admission
        admission.running -= 1
        admission.slots().release()
        admission._changed()
        self._release()


class ClientGone(Exception):
    """The client closed the connection before its answer."""


async def _first(work: asyncio.Future[Any], gone: asyncio.Future[Any], deadline: float, stage: str) -> Any:
    """``work``'s result, unless ``gone`` completes first or ``deadline`` passes."""
    remaining = deadline - asyncio.get_running_loop().time()
    done, _ = await asyncio.wait({work, gone}, timeout=max(remaining, 0.0), return_when=asyncio.FIRST_COMPLETED)
    if work in done:
        return work.result()
    if gone in done:
        work.cancel()
        raise ClientGone()
    work.cancel()
    raise ServiceError(504, "deadline_exceeded", f"the request's deadline passed while {stage}")
