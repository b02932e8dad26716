"""Real servers on 127.0.0.1 in subprocesses: the concurrency cap, a slow client, clients that
leave mid-request, bodies far too large, the Python client, and SIGTERM with requests in flight."""

from __future__ import annotations

import io
import json
import re
import signal
import socket
import threading
import time

import httpx
import jsonschema
import numpy as np
import pytest

from affordgrasp.client import ServiceClient, ServiceRequestError
from tests.service.helpers import SCHEMA

NPY = {"Content-Type": "application/x-npy"}


def _npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


def _fit_body(points: np.ndarray) -> bytes:
    return _npy(points[::4])


def _good_fit(url: str, points: np.ndarray) -> None:
    """A good request is answered (after waiting out any 503, as a client should)."""
    for _ in range(100):
        answer = httpx.post(f"{url}/v1/fit", content=_fit_body(points), headers=NPY, timeout=30)
        if answer.status_code != 503:
            break
        time.sleep(float(answer.headers["Retry-After"]) / 4)
    assert answer.status_code == 200, answer.text
    assert answer.json()["points"] > 100


def _metric(url: str, name: str, headers=None) -> float:
    text = httpx.get(f"{url}/metrics", headers=headers or {}, timeout=10).text
    match = re.search(rf"^{name} (\S+)$", text, re.MULTILINE)
    return float(match.group(1)) if match else 0.0


