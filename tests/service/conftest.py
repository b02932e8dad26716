"""Fixtures of the service tests: clouds and images as files' bytes, an in-process app (with a
token), and real servers on 127.0.0.1 in subprocesses.

The real servers take long to start (each of their workers loads the models), and a test
waiting for them does nothing else meanwhile. So when the run includes a test that uses them,
they are started in the background as soon as the in-process app is ready (the backbone's runtime
graph is then in the session's cache, to be read rather than written again): their models load
on the core the in-process tests leave free, and the ``servers`` fixture finds them ready or
nearly so.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from affordgrasp.io.clouds import write_cloud
from affordgrasp.service import ServiceSettings, create_app
from affordgrasp.service.worker import warm_cloud
from tests.service.helpers import MAX_BODY, TOKEN, Server, wait_ready

# The pair started in the background, until the ``servers`` fixture takes it; and whether a
# pair was started at all (a run that used the servers before the app needs no second pair).
_BACKGROUND: list[tuple[Server, Server]] = []
_STARTED: list[bool] = []


def _start_servers(folder: Path) -> tuple[Server, Server]:
    """A: two worker processes, queue 6, a token, a long deadline. B: one thread worker, queue 1,
    a 1 MB body limit and a 3 s deadline. Both start at once (their models load side by side)."""
    _STARTED.append(True)
    token = folder / "token"
    token.write_text("a-token\n")
    token.chmod(0o600)
    a = Server("--workers", "2", "--queue", "6", "--deadline", "300", "--grace", "300", "--token-file", str(token),
               log=folder / "a.log")
    b = Server("--workers", "1", "--queue", "1", "--deadline", "3", "--max-body-mb", "1", "--pool", "thread",
               log=folder / "b.log")
    return a, b


def _start_servers_in_background(request: pytest.FixtureRequest) -> None:
    """Start the real servers now if a test of this run will use them and they are not yet started."""
    if _STARTED or not any("servers" in getattr(item, "fixturenames", ()) for item in request.session.items):
        return
    folder = request.getfixturevalue("tmp_path_factory").mktemp("servers")
    _BACKGROUND.append(_start_servers(folder))


def pytest_sessionfinish(session: pytest.Session) -> None:
    """Stop servers started in the background whose tests never ran (a run stopped early)."""
    while _BACKGROUND:
        for server in _BACKGROUND.pop():
            server.stop()


@pytest.fixture(scope="session")
def points() -> np.ndarray:
    return warm_cloud(seed=3)


@pytest.fixture(scope="session")
def cloud_files(points, tmp_path_factory) -> dict[str, Path]:
    """The same cloud as PCD (with colors), PLY and NPY files."""
    folder = tmp_path_factory.mktemp("clouds")
    colors = np.full(points.shape, 120, dtype=np.uint8)
    files = {"pcd": write_cloud(folder / "mug.pcd", points, colors_rgb=colors),
             "ply": write_cloud(folder / "mug.ply", points)}
    np.save(folder / "mug.npy", points)
    files["npy"] = folder / "mug.npy"
    return files


@pytest.fixture(scope="session")
def crop_png() -> bytes:
    rng = np.random.default_rng(0)
    buffer = io.BytesIO()
    Image.fromarray(rng.integers(0, 256, size=(48, 48, 3), dtype=np.uint8)).save(buffer, format="PNG")
    return buffer.getvalue()


@pytest.fixture(scope="session")
def app_client(request: pytest.FixtureRequest) -> Iterator:
    """An in-process app (one thread worker, queue 2, 2 MB bodies, a token); its client sends the
    token. Once it is ready, the real servers start in the background if the run needs them."""
    from fastapi.testclient import TestClient

    settings = ServiceSettings(pool="thread", workers=1, queue=2, max_body_bytes=MAX_BODY, deadline_s=60.0,
                               token=TOKEN)
    with TestClient(create_app(settings), headers={"Authorization": f"Bearer {TOKEN}"}) as client:
        wait_ready(client.get)
        _start_servers_in_background(request)
        yield client


@pytest.fixture(scope="module")
def servers(tmp_path_factory) -> Iterator[tuple[Server, Server]]:
    """The two real servers of :func:`_start_servers`, ready (the pair started in the background,
    if it was); stopped after the module's tests."""
    a, b = _BACKGROUND.pop() if _BACKGROUND else _start_servers(tmp_path_factory.mktemp("servers"))
    try:
        a.wait_ready()
        b.wait_ready()
        yield a, b
    finally:
        a.stop()
        b.stop()
