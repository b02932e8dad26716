"""Fixtures of the service tests: clouds and images as files' bytes, an in-process app (with a
token), and real servers on 127.0.0.1 in subprocesses."""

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
from tests.service.helpers import MAX_BODY, TOKEN, wait_ready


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
def app_client() -> Iterator:
    """An in-process app (one thread worker, queue 2, 2 MB bodies, a token); its client sends the token."""
    from fastapi.testclient import TestClient

    settings = ServiceSettings(pool="thread", workers=1, queue=2, max_body_bytes=MAX_BODY, deadline_s=60.0,
                               token=TOKEN)
    with TestClient(create_app(settings), headers={"Authorization": f"Bearer {TOKEN}"}) as client:
        wait_ready(client.get)
        yield client


