"""A batch stopped in the caller stops its workers; a Ray address nothing answers at is refused."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from affordgrasp.batch.executors import ProcessExecutor
from affordgrasp.batch.ray_executor import RAY_CONNECT_TIMEOUT_S, RayExecutor
from affordgrasp.errors import InputError


def slow_mark(folder: Path, item: int) -> int:
    """Item 0 at once; the others after a while, leaving a mark when they finish."""
    if item:
        time.sleep(3.0)
        (folder / f"done-{item}").write_text("")
    return item


def _stop_after_first(stage: str, done: int, total: int) -> None:
    raise KeyboardInterrupt


def test_an_interrupt_in_the_caller_stops_the_running_items(tmp_path):
    import functools

    with pytest.raises(KeyboardInterrupt):
        ProcessExecutor(workers=2).map(functools.partial(slow_mark, tmp_path), [0, 1, 2, 3],
                                       progress=_stop_after_first)
    time.sleep(4.0)  # longer than an item takes: a worker left running would have marked it
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("address", ["127.0.0.1:1", "ray://127.0.0.1:1"])
def test_a_ray_address_nothing_answers_at(address):
    ray = pytest.importorskip("ray")
    assert not ray.is_initialized()  # else the executor would use the running instance, whatever the address
    with pytest.raises(InputError, match=f"expected a Ray cluster answering at {address}, got .*refused"):
        RayExecutor(address).map(abs, [1])
    assert not ray.is_initialized()
    assert RAY_CONNECT_TIMEOUT_S <= 30  # the wait is bounded
