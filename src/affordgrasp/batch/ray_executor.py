"""The Ray executor: one actor per worker on a Ray cluster (``pip install 'affordgrasp[ray]'``).

It runs the same workers as the process pool (:mod:`affordgrasp.batch.executors`), so results do
not depend on the executor; Ray is imported on the first ``map`` call only.
"""

from __future__ import annotations

import functools
import logging
import os
import socket
from collections.abc import Callable, Iterable
from importlib import util
from typing import Any

from affordgrasp._checks import check_count
from affordgrasp.batch.executors import (
    _DEFAULT_STAGE,
    _RAY_INSTALL,
    ItemResult,
    R,
    Setup,
    T,
    _Collector,
    _describe,
    _RemoteWorker,
)
from affordgrasp.errors import InputError
from affordgrasp.progress import Progress

__all__ = ["RAY_CONNECT_TIMEOUT_S", "RayExecutor"]

logger = logging.getLogger(__name__)


@functools.cache
def _ray_actor_class() -> Any:
    import ray

    return ray.remote(num_cpus=1)(_RemoteWorker)


class RayExecutor:
    """One Ray actor per worker, each holding one CPU, started for each ``map`` call.

    Parameters
    ----------
    address
        The cluster to connect to (``"auto"``, ``"ray://host:10001"``, ...); None starts a
        local instance unless Ray is already initialised in this process (then that one is
        used, whatever ``address`` says) or ``RAY_ADDRESS`` names one.
    num_cpus
        Workers to start (default: the cluster's CPUs), at most the cluster's CPUs and the
        number of items; a local instance started here gets this many CPUs.

    Notes
    -----
    Ray is imported on the first ``map`` call; an instance started then stays up for later
    calls until ``ray.shutdown()`` or the end of the process. The workers import ``fn`` and
    the setup, so affordgrasp (and the module defining ``fn``) must be installed on every node,
    and files the items name must be readable there.
    """

    def __init__(self, address: str | None = None, num_cpus: int | None = None) -> None:
        check_count(num_cpus, "num_cpus", allow_none=True)
        if util.find_spec("ray") is None:
            raise InputError(f"expected Ray installed for the ray executor ({_RAY_INSTALL}), got no module 'ray'")
        self.address = address
        self.num_cpus = num_cpus

    def __repr__(self) -> str:
        return f"RayExecutor(address={self.address!r}, num_cpus={self.num_cpus})"

    def _workers(self, ray: Any, n_items: int) -> int:
        if not ray.is_initialized():
            local = self.address is None and "RAY_ADDRESS" not in os.environ
            if not local:
                _check_reachable(self.address or os.environ["RAY_ADDRESS"])
            ray.init(address=self.address, num_cpus=self.num_cpus if local else None,
                     include_dashboard=False if local else None, logging_level=logging.WARNING)
        cpus = int(ray.cluster_resources().get("CPU", 0))
        if cpus < 1:
            raise InputError(f"expected a Ray cluster with CPUs, got {dict(ray.cluster_resources())}")
        wanted = self.num_cpus if self.num_cpus is not None else cpus
        if wanted > cpus:
            logger.warning("%d Ray workers asked for, but the cluster has %d CPUs: using %d", wanted, cpus, cpus)
        return min(wanted, cpus, n_items)

    def map(self, fn: Callable[..., R], items: Iterable[T], *, setup: Setup[Any] | None = None,
            progress: Progress | None = None, stage: str = _DEFAULT_STAGE) -> list[ItemResult[T, R]]:
        """See :class:`Executor`."""
        import ray

        todo = list(items)
        collector = _Collector(todo, progress, stage)
        if not todo:
            return []
        try:
            payload = ray.cloudpickle.dumps((fn, setup))
        except Exception as exc:
            raise InputError(f"expected a function and setup Ray can serialise, got {_describe(exc)}") from None
        actor_class = _ray_actor_class()
        actors: list[Any] = []
        try:
            actors += [actor_class.remote(payload) for _ in range(self._workers(ray, len(todo)))]
            queue = iter(range(len(todo)))
            # One call in flight per actor: the next item goes to whichever actor finishes first.
            running = {actor.run.remote(todo[index]): (index, actor) for actor, index in zip(actors, queue)}
            while running:
                (ref,), _ = ray.wait(list(running), num_returns=1)
                index, actor = running.pop(ref)
                try:
                    collector.add(index, ray.get(ref))
                except ray.exceptions.RayActorError as exc:  # the worker died: go on with the others
                    collector.fail(index, exc)
                    actors.remove(actor)
                    if not actors:
                        for rest in queue:
                            collector.fail(rest, exc)
                    continue
                except ray.exceptions.RayError as exc:
                    collector.fail(index, exc)
                following = next(queue, None)
                if following is not None:
                    running[actor.run.remote(todo[following])] = (following, actor)
        finally:
            for actor in actors:
                ray.kill(actor)
        return collector.collected()


RAY_CONNECT_TIMEOUT_S = 10.0
"""Seconds to wait for a Ray cluster's address to answer before giving up (Ray itself retries
a closed port without end)."""


def _check_reachable(address: str) -> None:
    """Refuse a ``host:port`` (or ``ray://host:port``) Ray address nothing answers at within
    :data:`RAY_CONNECT_TIMEOUT_S`; ``"auto"`` and other forms are left to Ray."""
    rest = address.removeprefix("ray://")
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit():
        return
    host = host.strip("[]")  # an IPv6 address in brackets
    try:
        with socket.create_connection((host, int(port)), timeout=RAY_CONNECT_TIMEOUT_S):
            pass
    except (OSError, OverflowError) as exc:
        reason = "no answer" if isinstance(exc, TimeoutError) else getattr(exc, "strerror", None) or str(exc)
        raise InputError(f"expected a Ray cluster answering at {address}, got {reason} "
                         f"(waited at most {RAY_CONNECT_TIMEOUT_S:g} s)") from None
