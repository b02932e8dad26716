"""Shared test settings: deterministic hypothesis runs, sized for a 2-core CI machine, and a
user cache of the session's own."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci",
    derandomize=True,
    deadline=None,
    max_examples=25,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("ci")


@pytest.fixture(scope="session", autouse=True)
def _user_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Whatever the library keeps per machine (the backbone's runtime graph) goes to a folder
    of this session, not to the user's cache; subprocesses inherit it."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("AFFORDGRASP_CACHE_DIR", str(tmp_path_factory.mktemp("user-cache")))
        yield
