"""Stopping process workers cleanly: Ctrl-C left to the caller, SIGTERM that runs the cleanup.

A terminal sends SIGINT to every process of its group, so without care each pool worker would
print its own ``KeyboardInterrupt`` traceback. Workers are therefore started with SIGINT
ignored (:func:`sigint_ignored_by_children`; an ignored signal stays ignored across ``exec``,
so it holds during their start-up imports too) and keep it ignored. The caller stops workers
with SIGTERM (:func:`terminate`); in a worker it raises :class:`WorkerStopped` while an item
runs (:func:`running_item`), so the item's ``finally`` and ``except BaseException`` blocks
remove what it was writing, and ends the process at once when it waits for work.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import os
import signal
from collections.abc import Iterator
from typing import Any

__all__ = ["WorkerStopped", "install_worker_handlers", "running_item", "sigint_ignored_by_children", "terminate"]


class WorkerStopped(BaseException):
    """SIGTERM in a pool worker, while it ran an item (not an Exception: the item's handlers of
    errors let it pass, its cleanup runs)."""


_running = False  # whether this worker is inside an item (there is cleanup to run)


def _on_sigterm(signum: int, frame: Any) -> None:
    if not _running:  # waiting for work: nothing to clean up, and nobody to tell
        os._exit(128 + signum)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a second one ends the process at once
    raise WorkerStopped


def install_worker_handlers() -> None:
    """In a worker process: SIGINT ignored, SIGTERM as :class:`WorkerStopped`."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_sigterm)


@contextlib.contextmanager
def running_item() -> Iterator[None]:
    """Run one item; if SIGTERM stops it, exit the worker once its cleanup has run (the pool
    would otherwise send the exception back as a result and go on to the next item)."""
    global _running
    _running = True
    try:
        yield
    except WorkerStopped:
        os._exit(128 + signal.SIGTERM)
    finally:
        _running = False


@contextlib.contextmanager
def sigint_ignored_by_children() -> Iterator[None]:
    """SIGINT ignored in this process while worker processes start (they inherit it)."""
    try:
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread: signals are the main thread's to set
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def terminate(pool: concurrent.futures.ProcessPoolExecutor) -> None:
    """Stop the pool's worker processes now rather than after their current items."""
    # concurrent.futures has no public way to do it; its pool keeps the processes in _processes.
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        process.terminate()
