"""The cloud every format test round-trips."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def cloud() -> tuple[np.ndarray, np.ndarray]:
    """(257, 3) float64 points and (257, 3) uint8 colors."""
    rng = np.random.default_rng(7)
    return rng.normal(scale=0.3, size=(257, 3)), rng.integers(0, 256, size=(257, 3), dtype=np.uint8)
