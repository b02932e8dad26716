"""Run one function over many items: in this process, on a local process pool, or on a Ray cluster.

Every executor has one method, :meth:`Executor.map`, with the same contract:

* ``fn`` is called once per item and the results come back in input order, one
  :class:`ItemResult` per item;
* an item whose call raises is reported with its input and the error (``"TypeName: message"``)
  and the other items still run;
* ``progress(stage, done, total)`` (:data:`affordgrasp.progress.Progress`), if given, is
  called in the calling process after every finished item, whichever worker ran it, with the
  ``stage`` named to ``map`` (``"items"`` when none is).

Per-worker state
----------------
Batch work often needs heavy state -- a :class:`~affordgrasp.pipeline.Pipeline` holds a
knowledge base and an image network -- that should be built once per worker, not sent with
every item. ``map`` takes it as a *setup*: a small picklable object with a ``build()`` method
(e.g. :class:`~affordgrasp.batch.PipelineSpec`). The setup travels to each worker once; the
worker calls ``setup.build()`` on the first item it runs and keeps the result for the rest of
the ``map`` call, and ``fn`` is then called as ``fn(state, item)`` instead of ``fn(item)``::

    @dataclass(frozen=True)
    class TableSpec:                                # the setup: small, picklable
        path: Path

        def build(self) -> dict[str, float]:        # heavy: runs once per worker
            return read_table(self.path)

    def look_up(table: dict[str, float], key: str) -> float:   # top-level: workers import it
        return table[key]

    results = ProcessExecutor(workers=2).map(look_up, keys, setup=TableSpec(path))

"Once per worker" is once per worker process and ``map`` call (the local executor builds it
once per call, in the calling process); a worker that runs no item never builds it.
A setup whose ``build()`` raises fails the whole ``map`` call: the exception is raised in the
caller and the remaining items are cancelled, since no item could run without it.

Workers
-------
:class:`LocalExecutor` runs everything in the calling thread. :class:`ProcessExecutor` starts
a ``concurrent.futures`` process pool for each ``map`` call with the ``spawn`` (default) or
``forkserver`` start method -- never ``fork``, which is unsafe once a library (torch, ONNX
Runtime, BLAS) has started its threads. :class:`~affordgrasp.batch.ray_executor.RayExecutor`
starts one Ray actor per worker for each ``map`` call, each holding one CPU, and gathers results
with ``ray.wait`` as they finish. Process and Ray workers
limit torch, OpenMP and BLAS to one thread, so ``n`` workers use ``n`` cores; the local
executor leaves the calling process's thread settings alone.

A ``map`` call that ends early (an exception or an interrupt in the caller) stops its process
workers at once, each after its item's cleanup; they leave Ctrl-C to the caller
(:mod:`affordgrasp.batch._stopping`).

``fn`` and ``setup`` must be importable by the workers: top-level functions and classes of an
installed module. Items, setups and values cross to and from process workers through
:mod:`pickle`, extended to read-only mappings (:class:`types.MappingProxyType`, which the
library's frozen option classes hold); Ray serialises with its cloudpickle, so a module the
Ray workers cannot import can be sent by value after
``ray.cloudpickle.register_pickle_by_value(module)``.
"""

from __future__ import annotations

import concurrent.futures
import copyreg
import io
import logging
import multiprocessing
import os
import pickle
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Generic, Protocol, TypeVar

from affordgrasp._checks import check_count
from affordgrasp.batch._stopping import install_worker_handlers, running_item, sigint_ignored_by_children, terminate
from affordgrasp.errors import AffordGraspError, InputError
from affordgrasp.progress import Progress

__all__ = ["EXECUTORS", "Executor", "ItemResult", "LocalExecutor", "ProcessExecutor", "Setup",
           "make_executor"]

logger = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")
S = TypeVar("S", covariant=True)

EXECUTORS = ("local", "process", "ray")
"""Names :func:`make_executor` understands."""

_DEFAULT_STAGE = "items"  # the stage of ``map``'s progress calls when it is named none
_START_METHODS = ("spawn", "forkserver")
_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
_RAY_INSTALL = "pip install 'affordgrasp[ray]'"


@dataclass(frozen=True)
class ItemResult(Generic[T, R]):
    """The outcome of one item.

    Attributes
    ----------
    item
        The input, as given to ``map``.
    value
        What ``fn`` returned, or None when it raised.
    error
        None on success, else ``"TypeName: message"`` of the exception ``fn`` raised, or of
        what kept it from running (an item that could not be sent, a worker that died).
    """

    item: T
    value: R | None
    error: str | None

    @property
    def ok(self) -> bool:
        """Whether ``fn`` returned."""
        return self.error is None


class Setup(Protocol[S]):
    """Per-worker state: a small picklable description whose ``build()`` makes the state."""

    def build(self) -> S:
        """The state ``fn`` receives as its first argument (called once per worker)."""
        ...