def _raw(port: int, head: bytes, *, timeout_s: float = 30.0) -> bytes:
    """Send ``head`` on a fresh connection and read until the server closes it or the answer is complete."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout_s) as connection:
        connection.sendall(head)
        received = b""
        while b"\r\n\r\n" not in received or not received.rstrip().endswith(b"}"):
            chunk = connection.recv(65536)
            if not chunk:
                break
            received += chunk
    return received


def test_beyond_the_cap_is_503_with_retry_after(servers, points):
    _, b = servers
    body = _fit_body(points)
    start = threading.Barrier(6)
    answers: list[httpx.Response] = []

    def call() -> None:
        start.wait()
        answers.append(httpx.post(f"{b.url}/v1/fit", content=body, headers=NPY, timeout=60))

    threads = [threading.Thread(target=call) for _ in range(6)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    statuses = sorted(a.status_code for a in answers)
    assert set(statuses) <= {200, 503} and 200 in statuses and 503 in statuses, statuses
    for answer in answers:
        if answer.status_code == 503:
            assert answer.headers["Retry-After"] == "1" and answer.json()["error"]["code"] == "overloaded"
    _good_fit(b.url, points)


def test_a_slow_client_gets_408_at_the_deadline(servers, points):
    _, b = servers
    head = (b"POST /v1/fit HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/x-npy\r\n"
            b"Content-Length: 100000\r\n\r\n" + _fit_body(points)[:1000])
    answer = _raw(b.port, head)
    assert answer.startswith(b"HTTP/1.1 408"), answer[:200]
    assert json.loads(answer.split(b"\r\n\r\n", 1)[1])["error"]["code"] == "request_timeout"
    _good_fit(b.url, points)


def test_clients_that_leave_mid_body_and_mid_computation(servers, points):
    _, b = servers
    before = _metric(b.url, "affordgrasp_client_disconnects_total")
    body = _npy(points)
    for sent in (body[: len(body) // 2], body):  # half the body; the whole body, then gone while computing
        with socket.create_connection(("127.0.0.1", b.port)) as connection:
            connection.sendall(b"POST /v1/predict HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/x-npy\r\n"
                               + f"Content-Length: {len(body)}\r\n\r\n".encode() + sent)
            time.sleep(0.2)
    stop = time.monotonic() + 60
    while _metric(b.url, "affordgrasp_client_disconnects_total") < before + 2 and time.monotonic() < stop:
        time.sleep(0.2)
    # The client gone mid-body is always seen; the one gone mid-computation only when the
    # prediction outlasts its 0.2 s (on a quiet machine it may be answered first).
    assert before + 1 <= _metric(b.url, "affordgrasp_client_disconnects_total") <= before + 2
    _good_fit(b.url, points)


def test_a_200_mb_body_is_refused_before_it_is_sent_and_a_streamed_one_while_it_streams(servers, points):
    _, b = servers
    answer = _raw(b.port, b"POST /v1/fit HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/x-npy\r\n"
                          b"Content-Length: 209715200\r\n\r\n")
    assert answer.startswith(b"HTTP/1.1 413"), answer[:200]
    streamed = httpx.post(f"{b.url}/v1/fit", content=iter([b"\0" * 2**16] * 48), headers=NPY, timeout=30)  # 3 MB
    assert streamed.status_code == 413 and streamed.json()["error"]["code"] == "body_too_large"
    _good_fit(b.url, points)


def test_the_python_client(servers, cloud_files, points, crop_png, tmp_path):
    a, _ = servers
    client = ServiceClient(a.url, token="a-token")
    assert client.health()["status"] == "alive" and client.ready()
    crop = tmp_path / "crop.png"
    crop.write_bytes(crop_png)
    payload = client.predict(cloud_files["pcd"], image=crop, room="kitchen", viewpoint=(0.0, 0.0, 0.0))
    jsonschema.validate(payload, SCHEMA)
    assert payload["attributes"]["environment"]["best"] == "kitchen"
    by_points = client.predict(points=points, frame="wrist")
    assert by_points["frame_id"] == "wrist"
    fitted = client.fit(cloud_files["ply"].read_bytes(), cloud_format="ply", name="mug")
    assert fitted["cloud"] == "mug"
    assert "affordgrasp_requests_total" in client.metrics()
    with pytest.raises(ServiceRequestError) as wrong:
        ServiceClient(a.url, token="not-it").fit(cloud_files["npy"])
    assert wrong.value.status == 401 and wrong.value.code == "unauthorized"
    with pytest.raises(ServiceRequestError) as unknown:
        client.predict(cloud_files["npy"], room="moon")
    assert unknown.value.status == 422 and unknown.value.code == "unknown_label"
    with pytest.raises(ServiceRequestError) as gone:
        ServiceClient("http://127.0.0.1:9", timeout_s=2).health()
    assert gone.value.code == "unreachable"


def test_sigterm_with_8_requests_in_flight_answers_all_and_exits_0(servers, cloud_files):
    a, _ = servers
    headers = {**NPY, "Authorization": "Bearer a-token"}
    body = cloud_files["npy"].read_bytes()
    answers: list[httpx.Response] = []
    threads = [threading.Thread(target=lambda: answers.append(
        httpx.post(f"{a.url}/v1/predict", content=body, headers=headers, timeout=300))) for _ in range(8)]
    for thread in threads:
        thread.start()
    stop = time.monotonic() + 60
    auth = {"Authorization": "Bearer a-token"}
    while time.monotonic() < stop:
        in_flight = _metric(a.url, "affordgrasp_queue_depth", auth) + _metric(a.url, "affordgrasp_jobs_running", auth)
        # All 8 in flight, or (on a fast machine) every request either in flight or answered.
        answered = len(answers)
        if in_flight >= 1 and in_flight + answered >= 8:
            break
        time.sleep(0.01)
    assert in_flight >= 1 and in_flight + answered >= 8
    a.process.send_signal(signal.SIGTERM)
    for thread in threads:
        thread.join(timeout=300)
    assert [r.status_code for r in answers] == [200] * 8, [r.text[:200] for r in answers]
    for answer in answers:
        jsonschema.validate(answer.json(), SCHEMA)
    with pytest.raises(httpx.HTTPError):  # no longer listening
        httpx.post(f"{a.url}/v1/predict", content=body, headers=headers, timeout=10).raise_for_status()
    assert a.process.wait(timeout=300) == 0, a.log.read_text()
