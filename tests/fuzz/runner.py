"""Run fuzz cases in worker processes, each case under a time limit and each worker under a memory cap.

A worker is a forked process with ``RLIMIT_AS`` set to its size at start plus ``memory_bytes``, so an
allocation a damaged header asks for fails inside it (``MemoryError``, counted as a memory kill)
instead of taking the machine down. A case that runs past ``timeout_s`` is a hang: its worker is
killed and replaced. Outcomes per case:

``clean_error``  the loader raised the library's own error (an ``AffordGraspError``)
``valid``        the loader returned a result that passed :func:`~tests.fuzz.targets.check_result`
``crash``        any other exception (or warning), or the worker died
``invalid``      a result that breaks the contract (NaN, wrong shape, absurd value)
``hang``         past the time limit
``memory``       ``MemoryError`` under the cap, or the worker killed by the kernel
"""

from __future__ import annotations

import multiprocessing
import resource
import shutil
import signal
import tempfile
import time
import traceback
import warnings
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from multiprocessing.connection import wait
from pathlib import Path

__all__ = ["OUTCOMES", "CLEAN", "Failure", "run_cases"]

OUTCOMES = ("clean_error", "valid", "crash", "invalid", "hang", "memory")
CLEAN = frozenset({"clean_error", "valid"})


@dataclass(frozen=True)
class Failure:
    """A case that broke the contract, with what it takes to make its input again."""

    target: str
    index: int
    outcome: str
    detail: str
    steps: tuple[str, ...]

    def __str__(self) -> str:
        return f"{self.target} case {self.index} ({' + '.join(self.steps)}): {self.outcome}: {self.detail}"


def _virtual_size() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


def _run_one(name: str, index: int, seed: int, scratch: Path) -> tuple[str, str, tuple[str, ...]]:
    from affordgrasp.errors import AffordGraspError
    from tests.fuzz.targets import TARGETS, InvalidResult, check_result

    target = TARGETS[name]
    data, steps = target.case(seed, index)
    directory = Path(tempfile.mkdtemp(dir=scratch))
    try:
        path = target.write(data, directory)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a reader's warning reaches the user too
            result = target.load(path)
            check_result(name, result)
        return "valid", "", steps
    except AffordGraspError:
        return "clean_error", "", steps
    except InvalidResult as exc:
        return "invalid", str(exc)[:300], steps
    except MemoryError:
        return "memory", "MemoryError", steps
    except Exception as exc:  # the contract: nothing else may escape a reader
        frame = traceback.extract_tb(exc.__traceback__)[-1]
        where = f"{Path(frame.filename).name}:{frame.lineno}"
        return "crash", f"{type(exc).__name__} at {where}: {str(exc)[:240]}", steps
    finally:
        shutil.rmtree(directory, ignore_errors=True)


def _worker(connection, seed: int, memory_bytes: int, scratch: str) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops the run
    limit = _virtual_size() + memory_bytes
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    while True:
        job = connection.recv()
        if job is None:
            return
        name, index = job
        connection.send((name, index, *_run_one(name, index, seed, Path(scratch))))


class _Slot:
    def __init__(self, context, seed: int, memory_bytes: int, scratch: str) -> None:
        self.connection, child = context.Pipe()
        self.process = context.Process(target=_worker, args=(child, seed, memory_bytes, scratch), daemon=True)
        self.process.start()
        child.close()
        self.job: tuple[str, int] | None = None
        self.started = 0.0

    def give(self, job: tuple[str, int]) -> None:
        self.job, self.started = job, time.monotonic()
        self.connection.send(job)

    def stop(self) -> None:
        if self.process.is_alive():
            self.process.kill()
        self.process.join()
        self.connection.close()


def run_cases(jobs_: Iterable[tuple[str, int]], *, seed: int, jobs: int = 1, timeout_s: float = 10.0,
              memory_bytes: int = 1 << 30, on_result=None) -> tuple[dict[str, Counter], list[Failure]]:
    """Run ``(target, case index)`` pairs; outcome counts per target, and every failure.

    On SIGINT or SIGTERM the run stops after the cases under way and returns what it has."""
    from tests.fuzz.targets import TARGETS

    context = multiprocessing.get_context("fork")
    pending = list(jobs_)
    pending.reverse()
    counts: dict[str, Counter] = {}
    failures: list[Failure] = []
    scratch = tempfile.mkdtemp(prefix="fuzz-")

    def record(name: str, index: int, outcome: str, detail: str, steps: tuple[str, ...]) -> None:
        counts.setdefault(name, Counter())[outcome] += 1
        if outcome not in CLEAN:
            failures.append(Failure(name, index, outcome, detail, steps))
        if on_result is not None:
            on_result(name, outcome)

    for name in {name for name, _ in pending}:
        TARGETS[name].case(seed, 0)  # seeds are built once, here, and inherited by the workers
    slots = [_Slot(context, seed, memory_bytes, scratch) for _ in range(max(1, jobs))]

    def stop(signum, frame) -> None:
        pending.clear()  # finish the cases under way, start no more

    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        for slot in slots:
            if pending:
                slot.give(pending.pop())
        while any(slot.job is not None for slot in slots):
            busy = {slot.connection: slot for slot in slots if slot.job is not None}
            for connection in wait(list(busy), timeout=0.2):
                slot = busy[connection]
                try:
                    record(*connection.recv())
                except (EOFError, OSError):
                    slot.process.join()
                    code = slot.process.exitcode
                    name, index = slot.job
                    outcome = "memory" if code == -signal.SIGKILL else "crash"
                    record(name, index, outcome, f"worker died (exit code {code})",
                           TARGETS[name].case(seed, index)[1])
                    slots[slots.index(slot)] = slot = _replace(slot, context, seed, memory_bytes, scratch)
                slot.job = None
                if pending:
                    slot.give(pending.pop())
            now = time.monotonic()
            for k, slot in enumerate(slots):
                if slot.job is not None and now - slot.started > timeout_s:
                    name, index = slot.job
                    record(name, index, "hang", f"over {timeout_s:g} s", TARGETS[name].case(seed, index)[1])
                    slots[k] = slot = _replace(slot, context, seed, memory_bytes, scratch)
                    if pending:
                        slot.give(pending.pop())
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for slot in slots:
            if slot.process.is_alive() and slot.job is None:
                try:
                    slot.connection.send(None)
                except OSError:
                    pass
            slot.stop()
        shutil.rmtree(scratch, ignore_errors=True)
    return counts, failures


def _replace(slot: _Slot, context, seed: int, memory_bytes: int, scratch: str) -> _Slot:
    slot.stop()
    return _Slot(context, seed, memory_bytes, scratch)


