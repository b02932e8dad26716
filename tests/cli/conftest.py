"""Fixtures shared by the command tests."""

from __future__ import annotations

import pytest

from affordgrasp.datasets.builtin import build_builtin


@pytest.fixture(scope="session")
def small_builtin(tmp_path_factory):
    """A built-in data set of five objects (three to train on, two held out), two views each."""
    root = tmp_path_factory.mktemp("builtin") / "set"
    build_builtin(root, views=2, elevations_deg=(45.0,), objects=["mug", "soccer_ball", "jenga_block", "lemon", "domino"],
                  seed=0)
    return root
