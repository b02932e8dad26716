"""Admission, settings, the token file and the error table, without a server."""

from __future__ import annotations

import asyncio
import inspect
import json

import pytest

from affordgrasp import errors
from affordgrasp.errors import InputError
from affordgrasp.service.errors import ERROR_STATUS, ServiceError, error_body, library_error
from affordgrasp.service.inputs import Job
from affordgrasp.service.pool import Admission, ClientGone
from affordgrasp.service.settings import ServiceSettings, read_token


class _Pool:
    """Stands in for the worker pool: jobs finish when the test says."""

    def __init__(self, settings: ServiceSettings) -> None:
        self.settings = settings
        self.jobs: list[asyncio.Future] = []

    def submit(self, function, *args) -> asyncio.Future:
        future = asyncio.get_running_loop().create_future()
        self.jobs.append(future)
        return future


def _job() -> Job:
    return Job("fit", "application/x-npy")


async def _until(condition) -> None:
    """Let the event loop run until ``condition()`` holds (by turns, not by time)."""
    for _ in range(10_000):
        if condition():
            return
        await asyncio.sleep(0)
    raise AssertionError("the condition never held")


def test_admission_caps_queues_and_releases_when_jobs_end():
    async def scenario() -> None:
        pool = _Pool(ServiceSettings(workers=1, queue=1, retry_after_s=3))
        changes = []
        admission = Admission(pool, on_change=lambda waiting, running: changes.append((waiting, running)))
        loop = asyncio.get_running_loop()
        never = loop.create_future()
        first, second = admission.admit(), admission.admit()
        with pytest.raises(ServiceError) as full:
            admission.admit()
        assert full.value.status == 503 and full.value.code == "overloaded" and full.value.headers["Retry-After"] == "3"
        running = asyncio.ensure_future(first.run(_job(), deadline=loop.time() + 5, gone=never))
        waiting = asyncio.ensure_future(second.run(_job(), deadline=loop.time() + 5, gone=never))
        await _until(lambda: len(pool.jobs) == 1 and admission.waiting == 1)
        assert (admission.waiting, admission.running, len(pool.jobs)) == (1, 1, 1)  # one computes, one waits
        pool.jobs[0].set_result(b"one")
        assert await running == b"one"
        first.close()
        await _until(lambda: len(pool.jobs) == 2)
        assert len(pool.jobs) == 2 and admission.admitted == 1
        third = admission.admit()  # the first one's place is free again
        pool.jobs[1].set_result(b"two")
        assert await waiting == b"two"
        second.close()
        third.close()
        assert (admission.admitted, admission.waiting, admission.running) == (0, 0, 0)
        assert (1, 1) in changes and changes[-1] == (0, 0)

    asyncio.run(scenario())


def test_a_job_past_its_deadline_or_left_by_its_client_keeps_its_worker_until_it_ends():
    async def scenario() -> None:
        pool = _Pool(ServiceSettings(workers=1, queue=0))
        admission = Admission(pool)
        loop = asyncio.get_running_loop()
        ticket = admission.admit()
        with pytest.raises(ServiceError) as late:
            await ticket.run(_job(), deadline=loop.time() + 0.05, gone=loop.create_future())
        assert late.value.status == 504 and late.value.code == "deadline_exceeded"
        ticket.close()
        assert admission.admitted == 1 and admission.running == 1  # still computing: still counted
        with pytest.raises(ServiceError):
            admission.admit()
        pool.jobs[0].set_result(b"late")
        await _until(lambda: admission.admitted == 0)
        assert admission.running == 0
        ticket = admission.admit()
        gone = loop.create_future()
        loop.call_later(0.05, gone.set_result, None)
        with pytest.raises(ClientGone):
            await ticket.run(_job(), deadline=loop.time() + 5, gone=gone)
        ticket.close()
        pool.jobs[1].set_result(b"unread")
        await _until(lambda: admission.admitted == 0)

    asyncio.run(scenario())


def test_waiting_for_a_worker_past_the_deadline_is_a_504_and_frees_the_place():
    async def scenario() -> None:
        pool = _Pool(ServiceSettings(workers=1, queue=1))
        admission = Admission(pool)
        loop = asyncio.get_running_loop()
        busy = admission.admit()
        task = asyncio.ensure_future(busy.run(_job(), deadline=loop.time() + 5, gone=loop.create_future()))
        await _until(lambda: len(pool.jobs) == 1)
        queued = admission.admit()
        with pytest.raises(ServiceError) as late:
            await queued.run(_job(), deadline=loop.time() + 0.05, gone=loop.create_future())
        assert late.value.code == "deadline_exceeded" and "waiting for a worker" in late.value.message
        queued.close()
        assert admission.waiting == 0 and len(pool.jobs) == 1
        pool.jobs[0].set_result(b"done")
        assert await task == b"done"
        busy.close()
        assert admission.admitted == 0

    asyncio.run(scenario())


@pytest.mark.parametrize("change", [dict(workers=0), dict(queue=-1), dict(max_body_bytes=0), dict(deadline_s=0),
                                    dict(deadline_s=float("nan")), dict(port=70000), dict(pool="fork"),
                                    dict(model="mine.npz"), dict(reasoner="oracle"), dict(token=""),
                                    dict(token="two words"), dict(workers=True)])
def test_settings_check_themselves(change):
    with pytest.raises(InputError, match="expected"):
        ServiceSettings(**change)


def test_the_token_is_hidden_and_its_file_must_be_private(tmp_path):
    assert "secret" not in repr(ServiceSettings(token="secret"))
    path = tmp_path / "token"
    path.write_text("  secret\n")
    path.chmod(0o644)
    with pytest.raises(InputError, match="chmod 600"):
        read_token(path)
    path.chmod(0o600)
    assert read_token(path) == "secret"
    path.write_text("\n")
    with pytest.raises(InputError, match="empty"):
        read_token(path)
    with pytest.raises(InputError, match="cannot read"):
        read_token(tmp_path / "missing")


def test_every_library_error_has_a_status_and_request_errors_are_4xx():
    classes = [c for _, c in inspect.getmembers(errors, inspect.isclass) if issubclass(c, errors.AffordGraspError)]
    for kind in classes:
        exc = kind("expected X, got Y") if kind is not errors.OutputError else kind("cannot write /srv/x")
        mapped = library_error(exc)
        assert mapped.code == next(code for k, _, code in ERROR_STATUS if isinstance(exc, k))
        provoked_by_requests = issubclass(kind, (errors.InputError, errors.CloudFormatError, errors.FitError))
        assert (400 <= mapped.status < 500) == provoked_by_requests, kind
    assert len({code for _, _, code in ERROR_STATUS}) == len(ERROR_STATUS)  # codes are distinct


def test_server_paths_are_replaced_in_messages_and_bodies_are_one_line():
    mapped = library_error(errors.CloudFormatError("/tmp/affordgrasp-x/abc.pcd: truncated"),
                           names={"/tmp/affordgrasp-x/abc.pcd": "cloud"})
    assert mapped.message == "cloud: truncated" and mapped.status == 400
    body = error_body("bad_json", "line one\nline two")
    assert body.count(b"\n") == 1 and json.loads(body) == {"error": {"code": "bad_json", "message": "line one line two"}}