class Executor(Protocol):
    """Runs ``fn`` over ``items`` (see the module docstring for the contract)."""

    def map(self, fn: Callable[..., R], items: Iterable[T], *, setup: Setup[Any] | None = None,
            progress: Progress | None = None, stage: str = _DEFAULT_STAGE) -> list[ItemResult[T, R]]:
        """One :class:`ItemResult` per item, in input order; ``fn(item)``, or
        ``fn(setup.build(), item)`` with the state built once per worker; ``progress(stage,
        done, len(items))`` after each finished item."""
        ...


# -- what runs inside a worker ----------------------------------------------------------------------
@dataclass(frozen=True)
class _Outcome:
    """One call's outcome as a worker sends it back."""

    value: Any = None
    error: str | None = None
    setup_error: BaseException | None = None


_UNBUILT = object()


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


class _Worker:
    """``fn`` and the setup of one worker; the setup is built on the first item."""

    def __init__(self, fn: Callable[..., Any], setup: Setup[Any] | None) -> None:
        self._fn = fn
        self._setup = setup
        self._state: Any = _UNBUILT

    def run(self, item: Any) -> _Outcome:
        if self._setup is not None and self._state is _UNBUILT:
            try:
                self._state = self._setup.build()
            except Exception as exc:
                return _Outcome(setup_error=exc)
        try:
            value = self._fn(item) if self._setup is None else self._fn(self._state, item)
        except Exception as exc:
            return _Outcome(error=_describe(exc))
        return _Outcome(value=value)


def _limit_threads() -> None:
    """One thread for torch, OpenMP and BLAS in this (worker) process."""
    # Libraries not loaded yet (torch, usually) read the variables when they load; threadpoolctl
    # limits the ones numpy and scipy have already loaded.
    for name in _THREAD_VARIABLES:
        os.environ[name] = "1"
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def _restore_mapping(items: dict[Any, Any]) -> MappingProxyType[Any, Any]:
    return MappingProxyType(items)


def _reduce_mapping(mapping: MappingProxyType[Any, Any]) -> tuple[Any, ...]:
    return _restore_mapping, (dict(mapping),)


class _Pickler(pickle.Pickler):
    """The standard pickler, also for read-only mappings."""

    dispatch_table = {**copyreg.dispatch_table, MappingProxyType: _reduce_mapping}


def _dumps(obj: Any) -> bytes:
    buffer = io.BytesIO()
    _Pickler(buffer, protocol=pickle.HIGHEST_PROTOCOL).dump(obj)
    return buffer.getvalue()


def _send(outcome: _Outcome) -> bytes:
    """``outcome`` pickled, or a description of why it cannot be."""
    try:
        return _dumps(outcome)
    except Exception as exc:
        if outcome.setup_error is not None:
            return _dumps(_Outcome(setup_error=AffordGraspError(_describe(outcome.setup_error))))
        return _dumps(_Outcome(error=f"expected a picklable value, got {_describe(exc)}"))


class _RemoteWorker:
    """A worker in another process: ``fn`` and the setup arrive pickled and load on the first item.

    Loading them there rather than on arrival lets a failure (a function the worker cannot
    import) come back as a setup error with a plain message, instead of breaking the pool.
    """

    def __init__(self, payload: bytes) -> None:
        _limit_threads()
        self._payload = payload
        self._worker: _Worker | None = None

    def run(self, item: Any) -> _Outcome:
        if self._worker is None:
            try:
                self._worker = _Worker(*pickle.loads(self._payload))
            except Exception as exc:
                return _Outcome(setup_error=InputError(
                    f"expected a function and setup the workers can import, got {_describe(exc)}"))
        return self._worker.run(item)


_process_worker: _RemoteWorker | None = None


def _start_process_worker(payload: bytes) -> None:
    """Process-pool initializer: one worker per process."""
    global _process_worker
    install_worker_handlers()  # Ctrl-C is the caller's to report; SIGTERM runs the item's cleanup
    _process_worker = _RemoteWorker(payload)


def _run_in_process(payload: bytes) -> bytes:
    assert _process_worker is not None, "the pool initializer sets the worker"
    with running_item():
        try:
            item = pickle.loads(payload)
        except Exception as exc:
            return _send(_Outcome(error=f"expected an item the worker can unpickle, got {_describe(exc)}"))
        return _send(_process_worker.run(item))


# -- what runs in the caller -----------------------------------------------------------------------
class _Collector:
    """Outcomes in input order, with the progress calls."""

    def __init__(self, items: Sequence[Any], progress: Progress | None, stage: str) -> None:
        self.items = items
        self.results: list[ItemResult[Any, Any] | None] = [None] * len(items)
        self.done = 0
        self._progress = progress
        self._stage = stage

    def add(self, index: int, outcome: _Outcome) -> None:
        if outcome.setup_error is not None:
            raise outcome.setup_error
        self.results[index] = ItemResult(self.items[index], outcome.value, outcome.error)
        self.done += 1
        if self._progress is not None:
            self._progress(self._stage, self.done, len(self.items))

    def fail(self, index: int, exc: BaseException) -> None:
        self.add(index, _Outcome(error=_describe(exc)))

    def collected(self) -> list[ItemResult[Any, Any]]:
        assert all(r is not None for r in self.results), "every item has an outcome"
        return list(self.results)  # type: ignore[arg-type]


class LocalExecutor:
    """Every item in the calling thread, one after the other; the setup is built once."""

    def __repr__(self) -> str:
        return "LocalExecutor()"

    def map(self, fn: Callable[..., R], items: Iterable[T], *, setup: Setup[Any] | None = None,
            progress: Progress | None = None, stage: str = _DEFAULT_STAGE) -> list[ItemResult[T, R]]:
        """See :class:`Executor`."""
        todo = list(items)
        collector = _Collector(todo, progress, stage)
        worker = _Worker(fn, setup)
        for index, item in enumerate(todo):
            collector.add(index, worker.run(item))
        return collector.collected()


class ProcessExecutor:
    """A pool of ``workers`` processes on this machine, started for each ``map`` call.

    Parameters
    ----------
    workers
        Number of processes (default ``os.cpu_count()``); no more are started than there
        are items.
    start_method
        ``"spawn"`` (default) or ``"forkserver"``; ``fork`` is refused, as torch's threads do
        not survive it.

    Notes
    -----
    Workers start by importing the calling program's main module, so a script that maps must
    guard its entry point with ``if __name__ == "__main__":``. A worker that dies (a crash, the
    out-of-memory killer) breaks a ``concurrent.futures`` pool: the items not finished by then
    are reported with ``BrokenProcessPool``. Ray goes on with the workers it has left.
    """

    def __init__(self, workers: int | None = None, *, start_method: str = "spawn") -> None:
        check_count(workers, "workers", allow_none=True)
        if start_method not in _START_METHODS:
            raise InputError(f"expected start_method in {', '.join(_START_METHODS)}, got {start_method!r}")
        self.workers = workers if workers is not None else (os.cpu_count() or 1)
        self.start_method = start_method

    def __repr__(self) -> str:
        return f"ProcessExecutor(workers={self.workers}, start_method={self.start_method!r})"

    def map(self, fn: Callable[..., R], items: Iterable[T], *, setup: Setup[Any] | None = None,
            progress: Progress | None = None, stage: str = _DEFAULT_STAGE) -> list[ItemResult[T, R]]:
        """See :class:`Executor`."""
        todo = list(items)
        collector = _Collector(todo, progress, stage)
        if not todo:
            return []
        try:
            payload = _dumps((fn, setup))
        except Exception as exc:
            raise InputError(f"expected a top-level function and a picklable setup for the workers, "
                             f"got {_describe(exc)}") from None
        blobs: list[bytes | None] = []
        for index, item in enumerate(todo):
            try:
                blobs.append(_dumps(item))
            except Exception as exc:
                blobs.append(None)
                collector.fail(index, exc)
        pool = concurrent.futures.ProcessPoolExecutor(
            max_workers=min(self.workers, len(todo)), mp_context=multiprocessing.get_context(self.start_method),
            initializer=_start_process_worker, initargs=(payload,))
        stopped = False
        try:
            with sigint_ignored_by_children():  # workers start while the items are submitted
                futures = {pool.submit(_run_in_process, blob): index
                           for index, blob in enumerate(blobs) if blob is not None}
            for future in concurrent.futures.as_completed(futures):
                index = futures[future]
                try:
                    outcome = pickle.loads(future.result())
                except Exception as exc:  # the transport failed: a worker died, say
                    collector.fail(index, exc)
                else:
                    collector.add(index, outcome)
        except BaseException:
            stopped = True
            raise
        finally:
            if stopped:  # an error or a signal: the items still running are not wanted
                terminate(pool)
            pool.shutdown(wait=True, cancel_futures=True)
        return collector.collected()


def make_executor(name: str, *, workers: int | None = None, ray_address: str | None = None) -> Executor:
    """The executor called ``name`` (one of :data:`EXECUTORS`).

    ``workers`` is the number of processes (``"process"``) or Ray workers (``"ray"``);
    ``ray_address`` the Ray cluster to connect to. Options that do not apply to ``name`` are
    refused rather than ignored.
    """
    if name not in EXECUTORS:
        raise InputError(f"expected an executor in {', '.join(EXECUTORS)}, got {name!r}")
    if name == "local" and workers is not None:
        raise InputError(f"expected no worker count for the local executor, got {workers!r}")
    if name != "ray" and ray_address is not None:
        raise InputError(f"expected a Ray address only with the ray executor, got one with {name!r}")
    if name == "local":
        return LocalExecutor()
    if name == "process":
        return ProcessExecutor(workers)
    from affordgrasp.batch.ray_executor import RayExecutor

    return RayExecutor(ray_address, num_cpus=workers)
